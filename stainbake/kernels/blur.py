"""The stain volume's masked Gaussian blur on a Warp device (the accumulate stage on a GPU).

Fields are stacked as (fields x sides, nx, ny, nz) float32; ``mask`` is (sides, nx, ny, nz)
float32 (1 on a surface slot, else 0).  A pass filters one axis with the symmetric 1D Gaussian
of :func:`stainbake.kernels.blur.gaussian_weights`, zero outside the grid, summing in float64
outermost pair first as ``scipy.ndimage.gaussian_filter1d`` (mode "constant") does, and stores
float32 after each pass as scipy does; with no fused multiply-adds (``fuse_fp`` off) the result
is scipy's to the bit on the CPU and on CUDA.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"fuse_fp": False})

def gaussian_weights(sigma: float, truncate: float = 4.0) -> np.ndarray:
    """scipy.ndimage's 1D Gaussian for ``sigma`` (cells): 2 r + 1 float64 weights summing to 1,
    r = int(truncate sigma + 0.5)."""
    radius = int(truncate * float(sigma) + 0.5)
    x = np.arange(-radius, radius + 1)
    phi = np.exp(-0.5 / (float(sigma) * float(sigma)) * x ** 2)
    return phi / phi.sum()


@wp.kernel
def masked_fields(values: wp.array4d(dtype=wp.float32), keeps_sign: wp.array(dtype=wp.int32),
                  mask: wp.array4d(dtype=wp.float32), sides: int):
    """values[f] <- clean(values[f]) x mask of its side, in place: NaN -> 0, +-inf -> +-FLT_MAX,
    and negatives -> 0 unless the field is signed (``keeps_sign[f // sides]``)."""
    f, i, j, k = wp.tid()
    v = values[f, i, j, k]
    if wp.isnan(v):
        v = 0.0
    elif wp.isinf(v):
        v = wp.where(v > 0.0, 3.4028234663852886e38, -3.4028234663852886e38)
    if keeps_sign[f / sides] == 0:
        v = wp.max(v, 0.0)
    values[f, i, j, k] = v * mask[f % sides, i, j, k]


@wp.kernel
def gaussian_pass(src: wp.array4d(dtype=wp.float32), dst: wp.array4d(dtype=wp.float32),
                  weights: wp.array(dtype=wp.float64), radius: int, di: int, dj: int, dk: int, n: int):
    """dst = src filtered along the axis of unit step (di, dj, dk) (length ``n`` cells), zero
    outside the grid; float64 sum, outermost pair first."""
    f, i, j, k = wp.tid()
    c = i * di + j * dj + k * dk
    acc = wp.float64(src[f, i, j, k]) * weights[radius]
    for step in range(radius):
        t = radius - step
        lo = wp.float64(0.0)
        hi = wp.float64(0.0)
        if c - t >= 0:
            lo = wp.float64(src[f, i - t * di, j - t * dj, k - t * dk])
        if c + t < n:
            hi = wp.float64(src[f, i + t * di, j + t * dj, k + t * dk])
        acc += (lo + hi) * weights[radius - t]
    dst[f, i, j, k] = wp.float32(acc)


@wp.kernel
def normalise(values: wp.array4d(dtype=wp.float32), weight: wp.array4d(dtype=wp.float32),
              mask: wp.array4d(dtype=wp.float32), sides: int):
    """values[f] <- values[f] / max(weight, 1e-12) on the mask's slots, 0 elsewhere (``weight``:
    the blurred mask: a normalised convolution over the mask)."""
    f, i, j, k = wp.tid()
    s = f % sides
    if mask[s, i, j, k] > 0.0:
        values[f, i, j, k] = values[f, i, j, k] / wp.max(weight[s, i, j, k], 1.0e-12)
    else:
        values[f, i, j, k] = 0.0
