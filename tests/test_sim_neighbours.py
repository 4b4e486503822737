"""Cell-grid neighbour sums (density) and counts against brute force on random particle sets,
also where the cell keys wrap (a domain many times the grid's ``dim`` cells, on every axis)."""

import numpy as np
import pytest
import warp as wp
from hypothesis import given, settings, strategies as st

from stainbake.grid import GridSpec
from stainbake.sim import SimSettings, parse_effects
from stainbake.sim.analytic import plane, sdf_grid
from stainbake.sim.solver import Solver
from stainbake.sim.tables import poly6

WALL = GridSpec(origin=(-0.2, -0.2, -0.2), voxel_size=0.04, shape=(11, 11, 11))
NO_WALL = sdf_grid(plane((0, 0, -10.0), (0, 0, 1)), WALL)   # d > h everywhere: no wall terms


@settings(max_examples=24, deadline=None)
@given(n=st.integers(1, 400), extent=st.floats(0.03, 0.35), ratio=st.sampled_from([1.5, 2.0, 2.6]),
       dim=st.sampled_from([3, 4, 32]), corner=st.booleans(), rows=st.booleans(),
       count_sort=st.booleans(), seed=st.integers(0, 2**31 - 1))
def test_density_and_counts_match_brute_force(n, extent, ratio, dim, corner, rows, count_sort, seed):
    """dim 3 and 4: cells 3-4 apart share keys on every axis (the walk's rows wrap); corner:
    the particles sit around the domain's lower corner (negative cell indices too); rows: the
    row-lane path (9 threads a particle, CUDA's for small counts); count_sort: the cell grid
    built by the counting sort (Particles.use_count_sort, CUDA's on grids of at most 128^3
    cells)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-extent / 2, extent / 2, size=(n, 3)) + (np.array(WALL.origin) if corner else 0.0)
    s = SimSettings(particle_spacing=0.02, smoothing_ratio=ratio, max_particles=n + 7, hash_grid_dim=dim)
    solver = Solver(NO_WALL, WALL, s, parse_effects({"rain": {"rate": 0.0}}, "effects"), 0, "cpu")
    solver.use_row_lanes(rows)
    solver.particles.use_count_sort(count_sort)
    solver.place(x)
    solver.compute_density()
    state = solver.live_state()
    xs = state["x"].astype(np.float64)
    r = np.linalg.norm(xs[:, None, :] - xs[None, :, :], axis=-1)
    expected = solver.mass * poly6(r, solver.h).sum(axis=1)
    assert np.allclose(state["rho"], expected, rtol=1e-4, atol=1e-6 * expected.max())
    solver.sample_diagnostics()
    counts = solver.arrays["neighbours"].numpy()[state["index"]]
    brute = (r < solver.h).sum(axis=1) - 1
    close = np.abs(r - solver.h) < 1e-5 * solver.h          # float32 ties at the support edge
    assert np.all(np.abs(counts - brute) <= close.sum(axis=1))


def _cell_grid(solver):
    p = solver.particles
    p.build_cells(pack=True)
    c, n = p.cells, p.n
    keys, start, end = c.keys.numpy()[:n], c.start.numpy(), c.end.numpy()
    occupied = start >= 0
    return (keys, c.order.numpy()[:n], occupied, start[occupied], end[occupied], p.pos4.numpy())


@pytest.mark.parametrize("device", ["cpu"] + (["cuda"] if wp.is_cuda_available() else []))
@pytest.mark.parametrize("n", [1, 37, 512, 3000, 8000, 40000])
def test_the_counting_sort_builds_the_radix_sorts_cell_grid(device, n):
    """The cell grid built by the counting sort (a count per cell, a scan, two scatters; the
    cell counts taken with atomics, in no set order on CUDA) against the radix sort (stable):
    the same keys and slots by sorted position, the same occupied cells with the same runs and
    the same packed positions, to the bit; ``n`` slots with a tenth free and a few non-finite
    (they sort last, with the free ones), at dim 4 (keys shared by cells 4 apart: runs of
    several cells) and 32; then the particles move (a second build must clear the cells the
    first occupied: expected none left marked) and a third build runs on the same positions
    (the same grid again)."""
    builds = {}
    for count_sort in (False, True):
        for dim in (4, 32):
            s = SimSettings(particle_spacing=0.02, max_particles=n, hash_grid_dim=dim)
            solver = Solver(NO_WALL, WALL, s, parse_effects({"rain": {"rate": 0.0}}, "effects"), 0, device)
            solver.particles.use_count_sort(count_sort)
            live = max(1, n - n // 10)
            x = np.random.default_rng(n + dim).uniform(-0.3, 0.3, size=(live, 3))
            x[: live // 50] = np.nan
            solver.place(x)
            first = _cell_grid(solver)
            moved = np.random.default_rng(n + dim + 1).uniform(-0.1, 0.1, size=(n, 3)).astype(np.float32)
            solver.particles.x.assign(moved)
            builds[count_sort, dim] = first, _cell_grid(solver), _cell_grid(solver)
    for dim in (4, 32):
        for radix, counted in zip(builds[False, dim], builds[True, dim]):
            for a, b in zip(radix, counted):
                assert np.array_equal(a, b, equal_nan=True), (dim, a, b)


def test_cuda_takes_the_counting_sort_on_grids_up_to_128_cubed_and_the_budget_counts_it():
    """Expected: CUDA builds the cell grid by the counting sort on a bake's default grid (dim 128,
    the largest timed) and by the radix sort on a larger one (dim 129); the simulate term's
    CUDA-over-CPU excess then grows by exactly the counting sort's arrays at dim 128 (12 B a
    slot, 8 B a cell) and not at dim 129."""
    import dataclasses

    from stainbake.budget import COUNT_SORT_CELL_BYTES, COUNT_SORT_PARTICLE_BYTES, estimate_memory
    from stainbake.config import load_preset
    from stainbake.sim.solver import counting_sort_on

    assert counting_sort_on(128) and not counting_sort_on(129)
    preset = load_preset("final")
    n = preset.simulate.max_particles

    def cuda_excess(dim):
        p = dataclasses.replace(preset, simulate=dataclasses.replace(preset.simulate, hash_grid_dim=dim))
        sim = {d: next(x.device_bytes for x in estimate_memory(p, None, d) if x.setting.startswith("simulate"))
               for d in ("cuda:0", "cpu")}
        return sim["cuda:0"] - sim["cpu"]

    assert cuda_excess(128) - cuda_excess(129) == n * COUNT_SORT_PARTICLE_BYTES + 128 ** 3 * COUNT_SORT_CELL_BYTES
