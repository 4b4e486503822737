"""Effect ``moss``: the channel formula, a pattern with its rain-off control, and its stage."""

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, TINY, ledge_tower
from stainbake.asset.images import read_data_map
from stainbake.effects import REGISTRY, parse_effects
from stainbake.sim import SimSettings
from stainbake.sim.analytic import ledge_scene
from stainbake.sim.solver import Solver

MOSS = REGISTRY["moss"]


def test_channel_matches_the_formula():
    rng = np.random.default_rng(3)
    shape = (6, 5, 4)
    wet = rng.uniform(0, 2, shape)
    flow = rng.uniform(0, 0.3, shape) * (rng.uniform(size=shape) > 0.3)
    wet[0, 0, 0] = 0.0
    surface = rng.uniform(size=shape) > 0.2
    channels = {"wetness": np.clip(wet / 1.5, 0, 1)}
    p = MOSS.Params(coverage=2.0, scour_speed=0.1)
    got = MOSS.channels(p, {"wetness": wet, "flow": flow}, surface, channels)["moss"]
    want = np.zeros(shape)
    for idx in np.ndindex(shape):                      # brute force, one cell at a time
        if surface[idx] and wet[idx] > 0:
            u = flow[idx] / wet[idx]
            want[idx] = min(1.0, 2.0 * channels["wetness"][idx] * 0.1 / (0.1 + u))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    assert got[0, 0, 0] == 0.0                          # never wet: bare


def test_moss_changes_no_simulation():
    """moss acts in accumulate: a scene with it compiles and runs the same simulation."""
    wall, spec = ledge_scene(0.05)
    settings = SimSettings(particle_spacing=0.03, max_particles=500, duration=0.05)
    with_moss = Solver(wall, spec, settings, parse_effects({"moss": {}}, "effects"), 0, "cpu")
    without = Solver(wall, spec, settings, parse_effects({}, "effects"), 0, "cpu")
    assert with_moss.kernels["module"] == without.kernels["module"]
    assert "moss" not in with_moss.effects and set(with_moss.arrays) == set(without.arrays)


def _scene(path, rate, coverage):
    path.write_text(f"""
[effects.rain]
rate = {rate}
[effects.adhesion]
[effects.evaporation]
rate = 0.3
[effects.moss]
coverage = {coverage}
""")
    return path


def _bake(model, out, cache, scene):
    proc = subprocess.run([sys.executable, "-m", "stainbake.cli", str(model), "-o", str(out), "--cache-dir",
                           str(cache), "--scene", str(scene), *TINY], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "bake.json").read_text())
    statuses = {s["name"]: s["status"] for s in report["stages"]}
    return read_data_map(out / "tower_moss.png"), statuses, out


@pytest.fixture(scope="module")
def tower(tmp_path_factory):
    root = tmp_path_factory.mktemp("moss")
    return root, ledge_tower(root / "tower.obj")


def test_moss_grows_only_where_rain_wet_the_surface(tower):
    """Expected: with rain, some surface grows moss (max > 0.2) and moss never exceeds
    coverage x wetness; with the rain off (rate 0, the control) there is none at all."""
    root, model = tower
    moss, _, out = _bake(model, root / "rain", root / "cache", _scene(root / "rain.toml", 60.0, 1.0))
    wet = read_data_map(out / "tower_wetness.png")
    assert moss.max() > 0.2, moss.max()
    assert (moss <= wet + 2.5 / 255).all()
    dry, _, _ = _bake(model, root / "dry", root / "cache", _scene(root / "dry.toml", 0.0, 1.0))
    assert dry.max() == 0.0


def test_moss_parameters_rerun_accumulate_not_the_rain(tower):
    root, model = tower
    _bake(model, root / "a", root / "cache", _scene(root / "a.toml", 60.0, 1.0))
    more, statuses, _ = _bake(model, root / "b", root / "cache", _scene(root / "b.toml", 60.0, 3.0))
    assert statuses["simulate"] in ("hit", "cached") and statuses["voxelize"] in ("hit", "cached"), statuses
    assert statuses["accumulate"] == "miss" and statuses["resample"] == "miss", statuses
    base, _, _ = _bake(model, root / "c", root / "cache", _scene(root / "c.toml", 60.0, 1.0))
    assert more.sum() > 1.5 * base.sum()
