"""The accuracy study end to end on a tiny mesh, and its level / settings helpers."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from PIL import Image

from conftest import ledge_tower
from stainbake.config import load_preset
from stainbake.errors import ConfigError
from stainbake.study import accuracy, factors
from stainbake.study.plot import Chart, draw, figure

TINY_BASE = ["--set", "simulate.duration=0.4", "--set", "bake.texture_size=128", "--set", "voxelize.resolution=32",
             "--set", "accumulate.resolution=40", "--set", "bake.supersample=1"]


def test_factor_levels_end_one_refinement_above_the_base():
    f = factors.FACTORS
    assert factors.factor_levels(f["sdf"], 128, 4) == [32, 64, 128, 256]
    assert factors.factor_levels(f["texture"], 1024, 3) == [512, 1024, 2048]
    assert factors.factor_levels(f["dt"], 0.4, 4) == [0.8, 0.4, 0.2, 0.1]
    spacing = factors.factor_levels(f["spacing"], 0.02, 3)
    assert spacing == pytest.approx([0.02 * math.sqrt(2), 0.02, 0.02 / math.sqrt(2)], rel=1e-5)
    # values outside the declared range are left out (cfl <= 1)
    assert factors.factor_levels(f["dt"], 0.4, 5) == [0.8, 0.4, 0.2, 0.1]
    with pytest.raises(ConfigError):
        factors.factor_levels(f["sdf"], 128, 1)


def test_coupled_settings_keep_the_band_and_the_budget():
    base = load_preset("standard")
    # 4x finer particles -> 64x the particles; the SDF band still covers h at 256 voxels
    out = factors.coupled_overrides("standard", {"simulate": {"particle_spacing": base.simulate.particle_spacing / 4},
                                                  "voxelize": {"resolution": 256}}, base)
    assert out["simulate"]["max_particles"] == 64 * base.simulate.max_particles
    voxel = (1.0 + 2 * base.voxelize.pad) / 255
    h = base.simulate.smoothing_ratio * base.simulate.particle_spacing / 4
    assert out.get("voxelize", {}).get("band", base.voxelize.band) * voxel >= 1.25 * h
    coarse_h = factors.coupled_overrides("standard", {"simulate": {"particle_spacing": 0.08}}, base)
    assert coarse_h["voxelize"]["band"] * (1.1 / 127) >= 1.25 * 0.16
    assert factors.coupled_overrides("standard", {}, base) == {}


def test_band_covers_h_and_voxels_match_the_voxelize_grid():
    from stainbake.sdf import VoxelizeSettings, grid_for

    # the study's voxel is the voxelize stage's: a 2 m model at 64 voxels with 0.1 m padding
    box = np.array([[0.0, 0.0, 0.0], [2.0, 1.0, 0.5]])
    grid = grid_for(box, VoxelizeSettings(resolution=64, pad=0.1))
    assert factors.voxel_size(64, 0.1, object_size=2.0) == pytest.approx(grid.voxel_size, rel=1e-12)
    assert grid.voxel_size == pytest.approx(2.2 / 63)
    # band * voxel >= 1.25 h, and the smallest whole band that does it
    voxel, h = 2.2 / 63, 0.1
    band = factors.band_covering_h(64, 0.1, h, object_size=2.0)
    assert band * voxel >= 1.25 * h > (band - 1) * voxel


def test_plot_draws_every_series_on_log_axes(tmp_path):
    import matplotlib.pyplot as plt

    chart = Chart("t", "time (s)", "error", series={"a": [(1.0, 0.5), (10.0, 0.05), (20.0, 0.0)],
                                                   "b": [(2.0, 0.3), (30.0, 0.2)]},
                  markers=[("draft", 3.0, 0.2)], band=("noise", 0.01, 0.02), point_labels={"a": ["x", "y", "z"]})
    fig = figure(chart)
    ax = fig.axes[0]
    assert ax.get_xscale() == ax.get_yscale() == "log"
    lines = {line.get_label(): line.get_xydata().tolist() for line in ax.lines}
    assert lines["a"] == [[1.0, 0.5], [10.0, 0.05]]       # the zero error cannot sit on a log axis
    assert lines["b"] == [[2.0, 0.3], [30.0, 0.2]]
    assert [t.get_text() for t in ax.texts] == ["x", "y", "draft"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["a", "b", "noise"]
    plt.close(fig)
    draw(chart, tmp_path / "p.png")
    with Image.open(tmp_path / "p.png") as image:
        assert image.size == (990, 660)


def test_study_on_a_tiny_mesh(tmp_path):
    mesh = ledge_tower(tmp_path / "tower.obj")
    out = tmp_path / "study"
    rc = accuracy.run([str(mesh), "--out", str(out), "--quick", "--factors", "sdf,texture", "--levels", "3",
                       "--seeds", "2", "--compare-size", "128", "--blur", "0.06", "--no-presets",
                       "--quiet", *TINY_BASE])
    assert rc == 0
    for name in ("accuracy.csv", "accuracy.md", "accuracy.png", "study.json"):
        assert (out / name).stat().st_size > 0
    with Image.open(out / "accuracy.png") as image:
        assert image.size[0] > 500
    rows = list(csv.DictReader(open(out / "accuracy.csv")))
    study = json.loads((out / "study.json").read_text())
    for factor, values in (("sdf", ["16", "32", "64"]), ("texture", ["64", "128", "256"])):
        levels = [r for r in rows if r["factor"] == factor]
        assert [r["value"] for r in levels] == values
        errors = [float(r["error"]) for r in levels]
        assert errors[0] > errors[1] > errors[2] == 0.0, (factor, errors)
        assert levels[-1]["reference"] == "True"
        assert all(float(r["peak_rss_mib"]) > 50 and float(r["cold_s"]) > 0 for r in levels)
    # texture levels reuse the base simulation: cache hits, no Monte Carlo noise between them
    texture = [r for r in rows if r["factor"] == "texture" and r["value"] != "128"]
    assert all("simulate" in r["cache_hits"] for r in texture)
    assert all(r["noisy"] == "False" for r in rows if r["factor"] == "texture")
    assert study["noise"]["samples"] == 1 and study["noise"]["mean"] > 0
    assert [p["name"] for p in study["proposals"]] == ["draft", "standard", "final"]
    md = (out / "accuracy.md").read_text()
    assert "| sdf | 16 |" in md and "Proposed presets" in md and "cores" in md
    # every bake is on the engine's cache: a rerun bakes nothing again (no child process at all)
    # and finds the same errors from the cached maps
    bakes = out / "work" / study["code_digest"] / "bakes"
    folders = sorted(p.name for p in bakes.iterdir())
    assert len(folders) == 6            # base, 2 sdf + 2 texture levels, 1 other seed
    assert accuracy.run([str(mesh), "--out", str(out), "--quick", "--factors", "sdf,texture", "--levels", "3",
                         "--seeds", "2", "--compare-size", "128", "--blur", "0.06", "--no-presets",
                         "--quiet", *TINY_BASE]) == 0
    assert sorted(p.name for p in bakes.iterdir()) == folders
    again = list(csv.DictReader(open(out / "accuracy.csv")))
    assert [r["error"] for r in again] == [r["error"] for r in rows]
    assert [r["cold_s"] for r in again] == [r["cold_s"] for r in rows]
