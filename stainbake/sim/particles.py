"""The changing state of a rain run: per-particle arrays, free slots, the sort by cell.

Slots are re-sorted by grid cell at the start of every chunk (:meth:`Particles.sort_by_cell`),
so a slot index names a particle only until then; ``emission`` names it for its whole life.
Every substep sorts the particles by cell again for the neighbour walks (:meth:`Particles.build_cells`:
sorted positions, not slots, which stay where they are within a chunk).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from stainbake.kernels import cells as cell_grid
from stainbake.kernels import order, sph


class Particles:
    """Per-particle device arrays for ``n`` slots (all free and parked at first).

    x, v (m, m/s) and their next values; alive (0 free, 1 live, 2 non-finite); age (s); water
    (kg, float64); emission (the particle's id); falling (1: a raindrop still at its
    terminal velocity, see sph.forces); rho, pressure, wall samples (d, n), contact cell; the
    cell grid ``cells`` (:mod:`stainbake.kernels.cells`) and, by its sorted positions, the
    packed neighbour state pos4 = (x, p/rho^2), vel4 = (v, rho) and the neighbour lists
    (48, n) and counts `density` writes for `forces`; the free-slot stack; the water ledger
    ``book`` (sph.BOOK_*), counters and per-step stats.
    """

    def __init__(self, n: int, model, sim, hash_grid_dim: int):
        """``sim``: the solver, whose ``zeros``, ``launch`` and ``launches`` it uses."""
        self.n, self.model, self.device, self.sim = n, model, model.device, sim
        zeros, launch, device = sim.zeros, sim.launch, model.device
        self.x = zeros("x", n, wp.vec3)
        self.v = zeros("v", n, wp.vec3)
        self.x_next = zeros("x_next", n, wp.vec3)       # forces' output; sort scratch
        self.v_next = zeros("v_next", n, wp.vec3)
        self.alive = zeros("alive", n, int)
        self.age = zeros("age", n, float)
        self.water = zeros("water", n, wp.float64)
        self.emission = zeros("emission", n, int)   # particle id: emission number, or -1, -2.. placed
        self.rho = zeros("rho", n, float)
        self.pressure = zeros("pressure", n, float)
        self.wall_sample = zeros("wall_sample", n, wp.vec4)
        self.pos4 = zeros("pos4", n, wp.vec4)        # (x, p / rho^2) by sorted position
        self.vel4 = zeros("vel4", n, wp.vec4)        # (v, rho) by sorted position
        self.neighbours = zeros("neighbour_list", (sph.NEIGHBOUR_SLOTS, n), int)   # density -> forces
        self.neighbour_count = zeros("neighbour_count", n, int)                    # by sorted position
        self.cell = zeros("cell", n, int)
        self.last_cell = zeros("last_cell", n, int)   # contact cell last substep, -(k+2) airborne since k, -1 never
        self.falling = zeros("falling", n, int)       # 1: a raindrop still at its terminal velocity
        self.free_stack = zeros("free_stack", n, int)
        self.free_top = zeros("free_top", 1, int)
        self.scratch64 = zeros("scratch64", n, wp.float64)
        self.book = zeros("book", sph.BOOK_SIZE, wp.float64)
        self.counters = zeros("counters", sph.COUNT_SIZE, int)
        self.step_stats = zeros("step_stats", sph.STAT_SIZE, float)
        self.penetration = zeros("penetration", 1, float)
        launch(sph.park_all, n, [model.fluid, self.x, self.v, self.alive])
        self.next_placed_id = -1          # emission numbers of placed particles: -1, -2, ...
        self.cells = self.make_cells(hash_grid_dim, model.h)
        self.use_count_sort(False)
        self.rows = self.make_rows(False)
        self.rebuild_free_stack(np.zeros(n, np.int32))
        #: per-particle arrays of the effects that carry over between substeps
        self.effect_arrays: list[wp.array] = []

    def carried_arrays(self) -> list[wp.array]:
        """Every per-particle array that carries state from one substep to the next."""
        return [self.x, self.v, self.alive, self.age, self.water, self.emission,
                self.last_cell, self.falling] + self.effect_arrays

    def make_cells(self, dim: int, cell: float) -> cell_grid.Cells:
        """The cell grid (``dim`` cells an axis before the keys wrap, side ``cell`` m >= h, from
        the domain's lower corner) and its arrays."""
        zeros = self.sim.zeros
        c = cell_grid.Cells()
        c.origin = self.model.fluid.lower
        c.inv_cell = 1.0 / cell
        c.dim = int(dim)
        c.free_key = int(dim) ** 3
        c.segments = 18
        c.keys = zeros("cell_keys", 2 * self.n, int)        # the radix sort needs 2n
        c.order = zeros("cell_order", 2 * self.n, int)
        c.start = zeros("cell_start", c.free_key, int)
        c.start.fill_(-1)                                     # no cell occupied yet
        c.end = zeros("cell_end", c.free_key, int)
        return c

    def use_count_sort(self, on: bool) -> None:
        """Build the cell grid with the counting sort (:func:`~stainbake.kernels.cells.count_cells`
        and the passes after it; CUDA's, ``solver.counting_sort_on``) or with the radix sort;
        before the first chunk (a captured graph keeps the sort it was captured with).  The same
        grid either way, to the bit."""
        c, zeros = self.cells, self.sim.zeros
        size = c.free_key + 1 + self.n if on else 1
        c.counts = zeros("cell_counts", size, int)
        c.offsets = zeros("cell_offsets", size, int)
        c.rank = zeros("cell_rank", self.n if on else 1, int)
        scan_bytes = wp.utils.array_scan_temp_storage_size(size, wp.int32, self.device) if on else 0
        self.scan_storage = zeros("cell_scan_storage", max(1, scan_bytes), wp.uint8)
        self.count_sort = bool(on)

    def make_rows(self, on: bool) -> sph.RowSums:
        """The row-lane path's arrays (:class:`~stainbake.kernels.sph.RowSums`; ``on`` False:
        placeholders, the path unused)."""
        r = sph.RowSums()
        r.on = int(bool(on))
        n = self.n if on else 1
        rows = int(sph.ROWS) if on else 1
        zeros = self.sim.zeros
        r.density = zeros("row_density", (rows, n), float)
        r.count = zeros("row_count", (rows, n), int)
        r.lists = zeros("row_lists", (rows * int(sph.ROW_SLOTS) if on else 1, n), int)
        r.f_p = zeros("row_f_p", (rows, n), wp.vec3)
        r.f_v = zeros("row_f_v", (rows, n), wp.vec3)
        r.f_av = zeros("row_f_av", (rows, n), wp.vec3)
        r.found = zeros("row_found", (rows, n), int)
        return r

    def build_cells(self, pack: bool = False) -> None:
        """Sort the slots by the cell of their current position (free slots last) into
        ``cells.order`` and record each cell's run of sorted positions; ``pack``: and the
        positions in sorted order into ``pos4`` (its w component left 0)."""
        c, n, sim = self.cells, self.n, self.sim
        if self.count_sort:
            sim.launch(cell_grid.count_cells, n, [c, self.x, self.alive, n])
            wp.utils.array_scan(c.counts, c.offsets, inclusive=False, temp_storage=self.scan_storage)
            sim.launches["cell_scan"] += 1
            sim.launch(cell_grid.scatter_by_cell, n, [c, n])
            sim.launch(cell_grid.place_by_cell, n, [c, n, self.x, int(pack), self.pos4])
            return
        sim.launch(cell_grid.cell_keys, n, [c, self.x, self.alive])
        wp.utils.radix_sort_pairs(c.keys, c.order, n, 0, c.free_key.bit_length())
        sim.launches["radix_sort"] += 1
        c.start.fill_(-1)
        sim.launch(cell_grid.cell_bounds, n, [c, n])
        if pack:
            sim.launch(sph.pack_positions, n, [c, self.x, self.pos4])

    def sort_by_cell(self, sort: bool = True) -> None:
        """Quarantine non-finite particles, sort the slots by cell (free slots last), permute
        every carried array and rebuild the free-slot stack.  Values that a substep recomputes
        (density, pressure, wall samples, contact cells) are not carried; their arrays, and
        x_next / v_next, serve as the permutation's scratch.  ``sort`` False: quarantine only
        (the free-slot stack is kept as it is)."""
        n = self.n
        self.sim.launch(order.quarantine, n, [self.model.fluid.park, 2.0 * self.model.h, self.x, self.v, self.alive])
        if not sort:
            return
        self.build_cells()
        c = self.cells
        self.sim.launch(order.free_stack_from_sorted, n, [c.keys, c.free_key, n, self.free_stack, self.free_top])
        scratch = {wp.vec3: [self.x_next, self.v_next], wp.float32: [self.rho], wp.int32: [self.cell],
                   wp.float64: [self.scratch64]}
        for array in self.carried_arrays():
            pool = scratch[array.dtype]
            tmp = pool.pop(0)
            self.sim.launch(order.gather, n, [c.order, array, tmp])
            wp.copy(array, tmp)
            pool.append(tmp)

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
        mass = self.model.mass
        xs, vs = self.x.numpy(), self.v.numpy()
        xs[free], vs[free] = x, v
        alive[free] = 1
        water = self.water.numpy()
        water[free] = mass
        book = self.book.numpy()
        book[sph.BOOK_WATER_RAIN] += mass * len(x)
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
        falling = self.falling.numpy()
        falling[free] = 0                 # placed water moves under gravity from the start
        self.falling.assign(falling)
        self.rebuild_free_stack(alive)

    def rebuild_free_stack(self, alive: np.ndarray) -> None:
        """Free-slot stack from host statuses (lowest free slot on top)."""
        free = np.nonzero(alive == 0)[0].astype(np.int32)
        stack = np.zeros(self.n, np.int32)
        stack[: len(free)] = free[::-1]
        self.free_stack.assign(stack)
        self.free_top.assign(np.array([len(free)], np.int32))
