"""The stepper of one rain run: builds the model, the particles and the effects' state, and
launches the substeps.

The substep loop runs without the host: the device clock (:mod:`stainbake.kernels.clock`) picks
each dt and the rain it brings, and free slots come from a device stack.  The host launches
chunks of :data:`CHUNK_STEPS` substeps, each opened by a sort of the particles by grid cell
(:mod:`stainbake.kernels.order`); on CUDA a chunk is captured once as a graph and replayed.
Between chunks the host reads back the time and the step count only.  A launch log
(``launches``) and the allocation table (``arrays``) let tests check that a disabled effect
costs nothing.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import warp as wp

from stainbake.effects import enabled, in_stage
from stainbake.grid import GridSpec
from stainbake.kernels import cells as cell_grid
from stainbake.kernels import clock as clk
from stainbake.kernels import sph
from stainbake.sdf import SdfGrid
from stainbake.sim import diagnostics as diag
from stainbake.sim.compose import kernels_for
from stainbake.sim.emitter import make_rain, rain_velocities
from stainbake.sim.model import SimModel
from stainbake.sim.particles import Particles
from stainbake.sim.result import SimResult
from stainbake.sim.settings import SimSettings
from stainbake.sim.threads import SplitLauncher, cpu_threads

#: Substeps per chunk: one sort by cell and one host read-back (time, steps) per chunk.
CHUNK_STEPS = 32
#: Entries of the device dt log; the host reads it before it could wrap.
DT_LOG_SIZE = 4096
#: On CUDA, runs of at most this many particle slots take the row-lane path (sph.RowSums: 9
#: threads a particle for the neighbour walks; measured faster there, BENCHMARKS.md).
ROW_LANES_MAX_SLOTS = 32768
#: On CUDA, build the cell grid with the counting sort (Particles.use_count_sort) on grids of at
#: most cells.COUNT_SORT_MAX_CELLS cells: on an H100 the same grid to the bit, and 8k slots
#: 0.116 -> 0.087 ms per substep, 1.1 M 1.71 -> 1.67 ms (BENCHMARKS.md, log 30).  The CPU keeps
#: the radix sort (faster there).
COUNT_SORT_ON_CUDA = True
#: Spin-up: the water on the wall is compared between successive intervals of this length (s).
STEADY_INTERVAL = 0.2


def counting_sort_on(hash_grid_dim: int) -> bool:
    """Whether a CUDA solver builds its cell grid of ``hash_grid_dim``^3 cells with the counting
    sort (else the radix sort); the CPU always takes the radix sort."""
    return COUNT_SORT_ON_CUDA and hash_grid_dim ** 3 <= cell_grid.COUNT_SORT_MAX_CELLS


class Solver:
    """One rain simulation on ``wall`` with fields on ``surface`` (see :func:`stainbake.sim.simulate`).

    model: the static :class:`SimModel`; particles: the :class:`Particles`; states: {effect
    name: its device State}; fx: the combined effect struct the kernels receive.
    """

    def __init__(self, wall: SdfGrid, surface: GridSpec, settings: SimSettings,
                 effects: dict[str, object], seed: int, device: str,
                 surface_inputs: dict | None = None):
        if "rain" not in effects:
            raise ValueError("effects must contain 'rain' (use stainbake.effects.parse_effects)")
        self.settings = settings
        self.effects = in_stage(effects, "simulate")     # later stages' effects change no rain
        self.active = enabled(self.effects)
        self.device = device
        self.seed = int(seed)
        self.launches: Counter = Counter()
        self.dt_limited_by: Counter = Counter()
        self.arrays: dict[str, wp.array] = {}
        self.cache: dict = {}             # values effects compute once per run (e.g. exposure)
        self.initial: dict[str, float] = {"water": 0.0}     # kg per conserved quantity
        self.initial_fields: dict[str, np.ndarray] = {}     # kg per cell (flat) per dirt kind
        self.deposits: dict = {}          # dirt kind -> its state (see effects.dirt)
        self.time = 0.0                   # s, the device clock's as of the last read-back
        self.steps = 0
        self.dts: list[float] = []        # dt of every substep (s), read from the device log
        self.neighbour_samples: list[float] = []
        self.live_samples: list[int] = []
        self.kernels = kernels_for(frozenset(self.effects))
        self.model = model = SimModel(wall, surface, settings, device, self.alloc)
        self.wall, self.surface = wall, surface
        self.h, self.l0, self.mass = model.h, model.l0, model.mass
        self.n = settings.max_particles
        self.particles = Particles(self.n, model, self, settings.hash_grid_dim)
        if wp.get_device(device).is_cuda:
            self.particles.use_count_sort(counting_sort_on(settings.hash_grid_dim))
            if self.n <= ROW_LANES_MAX_SLOTS:
                self.use_row_lanes(True)
        #: the neighbour passes on the CPU run on all cores (threads.py); CUDA launches whole
        self.split = self.split_launcher(1 if wp.get_device(device).is_cuda else cpu_threads())
        self.surface_inputs = dict(surface_inputs or {})
        rain = self.effects["rain"]
        self.rain_velocities = rain_velocities(rain, self.active, settings.speed_cap)
        self.rain, self.drops_per_second, self.emitter = make_rain(
            model, rain, self.rain_velocities, self.seed, model.surface_distance(self.launch), self.alloc)
        self.drop_particles = rain.drop_particles
        self.kw_multiplier_max = 1.0      # set by effect adhesion_map
        self.window_start = 0.0           # s: when the surface statistics were last zeroed
        self.spinup: dict = {}
        self.states: dict[str, object] = {}
        self.fx = self.kernels["Effects"]()
        for effect, params in self.active:
            state = effect.allocate(params, self)
            if effect.State is not None:
                setattr(self.fx, effect.name, state)
                self.states[effect.name] = state
                self.particles.effect_arrays += effect.particle_arrays(state)
        if not self.states:
            self.fx.unused = 0
        self._init_clock()
        #: replay chunks as CUDA graphs (CUDA only; the first chunk runs eagerly, compiling the
        #: kernels; a capture that fails falls back to eager launches and says why)
        self.use_graphs = wp.get_device(device).is_cuda
        self.graph_note = "" if self.use_graphs else "not CUDA: eager launches"
        self.graph_replays = 0
        self._graphs: dict[int, tuple] = {}
        self._warm = False
        # tuning switch (benchmarks/bench_sim.py --variants): sort the slots by cell each chunk
        self.sort_particles = True

    def use_row_lanes(self, on: bool) -> None:
        """Take the row-lane path (9 threads a particle walk the neighbours, sph.RowSums) or not;
        before the first chunk (a captured graph keeps the path it was captured with)."""
        self.particles.rows = self.particles.make_rows(on)

    def _init_clock(self) -> None:
        """The device clock (time 0, no end: steps run until a run sets one) and the constants of
        its time step bounds and rain schedule."""
        s = self.settings
        clock = clk.Clock()
        clock.time = self.alloc("clock_time", np.array([0.0, np.inf]))
        clock.dt = self.zeros("clock_dt", 1, float)
        clock.count = self.zeros("clock_count", 4, int)
        clock.dt_log = self.zeros("dt_log", DT_LOG_SIZE, wp.float64)
        clock.limit_log = self.zeros("limit_log", DT_LOG_SIZE, int)
        self.clock = clock
        self.logged_steps = 0             # substeps whose dt the host has read
        bounds = self.dt_bounds(0.0, 0.0)
        effect_bounds = {k: v for k, v in bounds.items() if k in self.effects}
        #: the effect whose acceleration bound is tightest (names the clock's "effect" limit)
        self.limiting_effect = min(effect_bounds, key=effect_bounds.get) if effect_bounds else ""
        limits = clk.StepLimits()
        limits.dt_max = s.dt_max
        limits.cfl_h = s.cfl * self.h
        limits.sound_speed = s.sound_speed
        limits.geometric = bounds["geometric"]
        limits.h = self.h
        limits.viscous = bounds.get("viscous", 0.0)
        limits.effect = effect_bounds.get(self.limiting_effect, 0.0)
        limits.drops_per_second = self.drops_per_second
        limits.drop_particles = self.drop_particles
        # at most ceil(dt_max R) + 1 drops start in one substep; one spare
        per_step = (math.ceil(s.dt_max * self.drops_per_second) + 2) * self.drop_particles
        self.emit_capacity = int(min(per_step, max(self.n, self.drop_particles)))
        limits.emit_capacity = self.emit_capacity
        self.limits = limits

    # --- allocation and launches (also used by the effects) --------------------------------
    def alloc(self, name: str, host: np.ndarray, dtype=None) -> wp.array:
        """A device copy of ``host`` recorded as ``arrays[name]``."""
        if dtype is None:
            dtype = {np.dtype(np.float32): wp.float32, np.dtype(np.float64): wp.float64,
                     np.dtype(np.int32): wp.int32}[np.asarray(host).dtype]
        a = wp.array(host, dtype=dtype, device=self.device)
        self.arrays[name] = a
        return a

    def zeros(self, name: str, n: int, dtype) -> wp.array:
        """``n`` zeros of ``dtype`` on the device, recorded as ``arrays[name]``."""
        a = wp.zeros(n, dtype=dtype, device=self.device)
        self.arrays[name] = a
        return a

    def launch(self, kernel, dim: int, inputs: list) -> None:
        """Launch ``kernel`` on the run's device and count it in ``launches``."""
        wp.launch(kernel, dim=dim, inputs=inputs, device=self.device)
        self.launches[kernel.key.split("__")[-1]] += 1

    def split_launcher(self, threads: int) -> SplitLauncher:
        """A launcher of the neighbour passes in ``threads`` parts, with private copies of what
        the passes share (the counters; the step maxima and the penetration)."""
        p = self.particles
        return SplitLauncher(self.device, threads, [p.counters], [p.step_stats, p.penetration])

    def launch_split(self, kernel, inputs: list) -> None:
        """Launch a neighbour pass (its third and fourth arguments: part, parts) over every slot:
        on the CPU in parts at once on all cores (:mod:`stainbake.sim.threads`)."""
        self.split.launch(kernel, self.n, inputs)
        self.launches[kernel.key.split("__")[-1]] += 1

    def surface_input(self, name: str, default: float) -> np.ndarray:
        """The surface input ``name`` as a flat (ncell,) float32 array (``default`` if absent)."""
        values = self.surface_inputs.get(name)
        if values is None:
            values = np.full(tuple(self.surface.shape), default, np.float32)
        values = np.asarray(values, dtype=np.float32)
        if values.shape != tuple(self.surface.shape):
            raise ValueError(f"surface_inputs[{name!r}] has shape {values.shape}, "
                             f"expected the surface grid's {tuple(self.surface.shape)}")
        return np.ascontiguousarray(values.reshape(-1))

    # --- stepping ---------------------------------------------------------------------------
    def dt_bounds(self, v_max: float, a_max: float) -> dict[str, float]:
        """The time step limits (s) for the current maximum speed and acceleration (the device
        clock evaluates the same formulas); effects' bounds are keyed by the effect's name."""
        s = self.settings
        h = self.h
        nu = s.viscosity / self.model.rho0
        voxel = min(self.wall.spec.voxel_size, self.surface.voxel_size, self.l0)
        bounds = {
            "max": s.dt_max,
            "acoustic": s.cfl * h / (s.sound_speed + v_max),
            "geometric": 0.5 * voxel / s.speed_cap,
        }
        if a_max > 0.0:
            bounds["force"] = 0.25 * math.sqrt(h / a_max)
        if nu > 0.0:
            bounds["viscous"] = 0.125 * h * h / nu
        for effect, params in self.active:
            a = effect.accel_bound(params, self)
            if a > 0.0:
                bounds[effect.name] = 0.25 * math.sqrt(h / a)
        return bounds

    def step(self) -> float:
        """Advance one substep and read it back; returns its dt (s)."""
        self.advance(1)
        self._read_dt_log()
        return self.dts[-1]

    def advance(self, steps: int) -> None:
        """Advance ``steps`` substeps (fewer once the clock reaches a run's end), then read back
        the time and step count.  On CUDA the chunk runs as a CUDA graph captured on first use."""
        if self.use_graphs and self._warm:
            self._replay(steps)
        else:
            self._record_chunk(steps)
            self._warm = True
        self._read_clock()
        if self.steps - self.logged_steps > DT_LOG_SIZE - CHUNK_STEPS:
            self._read_dt_log()

    def _replay(self, steps: int) -> None:
        """Launch the chunk's graph (captured on first use with the launch counts it makes)."""
        if steps not in self._graphs:
            counted, self.launches = self.launches, Counter()
            try:
                with wp.ScopedCapture(device=self.device) as capture:
                    self._record_chunk(steps)
            except Exception as exc:          # a Warp or driver that cannot capture: run eagerly
                self.launches = counted
                self.use_graphs = False
                self.graph_note = f"graph capture failed, eager launches: {exc}"
                self._record_chunk(steps)
                return
            counted, self.launches = self.launches, counted
            self._graphs[steps] = (capture.graph, counted)
            kind = "CUDA" if wp.get_device(self.device).is_cuda else "CPU"
            self.graph_note = f"chunks replayed as {kind} graphs"
        graph, counted = self._graphs[steps]
        wp.capture_launch(graph)
        self.graph_replays += 1
        self.launches.update(counted)

    def _record_chunk(self, steps: int) -> None:
        """Launch (or record) a sort by cell and ``steps`` substeps; no host reads."""
        self.particles.sort_by_cell(self.sort_particles)
        for _ in range(steps):
            self._record_step()

    def _record_step(self) -> None:
        """Launch one substep: clock, rain, cell grid, density, forces (with the contact hooks),
        the effects' exchange (if any), finish."""
        k, p, m = self.kernels, self.particles, self.model
        self.launch(clk.advance_clock, 1, [self.limits, self.clock, p.step_stats])
        self.launch(k["emit"], self.emit_capacity,
                    [m.fluid, self.rain, self.clock, p.free_stack, p.free_top, p.x, p.v, p.alive,
                     p.age, p.water, p.emission, p.book, p.counters, p.last_cell, p.falling,
                     self.fx])
        self.compute_density()
        if p.rows.on:
            self.launch(sph.forces_rows, (int(sph.ROWS), self.n),
                        [p.cells, m.fluid, p.x, p.v, p.alive, p.rho, p.pressure, p.pos4, p.vel4, p.rows])
        self.launch_split(k["forces"], [p.cells, m.fluid, m.tables, m.field,
                                          m.surf, self.clock, p.x, p.v, p.alive, p.rho, p.pressure,
                                          p.wall_sample, p.pos4, p.vel4, p.x_next, p.v_next, p.cell,
                                          p.step_stats, p.penetration, p.counters, p.falling,
                                          p.neighbours, p.neighbour_count, p.rows, self.fx])
        if k["exchange"] is not None:
            self.launch(k["exchange"], self.n, [m.surf, self.clock, p.alive, p.cell, self.fx])
        self.launch(k["finish"], self.n, [m.fluid, m.surf, self.clock, p.x_next, p.v_next, p.x,
                                          p.v, p.alive, p.age, p.water, p.cell, p.book, p.counters,
                                          p.free_stack, p.free_top, p.last_cell, self.fx])

    def compute_density(self) -> None:
        """The cell grid over the current positions, then density, pressure, wall samples and
        each particle's neighbour list (for ``forces``)."""
        p, m = self.particles, self.model
        p.build_cells(pack=True)
        if p.rows.on:
            self.launch(sph.density_rows, (int(sph.ROWS), self.n), [p.cells, m.fluid, p.x, p.alive, p.pos4, p.rows])
        self.launch_split(self.kernels["density"], [p.cells, m.fluid, m.tables,
                                                      m.field, p.x, p.v, p.alive, p.rho, p.pressure,
                                                      p.wall_sample, p.counters, p.pos4, p.vel4,
                                                      p.neighbours, p.neighbour_count, p.rows])

    def _read_clock(self) -> None:
        self.time = float(self.clock.time.numpy()[0])
        self.steps = int(self.clock.count.numpy()[clk.COUNT_STEPS])

    def _read_dt_log(self) -> None:
        """Append the substeps not yet read to ``dts`` and ``dt_limited_by``."""
        new = self.steps - self.logged_steps
        if new <= 0:
            return
        slots = np.arange(self.logged_steps, self.steps) % DT_LOG_SIZE
        self.dts.extend(self.clock.dt_log.numpy()[slots].tolist())
        for index in self.clock.limit_log.numpy()[slots]:
            name = clk.LIMITS[int(index)]
            self.dt_limited_by[self.limiting_effect if name == "effect" else name] += 1
        self.logged_steps = self.steps

    def _set_end(self, end: float) -> None:
        """Where the device clock stops (s); inf: no end (single steps)."""
        self.clock.time.assign(np.array([self.time, end]))

    def run(self, duration: float, progress=None, sample_every: int = 200) -> None:
        """Step until ``duration`` simulated seconds (the last substep may pass it, as a host loop
        would); progress(fraction) and diagnostics about every ``sample_every`` substeps."""
        end = self.time + duration
        self._set_end(end)
        next_sample = (self.steps // sample_every + 1) * sample_every
        try:
            while self.time < end - 1e-12:
                self.advance(CHUNK_STEPS)
                if self.steps >= next_sample:
                    next_sample = (self.steps // sample_every + 1) * sample_every
                    self.sample_diagnostics()
                    if progress is not None:
                        progress(min(1.0, self.time / end))
        finally:
            self._set_end(math.inf)
        self._read_dt_log()
        self.sample_diagnostics()
        if progress is not None:
            progress(1.0)

    def wall_water_seconds(self) -> float:
        """Water in contact with the wall x time since the start (kg s): the sum of the book's
        sph.CONTACT_STRIPES slots."""
        return float(self.particles.book.numpy()[sph.BOOK_WATER_CONTACT:].sum())

    def spin_up(self, progress=None) -> dict:
        """Rain until the water on the wall is steady: its mean over an interval of
        STEADY_INTERVAL differs from the previous interval's by less than ``steady_tolerance``
        of it (and is not zero), or ``spinup_max`` seconds have passed.  Then the surface
        statistics are zeroed: the averaging window starts.  Returns what happened (bake.json)."""
        s = self.settings
        means: list[float] = []
        steady = self.drops_per_second <= 0        # no rain: nothing to wait for
        while not steady and self.time < s.spinup_max - 1e-12:
            before, t0 = self.wall_water_seconds(), self.time
            self.run(min(STEADY_INTERVAL, s.spinup_max - self.time))
            means.append((self.wall_water_seconds() - before) / max(self.time - t0, 1e-12))
            if progress is not None:
                progress(min(1.0, self.time / max(s.spinup_max, 1e-12)))
            if len(means) >= 2 and means[-1] > 0 and abs(means[-1] - means[-2]) <= s.steady_tolerance * means[-1]:
                steady = True
                break
        self.model.reset_statistics()
        self.window_start = self.time
        self.spinup = {"seconds": self.time, "steady": steady, "wall_water_kg": means,
                       "interval_s": STEADY_INTERVAL, "tolerance": s.steady_tolerance}
        return self.spinup

    def sample_diagnostics(self) -> None:
        """Record the live count and the mean neighbour count (a pass over the cell grid)."""
        p = self.particles
        nbr = self.arrays.get("neighbours")
        if nbr is None:
            nbr = self.zeros("neighbours", self.n, int)
        p.build_cells(pack=True)
        self.launch(sph.count_neighbours, self.n, [p.cells, p.pos4, p.alive, self.h, nbr])
        counts = nbr.numpy()
        live = counts >= 0
        self.live_samples.append(int(live.sum()))
        if live.any():
            self.neighbour_samples.append(float(counts[live].mean()))

    # --- read-back --------------------------------------------------------------------------
    def kernel_source(self) -> str:
        """Generated C++ source of this effect set's step module, as compiled for ``device``
        (read back from Warp's kernel cache; for tests of the effect specialisation)."""
        module = self.kernels["emit"].module
        block_dim = 1 if wp.get_device(self.device).is_cpu else None   # as wp.launch does on CPU
        module.load(self.device, block_dim)
        folder = Path(wp.config.kernel_cache_dir) / module.get_module_identifier(block_dim)
        sources = sorted(folder.glob("*.cpp")) + sorted(folder.glob("*.cu"))
        if not sources:
            raise FileNotFoundError(f"no generated source for module {module.name} in {folder}")
        return sources[0].read_text()

    def ledgers(self) -> dict[str, dict[str, float]]:
        """Conservation ledgers (kg, float64): surface + particles + lost = initial + rain_borne,
        water first, then the effects' in registry order."""
        live = self.particles.alive.numpy() == 1
        terms = {"water": diag.water_terms(self.particles, live)}
        for effect, params in self.active:
            effect.ledger(self.states.get(effect.name), self, live, terms)
        return {name: diag.close(t) for name, t in terms.items()}

    def diagnostics(self) -> dict:
        self._read_dt_log()
        dts = np.asarray(self.dts) if self.dts else np.zeros(1)
        out = {
            "steps": self.steps,
            "simulated_time_s": self.time,
            "dt_min_s": float(dts.min()), "dt_median_s": float(np.median(dts)),
            "dt_max_s": float(dts.max()),
            "particles_live_end": self.live_samples[-1] if self.live_samples else 0,
            "particles_live_max": max(self.live_samples) if self.live_samples else 0,
            **diag.counters(self.particles),
            "dt_limited_by": dict(self.dt_limited_by),
            "mean_neighbours": float(np.mean(self.neighbour_samples)) if self.neighbour_samples else 0.0,
            "rest_density": self.model.rho0, "sound_speed": self.settings.sound_speed,
            "h": self.h, "particle_mass": self.mass,
            "emitter": self.emitter,
            "effects": sorted(self.effects),
            "launches": dict(self.launches),
            "graphs": {"note": self.graph_note, "replays": self.graph_replays,
                       "steps_per_chunk": CHUNK_STEPS},
        }
        out["warnings"] = diag.warnings(out, self.n, self.drops_per_second, self.time)
        return out

    def result(self) -> SimResult:
        fields = self.model.statistics()
        for effect, params in self.active:
            fields.update(effect.fields(self.states.get(effect.name), self))
        drips, dropped = self.model.drip_links()
        diagnostics = self.diagnostics()
        diagnostics["window_s"] = self.time - self.window_start
        diagnostics["spinup"] = self.spinup
        diagnostics["drip_events_dropped"] = dropped
        if dropped:
            diagnostics["warnings"].append(f"{dropped} drip events did not fit the record; drips are undercounted")
        if self.spinup and not self.spinup["steady"]:
            diagnostics["warnings"].append(
                f"the water on the wall was not steady after {self.spinup['seconds']:.2f} s of spin-up; "
                "raise simulate.spinup_max")
        return SimResult(spec=self.surface, fields=fields, ledgers=self.ledgers(),
                         diagnostics=diagnostics, drips=drips)

    # --- inspection helpers for tests -------------------------------------------------------
    def set_surface_amount(self, kind: str, amount: np.ndarray) -> None:
        """Replace the initial deposit of dirt kind 'insoluble' or 'soluble' (kg per cell,
        surface.shape); only before the first step (the ledger's initial term follows)."""
        if self.steps:
            raise RuntimeError("set_surface_amount is only allowed before the first step")
        host = np.asarray(amount, np.float64).reshape(-1)
        self.deposits[kind].deposit.assign(host)
        self.initial[kind] = float(host.sum())
        self.initial_fields[kind] = host.copy()

    def live_state(self) -> dict[str, np.ndarray]:
        """See :meth:`Particles.live_state`."""
        return self.particles.live_state()

    def place(self, x: np.ndarray, v: np.ndarray | None = None) -> None:
        """See :meth:`Particles.place`."""
        self.particles.place(x, v)
