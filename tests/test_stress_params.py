"""Stress suite, hard parameters: the solver stepped directly on the analytic ledge scene with
extreme settings, every invariant of :func:`stress_meshes.check_invariants` checked every 10 steps.

Cases: k_w = 0 and k_w at its upper limit (1e5 N/m^3), rain at the rate limit (1000 kg/(m^2 s)),
rain at a steep angle with strong wind, the time-step factor at its limit (cfl = 1) with the
acoustic bound limiting, a high speed cap (50 m/s), and long runs (slow).
"""

from __future__ import annotations

import numpy as np
import pytest

from stainbake.params import build
from stainbake.sim import SimSettings, parse_effects
from stainbake.sim.analytic import ledge_scene
from stainbake.sim.solver import Solver
from stress_meshes import check_invariants, run_checked, wall_distance

#: The default scene's effect set (one compiled module shared by most cases).
DEFAULT_EFFECTS = ("adhesion", "evaporation", "insoluble_dirt", "soluble_dirt")
STEPS = 300


@pytest.fixture(scope="module")
def scene():
    """The 1 m ledge scene at a 0.03 m voxel (wall SdfGrid, surface GridSpec)."""
    return ledge_scene(0.03)


def make_solver(scene, effects: dict | None = None, settings: dict | None = None, extra=(), seed=0,
                device="cpu"):
    """Solver on ``scene`` with the default effects (+ ``extra`` names), rain 60 kg/(m^2 s),
    overrides ``effects`` {name: {key: value}} and ``settings`` {key: value} (range-checked)."""
    table = {name: {} for name in (*DEFAULT_EFFECTS, *extra)}
    table["rain"] = {"rate": 60.0}
    for name, values in (effects or {}).items():
        table.setdefault(name, {}).update(values)
    sim = build(SimSettings, {"particle_spacing": 0.03, "max_particles": 3000, **(settings or {})}, "simulate")
    wall, surface = scene
    return Solver(wall, surface, sim, parse_effects(table, "effects"), seed, device)


CASES = {
    "k_w_zero": ({"adhesion": {"k_w": 0.0}}, {}),
    "k_w_max": ({"adhesion": {"k_w": 1e5}}, {}),
    "cfl_limit": ({}, {"cfl": 1.0, "sound_speed_factor": 4.0, "dt_max": 0.1}),
    "speed_cap_50": ({"rain": {"rate": 200.0, "speed": 20.0}}, {"speed_cap": 50.0}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_hard_parameters_keep_invariants(scene, case):
    effects, settings = CASES[case]
    solver = make_solver(scene, effects, settings)
    worst = run_checked(solver, STEPS)
    assert solver.diagnostics()["particles_emitted"] > 100, "the case must actually rain"
    assert worst["live"] > 50


def test_k_w_max_is_limited_by_the_adhesion_dt_bound(scene):
    solver = make_solver(scene, {"adhesion": {"k_w": 1e5}})
    bounds = solver.dt_bounds(0.0, 0.0)
    assert min(bounds, key=bounds.get) == "adhesion"
    run_checked(solver, 50)
    assert max(solver.dts) <= bounds["adhesion"] * (1 + 1e-9)


def test_cfl_limit_is_acoustic_limited(scene):
    """At cfl = 1 with c = 4 v_cap the acoustic bound C h / (c + v_max) sets most steps (the force
    bound takes over on impacts) and no step exceeds it."""
    effects, settings = CASES["cfl_limit"]
    solver = make_solver(scene, effects, settings)
    limits = []
    for _ in range(100):
        stats = solver.particles.step_stats.numpy()
        bounds = solver.dt_bounds(float(stats[0]), float(stats[1]))
        limits.append(min(bounds, key=bounds.get))
        dt = solver.step()
        assert dt <= bounds["acoustic"] * (1 + 1e-12)
    assert limits.count("acoustic") >= 80 and set(limits) <= {"acoustic", "force"}, limits
    check_invariants(solver)


def test_heavy_rain_at_the_rate_limit(scene):
    """1000 kg/(m^2 s) fills the particle budget: dense sheets of water, densities near rho0."""
    solver = make_solver(scene, {"rain": {"rate": 1000.0}}, {"max_particles": 6000})
    worst = run_checked(solver, 200, every=20)
    assert worst["live"] > 3000
    assert worst["rho_max_over_rho0"] > 1.0, "the case must produce compressed water"


def expected_particles(solver) -> float:
    """Particles the rain should have brought by now: rate x (footprint + margin) x t / m (the
    horizontal footprint; for slanted rain a rough measure, used with a factor-2 margin)."""
    rain = solver.effects["rain"]
    wall = solver.wall.spec
    centres = solver.surface.centres().reshape(-1, 3)
    solid = centres[wall_distance(solver, centres) <= 0.5 * solver.surface.voxel_size]
    extent = np.maximum(solid[:, :2].max(0) - solid[:, :2].min(0) + 2 * rain.margin, 0.0)
    extent = np.minimum(extent, wall.upper[:2] - wall.lower[:2])
    return rain.rate * float(np.prod(extent)) * solver.time / solver.mass


@pytest.mark.parametrize("direction,wind", [((0.5, 0.0, -1.0), (3.0, 0.0, 0.0)),
                                            ((1.0, 0.0, -0.15), (20.0, 0.0, 0.0)),
                                            ((1.0, 0.0, -0.15), (0.0, 0.0, 0.0))],
                         ids=["wind_scene", "80deg_strong_wind", "80deg_no_wind"])
def test_steep_wind_rain_arrives(scene, direction, wind):
    solver = make_solver(scene, {"rain": {"direction": list(direction)}, "wind": {"velocity": list(wind)}},
                         extra=("wind",))
    run_checked(solver, 100)
    emitted = solver.diagnostics()["particles_emitted"]
    assert emitted >= 0.5 * expected_particles(solver), (emitted, expected_particles(solver), solver.emitter)


def test_vertical_rain_arrives_at_the_expected_rate(scene):
    """The reference for the wind case above: vertical rain brings what its rate promises."""
    solver = make_solver(scene)
    run_checked(solver, 100)
    emitted = solver.diagnostics()["particles_emitted"]
    assert 0.8 * expected_particles(solver) <= emitted <= 1.25 * expected_particles(solver)


def test_heavy_rain_on_cuda(scene, cuda_device):
    """The same dense case on the GPU, where atomics race for real (skips without CUDA)."""
    solver = make_solver(scene, {"rain": {"rate": 1000.0}}, {"max_particles": 6000}, device=cuda_device)
    worst = run_checked(solver, 300, every=20)
    assert worst["live"] > 3000


@pytest.mark.slow
@pytest.mark.parametrize("case", ["default", "heavy", "cfl_limit"])
def test_long_run(scene, case):
    """Many thousands of substeps: the invariants hold throughout (checked every 100 steps)."""
    effects, settings, steps = {
        "default": ({}, {"max_lifetime": 2.0}, 6000),
        "heavy": ({"rain": {"rate": 300.0}}, {"max_particles": 6000}, 3000),
        "cfl_limit": (CASES["cfl_limit"][0], CASES["cfl_limit"][1], 4000),
    }[case]
    solver = make_solver(scene, effects, settings)
    worst = run_checked(solver, steps, every=100)
    diag = solver.diagnostics()
    assert diag["steps"] == steps and diag["particles_died"] > 0
    print(case, diag["simulated_time_s"], worst)
