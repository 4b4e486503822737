"""Only enabled effects reach their stage's cache key; `enabled = false` switches one off."""

from __future__ import annotations

from pathlib import Path

import pytest

from stainbake.bakery import make_job
from stainbake.cache import Cache
from stainbake.errors import ConfigError
from stainbake.pipeline import Pipeline
from stainbake.progress import Reporter
from stainbake.stages import all_stages

from conftest import ledge_tower

BASE = """
[effects.rain]
rate = 8.0
[effects.adhesion]
k_w = 2500.0
"""


def keys_for(tmp_path: Path, scene_text: str, name: str) -> dict[str, str]:
    scene = tmp_path / f"{name}.toml"
    scene.write_text(scene_text)
    model = tmp_path / "m.obj"
    if not model.exists():
        ledge_tower(model)
    job = make_job(model, str(scene), "draft", None, "cpu", 0, "y", "keep", None)
    return Pipeline(all_stages(), Cache(tmp_path / "cache"), Reporter(quiet=True)).keys(job)


def test_disabled_effect_parameters_do_not_change_the_key(tmp_path):
    plain = keys_for(tmp_path, BASE, "plain")
    off_a = keys_for(tmp_path, BASE + "[effects.soluble_dirt]\nenabled = false\nrain_concentration = 0.001\n", "a")
    off_b = keys_for(tmp_path, BASE + "[effects.soluble_dirt]\nenabled = false\nrain_concentration = 0.5\n", "b")
    on = keys_for(tmp_path, BASE + "[effects.soluble_dirt]\nrain_concentration = 0.001\n", "on")
    assert plain["expose"] == off_a["expose"] == off_b["expose"]       # soluble_dirt acts in expose
    assert on["expose"] != plain["expose"]
    assert on["simulate"] == plain["simulate"], "a dirt effect must not rerun the rain"
    assert on["voxelize"] == plain["voxelize"] and on["unwrap"] == plain["unwrap"]


def test_enabled_effect_parameter_changes_the_key(tmp_path):
    a = keys_for(tmp_path, BASE, "a")
    b = keys_for(tmp_path, BASE.replace("2500.0", "2600.0"), "b")
    assert a["simulate"] != b["simulate"] and a["voxelize"] == b["voxelize"]


def test_disabled_effect_is_still_validated(tmp_path):
    with pytest.raises(ConfigError, match="unknown key"):
        keys_for(tmp_path, BASE + "[effects.wind]\nenabled = false\nspeed = 3\n", "bad")
    with pytest.raises(ConfigError, match="rain cannot be disabled"):
        keys_for(tmp_path, "[effects.rain]\nenabled = false\n", "norain")
