"""Dirt exchange against its closed form; the two-pass race guard; ledgers; same rain at any dt."""

import numpy as np
import pytest

from stainbake.grid import GridSpec
from stainbake.sim import SimSettings, parse_effects
from stainbake.sim.analytic import ledge_scene, plane, sdf_grid
from stainbake.sim.solver import Solver

L0 = 0.02
WALL = GridSpec(origin=(-0.1, -0.1, -0.06), voxel_size=0.01, shape=(21, 21, 21))
FLOOR = sdf_grid(plane((0, 0, 0), (0, 0, 1)), WALL)


def _floor_solver(effects, surface=WALL, **settings):
    s = SimSettings(particle_spacing=L0, max_particles=64, duration=1.0, **settings)
    table = {"rain": {"rate": 0.0}, **effects}
    return Solver(FLOOR, surface, s, parse_effects(table, "effects"), 0, "cpu")


def test_single_particle_exchange_matches_closed_form():
    k_p, k_d, u0 = 3.0, 1.0, 2e-6
    solver = _floor_solver({"insoluble_dirt": {"pickup_rate": k_p, "deposit_rate": k_d,
                                               "settle_speed": 100.0}})
    cell = np.zeros(WALL.shape)
    cell[10, 10, 6] = u0                         # the cell holding the surface point (0, 0, 0)
    solver.set_surface_amount("insoluble", cell)
    solver.place([[0.0, 0.0, 0.5 * L0]])
    for _ in range(300):
        solver.step()
    t = solver.time
    u = solver.states["insoluble_dirt"].carried.numpy()[solver.live_state()["index"][0]]
    expected = u0 * k_p / (k_p + k_d) * (1.0 - np.exp(-(k_p + k_d) * t))
    assert t > 0.3
    assert u == pytest.approx(expected, rel=2e-4)
    deposit = solver.states["insoluble_dirt"].deposit.numpy()
    assert deposit.sum() + u == pytest.approx(u0, rel=1e-12)
    solver.result().check_ledgers(1e-12)


def test_race_guard_never_overdraws_a_cell():
    coarse = GridSpec(origin=(-0.1, -0.1, -0.06), voxel_size=0.1, shape=(3, 3, 3))
    solver = _floor_solver({"insoluble_dirt": {"pickup_rate": 1000.0, "deposit_rate": 0.0}},
                           surface=coarse)
    u0 = 1e-5
    cell = np.zeros(coarse.shape)
    cell[1, 1, 1] = u0
    solver.set_surface_amount("insoluble", cell)
    xs = np.array([[i * L0, j * L0, 0.5 * L0] for i in (-1, 0, 1) for j in (-1, 0, 1)])
    solver.place(xs)
    solver.step()
    deposit = solver.states["insoluble_dirt"].deposit.numpy()
    carried = solver.states["insoluble_dirt"].carried.numpy()
    # each of 9 particles asked for ~78 % of the cell: without the guard the cell goes to -6 u0
    assert deposit.min() >= -1e-15 * u0
    assert carried.sum() <= u0 * (1 + 1e-12)
    assert carried.sum() == pytest.approx(u0, rel=1e-6)
    for _ in range(20):
        solver.step()
    assert solver.states["insoluble_dirt"].deposit.numpy().min() >= -1e-15 * u0
    solver.result().check_ledgers(1e-12)


def test_ledgers_close_on_a_longer_run_with_deaths():
    wall, spec = ledge_scene(0.05)
    s = SimSettings(particle_spacing=0.03, max_particles=1500, duration=1.0, max_lifetime=0.6)
    effects = parse_effects({"rain": {"rate": 40.0}, "adhesion": {}, "insoluble_dirt": {},
                             "soluble_dirt": {}, "evaporation": {"rate": 1.0}}, "effects")
    solver = Solver(wall, spec, s, effects, 11, "cpu")
    solver.run(s.duration)
    r = solver.result()
    assert r.diagnostics["particles_died"] > 100
    for name, ledger in r.ledgers.items():
        assert ledger["relative_error"] < 1e-9, name
        assert min(ledger["surface"], ledger["particles"], ledger["lost"]) >= 0.0
    assert r.ledgers["insoluble"]["surface"] < r.ledgers["insoluble"]["initial"]


def test_same_rain_at_any_dt():
    spec = GridSpec(origin=(-0.5, -0.5, -0.5), voxel_size=0.05, shape=(21, 21, 21))
    wall = sdf_grid(plane((0, 0, -0.4), (0, 0, 1)), spec)
    runs = []
    for dt_max in (0.002, 0.0005):
        s = SimSettings(particle_spacing=0.03, max_particles=3000, duration=0.1, dt_max=dt_max)
        rain = {"rain": {"rate": 25.0, "emit_height": 0.6}}
        solver = Solver(wall, spec, s, parse_effects(rain, "effects"), 9, "cpu")
        solver.run(s.duration)
        state = solver.live_state()
        runs.append(dict(zip(state["emission"], state["x"])))
    common = sorted(set(runs[0]) & set(runs[1]))
    assert len(common) > 30
    a = np.array([runs[0][k] for k in common])
    b = np.array([runs[1][k] for k in common])
    # no drop has reached the object yet: horizontal positions are the emitter's, exactly,
    # except for the few drops emitted within h of another one (pair forces differ with dt)
    same = np.abs(a[:, :2] - b[:, :2]).max(axis=1) < 1e-6
    assert same.mean() > 0.95
    assert np.abs(a[:, 2] - b[:, 2]).max() < 0.01
