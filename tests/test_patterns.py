"""Pattern metrics (stainbake/patterns.py) on synthetic maps whose answer is known; no bakes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from stainbake import patterns as pt

SPACING = 0.01   # m per grid cell


def full(values):
    return [(values, np.ones(values.shape, bool))]


def smooth_noise(rng, shape, sigma):
    """White noise blurred with a Gaussian of ``sigma`` cells (rows, cols), unit variance; its
    autocorrelation is exp(-l^2 / (4 sigma^2)), which falls to 1/e at l = 2 sigma."""
    field = gaussian_filter(rng.standard_normal(shape), sigma, mode="wrap")
    return field / field.std()


def test_e_folding_length_of_an_exponential():
    lags = np.arange(50)
    length, reached = pt.e_folding_length(np.exp(-lags / 7.3), SPACING)
    assert reached and length == pytest.approx(7.3 * SPACING, rel=0.02)
    length, reached = pt.e_folding_length(np.ones(10), SPACING)
    assert not reached and length == pytest.approx(9 * SPACING)


def test_vertical_stripes_have_a_ratio_far_above_one(rng):
    columns = rng.random(120)
    stripes = np.tile(columns, (100, 1))                  # constant along height, random across
    c = pt.correlation_lengths(full(stripes), SPACING)
    assert not c.vertical_reached                         # never decorrelates along the streaks
    assert c.vertical == pytest.approx(74 * SPACING, abs=2 * SPACING)   # the lags measured (min_overlap)
    assert c.horizontal < 1.5 * SPACING
    assert c.ratio > 20


def test_horizontal_bands_have_a_ratio_below_one(rng):
    bands = np.tile(rng.random(100)[:, None], (1, 120))
    assert pt.correlation_lengths(full(bands), SPACING).ratio < 0.05


@pytest.mark.parametrize("sigma", [2.0, 4.0])
def test_isotropic_noise_has_ratio_one_and_the_known_length(rng, sigma):
    field = smooth_noise(rng, (256, 256), sigma)
    c = pt.correlation_lengths(full(field), SPACING)
    assert c.vertical == pytest.approx(2 * sigma * SPACING, rel=0.15)
    assert c.horizontal == pytest.approx(2 * sigma * SPACING, rel=0.15)
    assert 0.8 < c.ratio < 1.25


def test_anisotropic_noise_has_the_ratio_of_its_blur(rng):
    c = pt.correlation_lengths(full(smooth_noise(rng, (256, 256), (6.0, 2.0))), SPACING)
    assert c.ratio == pytest.approx(3.0, rel=0.2)


def test_mask_holes_and_offsets_do_not_change_the_answer(rng):
    """A face with a hole (a sill) and a second face at another mean level pool into the same
    lengths as the field alone: masked cells and per-face means are left out."""
    field = smooth_noise(rng, (200, 200), (6.0, 2.0))
    mask = np.ones(field.shape, bool)
    mask[90:110, 40:160] = False
    holed = np.where(mask, field, 99.0)                   # values under the mask must not matter
    other = smooth_noise(rng, (150, 100), (6.0, 2.0)) + 5.0
    pooled = pt.correlation_lengths([(holed, mask), (other, np.ones(other.shape, bool))], SPACING)
    alone = pt.correlation_lengths(full(field), SPACING)
    assert pooled.vertical == pytest.approx(alone.vertical, rel=0.15)
    assert pooled.horizontal == pytest.approx(alone.horizontal, rel=0.15)


def test_a_uniform_map_has_no_length():
    c = pt.correlation_lengths(full(np.full((50, 50), 0.3)), SPACING)
    assert c.vertical == c.horizontal == 0.0 and np.isnan(c.ratio)


def test_contrast_of_a_dark_band_below_a_ledge():
    """A wall at 0.4 with a band at 0.6 below a ledge: (0.6 - 0.4) / (0.6 + 0.4) = 0.2."""
    h, x = np.meshgrid(np.linspace(0, 1, 101), np.linspace(0, 1, 101), indexing="ij")
    under_ledge = (x > 0.3) & (x < 0.7) & (h > 0.4) & (h < 0.6)
    beside = ~((x > 0.25) & (x < 0.75)) & (h > 0.4) & (h < 0.6)
    dirt = np.where(under_ledge, 0.6, 0.4)
    assert pt.contrast(dirt.ravel(), under_ledge.ravel(), beside.ravel()) == pytest.approx(0.2)
    assert pt.contrast(dirt.ravel(), beside.ravel(), under_ledge.ravel()) == pytest.approx(-0.2)
    assert pt.contrast(np.full(dirt.size, 0.5), under_ledge.ravel(), beside.ravel()) == 0.0
    assert np.isnan(pt.contrast(dirt.ravel(), under_ledge.ravel(), np.zeros(dirt.size, bool)))
    faint = np.where(under_ledge, 1e-4, 0.0).ravel()     # invisible in an 8-bit map
    assert pt.contrast(faint, under_ledge.ravel(), beside.ravel()) == 1.0
    assert pt.contrast(faint, under_ledge.ravel(), beside.ravel(), floor=2 / 255) == pytest.approx(0.01275)
    assert pt.contrast(dirt.ravel(), under_ledge.ravel(), beside.ravel(), floor=2 / 255) == pytest.approx(0.2)


def test_washed_share():
    initial = np.full(1000, 2.0)
    final = initial.copy()
    where = np.zeros(1000, bool)
    where[:400] = True
    final[:400] *= 0.3
    final[400:] = 50.0                                    # outside the region: ignored
    assert pt.washed_share(final, initial, where) == pytest.approx(0.7)
    assert pt.washed_share(initial, initial, where) == 0.0
    assert np.isnan(pt.washed_share(final, np.zeros(1000), where))


def test_edge_share(rng):
    distance = rng.random(20000) * 0.3                    # an underside 0.3 m deep, uniform samples
    where = np.ones(20000, bool)
    share, area = pt.edge_share(np.ones(20000), distance, where, 0.05)
    assert area == pytest.approx(1 / 6, abs=0.01) and share == pytest.approx(area)
    share, _ = pt.edge_share(np.where(distance < 0.05, 1.0, 0.0), distance, where, 0.05)
    assert share == 1.0
    share, _ = pt.edge_share(np.where(distance < 0.05, 3.0, 1.0), distance, where, 0.05)
    assert share == pytest.approx(3 * area / (3 * area + 1 - area), rel=1e-6)


def test_r_squared(rng):
    x = rng.random(100_000)
    assert pt.r_squared(x, x) == pytest.approx(1.0)
    assert pt.r_squared(3 * x + 1, x) == pytest.approx(1.0)
    assert pt.r_squared(rng.random(100_000), x) < 1e-3
    noisy = x + rng.normal(0, np.sqrt(1 / 12), x.size)    # equal signal and noise variance
    assert pt.r_squared(noisy, x) == pytest.approx(0.5, abs=0.01)
    assert pt.r_squared(x, np.full(x.size, 0.2)) == 0.0   # a uniform control explains nothing
    assert np.isnan(pt.r_squared(np.ones(10), x[:10]))


def wall_with_ledge():
    """A 1 m square wall in the plane z = 0 facing +z (y up) with UV = (x, y), plus a small
    horizontal roof over the floor strip in front of it (for the sky test)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],                # wall
                  [0, 0.5, 0.0], [1, 0.5, 0.0], [1, 0.5, 0.3], [0, 0.5, 0.3],  # roof slab (top faces +y)
                  [0, 0, 0.0], [1, 0, 0.0], [1, 0, 0.3], [0, 0, 0.3]], float)  # floor under it
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [8, 10, 9], [8, 11, 10]])
    uv = np.c_[v[:, 0], v[:, 1]]
    return pt.BakedSurface(v, f, uv)


def test_readers_on_a_wall_with_vertical_stripes(rng):
    surface = wall_with_ledge()
    image = np.tile(rng.random(128), (128, 1))            # stripes along v: vertical on the wall
    grids = pt.vertical_face_grids(surface, (0, 1, 0), SPACING, min_area=0.5)
    assert len(grids) == 1 and grids[0].mask.all() and grids[0].face.shape == (100, 100)
    g = grids[0]
    assert np.allclose(g.normal, [0, 0, 1]) and np.allclose(g.up, [0, 1, 0])
    c = pt.correlation_lengths([(g.values(surface, image), g.mask)], SPACING)
    assert c.ratio > 10
    transposed = pt.correlation_lengths([(g.values(surface, image.T.copy()), g.mask)], SPACING)
    assert transposed.ratio < 0.1
    assert pt.vertical_face_grids(surface, (0, 1, 0), SPACING, facing=(0, 0, -1)) == []


def test_map_at_reads_the_uv_position():
    surface = wall_with_ledge()
    gradient = np.tile(np.linspace(0, 1, 256), (256, 1))  # value = u (texel centres)
    s = pt.sample_surface(surface, 5000, seed=3)
    wall = np.abs(s.normals[:, 2]) > 0.9
    values = pt.map_at(surface, gradient, s.face[wall], s.bary[wall])
    u = s.points[wall, 0]
    inner = (u > 0.01) & (u < 0.99)
    assert np.allclose(values[inner], (u[inner] * 256 - 0.5) / 255, atol=2e-3)


def test_sample_surface_is_uniform_by_area():
    surface = wall_with_ledge()
    s = pt.sample_surface(surface, 40000, seed=1)
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1)
    wall = np.abs(s.normals[:, 2]) > 0.9
    assert wall.mean() == pytest.approx(1.0 / 1.6, abs=0.01)   # 1 m^2 of 1.6 m^2
    assert np.allclose(s.bary.sum(axis=1), 1) and (s.bary >= 0).all()


def test_open_to_sky():
    surface = wall_with_ledge()
    points = np.array([[0.5, 0.5, 0.15], [0.5, 0.0, 0.15], [0.5, 0.0, 0.6]])
    normals = np.array([[0, 1.0, 0], [0, 1.0, 0], [0, 1.0, 0]])
    open_ = pt.open_to_sky(surface, points, normals, np.array([0, 1.0, 0]))
    assert open_.tolist() == [True, False, True]         # roof top open, floor under the roof not


# ------------------------------------------------------------- the cases of bench patterns

@pytest.fixture(scope="module")
def bench():
    """benchmarks/bench_patterns.py (the checkout's root is not on sys.path under pytest)."""
    import importlib
    import sys

    from conftest import ROOT

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    return importlib.import_module("benchmarks.bench_patterns")


def test_pattern_samples_are_shipped_as_generated(tmp_path):
    """sample_meshes/*.obj are what make_samples.py writes (rerun it after editing a design)."""
    import sys

    from conftest import SAMPLES

    sys.path.insert(0, str(SAMPLES))
    import make_samples

    make_samples.main(tmp_path)
    for name in ("facade.obj", "overhang.obj", "plate.obj", "bracket.obj", "bracket.mtl"):
        assert (tmp_path / name).read_bytes() == (SAMPLES / name).read_bytes(), name
        assert (SAMPLES / name).stat().st_size < 100_000


def test_bracket_keeps_its_materials_and_only_metal_is_a_rust_source():
    from conftest import SAMPLES
    from stainbake.asset.load import load_model
    from stainbake.config import load_scene
    from stainbake.effects.soluble_dirt import EFFECT
    from stainbake.surface_maps import part_values

    model = load_model(SAMPLES / "bracket.obj")
    assert sorted(p.material_name for p in model.parts) == ["metal", "stone"]
    rust = load_scene("rust")
    source = rust.effects["soluble_dirt"]
    assert source.source_facing_up == 0.0                  # no painting of every up-facing face
    inputs = EFFECT.surface_inputs(source)
    values = part_values(model, inputs["soluble_source"])
    assert {p.material_name: v for p, v in zip(model.parts, values)} == {"metal": 1.0, "stone": 0.0}


def test_rain_off_scene_changes_only_the_rain_rate(tmp_path, bench):
    from stainbake.config import load_scene
    from stainbake.params import as_dict

    for name in ("default", "rust"):
        off = load_scene(str(bench.rain_off_scene(name, tmp_path)))
        on = load_scene(name)
        assert off.effects["rain"].rate == 0.0
        assert {k: as_dict(v) for k, v in off.effects.items() if k != "rain"} == \
            {k: as_dict(v) for k, v in on.effects.items() if k != "rain"}
        assert as_dict(off.look) == as_dict(on.look) and as_dict(off.world) == as_dict(on.world)


def test_case_regions_cover_the_intended_places(bench):
    """The facade's below/beside regions are disjoint bands at the same heights, under the sills
    and in the gaps; the overhang's underside distance runs from 0 at the drip edge to 0.3 m."""

    x, z = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201), indexing="ij")
    p = np.c_[x.ravel(), np.zeros(x.size), z.ravel()]
    r = bench.facade_regions(p)
    below, beside = r["below"], r["beside"]
    assert below.sum() > 500 and beside.sum() > 500 and not (below & beside).any()
    assert np.allclose(np.unique(p[below, 2]), np.unique(p[beside, 2]))
    sills = bench.samples.FACADE_SILLS
    assert all(any(x0 < px < x1 for x0, x1, _ in sills) for px in p[below, 0])
    assert not any(any(x0 < px < x1 for x0, x1, _ in sills) for px in p[beside, 0])
    (sx0, sx1), (sy0, sy1), (sz0, _) = bench.samples.OVERHANG_SLAB
    q = np.c_[np.full(50, 0.5 * (sx0 + sx1)), np.linspace(sy0 + 0.001, sy1 - 0.001, 50), np.full(50, sz0)]
    where, dist = bench.overhang_underside(q, np.tile([0.0, 0.0, -1.0], (50, 1)))
    assert where.all() and dist.min() == pytest.approx(0.001) and dist.max() == pytest.approx(0.299)


def test_bench_runs_a_case_end_to_end_and_its_control_is_clean(tmp_path, bench):
    """`stainbake bench patterns` at the tiny CI settings on the overhang (two bakes, ~6 s): every
    metric of the case is written, and with the rain off nothing is washed (a control that holds
    whatever the physics)."""
    import json

    from conftest import TINY

    tiny = [TINY[i + 1] for i, a in enumerate(TINY) if a == "--set"]
    argv = ["--preset", "draft", "--cases", "overhang", "--no-images", "--device", TINY[TINY.index("--device") + 1],
            "--cache-dir", str(tmp_path / "cache"), "--work-dir", str(tmp_path / "work"), "--out", str(tmp_path)]
    for item in tiny:
        argv += ["--set", item]
    assert bench.run(argv) == 0
    results = json.loads((tmp_path / "patterns.json").read_text())
    (row,) = results[next(iter(results))]["cases"].values()
    assert row["washed_off"] == 0.0 and np.isfinite(row["washed_on"])
    assert np.isfinite(row["edge_share_on"]) and 0 < row["edge_area_share"] < 0.3
    assert 0.0 <= row["r2_rain_off"] <= 1.0 and np.isfinite(row["ratio_flow_on"])
    assert "| overhang |" in (tmp_path / "patterns.md").read_text()


# --- the pattern targets on real bakes (slow: `make test-all`), each with its control ---

@pytest.mark.slow
def test_facade_dirt_streaks_vertically_only_with_rain(tmp_path, bench):
    """Facade with sills, standard preset.  Expected: the dirt map's vertical/horizontal
    correlation-length ratio > 2 with the rain, < 1 or undefined with the rain off (the control:
    a pre-deposit by face normal has no vertical structure; evaluated at the texel, a vertical
    wall is exactly uniform), and below/beside contrast above
    its rain-off value (which is ~0) by > 0.03 (measured 0.058)."""
    case = bench.cases()["facade"]
    row = bench.measure(case, *bench.bake_pair(case, tmp_path, bench.Settings("standard", device="cpu",
                                                                              cache_dir=str(tmp_path / "cache"))))
    assert row["ratio_dirt_on"] > 2.0, row
    assert not row["ratio_dirt_off"] >= 1.0, row      # < 1, or nan: the rain-off wall is uniform
    # measured at the default 500 mm: 0.058 (0.000 rain off); it grows with the exposure (BENCHMARKS)
    assert abs(row["contrast_dirt_off"]) < 0.05 and row["contrast_dirt_on"] > row["contrast_dirt_off"] + 0.03, row


@pytest.mark.slow
def test_bunny_dirt_is_made_by_the_rain(tmp_path, bench):
    """Stanford bunny, standard preset.  Expected: R² of the dirt map against the same bake with
    the rain off < 0.3 (the control itself, rain off against rain off, is 1 by definition), and
    the rain washes > 30 % of the grime on up-facing faces open to the sky (0 with it off)."""
    from conftest import asset

    asset("stanford-bunny/stanford-bunny.obj")
    case = bench.cases()["bunny"]
    row = bench.measure(case, *bench.bake_pair(case, tmp_path, bench.Settings("standard", device="cpu",
                                                                              cache_dir=str(tmp_path / "cache"))))
    assert row["r2_rain_off"] < 0.3, row
    assert row["washed_on"] > 0.3 and row["washed_off"] == 0.0, row
