"""Map-comparison metrics of the accuracy study against hand-computed values and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stainbake.study import metrics


def test_box_downsample_averages_blocks():
    values = np.arange(16, dtype=float).reshape(4, 4)
    out = metrics.resample(values, 2)
    # blocks [[0,1],[4,5]] -> 2.5, [[2,3],[6,7]] -> 4.5, [[8,9],[12,13]] -> 10.5, [[10,11],[14,15]] -> 12.5
    np.testing.assert_allclose(out, [[2.5, 4.5], [10.5, 12.5]])


def test_bilinear_upsample_aligns_texel_centres():
    values = np.array([[0.0, 1.0], [2.0, 3.0]])
    out = metrics.resample(values, 4)
    # source x = (x + 0.5) / 2 - 0.5 = -0.25, 0.25, 0.75, 1.25 -> clamped 0, 0.25, 0.75, 1
    np.testing.assert_allclose(out[0], [0.0, 0.25, 0.75, 1.0])
    np.testing.assert_allclose(out[:, 0], [0.0, 0.5, 1.5, 2.0])
    assert metrics.resample(values, 2) is not values and np.array_equal(metrics.resample(values, 2), values)


def test_bilinear_resample_matches_brute_force_interpolation():
    # any ratio that is not an integer shrink: each output texel interpolates the four input texels
    # around its centre (x_in = (x_out + 0.5) * n_in / n_out - 0.5, clamped to the edge texels)
    rng = np.random.default_rng(5)
    values = rng.random((6, 9))
    for shape in [(10, 4), (4, 6), (13, 13)]:
        out = metrics.resample(values, shape)
        assert out.shape == shape
        for i in range(shape[0]):
            for j in range(shape[1]):
                y = min(max((i + 0.5) * 6 / shape[0] - 0.5, 0.0), 5.0)
                x = min(max((j + 0.5) * 9 / shape[1] - 0.5, 0.0), 8.0)
                y0, x0 = int(y), int(x)
                y1, x1 = min(y0 + 1, 5), min(x0 + 1, 8)
                fy, fx = y - y0, x - x0
                brute = ((1 - fy) * ((1 - fx) * values[y0, x0] + fx * values[y0, x1])
                         + fy * ((1 - fx) * values[y1, x0] + fx * values[y1, x1]))
                assert out[i, j] == pytest.approx(brute, rel=1e-12), (shape, i, j)


def test_resample_mask_keeps_half_covered_texels():
    mask = np.zeros((4, 4), bool)
    mask[:2, :2] = True          # block (0, 0) fully covered
    mask[2, 2] = mask[2, 3] = True   # block (1, 1) half covered
    mask[0, 2] = True            # block (0, 1) a quarter covered
    np.testing.assert_array_equal(metrics.resample_mask(mask, 2), [[True, False], [False, True]])


def test_masked_blur_keeps_constants_and_ignores_background():
    mask = np.zeros((20, 20), bool)
    mask[3:15, 5:18] = True
    values = np.where(mask, 2.0, 100.0)            # background value must not leak in
    out = metrics.masked_blur(values, mask, sigma=2.0)
    np.testing.assert_allclose(out[mask], 2.0)
    assert np.all(out[~mask] == 0.0)


def test_masked_blur_matches_brute_force_normalised_convolution():
    # at a texel beside the mask's edge: sum over covered neighbours of w v / sum of their w,
    # with w the truncated Gaussian (radius ceil(3 sigma))
    rng = np.random.default_rng(11)
    values = rng.random((14, 16))
    mask = np.zeros((14, 16), bool)
    mask[2:11, 3:9] = True
    mask[6, 9:13] = True
    sigma = 1.7
    out = metrics.masked_blur(values, mask, sigma)
    radius = math.ceil(3 * sigma)
    for i, j in [(6, 8), (2, 3), (6, 12), (10, 5)]:
        num = den = 0.0
        for a in range(-radius, radius + 1):
            for b in range(-radius, radius + 1):
                if 0 <= i + a < 14 and 0 <= j + b < 16 and mask[i + a, j + b]:
                    w = math.exp(-0.5 * (a * a + b * b) / sigma ** 2)
                    num += w * values[i + a, j + b]
                    den += w
        assert out[i, j] == pytest.approx(num / den, rel=1e-12), (i, j)


def test_gaussian_blur_matches_brute_force_convolution():
    rng = np.random.default_rng(3)
    values = rng.random((12, 9))
    sigma = 1.3
    out = metrics.gaussian(values, sigma)
    radius = math.ceil(3 * sigma)
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    taps /= taps.sum()
    i, j = 5, 4
    brute = sum(taps[a + radius] * taps[b + radius] * values[i + a, j + b]
                for a in range(-radius, radius + 1) for b in range(-radius, radius + 1)
                if 0 <= i + a < 12 and 0 <= j + b < 9)
    assert out[i, j] == pytest.approx(brute, rel=1e-12)


def test_hand_computed_errors():
    # reference mass on texels 0, 1; test on 1, 2 (1 x 4 map, everything covered, no blur)
    ref = np.array([[1.0, 1.0, 0.0, 0.0]])
    test = np.array([[0.0, 1.0, 1.0, 0.0]])
    mask = np.ones_like(ref, bool)
    a, b = metrics.normalise_mass(test, mask), metrics.normalise_mass(ref, mask)
    np.testing.assert_allclose(b, [[0.5, 0.5, 0, 0]])
    e = metrics.map_errors(a, b, mask)
    assert e.rel_l1 == pytest.approx(1.0)          # |0-.5| + 0 + |.5-0| = 1, / 1
    assert e.rel_l2 == pytest.approx(1.0)          # sqrt(.25 + .25) / sqrt(.25 + .25)
    assert e.psnr_db == pytest.approx(10 * math.log10(0.25 / 0.125))   # peak .5, mse .5 / 4
    assert e.iou == pytest.approx(1 / 3)           # masks (> mean .25): {1, 2} vs {0, 1}


def test_errors_are_scale_free_and_zero_for_identical_maps():
    rng = np.random.default_rng(0)
    ref = rng.random((32, 32))
    mask = np.ones((32, 32), bool)
    mask[:, :4] = False
    e = metrics.compare_maps(3.0 * ref, ref, mask, 32, blur_px=1.0)
    assert e.rel_l1 == pytest.approx(0.0, abs=1e-12) and e.rel_l2 == pytest.approx(0.0, abs=1e-12)
    assert e.ssim == pytest.approx(1.0) and e.iou == 1.0 and e.psnr_db > 200


def test_compare_maps_across_resolutions():
    # a smooth field baked at 64 and 256 texels: compared at 64 the two agree closely
    y, x = np.mgrid[0:256, 0:256] / 256.0
    fine = 1.0 + np.sin(2 * np.pi * x) * np.cos(2 * np.pi * y)
    coarse = metrics.resample(fine, 64)
    mask = np.ones((256, 256), bool)
    e = metrics.compare_maps(coarse, fine, mask, 64, blur_px=0.0)
    assert e.rel_l1 < 1e-12
    shifted = np.roll(fine, 32, axis=1)
    assert metrics.compare_maps(shifted, fine, mask, 64, blur_px=0.0).rel_l1 > 0.2


def test_ssim_matches_brute_force_at_one_texel():
    rng = np.random.default_rng(7)
    a, b = rng.random((15, 15)), rng.random((15, 15))
    mask = np.ones((15, 15), bool)
    sigma, peak = 1.5, 1.0
    radius = math.ceil(3 * sigma)
    i = j = 7
    w = np.array([[math.exp(-0.5 * (p * p + q * q) / sigma ** 2) for q in range(-radius, radius + 1)]
                  for p in range(-radius, radius + 1)])
    w /= w.sum()
    pa, pb = a[i - radius:i + radius + 1, j - radius:j + radius + 1], b[i - radius:i + radius + 1, j - radius:j + radius + 1]
    mu_a, mu_b = (w * pa).sum(), (w * pb).sum()
    va, vb = (w * pa * pa).sum() - mu_a ** 2, (w * pb * pb).sum() - mu_b ** 2
    cov = (w * pa * pb).sum() - mu_a * mu_b
    c1, c2 = (0.01 * peak) ** 2, (0.03 * peak) ** 2
    brute = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (va + vb + c2))
    local = metrics.ssim_map(a, b, mask, peak, sigma)
    assert local[i, j] == pytest.approx(brute, rel=1e-9)
    assert metrics.ssim(a, b, mask, peak, sigma) == pytest.approx(local.mean(), rel=1e-12)
    assert metrics.ssim(a, a, mask, peak, sigma) == pytest.approx(1.0)


def test_empty_maps_and_relative_difference():
    mask = np.ones((4, 4), bool)
    zero = np.zeros((4, 4))
    e = metrics.map_errors(zero, zero, mask)
    assert e.rel_l1 == 0.0 and e.iou == 1.0
    assert metrics.relative_difference(3.0, 2.0) == pytest.approx(0.5)
    assert metrics.relative_difference(0.0, 0.0) == 0.0
    assert metrics.relative_difference(1.0, 0.0) == math.inf


def test_standard_error_and_observed_order():
    mean, se = metrics.standard_error([1.0, 2.0, 3.0])
    assert mean == pytest.approx(2.0) and se == pytest.approx(1.0 / math.sqrt(3.0))
    assert math.isnan(metrics.standard_error([1.0])[1])
    # e = C h^p with h = 1, 2, 4 and p = 2: recovered exactly, with or without the reference level
    p, c = 2.0, 0.1
    e1, e2, e3 = c * 1 ** p, c * 2 ** p, c * 4 ** p
    assert metrics.observed_order(e1, e2, e3, 2.0) == pytest.approx(2.0)
    # errors against the finest level itself (e1 = 0): C (2^p - 1) h^p, C (4^p - 1) h^p
    assert metrics.observed_order(0.0, c * (2 ** p - 1), c * (4 ** p - 1), 2.0) == pytest.approx(2.0)
    assert metrics.observed_order(0.0, 0.3, 0.2, 2.0) is None      # not monotone


def test_texture_sets_coverage_density_and_area():
    from types import SimpleNamespace

    from stainbake.mesh import Model, Part
    from stainbake.study.compare import texture_sets

    # a 2 m x 2 m square (4 m^2) on UVs [0.25, 0.75]^2, and a 1 m x 1 m square on [0, 0.5] x [0.5, 1]
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    corners = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    big = Part("big", 2.0 * corners, quad, uv=0.25 + 0.5 * corners[:, :2])
    small = Part("small", corners, quad, uv=np.array([0.0, 0.5]) + 0.5 * corners[:, :2])
    model = Model([big, small], np.eye(4), 1.0)
    sets = texture_sets(model, SimpleNamespace(images=[{}, {}], part_image=[0, 1]), 64)
    assert [s.area for s in sets] == pytest.approx([4.0, 1.0])
    # 32 x 32 texels of UV hold 4 m^2 (16 texels per m), 32 x 32 hold 1 m^2 (32 per m)
    assert [s.texels_per_metre for s in sets] == pytest.approx([16.0, 32.0])
    big_cov, small_cov = sets[0].coverage, sets[1].coverage
    assert big_cov[16:48, 16:48].all() and not big_cov[:15].any() and not big_cov[:, 49:].any()
    assert small_cov[0:32, 0:32].all() and not small_cov[33:].any() and not small_cov[:, 33:].any()
