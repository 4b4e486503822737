"""A hydrostatic tank relaxes: no gap at the wall, density near rest, pressure ~ rho g depth.

The tank's inner edges are rounded (radius > h): the 1D wall tables assume a locally planar wall
(sharp concave corners under-count wall density; see docs/physics.md)."""

import numpy as np
import pytest

from stainbake.grid import GridSpec
from stainbake.sim import SimSettings, parse_effects
from stainbake.sim.analytic import container, sdf_grid
from stainbake.sim.model import GRAVITY
from stainbake.sim.solver import Solver

L0 = 0.02
DEPTH = 0.2


@pytest.fixture(scope="module")
def tank():
    spec = GridSpec(origin=(-0.15, -0.15, -0.05), voxel_size=0.01, shape=(31, 31, 41))
    shape = container((-0.1, -0.1, 0.0), (0.1, 0.1, 0.35), radius=0.05)
    s = SimSettings(particle_spacing=L0, max_particles=1100, duration=1.2)
    solver = Solver(sdf_grid(shape, spec), spec, s, parse_effects({"rain": {"rate": 0.0}}, "effects"), 0, "cpu")
    ax = -0.1 + L0 * (np.arange(10) + 0.5)
    az = L0 * (np.arange(10) + 0.5)
    x = np.array(np.meshgrid(ax, ax, az, indexing="ij")).reshape(3, -1).T
    d, _ = shape(x)
    x = x[d > 0.45 * L0]
    solver.place(x)
    solver.run(s.duration)
    return solver, len(x)


def test_tank_keeps_all_water_and_relaxes(tank):
    solver, n = tank
    state = solver.live_state()
    assert len(state["x"]) == n
    speed = np.linalg.norm(state["v"], axis=1)
    assert np.sqrt((speed ** 2).mean()) < 0.05 * np.sqrt(GRAVITY * DEPTH)   # ~1.4 m/s free-fall scale
    assert state["wall"][:, 0].min() > 0.0                                    # nothing inside the wall
    assert solver.result().diagnostics["nan_respawned"] == 0


def test_tank_density_near_rest_and_no_gap_at_the_floor(tank):
    solver, _ = tank
    state = solver.live_state()
    z = state["x"][:, 2]
    deep = z < z.max() - 2 * L0
    assert abs(state["rho"][deep].mean() / solver.model.rho0 - 1.0) < 0.03
    centre = np.abs(state["x"][:, :2]).max(axis=1) < 0.04            # 0.08 m square: 16 per layer
    first_layer = np.sort(z[centre])[:16]
    assert 0.4 * L0 <= first_layer.mean() <= 0.75 * L0                 # at ~ l0 / 2: no gap


def test_tank_pressure_is_hydrostatic(tank):
    solver, _ = tank
    state = solver.live_state()
    z = state["x"][:, 2]
    surface = np.percentile(z, 99)
    inner = (np.abs(state["x"][:, :2]).max(axis=1) < 0.07) & (z < surface - 2 * L0)
    depth = surface - z[inner]
    slope, _ = np.polyfit(depth, state["pressure"][inner], 1)
    assert slope == pytest.approx(solver.model.rho0 * GRAVITY, rel=0.25)
