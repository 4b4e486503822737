"""The rain itself: ledgers over deaths, and the same rain at any time step."""

import numpy as np

from stainbake.effects import parse_effects
from stainbake.grid import GridSpec
from stainbake.sim import SimSettings
from stainbake.sim.analytic import ledge_scene, plane, sdf_grid
from stainbake.sim.solver import Solver


def test_water_ledger_closes_on_a_longer_run_with_deaths():
    wall, spec = ledge_scene(0.05)
    s = SimSettings(particle_spacing=0.03, max_particles=1500, duration=1.0, max_lifetime=0.6)
    effects = parse_effects({"rain": {"rate": 40.0}, "adhesion": {}, "evaporation": {"rate": 1.0}}, "effects")
    solver = Solver(wall, spec, s, effects, 11, "cpu")
    solver.run(s.duration)
    r = solver.result()
    assert r.diagnostics["particles_died"] > 100
    ledger = r.ledgers["water"]
    assert ledger["relative_error"] < 1e-9
    assert min(ledger["surface"], ledger["particles"], ledger["lost"]) >= 0.0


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
