"""How far a baked map is from a reference map: resolution-independent, scale-free errors.

numpy and ``scipy.ndimage``.  The recipe (:func:`compare_maps`), for a test map ``t`` and a
reference ``r``, both (H, W) texel arrays on the same UV layout, possibly of different sizes:

1. resample both to a common size (:func:`resample`: box average when shrinking by an integer
   factor, bilinear otherwise); the coverage mask (texels inside a UV chart) likewise;
2. blur both over the mask at the particle scale (:func:`masked_blur`, sigma in texels), so that
   where single rain particles happened to land does not count as error;
3. divide each by its total over the mask (:func:`normalise_mass`): the maps become
   distributions of the stain over the surface, free of the bake's own [0, 1] scaling;
4. relative L1 ``sum|a - b| / sum|b|`` (in [0, 2]), relative L2 ``||a - b|| / ||b||``, PSNR
   against the reference's peak, mean SSIM (Wang et al. 2004, Gaussian window restricted to the
   mask) and the IoU of the stain masks ``a > mean(a)`` and ``b > mean(b)`` (texels with more
   than the average stain).

Monte Carlo noise and convergence orders are summarised by :func:`standard_error` and
:func:`observed_order`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

#: SSIM constants (Wang et al. 2004), relative to the dynamic range L.
SSIM_K1, SSIM_K2 = 0.01, 0.03
#: SSIM Gaussian window sigma (texels of the compared size).
SSIM_SIGMA = 1.5


@dataclass(frozen=True)
class MapErrors:
    """Errors of one map against its reference (all dimensionless)."""

    rel_l1: float
    rel_l2: float
    psnr_db: float
    ssim: float
    iou: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def resample(values: np.ndarray, size: int | tuple[int, int]) -> np.ndarray:
    """(H, W) array -> (size, size) float64 (or ``size`` = (H', W')).

    Shrinking by an integer factor averages k x k blocks (every texel counts once); anything else
    is bilinear with texel centres aligned and edges clamped (``scipy.ndimage.zoom``)."""
    values = np.asarray(values, dtype=np.float64)
    out_h, out_w = (size, size) if isinstance(size, int) else size
    h, w = values.shape
    if (h, w) == (out_h, out_w):
        return values.copy()
    if h % out_h == 0 and w % out_w == 0:
        return values.reshape(out_h, h // out_h, out_w, w // out_w).mean(axis=(1, 3))
    return ndimage.zoom(values, (out_h / h, out_w / w), order=1, grid_mode=True, mode="nearest")


def resample_mask(mask: np.ndarray, size: int | tuple[int, int]) -> np.ndarray:
    """Coverage mask at another size: a texel is covered where at least half of it was."""
    return resample(np.asarray(mask, dtype=np.float64), size) >= 0.5


def gaussian(values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur, sigma in texels, truncated at ceil(3 sigma) texels (at least 1), zero
    outside the array (``scipy.ndimage.gaussian_filter``)."""
    values = np.asarray(values, dtype=np.float64)
    if sigma <= 0:
        return values.copy()
    return ndimage.gaussian_filter(values, sigma, mode="constant", cval=0.0,
                                   radius=max(1, math.ceil(3.0 * sigma)))


def masked_blur(values: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of ``values`` over ``mask`` only (normalised convolution): background texels
    neither contribute nor receive; a constant field stays constant on the mask."""
    mask = np.asarray(mask, dtype=bool)
    values = np.where(mask, np.asarray(values, dtype=np.float64), 0.0)
    if sigma <= 0:
        return values
    num = gaussian(values, sigma)
    den = gaussian(mask.astype(np.float64), sigma)
    return np.where(mask, num / np.maximum(den, 1e-300), 0.0)


def normalise_mass(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``values`` on ``mask`` divided by their sum there (a distribution summing to 1); all zeros
    when the map holds no stain."""
    values = np.where(mask, np.asarray(values, dtype=np.float64), 0.0)
    total = values.sum()
    return values / total if total > 0 else values


def ssim_map(a: np.ndarray, b: np.ndarray, mask: np.ndarray, dynamic_range: float,
             window_sigma: float = SSIM_SIGMA) -> np.ndarray:
    """Local structural similarity of ``a`` to ``b`` at every texel (Wang et al. 2004).

    Local means, variances and covariance use a Gaussian window restricted to ``mask``
    (normalised convolution); C1 = (K1 L)^2, C2 = (K2 L)^2 with L = ``dynamic_range`` > 0."""
    c1, c2 = (SSIM_K1 * dynamic_range) ** 2, (SSIM_K2 * dynamic_range) ** 2
    mu_a, mu_b = masked_blur(a, mask, window_sigma), masked_blur(b, mask, window_sigma)
    var_a = masked_blur(a * a, mask, window_sigma) - mu_a ** 2
    var_b = masked_blur(b * b, mask, window_sigma) - mu_b ** 2
    cov = masked_blur(a * b, mask, window_sigma) - mu_a * mu_b
    return ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2))


def ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray, dynamic_range: float,
         window_sigma: float = SSIM_SIGMA) -> float:
    """Mean of :func:`ssim_map` over ``mask`` (1 = identical)."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return 1.0
    if dynamic_range <= 0:
        return 1.0 if np.array_equal(a[mask], b[mask]) else 0.0
    return float(ssim_map(a, b, mask, dynamic_range, window_sigma)[mask].mean())


def stain_mask(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Texels of ``mask`` holding more than the mean stain over ``mask``."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return mask
    return mask & (values > values[mask].mean())


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def map_errors(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> MapErrors:
    """Errors of distribution ``a`` against distribution ``b`` (same shape, already resampled,
    blurred and normalised) over ``mask``."""
    mask = np.asarray(mask, dtype=bool)
    diff = (a - b)[mask]
    ref = b[mask]
    l1_ref, l2_ref = np.abs(ref).sum(), math.sqrt(float((ref ** 2).sum()))
    l1, l2 = float(np.abs(diff).sum()), math.sqrt(float((diff ** 2).sum()))
    rel_l1 = l1 / l1_ref if l1_ref > 0 else (0.0 if l1 == 0 else math.inf)
    rel_l2 = l2 / l2_ref if l2_ref > 0 else (0.0 if l2 == 0 else math.inf)
    mse = float((diff ** 2).mean()) if diff.size else 0.0
    peak = float(ref.max()) if ref.size else 0.0
    psnr = math.inf if mse == 0 else (10.0 * math.log10(peak ** 2 / mse) if peak > 0 else -math.inf)
    return MapErrors(rel_l1=rel_l1, rel_l2=rel_l2, psnr_db=psnr, ssim=ssim(a, b, mask, peak),
                     iou=iou(stain_mask(a, mask), stain_mask(b, mask)))


def prepare(values: np.ndarray, mask: np.ndarray, size: int, blur_px: float) -> np.ndarray:
    """One map made comparable: resampled to ``size``, blurred over ``mask`` (already at ``size``)
    with sigma ``blur_px`` texels of ``size``, normalised to unit mass."""
    return normalise_mass(masked_blur(resample(values, size), mask, blur_px), mask)


def compare_maps(test: np.ndarray, reference: np.ndarray, coverage: np.ndarray, size: int,
                 blur_px: float) -> MapErrors:
    """Errors of ``test`` against ``reference`` ((H, W) arrays of any sizes, same UV layout) at the
    common ``size``; ``coverage``: (H', W') bool, texels inside a UV chart (any size);
    ``blur_px``: the particle-scale blur sigma in texels of ``size``."""
    mask = resample_mask(coverage, size)
    return map_errors(prepare(test, mask, size, blur_px), prepare(reference, mask, size, blur_px), mask)


def relative_difference(value: float, reference: float) -> float:
    """(value - reference) / |reference|; 0 when both are 0, +-inf when only the reference is."""
    if reference == 0:
        return 0.0 if value == 0 else math.copysign(math.inf, value)
    return (value - reference) / abs(reference)


def standard_error(samples) -> tuple[float, float]:
    """(mean, standard error of the mean) of repeated measurements; the error is nan for one sample."""
    x = np.asarray(list(samples), dtype=np.float64)
    if x.size == 0:
        return math.nan, math.nan
    se = float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan
    return float(x.mean()), se


def observed_order(e_fine: float, e_mid: float, e_coarse: float, ratio: float) -> float | None:
    """Observed order of convergence p = ln((e3 - e2) / (e2 - e1)) / ln r of three levels whose
    step shrinks by ``ratio`` from coarse (e3) to mid (e2) to fine (e1); e may be errors against
    a reference (e1 = 0 when the fine level is the reference).  None unless e3 > e2 > e1
    (no monotone convergence: noise or a non-asymptotic range)."""
    if not (e_coarse > e_mid > e_fine) or ratio <= 1:
        return None
    return math.log((e_coarse - e_mid) / (e_mid - e_fine)) / math.log(ratio)
