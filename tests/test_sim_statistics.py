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
    f, window = r.fields, r.diagnostics["window_s"]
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
    fall = c[drips["from"], 2] - c[drips["to"], 2]
    assert np.average(fall, weights=drips["mass"]) > 0.05            # drips land lower down
    assert r.fields["drip"].sum() >= drips["mass"].sum() * (1 - 1e-6)


def test_rain_off_leaves_no_statistics(runs):
    """The control: without rain every statistic is zero."""
    _, out = runs
    r = out[0.0]
    for name, values in r.fields.items():
        assert not np.any(values), name
    assert len(r.drips["mass"]) == 0 and r.diagnostics["spinup"]["steady"]
