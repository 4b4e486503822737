"""Signed distance and normal fields of a triangle mesh (the voxelize stage's computation).

``compute_sdf(vertices, faces, settings, device)`` builds a narrow-band field stored in sparse
bricks (:class:`SdfGrid`); ``SdfGrid.to_warp(device)`` gives the :class:`WallField` the simulator
samples with ``stainbake.kernels.field.sample_wall``.  See docs/sdf.md.
"""

from __future__ import annotations

from stainbake.sdf.build import (SDF_FORMAT, VoxelizeSettings, brute_force_sdf, compute_sdf, grid_for,
                                 sdf_cache_params)
from stainbake.sdf.grid import BRICK_EDGE, SdfGrid

__all__ = ["SDF_FORMAT", "BRICK_EDGE", "SdfGrid", "VoxelizeSettings", "brute_force_sdf", "compute_sdf",
           "grid_for", "sdf_cache_params"]
