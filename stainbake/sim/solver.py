"""Orchestration of one rain run: allocation, kernel launches, read-back.

The :class:`Solver` owns the device arrays (only those the enabled effects need), launches the
kernels of :func:`stainbake.kernels.sph.make_kernels` for the enabled effect set, and keeps a
launch log so tests can check that a disabled effect costs nothing.

The substep loop runs without the host: the device clock (:mod:`stainbake.kernels.clock`) picks
each dt and the rain it brings, and free slots come from a device stack.  The host launches
chunks of :data:`CHUNK_STEPS` substeps, each opened by a sort of the particles by grid cell
(:mod:`stainbake.kernels.order`); on CUDA a chunk is captured once as a graph and replayed.
Between chunks the host reads back the time and the step count only.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import warp as wp

from stainbake.grid import GridSpec
from stainbake.kernels import clock as clk
from stainbake.kernels import order, sph
from stainbake.sdf import SdfGrid
from stainbake.sim import tables as tbl
from stainbake.sim.result import SimResult
from stainbake.sim.settings import SimSettings

GRAVITY = 9.81  #: m/s^2, along -z

#: Substeps per chunk: one sort by cell and one host read-back (time, steps) per chunk.
CHUNK_STEPS = 32
#: Entries of the device dt log; the host reads it before it could wrap.
DT_LOG_SIZE = 4096

_tables_cache: dict[tuple[float, float], tbl.WallTables] = {}


def wall_tables_for(l0: float, h: float) -> tbl.WallTables:
    """Wall tables for (l0, h), computed once per process and spacing."""
    key = (round(l0, 12), round(h, 12))
    if key not in _tables_cache:
        _tables_cache[key] = tbl.wall_tables(l0, h)
    return _tables_cache[key]


def cluster_offsets(l0: float) -> np.ndarray:
    """27 offsets of a 3x3x3 lattice (spacing l0), nearest the centre first: (27, 3) m."""
    grid = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], float)
    order = np.argsort((grid ** 2).sum(1), kind="stable")
    return (grid[order] * l0).astype(np.float32)


class Solver:
    """One rain simulation on ``wall`` with fields on ``surface`` (see :func:`stainbake.sim.simulate`)."""

    def __init__(self, wall: SdfGrid, surface: GridSpec, settings: SimSettings,
                 effects: dict[str, object], seed: int, device: str,
                 surface_inputs: dict | None = None):
        if "rain" not in effects:
            raise ValueError("effects must contain 'rain' (use stainbake.sim.effects.parse_effects)")
        self.settings = settings
        self.effects = dict(effects)
        self.device = device
        self.seed = int(seed)
        self.surface = surface
        self.wall = wall
        self.kernels = sph.make_kernels(frozenset(self.effects))
        self.launches: Counter = Counter()
        self.dt_limited_by: Counter = Counter()
        self.arrays: dict[str, wp.array] = {}
        self.time = 0.0                   # s, the device clock's as of the last read-back
        self.steps = 0
        self.dts: list[float] = []        # dt of every substep (s), read from the device log
        self.neighbour_samples: list[float] = []
        self.live_samples: list[int] = []
        s = settings
        self.l0, self.h = s.particle_spacing, s.h
        self.mass = tbl.RHO_WATER * self.l0 ** 3
        self.rho0 = tbl.rest_density(self.l0, self.h)
        self.n = s.max_particles
        self.field = wall.to_warp(device)
        self._init_fluid()
        self._init_tables()
        self._init_particles()
        self._init_surface()
        shell, up, sheltered = self._init_rain()
        self._init_effects(dict(surface_inputs or {}), shell, up, sheltered)
        self._init_clock()
        #: replay chunks as CUDA graphs (CUDA only; the first chunk runs eagerly, compiling the
        #: kernels; a capture that fails falls back to eager launches and says why)
        self.use_graphs = wp.get_device(device).is_cuda
        self.graph_note = "" if self.use_graphs else "not CUDA: eager launches"
        self.graph_replays = 0
        self._graphs: dict[int, tuple] = {}
        self._warm = False
        # tuning switches (benchmarks/bench_sim.py --variants): sort slots by cell each chunk;
        # threads walk particles in the hash grid's order (1) or the slots' (0); grid cell (m)
        self.sort_particles = True
        self.grid_order = 1
        self.grid_cell = self.h

    def _init_fluid(self) -> None:
        """Constants of the fluid (units in sph.Fluid)."""
        s, l0, h, wall = self.settings, self.l0, self.h, self.wall
        c = s.sound_speed
        fluid = sph.Fluid()
        fluid.mass = self.mass
        fluid.h = h
        fluid.poly6_coef = 315.0 / (64.0 * math.pi * h ** 9)
        fluid.spiky_coef = 45.0 / (math.pi * h ** 6)
        fluid.rho0 = self.rho0
        fluid.tait_b = self.rho0 * c * c / 7.0
        fluid.mu = s.viscosity
        fluid.alpha_c_h = s.artificial_viscosity * c * h
        fluid.gravity = wp.vec3(0.0, 0.0, -GRAVITY)
        fluid.d_min = 0.5 * l0
        fluid.contact = s.contact_factor * l0
        fluid.restitution = s.restitution
        fluid.speed_cap = s.speed_cap
        lower, upper = wall.spec.lower, wall.spec.upper
        fluid.lower = wp.vec3(*lower)
        fluid.upper = wp.vec3(*upper)
        fluid.park = wp.vec3(*(lower - 1000.0))
        fluid.max_lifetime = s.max_lifetime
        self.fluid = fluid

    def _init_tables(self) -> None:
        """Wall weight tables for (l0, h), uploaded."""
        table = wall_tables_for(self.l0, self.h)
        self.table_host = table
        tables = sph.Tables()
        tables.density = self._alloc("table_density", table.density.astype(np.float32))
        tables.pressure = self._alloc("table_pressure", table.pressure.astype(np.float32))
        tables.viscosity = self._alloc("table_viscosity", table.viscosity.astype(np.float32))
        tables.adhesion = self._alloc("table_adhesion", table.adhesion.astype(np.float32))
        tables.inv_step = 1.0 / table.step
        self.tables = tables

    def _init_particles(self) -> None:
        """Per-particle arrays every effect set needs; all slots free."""
        s, n = self.settings, self.n
        self.x = self._zeros("x", n, wp.vec3)
        self.v = self._zeros("v", n, wp.vec3)
        self.x_next = self._zeros("x_next", n, wp.vec3)       # forces' output; sort scratch
        self.v_next = self._zeros("v_next", n, wp.vec3)
        self.alive = self._zeros("alive", n, int)
        self.age = self._zeros("age", n, float)
        self.water = self._zeros("water", n, wp.float64)
        self.emission = self._zeros("emission", n, int)   # particle id: emission number, or -1, -2.. placed
        self.rho = self._zeros("rho", n, float)
        self.pressure = self._zeros("pressure", n, float)
        self.wall_sample = self._zeros("wall_sample", n, wp.vec4)
        self.pos4 = self._zeros("pos4", n, wp.vec4)        # (x, p / rho^2) for neighbour loops
        self.vel4 = self._zeros("vel4", n, wp.vec4)        # (v, rho)
        self.cell = self._zeros("cell", n, int)
        self.free_stack = self._zeros("free_stack", n, int)
        self.free_top = self._zeros("free_top", 1, int)
        self.sort_keys = self._zeros("sort_keys", 2 * n, int)   # radix sort needs 2n
        self.sort_perm = self._zeros("sort_perm", 2 * n, int)
        self.scratch64 = self._zeros("scratch64", n, wp.float64)
        self.book = self._zeros("book", sph.BOOK_SIZE, wp.float64)
        self.counters = self._zeros("counters", sph.COUNT_SIZE, int)
        self.step_stats = self._zeros("step_stats", sph.STAT_SIZE, float)
        self.penetration = self._zeros("penetration", 1, float)
        self._launch(sph.park_all, n, [self.fluid, self.x, self.v, self.alive])
        self.next_placed_id = -1          # emission numbers of placed particles: -1, -2, ...
        self.grid = wp.HashGrid(s.hash_grid_dim, s.hash_grid_dim, s.hash_grid_dim, device=self.device)
        if wp.get_device(self.device).is_cuda:
            self.grid.reserve(n)          # no allocation inside a captured graph
        self._rebuild_free_stack(np.zeros(n, np.int32))

    def _init_surface(self) -> None:
        """Surface grid struct with the wetness and flow fields."""
        surface = self.surface
        ncell = int(np.prod(surface.shape))
        self.ncell = ncell
        surf = sph.Surface()
        surf.origin = wp.vec3(*surface.origin)
        surf.inv_voxel = 1.0 / surface.voxel_size
        surf.nx, surf.ny, surf.nz = (int(v) for v in surface.shape)
        surf.wetness = self._zeros("wetness", ncell, float)
        surf.flow = self._zeros("flow", ncell, float)
        self.surf = surf

    def _init_rain(self):
        """Rain velocity (with wind, capped), exposure of the surface cells, emitter.

        Returns the shell weight, upward normal component and sheltered flag per surface cell."""
        s = self.settings
        rain = self.effects["rain"]
        velocity = np.asarray(rain.direction, float)
        velocity = velocity / np.linalg.norm(velocity) * rain.speed
        if "wind" in self.effects:
            velocity = velocity + np.asarray(self.effects["wind"].velocity, float)
        if velocity[2] >= -1e-3:
            velocity[2] = -max(rain.speed, 0.1)
        speed = float(np.linalg.norm(velocity))
        if speed > s.speed_cap:
            velocity *= s.speed_cap / speed
        self.rain_velocity = velocity
        shell, up, sheltered, dist = self._exposure(velocity / np.linalg.norm(velocity))
        self.rain = self._make_rain(rain, velocity, dist)
        return shell, up, sheltered

    def _init_effects(self, surface_inputs: dict, shell, up, sheltered) -> None:
        """Structs and arrays of the enabled effects (Disabled placeholders for the others)."""
        surface, n, ncell = self.surface, self.n, self.ncell
        self.initial: dict[str, float] = {"water": 0.0}
        structs = self.kernels["structs"]
        self.adh = self._disabled()
        self.adh_map = self._disabled()
        self.wind = self._disabled()
        self.evap = self._disabled()
        self.ins = self._disabled()
        self.sol = self._disabled()
        voxel2 = surface.voxel_size ** 2
        if "adhesion" in self.effects:
            self.adh = structs["adhesion"]()
            self.adh.k_w = self.effects["adhesion"].k_w
        self.kw_multiplier_max = 1.0
        if "adhesion_map" in self.effects:
            m = surface_inputs.get("kw_multiplier")
            if m is None:
                m = np.ones(surface.shape, np.float32)
            self.kw_multiplier_max = float(np.max(m)) if np.size(m) else 1.0
            self.adh_map = structs["adhesion_map"]()
            self.adh_map.multiplier = self._alloc("kw_multiplier", self._cells(m, "kw_multiplier"))
            self.adh_map.strength = self.effects["adhesion_map"].strength
        if "wind" in self.effects:
            self.wind = structs["wind"]()
            self.wind.velocity = wp.vec3(*self.effects["wind"].velocity)
            self.wind.inv_tau = 1.0 / self.effects["wind"].drag_time
        if "evaporation" in self.effects:
            p = self.effects["evaporation"]
            self.evap = structs["evaporation"]()
            self.evap.rate = p.rate * self.mass
            self.evap.w_min = p.min_fraction * self.mass
            self.evap.evaporated = self._zeros("evaporated", n, wp.float64)
        if "insoluble_dirt" in self.effects:
            p = self.effects["insoluble_dirt"]
            initial = p.initial_density * voxel2 * shell * (1.0 + p.upward_gain * up
                                                            + p.shelter_gain * sheltered)
            self.ins = structs["insoluble_dirt"]()
            self._fill_dirt(self.ins, "insoluble", initial, p.pickup_rate, p.deposit_rate, p.settle_speed)
        if "soluble_dirt" in self.effects:
            p = self.effects["soluble_dirt"]
            source = surface_inputs.get("soluble_source")
            source = np.zeros(ncell) if source is None else self._cells(source, "soluble_source")
            initial = p.source_density * voxel2 * shell * np.clip(source, 0.0, 1.0)
            self.sol = structs["soluble_dirt"]()
            self._fill_dirt(self.sol, "soluble", initial, p.dissolve_rate, p.deposit_rate, p.settle_speed)
            self.sol.rain_concentration = p.rain_concentration

    def _init_clock(self) -> None:
        """The device clock (time 0, no end: steps run until a run sets one) and the constants of
        its time step bounds and rain schedule."""
        s = self.settings
        clock = clk.Clock()
        clock.time = self._alloc("clock_time", np.array([0.0, np.inf]))
        clock.dt = self._zeros("clock_dt", 1, float)
        clock.count = self._zeros("clock_count", 4, int)
        clock.dt_log = self._zeros("dt_log", DT_LOG_SIZE, wp.float64)
        clock.limit_log = self._zeros("limit_log", DT_LOG_SIZE, int)
        self.clock = clock
        self.logged_steps = 0             # substeps whose dt the host has read
        bounds = self.dt_bounds(0.0, 0.0)
        limits = clk.StepLimits()
        limits.dt_max = s.dt_max
        limits.cfl_h = s.cfl * self.h
        limits.sound_speed = s.sound_speed
        limits.geometric = bounds["geometric"]
        limits.h = self.h
        limits.viscous = bounds.get("viscous", 0.0)
        limits.adhesion = bounds.get("adhesion", 0.0)
        limits.drops_per_second = self.drops_per_second
        limits.drop_particles = self.drop_particles
        # at most ceil(dt_max R) + 1 drops start in one substep; one spare
        per_step = (math.ceil(s.dt_max * self.drops_per_second) + 2) * self.drop_particles
        self.emit_capacity = int(min(per_step, max(self.n, self.drop_particles)))
        limits.emit_capacity = self.emit_capacity
        self.limits = limits

    # --- setup helpers ----------------------------------------------------------------------
    def _alloc(self, name: str, host: np.ndarray, dtype=None) -> wp.array:
        if dtype is None:
            dtype = {np.dtype(np.float32): wp.float32, np.dtype(np.float64): wp.float64,
                     np.dtype(np.int32): wp.int32}[np.asarray(host).dtype]
        a = wp.array(host, dtype=dtype, device=self.device)
        self.arrays[name] = a
        return a

    def _zeros(self, name: str, n: int, dtype) -> wp.array:
        a = wp.zeros(n, dtype=dtype, device=self.device)
        self.arrays[name] = a
        return a

    @staticmethod
    def _disabled():
        d = sph.Disabled()
        d.unused = 0
        return d

    def _cells(self, values, name: str) -> np.ndarray:
        values = np.asarray(values, dtype=np.float32)
        if values.shape != tuple(self.surface.shape):
            raise ValueError(f"surface_inputs[{name!r}] has shape {values.shape}, "
                             f"expected the surface grid's {tuple(self.surface.shape)}")
        return np.ascontiguousarray(values.reshape(-1))

    def _fill_dirt(self, struct, name: str, initial: np.ndarray, k_up: float, k_down: float,
                   settle: float) -> None:
        initial = np.asarray(initial, dtype=np.float64)
        self.initial[name] = float(initial.sum())
        self.initial_fields[name] = initial
        struct.carried = self._zeros(f"{name}_carried", self.n, wp.float64)
        struct.request = self._zeros(f"{name}_request", self.n, wp.float64)
        struct.deposit = self._alloc(f"{name}_deposit", initial, dtype=wp.float64)
        struct.demand = self._zeros(f"{name}_demand", self.ncell, wp.float64)
        struct.k_up = k_up
        struct.k_down = k_down
        struct.settle_speed = settle

    initial_fields: dict

    def _exposure(self, rain_dir: np.ndarray):
        """Shell weight, upward normal component, sheltered flag and distance per surface cell."""
        self.initial_fields = {}
        shell = wp.zeros(self.ncell, dtype=float, device=self.device)
        up = wp.zeros(self.ncell, dtype=float, device=self.device)
        sheltered = wp.zeros(self.ncell, dtype=float, device=self.device)
        reach = float(np.linalg.norm(self.wall.spec.upper - self.wall.spec.lower))
        self._launch(sph.surface_exposure, self.ncell,
                     [self.field, self.surf, wp.vec3(*rain_dir), reach,
                      wp.vec3(*self.wall.spec.lower), wp.vec3(*self.wall.spec.upper),
                      shell, up, sheltered])
        dist = self._surface_distance()
        return (shell.numpy().astype(np.float64), up.numpy().astype(np.float64),
                sheltered.numpy().astype(np.float64), dist)

    def _surface_distance(self) -> np.ndarray:
        """Wall distance at each surface cell centre, sampled with sample_wall (m)."""
        pts = self.surface.centres().reshape(-1, 3).astype(np.float32)
        out = wp.zeros(len(pts), dtype=wp.vec4, device=self.device)
        self._launch(_sample_points, len(pts), [self.field, wp.array(pts, dtype=wp.vec3, device=self.device), out])
        return out.numpy()[:, 0]

    def _make_rain(self, params, velocity: np.ndarray, dist: np.ndarray):
        """Emitter faces of the emission box (the domain inset by l0/2, its top lowered to
        ``emit_height`` above the object): the top rectangle over the footprint (+ margin), shifted
        upwind by the drift of slanted rain, and the upwind side faces.  ``rate`` is the flux
        through a plane perpendicular to the rain, so face f receives rate |v.n_f| / |v| per m^2."""
        centres = self.surface.centres().reshape(-1, 3)
        solid = centres[dist <= 0.5 * self.surface.voxel_size]
        inset = 0.5 * self.l0
        lo = self.wall.spec.lower + inset
        hi = self.wall.spec.upper - inset
        if len(solid) == 0:
            foot_lo, foot_hi, z_top, z_bottom = lo[:2], hi[:2], hi[2], lo[2]
        else:
            foot_lo, foot_hi = solid[:, :2].min(0), solid[:, :2].max(0)
            z_top, z_bottom = solid[:, 2].max(), solid[:, 2].min()
        z = float(np.clip(z_top + params.emit_height, lo[2] + inset, hi[2]))
        unit = velocity / np.linalg.norm(velocity)
        slope = -velocity[:2] / abs(velocity[2])               # horizontal shift per metre of fall
        drifts = [slope * max(z - z_top, 0.0), slope * max(z - z_bottom, 0.0)]
        top_lo = np.maximum(np.minimum(*(foot_lo + dr for dr in drifts)) - params.margin, lo[:2])
        top_hi = np.minimum(np.maximum(*(foot_hi + dr for dr in drifts)) + params.margin, hi[:2])
        size = np.maximum(top_hi - top_lo, 0.0)
        faces = [(np.array([top_lo[0], top_lo[1], z]), np.array([size[0], 0, 0]),
                  np.array([0, size[1], 0]), abs(unit[2]) * size[0] * size[1])]
        height = z - lo[2]
        for axis in (0, 1):
            other = 1 - axis
            origin = lo.copy()
            origin[2] = lo[2]
            if unit[axis] < 0:
                origin[axis] = hi[axis]
            u = np.zeros(3)
            u[other] = hi[other] - lo[other]
            w = np.array([0.0, 0.0, height])
            faces.append((origin, u, w, abs(unit[axis]) * u[other] * height))
        area = np.array([f[3] for f in faces])                # perpendicular-flux areas, m^2
        cdf = np.cumsum(area) / max(area.sum(), 1e-30)
        rain = sph.Rain()
        rain.face_origin = wp.mat33(*np.stack([f[0] for f in faces]).ravel())
        rain.face_u = wp.mat33(*np.stack([f[1] for f in faces]).ravel())
        rain.face_v = wp.mat33(*np.stack([f[2] for f in faces]).ravel())
        rain.face_cdf = wp.vec3(*cdf)
        rain.velocity = wp.vec3(*velocity)
        rain.seed = self.seed
        rain.drop_particles = params.drop_particles
        rain.offsets = self._alloc("drop_offsets", cluster_offsets(self.l0), dtype=wp.vec3)
        self.drops_per_second = params.rate * float(area.sum()) / (self.mass * params.drop_particles)
        rain.drops_per_second = max(self.drops_per_second, 1e-30)
        self.drop_particles = params.drop_particles
        rain.water = self.mass
        self.emitter = {"top_lo": top_lo.tolist(), "top_hi": top_hi.tolist(), "z": z,
                        "face_areas_m2": area.tolist(), "velocity": velocity.tolist(),
                        "drops_per_second": self.drops_per_second}
        return rain

    # --- stepping ---------------------------------------------------------------------------
    def _launch(self, kernel, dim: int, inputs: list) -> None:
        wp.launch(kernel, dim=dim, inputs=inputs, device=self.device)
        self.launches[kernel.key.split("__")[-1]] += 1

    def dt_bounds(self, v_max: float, a_max: float) -> dict[str, float]:
        """The time step limits (s) for the current maximum speed and acceleration (the device
        clock evaluates the same formulas; keys in :data:`stainbake.kernels.clock.LIMITS` order)."""
        s = self.settings
        h = self.h
        nu = s.viscosity / self.rho0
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
        if "adhesion" in self.effects:
            a_adh = self.effects["adhesion"].k_w * float(self.table_host.adhesion[0]) / tbl.RHO_WATER
            if "adhesion_map" in self.effects:
                a_adh *= max(1.0, self.kw_multiplier_max)
            if a_adh > 0.0:
                bounds["adhesion"] = 0.25 * math.sqrt(h / a_adh)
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
        self.sort_by_cell()
        for _ in range(steps):
            self._record_step()

    def _record_step(self) -> None:
        """Launch one substep: clock, rain, hash grid, density, forces (+ exchange pass 1),
        exchange pass 2 (with dirt), finish."""
        k = self.kernels
        self._launch(clk.advance_clock, 1, [self.limits, self.clock, self.step_stats])
        self._launch(k["emit"], self.emit_capacity,
                     [self.fluid, self.rain, self.clock, self.free_stack, self.free_top, self.x,
                      self.v, self.alive, self.age, self.water, self.emission, self.book,
                      self.counters, self.evap, self.ins, self.sol])
        self.compute_density()
        self._launch(k["forces"], self.n, [self.grid.id, self.grid_order, self.fluid, self.tables,
                                            self.field, self.surf, self.clock, self.x, self.v,
                                            self.alive, self.rho, self.pressure, self.wall_sample,
                                            self.pos4, self.vel4, self.x_next, self.v_next,
                                            self.cell, self.step_stats, self.penetration,
                                            self.counters, self.adh, self.adh_map, self.wind,
                                            self.ins, self.sol])
        if k["exchange_apply"] is not None:
            self._launch(k["exchange_apply"], self.n, [self.clock, self.alive, self.cell,
                                                       self.ins, self.sol])
        self._launch(k["finish"], self.n, [self.fluid, self.surf, self.clock, self.x_next,
                                            self.v_next, self.x, self.v, self.alive, self.age,
                                            self.water, self.cell, self.book, self.counters,
                                            self.free_stack, self.free_top, self.evap, self.ins,
                                            self.sol])

    def particle_arrays(self) -> list[wp.array]:
        """Every per-particle array that carries state from one substep to the next."""
        arrays = [self.x, self.v, self.alive, self.age, self.water, self.emission]
        if "evaporation" in self.effects:
            arrays.append(self.evap.evaporated)
        for struct in (self.ins, self.sol):
            if hasattr(struct, "carried"):
                arrays.append(struct.carried)
        return arrays

    def sort_by_cell(self) -> None:
        """Quarantine non-finite particles, sort the slots by hash cell (free slots last),
        permute every state array and rebuild the free-slot stack.  Values that a substep
        recomputes (density, pressure, wall samples, contact cells) are not carried; their
        arrays, and x_next / v_next, serve as the permutation's scratch."""
        n = self.n
        keys, perm = self.sort_keys, self.sort_perm
        self._launch(order.cell_keys, n, [self.fluid.lower, 1.0 / self.h, self.fluid.park,
                                           2.0 * self.h, self.x, self.v, self.alive, keys, perm])
        if not self.sort_particles:
            return                        # quarantine only; the free-slot stack is kept as it is
        wp.utils.radix_sort_pairs(keys, perm, n)
        self.launches["radix_sort"] += 1
        self._launch(order.free_stack_from_sorted, n, [keys, n, self.free_stack, self.free_top])
        scratch = {wp.vec3: [self.x_next, self.v_next], wp.float32: [self.rho], wp.int32: [self.cell],
                   wp.float64: [self.scratch64]}
        for array in self.particle_arrays():
            pool = scratch[array.dtype]
            tmp = pool.pop(0)
            self._launch(order.gather, n, [perm, array, tmp])
            wp.copy(array, tmp)
            pool.append(tmp)

    def compute_density(self) -> None:
        """Hash grid over the current positions, then density, pressure and wall samples."""
        self.grid.build(self.x, self.grid_cell)
        self.launches["hash_grid_build"] += 1
        self._launch(sph.pack_positions, self.n, [self.x, self.pos4])
        self._launch(self.kernels["density"], self.n, [self.grid.id, self.grid_order, self.fluid,
                                                        self.tables, self.field, self.x, self.v,
                                                        self.alive, self.rho, self.pressure,
                                                        self.wall_sample, self.counters, self.pos4,
                                                        self.vel4])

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
            self.dt_limited_by[clk.LIMITS[int(index)]] += 1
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

    def sample_diagnostics(self) -> None:
        """Record the live count and the mean neighbour count (a hash-grid pass)."""
        nbr = self.arrays.get("neighbours")
        if nbr is None:
            nbr = self._zeros("neighbours", self.n, int)
        self.grid.build(self.x, self.h)
        self._launch(sph.count_neighbours, self.n, [self.grid.id, self.x, self.alive, self.h, nbr])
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
        """Conservation ledgers (kg, float64): surface + particles + lost = initial + rain_borne."""
        book = self.book.numpy().astype(np.float64)
        live = self.alive.numpy() == 1
        out = {}
        water_particles = float(self.water.numpy()[live].sum())
        water_lost = float(book[sph.BOOK_WATER_LOST])
        if "evaporation" in self.effects:
            water_lost += float(self.evap.evaporated.numpy()[live].sum())
        out["water"] = _ledger(0.0, float(book[sph.BOOK_WATER_RAIN]), float(book[sph.BOOK_WATER_SURFACE]),
                               water_particles, water_lost)
        if "insoluble_dirt" in self.effects:
            out["insoluble"] = _ledger(self.initial["insoluble"], 0.0,
                                       float(self.ins.deposit.numpy().sum()),
                                       float(self.ins.carried.numpy()[live].sum()),
                                       float(book[sph.BOOK_INSOLUBLE_LOST]))
        if "soluble_dirt" in self.effects:
            out["soluble"] = _ledger(self.initial["soluble"], float(book[sph.BOOK_SOLUBLE_RAIN]),
                                     float(self.sol.deposit.numpy().sum()),
                                     float(self.sol.carried.numpy()[live].sum()),
                                     float(book[sph.BOOK_SOLUBLE_LOST]))
        return out

    def diagnostics(self) -> dict:
        self._read_dt_log()
        counters = self.counters.numpy()
        dts = np.asarray(self.dts) if self.dts else np.zeros(1)
        out = {
            "steps": self.steps,
            "simulated_time_s": self.time,
            "dt_min_s": float(dts.min()), "dt_median_s": float(np.median(dts)),
            "dt_max_s": float(dts.max()),
            "particles_live_end": self.live_samples[-1] if self.live_samples else 0,
            "particles_live_max": max(self.live_samples) if self.live_samples else 0,
            "particles_emitted": int(counters[sph.COUNT_EMITTED]),
            "particles_not_emitted_budget": int(counters[sph.COUNT_NOT_EMITTED]),
            "particles_died": int(counters[sph.COUNT_DIED]),
            "dt_limited_by": dict(self.dt_limited_by),
            "blocked_moves": int(counters[sph.COUNT_BLOCKED]),
            "mean_neighbours": float(np.mean(self.neighbour_samples)) if self.neighbour_samples else 0.0,
            "nan_respawned": int(counters[sph.COUNT_NAN]),
            "speed_capped": int(counters[sph.COUNT_SPEED_CAPPED]),
            "clamped_lookups": int(counters[sph.COUNT_CLAMPED]),
            "penetration_max_m": float(self.penetration.numpy()[0]),
            "rest_density": self.rho0, "sound_speed": self.settings.sound_speed,
            "h": self.h, "particle_mass": self.mass,
            "emitter": self.emitter,
            "effects": sorted(self.effects),
            "launches": dict(self.launches),
            "graphs": {"note": self.graph_note, "replays": self.graph_replays,
                       "steps_per_chunk": CHUNK_STEPS},
        }
        out["warnings"] = self._warnings(out)
        return out

    def _warnings(self, diag: dict) -> list[str]:
        """One line per guard that fired (copied into bake.json by the pipeline)."""
        out = []
        if diag["nan_respawned"]:
            out.append(f"{diag['nan_respawned']} particles had a non-finite (NaN) state and were "
                       "respawned; what they carried was booked as lost")
        if diag["particles_not_emitted_budget"]:
            out.append(f"{diag['particles_not_emitted_budget']} rain particles were not emitted: the "
                       f"particle budget was full (max_particles = {self.n}, live at most "
                       f"{diag['particles_live_max']}); raise simulate.max_particles")
        if diag["clamped_lookups"]:
            out.append(f"{diag['clamped_lookups']} wall look-ups came from inside the wall (clamped to "
                       f"d = 0; deepest {diag['penetration_max_m']:.3g} m); particles were projected out")
        if diag["blocked_moves"]:
            out.append(f"{diag['blocked_moves']} moves into features too thin for a wall normal were "
                       "blocked (knife edges, sheets thinner than ~2 voxels)")
        if self.drops_per_second > 0 and diag["particles_emitted"] == 0 and self.time > 0.1:
            out.append("no rain entered the domain: check rain.direction, wind and the grid padding")
        return out

    def result(self) -> SimResult:
        shape = tuple(self.surface.shape)
        fields = {
            "wetness": self.surf.wetness.numpy().reshape(shape).astype(np.float32),
            "flow": self.surf.flow.numpy().reshape(shape).astype(np.float32),
        }
        if "insoluble_dirt" in self.effects:
            fields["insoluble"] = self.ins.deposit.numpy().reshape(shape).astype(np.float32)
            fields["insoluble_initial"] = self.initial_fields["insoluble"].reshape(shape).astype(np.float32)
        if "soluble_dirt" in self.effects:
            fields["soluble"] = self.sol.deposit.numpy().reshape(shape).astype(np.float32)
            fields["soluble_initial"] = self.initial_fields["soluble"].reshape(shape).astype(np.float32)
        return SimResult(spec=self.surface, fields=fields, ledgers=self.ledgers(),
                         diagnostics=self.diagnostics())

    # --- inspection helpers for tests -------------------------------------------------------
    def set_surface_amount(self, name: str, amount: np.ndarray) -> None:
        """Replace the initial deposit of 'insoluble' or 'soluble' (kg per cell, surface.shape);
        only before the first step (the ledger's initial term follows)."""
        if self.steps:
            raise RuntimeError("set_surface_amount is only allowed before the first step")
        struct = {"insoluble": self.ins, "soluble": self.sol}[name]
        host = np.asarray(amount, np.float64).reshape(-1)
        struct.deposit.assign(host)
        self.initial[name] = float(host.sum())
        self.initial_fields[name] = host.copy()

    def live_state(self) -> dict[str, np.ndarray]:
        """Host copies of the live particles' state: x, v (m, m/s), rho, pressure, wall (d, n).

        ``index`` is each particle's slot now (slots are re-sorted by cell every chunk, so use it
        only until the next step); ``id`` names a particle for its whole life (its emission
        number; -1, -2, ... for placed particles)."""
        live = self.alive.numpy() == 1
        ids = self.emission.numpy()[live]
        return {"x": self.x.numpy()[live], "v": self.v.numpy()[live],
                "rho": self.rho.numpy()[live], "pressure": self.pressure.numpy()[live],
                "wall": self.wall_sample.numpy()[live], "index": np.nonzero(live)[0],
                "id": ids, "emission": ids, "age": self.age.numpy()[live]}

    def place(self, x: np.ndarray, v: np.ndarray | None = None) -> None:
        """Put particles at x (P, 3) with velocity v into the first free slots (tests, tanks)."""
        x = np.asarray(x, np.float32)
        v = np.zeros_like(x) if v is None else np.asarray(v, np.float32)
        alive = self.alive.numpy()
        free = np.nonzero(alive == 0)[0][: len(x)]
        if len(free) < len(x):
            raise ValueError("not enough free particle slots")
        xs, vs = self.x.numpy(), self.v.numpy()
        xs[free], vs[free] = x, v
        alive[free] = 1
        water = self.water.numpy()
        water[free] = self.mass
        book = self.book.numpy()
        book[sph.BOOK_WATER_RAIN] += self.mass * len(x)
        for arr, host in ((self.x, xs), (self.v, vs), (self.alive, alive), (self.water, water),
                          (self.book, book)):
            arr.assign(host)
        age = self.age.numpy()
        age[free] = 0.0
        self.age.assign(age)
        emission = self.emission.numpy()
        emission[free] = self.next_placed_id - np.arange(len(free))
        self.next_placed_id -= len(free)
        self.emission.assign(emission)
        self._rebuild_free_stack(alive)

    def _rebuild_free_stack(self, alive: np.ndarray) -> None:
        """Free-slot stack from host statuses (lowest free slot on top)."""
        free = np.nonzero(alive == 0)[0].astype(np.int32)
        stack = np.zeros(self.n, np.int32)
        stack[: len(free)] = free[::-1]
        self.free_stack.assign(stack)
        self.free_top.assign(np.array([len(free)], np.int32))


@wp.kernel(enable_backward=False)
def _sample_points(field: sph.WallField, points: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec4)):
    i = wp.tid()
    out[i] = sph.sample_wall(field, points[i])


def _ledger(initial: float, rain_borne: float, surface: float, particles: float, lost: float) -> dict:
    total_in = initial + rain_borne
    total_out = surface + particles + lost
    scale = max(abs(total_in), 1e-300)
    return {"initial": initial, "rain_borne": rain_borne, "surface": surface, "particles": particles,
            "lost": lost, "relative_error": abs(total_out - total_in) / scale if total_in else abs(total_out)}
