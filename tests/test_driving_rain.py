"""Driving rain: drops fall at their terminal velocity, from one or several wind directions."""

import numpy as np
import pytest

from stainbake.effects import parse_effects
from stainbake.errors import ConfigError
from stainbake.sim import SimSettings
from stainbake.sim.analytic import ledge_scene
from stainbake.sim.solver import Solver

SETTINGS = SimSettings(particle_spacing=0.03, max_particles=2500, duration=0.3, spinup_max=0.3)


@pytest.fixture(scope="module")
def scene():
    return ledge_scene(0.05)


def _rain(**rain):
    return parse_effects({"rain": {"rate": 60.0, **rain}}, "effects")


def test_directions_turn_the_rain_about_the_vertical():
    rain = _rain(direction=[0.5, 0.0, -1.0], azimuths=4)["rain"]
    d = rain.directions()
    assert d.shape == (4, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(d[:, 2], -1.0 / np.sqrt(1.25), atol=1e-12)      # same inclination
    angles = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360.0
    np.testing.assert_allclose(angles, [0.0, 90.0, 180.0, 270.0], atol=1e-9)
    assert _rain()["rain"].directions().tolist() == [[0.0, 0.0, -1.0]]


def test_wind_with_several_azimuths_is_refused():
    with pytest.raises(ConfigError, match="azimuths"):
        parse_effects({"rain": {"azimuths": 4}, "wind": {}}, "effects")


def test_a_falling_drop_keeps_its_velocity_until_it_meets_water_or_the_object(scene):
    """Terminal velocity: gravity and drag balance in the air, so a drop that has met nothing
    still moves exactly as it was emitted (a straight slanted line); once it has met the block
    it moves under gravity (control: those drops' velocities differ from every emission's)."""
    wall, spec = scene
    solver = Solver(wall, spec, SETTINGS, _rain(direction=[0.5, 0.0, -1.0], azimuths=4), 3, "cpu")
    solver.run(0.25)
    state = solver.live_state()
    emitted = solver.rain_velocities.astype(np.float32)                  # (4, 3) m/s
    falling = solver.particles.falling.numpy()[state["index"]] == 1
    assert falling.sum() > 50 and (~falling).sum() > 50
    gap = np.abs(state["v"][:, None, :] - emitted[None]).max(axis=2).min(axis=1)   # m/s
    assert gap[falling].max() < 1e-5
    assert np.median(gap[~falling]) > 0.05


def test_azimuths_share_the_rain_between_opposite_faces(scene):
    """Rain slanted toward +x wets the block's -x face only; the same rain from 4 azimuths wets
    the -x and +x faces alike (the +x face below the ledge is partly sheltered: within 3x)."""
    wall, spec = scene
    x = spec.centres()[..., 0]

    def faces(**rain):
        solver = Solver(wall, spec, SETTINGS, _rain(direction=[1.0, 0.0, -1.0], **rain), 2, "cpu")
        solver.run(SETTINGS.duration)
        wet = solver.result().fields["wetness"].sum(axis=0)
        return wet[(x < -0.18) & (x > -0.26)].sum(), wet[(x > 0.18) & (x < 0.26)].sum()

    minus, plus = faces()
    assert minus > 5 * max(plus, 1e-12)
    minus, plus = faces(azimuths=4)
    assert plus > 0 and 1 / 3 < minus / plus < 3


def test_the_exposure_reads_rain_mm_as_a_gauge_does():
    """A gauge measures the flux through a horizontal plane: rate x cos(theta) for rain at theta
    from the vertical, so 500 mm of slanted rain take 1 / cos(theta) longer (here 1.118x)."""
    from types import SimpleNamespace

    from stainbake.stages.expose import exposure_seconds

    def seconds(**rain):
        scene = SimpleNamespace(effects=_rain(**rain), world=SimpleNamespace(rain_mm=500.0))
        return exposure_seconds(SimpleNamespace(scene=scene))

    assert seconds() == pytest.approx(500.0 / 60.0)
    assert seconds(direction=[0.5, 0.0, -1.0], azimuths=8) == pytest.approx(500.0 / 60.0 * np.sqrt(1.25))
    assert seconds(rate=0.0) == 0.0
