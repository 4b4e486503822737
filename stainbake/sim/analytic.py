"""Analytic wall fields (plane, box, unions) as SdfGrids: test and benchmark geometry.

Each shape is a function ``points (P, 3) -> (distance (P,), unit normal (P, 3))`` with distance
positive outside (the fluid side) and the normal pointing away from the surface.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from stainbake.grid import GridSpec
from stainbake.sdf import SdfGrid

Shape = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def plane(point, normal) -> Shape:
    """Half space below the plane through ``point`` with outward ``normal`` is solid."""
    p0 = np.asarray(point, float)
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)

    def f(x):
        return (x - p0) @ n, np.broadcast_to(n, x.shape).copy()
    return f


def box(lo, hi) -> Shape:
    """Solid axis-aligned box [lo, hi] (m); exact signed distance and its gradient."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    c, half = 0.5 * (lo + hi), 0.5 * (hi - lo)

    def f(x):
        q = np.abs(x - c) - half
        s = np.sign(x - c)
        s[s == 0] = 1.0
        outside = np.maximum(q, 0.0)
        out_len = np.linalg.norm(outside, axis=1)
        inside = np.minimum(q.max(axis=1), 0.0)
        d = out_len + inside
        n = np.where(out_len[:, None] > 1e-12, outside / np.maximum(out_len, 1e-12)[:, None], 0.0)
        axis = q.argmax(axis=1)
        face = np.zeros_like(x)
        face[np.arange(len(x)), axis] = 1.0
        n = np.where((out_len > 1e-12)[:, None], n, face) * s
        return d, n
    return f


def container(lo, hi, radius: float = 0.0) -> Shape:
    """Solid everywhere except the box (lo, hi), whose inner edges and corners are rounded with
    ``radius`` (m): a closed tank whose inside is fluid.  Rounding with radius >= h keeps the
    wall locally planar on the kernel's scale, as the 1D wall tables assume."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    inner = box(lo + radius, hi - radius)

    def f(x):
        d, n = inner(x)
        return radius - d, -n
    return f


def union(*shapes: Shape) -> Shape:
    """Union of solids: the nearest shape's distance and normal."""
    def f(x):
        results = [s(x) for s in shapes]
        ds = np.stack([r[0] for r in results])
        k = ds.argmin(axis=0)
        d = ds[k, np.arange(len(x))]
        n = np.stack([r[1] for r in results])[k, np.arange(len(x))]
        return d, n
    return f


def sdf_grid(shape: Shape, spec: GridSpec, far: float | None = None,
             band: float | None = None) -> SdfGrid:
    """Sample ``shape`` at the voxel centres of ``spec``; distances above ``far`` (m) are clamped.
    With ``band`` (voxels), mimic the voxelize stage's narrow band instead: beyond it the distance
    reads +-band * voxel and the normal 0."""
    pts = spec.centres().reshape(-1, 3)
    d, n = shape(pts)
    if band is None:
        far = float(far if far is not None else 4.0 * spec.voxel_size * max(spec.shape))
        d = np.minimum(d, far)
    else:
        far = float(band * spec.voxel_size)
        outside = np.abs(d) > far
        d = np.clip(d, -far, far)
        n = np.where(outside[:, None], 0.0, n)
    return SdfGrid(spec=spec, sdf=d.reshape(spec.shape).astype(np.float32),
                   normal=n.reshape(*spec.shape, 3).astype(np.float32), far=far)


def ledge_scene(voxel: float = 0.02, band: float | None = None):
    """A 0.4 x 0.4 x 0.8 m block with a 0.15 m ledge half way up on the +x side, in a 1 m box:
    (wall SdfGrid, surface GridSpec)."""
    block = box((-0.2, -0.2, -0.4), (0.2, 0.2, 0.4))
    ledge = box((0.2, -0.2, 0.0), (0.35, 0.2, 0.05))
    spec = GridSpec.around(np.array([-0.5, -0.5, -0.5]), np.array([0.5, 0.5, 0.5]),
                           int(round(1.0 / voxel)) + 1, 0.0)
    return sdf_grid(union(block, ledge), spec, band), spec
