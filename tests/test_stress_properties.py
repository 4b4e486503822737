"""Stress suite, property tests (hypothesis) of the kernels on random particle sets and meshes.

- density (neighbour sums through the hash grid) equals the brute-force sum m W_poly6 over all
  pairs, and the neighbour counts equal brute force, for random clouds (clustered, sparse,
  coincident points);
- pair forces are antisymmetric: an isolated cluster with no wall and no gravity keeps its total
  momentum over one step (sum m dv ~ 0);
- the exposure never drives a deposit negative on random water graphs (cycles, dead ends, still
  cells), whatever the rates, deposits and lengths, and its ledger stays closed;
- the SDF of random convex meshes has the right sign everywhere and the exact distance in its band.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
import warp as wp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stainbake.grid import GridSpec, trilinear
from stainbake.sim import SimSettings, parse_effects
from stainbake.sim import tables as tbl
from stainbake.sim.analytic import plane, sdf_grid
from stainbake.sim.solver import Solver
from stress_meshes import by_id

L0 = 0.03
H = 2.0 * L0
FLOOR = -0.28            # far below every cloud: no wall within h of any particle
PROPERTY = settings(max_examples=12, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def far_wall():
    spec = GridSpec.around(np.array([-0.3] * 3), np.array([0.3] * 3), 25, 0.0)
    return sdf_grid(plane((0, 0, FLOOR), (0, 0, 1)), spec), spec


def cloud(seed: int, count: int, spread: float, duplicates: int) -> np.ndarray:
    """``count`` points in a cube of edge ``spread`` (m) around (0, 0, 0.05), ``duplicates`` of
    them copies of others (r = 0 pairs)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-spread / 2, spread / 2, size=(count, 3)) + [0.0, 0.0, 0.05]
    if duplicates:
        x[:duplicates] = x[-duplicates:]
    return x.astype(np.float32)


clouds = st.builds(cloud, seed=st.integers(0, 2**31 - 1), count=st.integers(2, 150),
                   spread=st.sampled_from([0.5 * L0, 2 * L0, 4 * L0, 0.2]), duplicates=st.integers(0, 3))


def rain_free_solver(far_wall, effects=None, **settings_) -> Solver:
    wall, spec = far_wall
    table = dict(effects or {})
    table["rain"] = {"rate": 0.0}
    sim = SimSettings(particle_spacing=L0, max_particles=settings_.pop("max_particles", 400), **settings_)
    return Solver(wall, spec, sim, parse_effects(table, "effects"), 0, "cpu")


@given(x=clouds)
@PROPERTY
def test_density_and_neighbours_match_brute_force(far_wall, x):
    solver = rain_free_solver(far_wall)
    solver.place(x)
    solver.compute_density()
    solver.sample_diagnostics()
    state = solver.live_state()
    xs = state["x"].astype(np.float64)
    r = np.linalg.norm(xs[:, None] - xs[None], axis=-1)
    expected = solver.mass * tbl.poly6(r, H).sum(axis=1)               # self included
    np.testing.assert_allclose(state["rho"], expected, rtol=2e-5, atol=1e-3)
    counts = solver.arrays["neighbours"].numpy()[state["index"]]
    np.fill_diagonal(r, np.inf)
    low = (r < H * (1 - 1e-5)).sum(axis=1)
    high = (r < H * (1 + 1e-5)).sum(axis=1)
    assert ((low <= counts) & (counts <= high)).all()


#: Clouds at most ~2 rho0 dense: their Tait pressure kick over 1 us stays far below the 50 m/s cap.
moderate_clouds = st.builds(cloud, seed=st.integers(0, 2**31 - 1), count=st.integers(2, 60),
                            spread=st.sampled_from([3 * L0, 4 * L0, 6 * L0]), duplicates=st.integers(0, 3))


@given(x=moderate_clouds, speed=st.floats(0.0, 1.0), seed=st.integers(0, 1000))
@PROPERTY
def test_pair_forces_conserve_momentum(far_wall, x, speed, seed):
    """No wall, no gravity, a step short enough that the speed cap never acts (dt = 1 us):
    sum_i m dv_i = dt sum_i m a_i = 0 up to float32 rounding of the velocities."""
    solver = rain_free_solver(far_wall, speed_cap=50.0, sound_speed_factor=1.0, viscosity=5.0,
                              artificial_viscosity=1.0, dt_max=1e-6)
    solver.model.fluid.gravity = wp.vec3(0.0, 0.0, 0.0)
    v = np.random.default_rng(seed).normal(0.0, speed + 1e-9, size=x.shape).astype(np.float32)
    solver.place(x, v)
    before = by_id(solver.live_state())
    solver.step()
    after = by_id(solver.live_state())
    assert np.array_equal(after["id"], before["id"]), "no particle may die in one step"
    assert solver.diagnostics()["speed_capped"] == 0
    dv = (after["v"].astype(np.float64) - before["v"]) * solver.mass
    v_max = float(np.abs(after["v"]).max())
    rounding = len(x) * solver.mass * 2.0 * np.finfo(np.float32).eps * v_max
    assert np.linalg.norm(dv.sum(axis=0)) <= 1e-4 * np.abs(dv).sum() + rounding, (dv.sum(axis=0), np.abs(dv).sum())


@given(seed=st.integers(0, 2**31 - 1), k_up=st.floats(0.0, 1000.0), k_down=st.floats(0.0, 1000.0),
       cells=st.integers(1, 60), seconds=st.sampled_from([0.0, 1e-3, 1.0, 1e3]),
       deposit_scale=st.sampled_from([0.0, 1e-12, 1e-6, 1.0]))
@PROPERTY
def test_exposure_never_negative(seed, k_up, k_down, cells, seconds, deposit_scale):
    """Dirt on random water graphs (cycles, dead ends, still cells, some zero and tiny deposits):
    deposits stay >= 0 and deposit + lost = initial + rain-borne."""
    from scipy import sparse

    from stainbake.exposure import DirtRates, SurfaceWater, expose

    rng = np.random.default_rng(seed)
    n = cells
    transfer = sparse.random(n, n, density=min(1.0, 3.0 / n), random_state=seed, format="csr") * 1e-2
    transfer.setdiag(0.0)
    zeros = np.zeros(n)
    pick = lambda scale: rng.uniform(0, scale, n) * (rng.random(n) < 0.7)
    water = SurfaceWater(spec=GridSpec(np.zeros(3), 0.1, (n, 1, 1)), cells=np.arange(n), area=np.full(n, 0.01),
                         up=zeros, wet=pick(1.0), water=pick(1e-3), speed=pick(1.0), loss=pick(1e-3),
                         arrival=pick(1e-3), transfer=transfer.tocsr(), runoff=pick(1e-3))
    initial = pick(deposit_scale)
    out = expose(water, initial, DirtRates(pickup=k_up, settle=k_down, settle_speed=0.2,
                                           rain_concentration=1e-3), seconds)
    assert out["deposit"].min() >= 0.0 and np.isfinite(out["deposit"]).all()
    total_in = initial.sum() + out["rain_borne"]
    assert abs(out["deposit"].sum() + out["lost"] - total_in) <= 1e-9 * max(total_in, 1e-300) + 1e-300


def random_convex_mesh(seed: int, count: int, flat: float) -> trimesh.Trimesh:
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(count, 3)) * [1.0, 1.0, flat]
    mesh = trimesh.convex.convex_hull(points)
    extent = mesh.extents.max()
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.apply_scale(1.0 / extent)
    return mesh


@given(seed=st.integers(0, 2**31 - 1), count=st.integers(4, 60), flat=st.sampled_from([1.0, 0.3, 0.12]))
@settings(max_examples=10, deadline=None, derandomize=True)
def test_sdf_of_random_convex_meshes(seed, count, flat):
    """Winding-number sign everywhere and distance within the band agree with trimesh's exact
    signed distance.  (sign = "winding": "auto" would make thin hulls, 2 V / A < 1 voxel, slabs.)"""
    from stainbake.sdf import VoxelizeSettings, compute_sdf

    mesh = random_convex_mesh(seed, count, flat)
    grid = compute_sdf(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                       VoxelizeSettings(resolution=24, band=3.0, sign="winding"), "cpu")
    voxel = grid.spec.voxel_size
    rng = np.random.default_rng(seed + 1)
    points = rng.uniform(grid.spec.lower + voxel, grid.spec.upper - voxel, size=(400, 3))
    exact = -trimesh.proximity.signed_distance(mesh, points)          # trimesh: positive inside
    d = trilinear(grid.sdf, grid.spec, points)
    clear = np.abs(exact) > 0.9 * voxel                               # trilinear blurs within a voxel
    assert ((d[clear] < 0) == (exact[clear] < 0)).all()
    band = np.abs(exact) < (grid.far - 1.8 * voxel)
    # trilinear interpolation of an exact distance: error below a voxel's worth of curvature
    assert np.abs(d[band] - exact[band]).max() <= 0.5 * voxel
    assert (np.abs(d) <= grid.far + 1e-6).all()
