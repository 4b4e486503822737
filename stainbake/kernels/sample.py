"""Point sampling of the wall field (used by the accumulate stage to find surface cells)."""

from __future__ import annotations

import warp as wp

from stainbake.kernels.field import WallField, sample_wall


@wp.kernel
def sample_wall_points(field: WallField, points: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec4)):
    """out[i] = (d, nx, ny, nz) of the wall field at points[i] (m, unit normal)."""
    i = wp.tid()
    out[i] = sample_wall(field, points[i])
