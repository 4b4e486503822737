"""Fluid pair forces of one substep against a brute-force numpy evaluation; momentum balance."""

import numpy as np
import pytest

import stainbake.sim.model as solver_module
from stainbake.grid import GridSpec
from stainbake.sim import SimSettings, parse_effects
from stainbake.sim import tables as T
from stainbake.sim.analytic import plane, sdf_grid
from stainbake.sim.solver import Solver
from stress_meshes import by_id

WALL = GridSpec(origin=(-0.2, -0.2, -0.2), voxel_size=0.04, shape=(11, 11, 11))
NO_WALL = sdf_grid(plane((0, 0, -10.0), (0, 0, 1)), WALL)
L0 = 0.02


def reference_accelerations(x, v, solver):
    """Brute-force a_i of the WCSPH forces (pressure, viscosity, artificial viscosity), float64."""
    s, h, m = solver.settings, solver.h, solver.mass
    r_vec = x[:, None] - x[None]
    r = np.linalg.norm(r_vec, axis=-1)
    rho = m * T.poly6(r, h).sum(1)
    p = np.maximum(solver.model.fluid.tait_b * ((rho / solver.model.rho0) ** 7 - 1), 0)
    np.fill_diagonal(r, 1.0)
    inside = r < h
    np.fill_diagonal(inside, False)
    grad = -(T.spiky_grad_mag(r, h) * inside / r)[..., None] * r_vec
    coef = m * (p[:, None] / rho[:, None] ** 2 + p[None] / rho[None] ** 2)
    f_p = -rho[:, None] * (coef[..., None] * grad).sum(1)
    lap = T.visc_lap(r, h) * inside
    v_ij = v[:, None] - v[None]
    f_v = s.viscosity * (m * (lap / rho[None])[..., None] * -v_ij).sum(1)
    approach = (v_ij * r_vec).sum(-1)
    pi_ij = np.where(approach < 0, -solver.model.fluid.alpha_c_h * approach
                     / ((r * r + 0.01 * h * h) * 0.5 * (rho[:, None] + rho[None])), 0.0)
    f_av = -rho[:, None] * ((m * pi_ij)[..., None] * grad).sum(1)
    return (f_p + f_v + f_av) / rho[:, None]


@pytest.mark.parametrize("rows", [False, True], ids=["thread a particle", "row lanes"])
@pytest.mark.parametrize("seed, squeeze", [(0, 0.95), (1, 0.95), (2, 0.8)])
def test_one_substep_matches_brute_force_and_conserves_momentum(monkeypatch, seed, squeeze, rows):
    """squeeze 0.95: every particle's neighbours fit the list `density` writes for `forces`
    (sph.NEIGHBOUR_SLOTS); 0.8: the block's inner particles have more, and `forces` walks the
    cells for them (both paths asserted taken).  rows: the row-lane path (sph.RowSums, CUDA's
    for small counts), whose per-row lists overflow at 0.8 too (asserted)."""
    from stainbake.kernels.sph import NEIGHBOUR_SLOTS, ROW_SLOTS

    monkeypatch.setattr(solver_module, "GRAVITY", 0.0)
    rng = np.random.default_rng(seed)
    ax = L0 * (np.arange(6) - 2.5)
    x = np.array(np.meshgrid(ax, ax, ax, indexing="ij")).reshape(3, -1).T
    x = x * squeeze + rng.normal(0, 0.1 * L0, x.shape)          # compressed and disordered
    v = rng.normal(0, 0.1, x.shape)
    s = SimSettings(particle_spacing=L0, max_particles=len(x), speed_cap=20.0,    # no capping here:
                    dt_max=0.005 if squeeze > 0.9 else 1e-5)               # a short step when squeezed
    solver = Solver(NO_WALL, WALL, s, parse_effects({"rain": {"rate": 0.0}}, "effects"), 0, "cpu")
    solver.use_row_lanes(rows)
    solver.place(x, v)
    before = by_id(solver.live_state())
    dt = solver.step()
    counts = solver.particles.neighbour_count.numpy()
    assert counts.min() > 0 and (counts.max() > NEIGHBOUR_SLOTS) == (squeeze < 0.9), (counts.min(), counts.max())
    if rows:
        per_row = solver.particles.rows.count.numpy()
        assert (per_row.max() > ROW_SLOTS) == (squeeze < 0.9), per_row.max()
    after = by_id(solver.live_state())
    assert np.array_equal(before["id"], after["id"])
    a_kernel = (after["v"] - before["v"]) / dt
    a_ref = reference_accelerations(before["x"].astype(np.float64), before["v"].astype(np.float64), solver)
    assert np.abs(a_ref).max() > 10.0                           # the pressure is really acting
    assert np.abs(a_kernel - a_ref).max() < 1e-4 * np.abs(a_ref).max()
    momentum_change = (solver.mass * a_kernel).sum(0)
    assert np.abs(momentum_change).max() < 1e-5 * (solver.mass * np.abs(a_kernel)).sum()
