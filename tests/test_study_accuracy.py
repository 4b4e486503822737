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
from stainbake.study import accuracy, factors, pattern_error, report
from stainbake.study.compare import TextureSet, map_errors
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
    # the pattern term: the tower is no pattern case, so it gets the generic metrics (washed share,
    # ratio on its planar vertical faces, R2 against the rain-off bake); every level's row has
    # them, and its error is the map and pattern errors in quadrature
    assert study["patterns"]["metrics"] == ["ratio_dirt", "washed", "r2_rain_off"], study["patterns"]
    assert set(report.CSV_COLUMNS) <= set(rows[0]) and {"pattern_washed", "pattern_washed_dev"} <= set(rows[0])
    for r in rows:
        for m in study["patterns"]["metrics"]:
            assert math.isfinite(float(r[f"pattern_{m}"])) and float(r[f"pattern_{m}_dev"]) >= 0, (m, r)
        assert float(r["error"]) == pytest.approx(math.hypot(float(r["map_error"]), float(r["pattern_error"])),
                                                  rel=1e-4, abs=1e-6)
    assert 0.0 < study["patterns"]["base"]["washed"] <= 1.0
    # texture size changes no deposit: the washed share (from the expose stage) is the reference's
    assert all(float(r["pattern_washed_dev"]) == 0.0 for r in rows if r["factor"] == "texture")
    assert "## Pattern metrics" in md and "| factor | value | ratio_dirt | washed | r2_rain_off | patterns | maps |" in md
    # every bake is on the engine's cache: a rerun bakes nothing again (no child process at all)
    # and finds the same errors from the cached maps
    bakes = out / "work" / study["code_digest"] / "bakes"
    folders = sorted(p.name for p in bakes.iterdir())
    assert len(folders) == 7            # base, 2 sdf + 2 texture levels, 1 other seed, base with the rain off
    assert accuracy.run([str(mesh), "--out", str(out), "--quick", "--factors", "sdf,texture", "--levels", "3",
                         "--seeds", "2", "--compare-size", "128", "--blur", "0.06", "--no-presets",
                         "--quiet", *TINY_BASE]) == 0
    assert sorted(p.name for p in bakes.iterdir()) == folders
    again = list(csv.DictReader(open(out / "accuracy.csv")))
    assert [r["error"] for r in again] == [r["error"] for r in rows]
    assert [r["cold_s"] for r in again] == [r["cold_s"] for r in rows]


# --- the pattern term of the error (stainbake/study/pattern_error.py) ---

def test_a_pattern_that_differs_from_the_reference_costs_error_even_with_identical_maps(rng):
    """Two levels with the same maps as their reference: the one whose pattern metrics match the
    reference's has the maps' error (0 here), the one whose washed share and sill contrast moved
    gets sqrt(maps^2 + RMS(deviation)^2); a deviation is relative to max(|reference|, 1): the
    absolute difference of a share or contrast, relative for a ratio above 1."""
    maps = {name: rng.random((32, 32)) for name in ("dirt", "wetness", "flow")}
    sets = [TextureSet(np.ones((32, 32), bool), 32.0, 1.0)]
    identical = map_errors([maps], [dict(maps)], sets, 32, 0.0)
    assert identical["error"] == 0.0
    reference = {"washed": 0.60, "contrast_dirt": 0.02, "ratio_dirt": 3.0}
    same = pattern_error.score(identical, dict(reference), reference)
    moved = pattern_error.score(identical, {"washed": 0.45, "contrast_dirt": 0.0, "ratio_dirt": 3.0}, reference)
    assert same["error"] == same["pattern_error"] == 0.0
    assert moved["error"] > same["error"]
    devs = {"washed": 0.15, "contrast_dirt": 0.02, "ratio_dirt": 0.0}
    for name, d in devs.items():
        assert moved[f"pattern_{name}_dev"] == pytest.approx(d)
        assert moved[f"pattern_{name}"] == {"washed": 0.45, "contrast_dirt": 0.0, "ratio_dirt": 3.0}[name]
    assert moved["pattern_error"] == pytest.approx(math.sqrt(sum(d * d for d in devs.values()) / 3))
    assert moved["map_error"] == 0.0 and moved["error"] == pytest.approx(moved["pattern_error"])
    # with a map error the two add in quadrature; a metric either side lacks does not count
    row = pattern_error.score({"error": 0.1}, {"washed": 0.45, "r2_rain_off": 0.2}, {"washed": 0.6})
    assert math.isnan(row["pattern_r2_rain_off_dev"]) and row["pattern_error"] == pytest.approx(0.15)
    assert row["error"] == pytest.approx(math.hypot(0.1, 0.15))
    # the ratio: relative above 1, absolute below; R2 near 0 is not blown up by a relative measure
    assert pattern_error.deviation(3.0, 2.0) == pytest.approx(0.5)
    assert pattern_error.deviation(0.3, 0.5) == pytest.approx(0.2)
    assert pattern_error.deviation(0.09, 0.04) == pytest.approx(0.05)
    assert math.isnan(pattern_error.deviation(math.nan, 0.5))
    # no pattern metric at all: the error is the map error, the pattern columns are absent
    plain = pattern_error.score({"error": 0.1}, {}, {})
    assert plain["error"] == 0.1 and math.isnan(plain["pattern_error"]) and "pattern_washed" not in plain


def _facade_maps(surface, size: int, below_dirt: float, bench) -> dict:
    """Maps of the facade: dirt 0.2, ``below_dirt`` in the bands under its sills (texels
    rasterised from the UV triangles and located on the model in the design frame)."""
    from stainbake import patterns as pt

    ij = np.stack(np.meshgrid(np.arange(size), np.arange(size), indexing="ij"), -1).reshape(-1, 2)
    uv = np.c_[(ij[:, 1] + 0.5) / size, 1.0 - (ij[:, 0] + 0.5) / size]
    face, bary = pt._locate(uv, surface.uv[surface.faces])
    inside = face >= 0
    points = np.einsum("nk,nkc->nc", bary[inside], surface.triangles[face[inside]])
    dirt = np.zeros(size * size)
    dirt[inside] = np.where(bench.facade_regions(bench.design(points))["below"], below_dirt, 0.2)
    return {"dirt": dirt.reshape(size, size), "flow": np.zeros((size, size))}


def test_the_facade_gets_its_sill_contrast_ratio_and_washed_share():
    """The study recognises the sample facade as bench_patterns' facade case (its sill regions and
    front face) and measures it from a bake's artifacts: a dark band under the sills gives a
    positive contrast, a fainter one less, and the level with the fainter band gets the larger
    pattern error; the washed share comes from the expose fields (kg)."""
    from conftest import ROOT, SAMPLES
    from stainbake.asset.load import load_model
    from stainbake.asset.unwrap import unwrap_model
    from stainbake.grid import GridSpec
    from stainbake.stages.expose import Exposure

    facade = SAMPLES / "facade.obj"
    unwrapped = unwrap_model(load_model(facade), texture_size=256, padding_px=2)
    probe = pattern_error.probe(ROOT, facade, unwrapped, 1)
    assert probe.case.name == "facade" and probe.case.regions is not None
    assert probe.applicable() == ["ratio_dirt", "contrast_dirt", "washed"]
    assert pattern_error.case_for(probe.bench, SAMPLES / "overhang.obj").name == "overhang"
    generic = pattern_error.case_for(probe.bench, SAMPLES / "box_on_plinth.obj")
    assert generic.regions is None and generic.facing is None and generic.faces

    vertices, _, _ = unwrapped.sim_mesh()
    spec = GridSpec.around(vertices.min(axis=0), vertices.max(axis=0), 40, 0.1)
    initial = np.ones(spec.shape, np.float32)
    exposure = Exposure(spec, {"insoluble_initial": initial, "insoluble": 0.25 * initial})
    reference = probe.measure(_facade_maps(probe.layout.surface, 256, 0.8, probe.bench), exposure)
    fainter = probe.measure(_facade_maps(probe.layout.surface, 256, 0.4, probe.bench), exposure)
    assert reference["washed"] == pytest.approx(0.75) and fainter["washed"] == pytest.approx(0.75)
    assert reference["contrast_dirt"] > fainter["contrast_dirt"] > 0.1, (reference, fainter)
    assert math.isfinite(reference["ratio_dirt"])
    maps_error = {"error": 0.0}
    assert pattern_error.score(maps_error, fainter, reference)["pattern_error"] > \
        pattern_error.score(maps_error, reference, reference)["pattern_error"] == 0.0


def _study(rows: list[dict], metrics: list[str]) -> dict:
    """A study.json-like dict (what report.markdown reads) around ``rows``."""
    return {"model": "m.obj", "machine": {"nproc": 2, "cpu": "cpu", "date_utc": "today"}, "device": "cpu",
            "preset": "draft", "base_overrides": {}, "scene": "default", "study_seconds": 1.0, "compare_size": 64,
            "blur_m": 0.02, "clock": "cpu", "rows": rows, "orders": {"sdf": {"p": None, "note": ""}},
            "factors": ["sdf"], "proposals": [], "failures": [], "plot": "p.png",
            "noise": {"samples": 1, "mean": 0.1, "se": math.nan, "high": 0.1, "map_mean": 0.08, "pattern_mean": 0.06},
            "patterns": {"case": "facade", "metrics": metrics, "floor": 1.0, "rain_off": "x",
                         "noise": {m: {"mean": 0.01, "se": math.nan} for m in metrics}}}


def test_the_study_tables_carry_the_pattern_columns(tmp_path):
    metrics = ["ratio_dirt", "contrast_dirt", "washed"]
    base = {f"cold_{s}_s": 1.0 for s in report.STAGES}
    base.update({f"{m}_{k}": 0.0 for m in ("dirt", "wetness", "flow") for k in ("rel_l1", "rel_l2", "psnr_db",
                                                                                  "ssim", "iou")})
    base.update(factor="sdf", seed=0, noisy=True, within_noise=False, cold_s=2.0, bake_s=1.0, peak_rss_mib=100.0,
                cache_hits="", soluble_mass_rel=0.0, washed_mass_rel=0.0, replica=False)
    rows = [pattern_error.score({**base, "value": 32, "reference": False, "error": 0.03},
                                {"ratio_dirt": 2.0, "contrast_dirt": 0.123, "washed": 0.5},
                                {"ratio_dirt": 2.5, "contrast_dirt": 0.2, "washed": 0.5}),
            pattern_error.score({**base, "value": 64, "reference": True, "error": 0.0},
                                {"ratio_dirt": 2.5, "contrast_dirt": 0.2, "washed": 0.5},
                                {"ratio_dirt": 2.5, "contrast_dirt": 0.2, "washed": 0.5})]
    report.write_csv(rows, tmp_path / "a.csv")
    written = list(csv.DictReader(open(tmp_path / "a.csv")))
    for m in pattern_error.METRICS:
        assert f"pattern_{m}" in written[0] and f"pattern_{m}_dev" in written[0]
    assert float(written[0]["pattern_contrast_dirt"]) == 0.123
    assert float(written[0]["pattern_contrast_dirt_dev"]) == pytest.approx(0.077, rel=1e-5)
    assert float(written[0]["map_error"]) == 0.03 and float(written[0]["error"]) > 0.03
    assert written[0]["pattern_r2_rain_off"] == ""           # not a metric of this model
    md = report.markdown(_study(rows, metrics))
    assert "| factor | value | ratio_dirt | contrast_dirt | washed | patterns | maps |" in md
    assert "| sdf | 32 | 2 (0.2) | 0.123 (0.077) | 0.5 (0) |" in md
    assert "RMS over the stain-pattern metrics (ratio_dirt, contrast_dirt, washed)" in md
    assert "max(|m_ref|, 1)" in md
    none = report.markdown(_study(rows[1:], []))
    assert "None for this model" in none
