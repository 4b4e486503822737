"""docs/physics.md's parameter tables are the declared ``param()`` metadata (docs/make_param_tables.py)."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import pytest

from stainbake.params import param

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("make_param_tables", ROOT / "docs" / "make_param_tables.py")
tables = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tables)


def test_physics_md_tables_match_the_declared_parameters():
    text = tables.PHYSICS.read_text(encoding="utf-8")
    assert tables.render(text) == text, "docs/physics.md's parameter tables are out of date: " \
                                        "run `python docs/make_param_tables.py`"
    assert tables.main(["--check"]) == 0


def test_every_preset_scene_and_effect_table_is_listed():
    from stainbake.config import PRESET_TABLES, SCENE_TABLES
    from stainbake.effects import parse_effects

    names = [name for name, _ in tables.param_tables()]
    settings = [t for t in PRESET_TABLES + SCENE_TABLES if t not in ("name", "description", "effects")]
    every_effect = {name: {} for name in tables.effects()}
    assert sorted(names) == sorted(settings + [f"effects.{e}" for e in parse_effects(every_effect, "effects")])


@dataclass(frozen=True)
class _Example:
    size: int = param(64, lo=8, hi=1024, unit="px", doc="texels per side")
    mode: str = param("auto", choices=("auto", "fast"), doc="a | b")
    colour: tuple[float, float, float] = param((0.5, 0.25, 1.0), lo=0.0, hi=1.0, unit="sRGB", doc="tint")
    flag: bool = param(False, doc="switch")
    path: str = param("", doc="file")


def test_table_rows_are_toml_defaults_with_escaped_cells():
    assert tables.table(_Example) == (
        "| parameter | default | unit | range | meaning |\n"
        "|---|---|---|---|---|\n"
        "| `size` | 64 | px | [8, 1024] | texels per side |\n"
        '| `mode` | "auto" | - | auto \\| fast | a \\| b |\n'
        "| `colour` | [0.5, 0.25, 1.0] | sRGB | [0.0, 1.0] | tint |\n"
        "| `flag` | false | - |  | switch |\n"
        '| `path` | "" | - |  | file |\n')


def test_render_replaces_only_the_blocks_and_rejects_unknown_tables():
    text = ("prose before\n<!-- params:begin world -->\nstale\n<!-- params:end -->\nprose between\n"
            "<!-- params:begin look -->\n<!-- params:end -->\nprose after\n")
    out = tables.render(text)
    assert out.startswith("prose before\n<!-- params:begin world -->\n| parameter |")
    assert "stale" not in out and "| `object_size` | 1.0 | m | [0.05, 100.0] |" in out
    assert "<!-- params:end -->\nprose between\n<!-- params:begin look -->\n" in out
    # the other tables follow the last block, before the prose after it
    head, tail = out.split("| `roughness_wet` | 0.35 | - | [0.0, 1.0] | roughness of fully wet marks |\n"
                           "<!-- params:end -->", 1)
    assert tail.startswith("\n\n#### `[voxelize]`\n\n<!-- params:begin voxelize -->\n| parameter |")
    assert tail.endswith("<!-- params:end -->\nprose after\n") and "#### effect `rain`" in tail
    assert tables.render(out) == out
    with pytest.raises(ValueError, match="unknown parameter table 'effects.adhesio'"):
        tables.render("<!-- params:begin effects.adhesio -->\n<!-- params:end -->\n")


def test_a_table_without_a_block_gets_one_after_the_last_block():
    # the last table of physics.md, taken out with its heading, comes back exactly as it was
    text = tables.PHYSICS.read_text(encoding="utf-8")
    name = tables.param_tables()[-1][0]
    start = text.index(f"\n\n#### effect `{name.removeprefix('effects.')}`")
    end = text.index("<!-- params:end -->", start) + len("<!-- params:end -->")
    assert tables.render(text[:start] + text[end:]) == text
