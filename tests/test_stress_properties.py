"""Stress suite, property tests (hypothesis) of the kernels on random particle sets and meshes.

- density (neighbour sums through the hash grid) equals the brute-force sum m W_poly6 over all
  pairs, and the neighbour counts equal brute force, for random clouds (clustered, sparse,
  coincident points);
- pair forces are antisymmetric: an isolated cluster with no wall and no gravity keeps its total
  momentum over one step (sum m dv ~ 0);
- the dirt exchange never drives a cell or a particle negative, whatever the rates, deposits and
  crowding, and the ledgers stay closed;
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
       crowd=st.integers(1, 40), dt_max=st.sampled_from([1e-4, 1e-3, 5e-3]),
       deposit_scale=st.sampled_from([0.0, 1e-12, 1e-6, 1.0]))
@PROPERTY
def test_exchange_never_negative(seed, k_up, k_down, crowd, dt_max, deposit_scale):
    """Particles crowd onto a few floor cells holding random (some zero, some tiny) deposits.
    (The default scene's effect set, so the compiled module is shared with the other stress tests.)"""
    crowded_exchange(seed, k_up, k_down, crowd, dt_max, deposit_scale, "cpu")


def test_exchange_crowding_on_cuda(cuda_device):
    """The worst crowding on the GPU, where the atomics of the race guard really race."""
    for seed in range(4):
        crowded_exchange(seed, 300.0, 300.0, 40, 5e-3, 1.0, cuda_device)


def crowded_exchange(seed, k_up, k_down, crowd, dt_max, deposit_scale, device) -> None:
    """Eight steps of ``crowd`` particles on a few floor cells; amounts >= 0 after each, ledgers closed."""
    spec = GridSpec.around(np.array([-0.3] * 3), np.array([0.3] * 3), 25, 0.0)
    wall = sdf_grid(plane((0, 0, -0.2), (0, 0, 1)), spec)
    effects = parse_effects({"rain": {"rate": 0.0}, "adhesion": {}, "evaporation": {"rate": 0.0},
                             "insoluble_dirt": {"pickup_rate": k_up, "deposit_rate": k_down},
                             "soluble_dirt": {"dissolve_rate": k_down, "deposit_rate": k_up}}, "effects")
    solver = Solver(wall, spec, SimSettings(particle_spacing=L0, max_particles=200, dt_max=dt_max),
                    effects, 0, device)
    rng = np.random.default_rng(seed)
    for name in ("insoluble", "soluble"):
        amount = rng.uniform(0.0, deposit_scale, size=spec.shape) * (rng.random(spec.shape) < 0.7)
        solver.set_surface_amount(name, amount)
    centre = rng.uniform(-0.1, 0.1, size=2)
    xy = centre + rng.normal(0.0, 0.3 * L0, size=(crowd, 2))
    x = np.c_[xy, np.full(crowd, -0.2 + 0.5 * L0) + rng.uniform(0, 0.3 * L0, crowd)]
    solver.place(x, rng.normal(0.0, 0.3, size=(crowd, 3)))
    for _ in range(8):
        solver.step()
        live = solver.live_state()["index"]
        for struct in solver.deposits.values():
            assert struct.deposit.numpy().min() >= 0.0
            assert struct.carried.numpy()[live].min() >= 0.0
    for name, ledger in solver.ledgers().items():
        assert ledger["relative_error"] < 1e-9, (name, ledger)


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
