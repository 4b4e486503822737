"""The surface water statistics the exposure reads, on the analytic ledge scene, with the rain
off as the control."""

import numpy as np
import pytest

from stainbake.effects import parse_effects
from stainbake.sim import SimSettings, simulate
from stainbake.sim.analytic import ledge_scene

SETTINGS = SimSettings(particle_spacing=0.03, max_particles=4000, duration=0.5, spinup_max=0.6)


@pytest.fixture(scope="module")
def runs():
    wall, spec = ledge_scene(0.04)
    out = {}
    for rate in (60.0, 0.0):
        effects = parse_effects({"rain": {"rate": rate}, "adhesion": {}, "evaporation": {}}, "effects")
        out[rate] = simulate(wall, spec, SETTINGS, effects, 1, "cpu")
    return spec, out


def test_statistics_are_physical(runs):
    spec, out = runs
    r = out[60.0]
    window = r.diagnostics["window_s"]
    assert all(v.shape == (2,) + tuple(spec.shape) for v in r.fields.values())     # two-sided
    f = {k: v.sum(axis=0) for k, v in r.fields.items()}                          # both sides of each cell
    assert window == pytest.approx(SETTINGS.duration, rel=0.05)
    assert (f["wet_time"] <= window * (1 + 1e-4)).all() and f["wet_time"].max() > 0
    assert f["arrival"].sum() > 0 and f["water_loss"].min() >= 0
    c = spec.centres()
    x, z = c[..., 0], c[..., 2]
    top = (np.abs(z - 0.4) < 0.03) & (np.abs(x) < 0.18)              # the block's roof
    assert f["arrival"][top].sum() > 0.2 * f["arrival"].sum()         # vertical rain lands on top
    wall_cells = (np.abs(x + 0.2) < 0.03) & (z < 0.3) & (z > -0.3)    # the -x wall below the roof edge
    assert f["flow_z"][wall_cells].sum() < -3 * abs(f["flow_x"][wall_cells].sum())   # runoff runs down


def test_drips_leave_lower_edges_and_land_below(runs):
    spec, out = runs
    r = out[60.0]
    drips = r.drips
    assert len(drips["mass"]) > 0 and (drips["mass"] > 0).all()
    c = spec.centres().reshape(-1, 3)
    ncell = len(c)
    fall = c[drips["from"] % ncell, 2] - c[drips["to"] % ncell, 2]            # slots -> cells
    assert np.average(fall, weights=drips["mass"]) > 0.05            # drips land lower down
    assert r.fields["drip"].sum() >= drips["mass"].sum() * (1 - 1e-6)


def test_rain_off_leaves_no_statistics(runs):
    """The control: without rain every statistic is zero."""
    _, out = runs
    r = out[0.0]
    for name, values in r.fields.items():
        assert not np.any(values), name
    assert len(r.drips["mass"]) == 0 and r.diagnostics["spinup"]["steady"]


@pytest.fixture(scope="module")
def thin_slab_runs():
    """Rain on a slab 12 mm thick whose faces share one layer of 50 mm stain cells."""
    from stainbake.grid import GridSpec
    from stainbake.sim.analytic import box, sdf_grid

    wall_spec = GridSpec.around(np.full(3, -0.5), np.full(3, 0.5), 201, 0.0)          # 5 mm SDF
    wall = sdf_grid(box((-0.25, -0.25, -0.006), (0.25, 0.25, 0.006)), wall_spec, band=8)
    # cell centres at z = -0.004 + 0.05 k: the slab's cells have their centre below its mid-plane,
    # so their reference normal (the wall normal there) points down and the wet top is side 1
    surface = GridSpec((-0.5, -0.5, -0.504), 0.05, (21, 21, 21))
    out = {}
    for rate in (60.0, 0.0):
        effects = parse_effects({"rain": {"rate": rate}, "adhesion": {}}, "effects")
        out[rate] = simulate(wall, surface, SimSettings(particle_spacing=0.02, max_particles=6000,
                                                        duration=0.4, spinup_max=0.4), effects, 3, "cpu")
    return surface, out


def test_a_thin_slab_keeps_its_wet_top_apart_from_its_dry_underside(thin_slab_runs):
    """Both faces of the slab lie in the same cells; their water goes to the cells' two sides.
    Expected: in the slab's middle the top's side (side 1: the top's normal opposes the cells'
    reference, which points down) holds > 80 % of the cells' wet time, the underside's side 0 <
    5 % of it; with the rain off there is none (the control fails it), and with one side only
    (everything in slot c) the top's water would be in side 0 and it fails too."""
    spec, out = thin_slab_runs
    c = spec.centres()
    middle = (np.abs(c[..., 0]) < 0.15) & (np.abs(c[..., 1]) < 0.15) & (np.abs(c[..., 2]) < 0.03)
    for rate, run in out.items():
        wet = run.fields["wet_time"]
        under, top = wet[0][middle].sum(), wet[1][middle].sum()
        holds = top > 0.8 * wet[:, middle].sum() > 0 and under < 0.05 * top
        assert holds == (rate > 0), (rate, top, under)


@pytest.mark.parametrize("rate", [60.0, 0.0])
def test_the_spin_ups_wall_water_is_the_surfaces_wetness(rate):
    """The spin-up's measure (water in contact x time, kg s, float64, summed over the book's
    stripes) against the surface statistics' wetness (the same water x time per cell, float32)
    over a run on the ledge: expected equal to 1e-4 and positive with rain; the control, rain
    off: both zero."""
    from stainbake.sim.solver import Solver

    wall, spec = ledge_scene(0.04)
    effects = parse_effects({"rain": {"rate": rate}, "adhesion": {}}, "effects")
    solver = Solver(wall, spec, SETTINGS, effects, 1, "cpu")
    solver.run(0.3)
    wetness = float(solver.model.surf.wetness.numpy().astype(np.float64).sum())
    if rate:
        assert wetness > 0
    else:
        assert wetness == 0
    assert solver.wall_water_seconds() == pytest.approx(wetness, rel=1e-4, abs=1e-30)
