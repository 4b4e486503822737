"""compute_sdf: the narrow-band signed distance + normal field of a triangle mesh, on CPU or CUDA.

Steps (all Warp kernels in :mod:`stainbake.kernels.sdf`):

1. bricks of 8³ voxels: one bounded closest-point query at each brick centre keeps the bricks
   within ``band + brick half-diagonal`` of the surface; every other brick gets one sign query
   at its centre (winding number) and reads ±far;
2. every voxel of a kept brick: exact closest point within the band (distance, normal from the
   closest point, sign by winding number / pseudo-normal / none);
3. voxels of kept bricks beyond the band take their sign from their neighbours (Jacobi sweeps)
   and read ±far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from stainbake.errors import InputError
from stainbake.grid import GridSpec
from stainbake.kernels import sdf as k
from stainbake.kernels.field import BRICK_VOXELS
from stainbake.params import as_dict, param
from stainbake.sdf.grid import BRICK_EDGE, SdfGrid, brick_counts

#: Version of the field's algorithm and storage; part of :func:`sdf_cache_params`.
SDF_FORMAT = 1

SIGN_MODES = {"winding": int(k.SIGN_WINDING), "pseudonormal": int(k.SIGN_PSEUDONORMAL), "unsigned": int(k.SIGN_UNSIGNED)}


@dataclass(frozen=True)
class VoxelizeSettings:
    """The SDF/normal grid the simulator's walls are made of (the preset's ``[voxelize]`` table)."""

    resolution: int = param(128, lo=8, hi=1024, unit="voxels",
                            doc="voxels along the longest axis of the padded bounding box")
    band: float = param(4.0, lo=1.0, hi=64.0, unit="voxels",
                        doc="half-width of the narrow band where distances are exact; beyond it |d| reads band * voxel "
                            "(keep band * voxel >= the wall interaction range)")
    pad: float = param(0.05, lo=0.0, hi=10.0, unit="m",
                       doc="padding around the mesh's bounding box")
    sign: str = param("winding", choices=("winding", "pseudonormal", "unsigned"),
                      doc="inside/outside test: winding (robust: open, non-manifold, self-intersecting meshes), "
                          "pseudonormal (faster, watertight meshes only), unsigned (every surface is a thin sheet)")
    sheet_thickness: float = param(1.0, lo=0.0, hi=16.0, unit="voxels",
                                   doc="sign = unsigned only: surfaces become slabs this thick, d = |d| - thickness / 2")
    winding_accuracy: float = param(2.0, lo=1.0, hi=8.0,
                                    doc="sign = winding only: far-field accuracy (beta of Barill et al. 2018); "
                                        "higher is more exact and slower")
    winding_threshold: float = param(0.5, lo=0.05, hi=0.95,
                                     doc="sign = winding only: a point is inside where the winding number exceeds this")


#: settings read only by some sign modes
_SIGN_ONLY = {"sheet_thickness": "unsigned", "winding_accuracy": "winding", "winding_threshold": "winding"}


def sdf_cache_params(settings: VoxelizeSettings) -> dict:
    """Everything besides the mesh that changes the field: the settings the chosen sign mode reads,
    the algorithm/storage version and the brick size.  (The device does not enter: CPU and CUDA
    agree to float32 rounding.)"""
    used = {name: value for name, value in as_dict(settings).items()
            if _SIGN_ONLY.get(name, settings.sign) == settings.sign}
    return {"settings": used, "format": SDF_FORMAT, "brick": BRICK_EDGE}


def grid_for(vertices: np.ndarray, settings: VoxelizeSettings) -> GridSpec:
    """The grid over the mesh's bounding box padded by ``settings.pad`` (at least 2 voxels per axis)."""
    spec = GridSpec.around(vertices.min(axis=0), vertices.max(axis=0), settings.resolution, settings.pad)
    if min(spec.shape) < 2:
        spec = GridSpec(spec.origin, spec.voxel_size, tuple(max(s, 2) for s in spec.shape))
    return spec


def _check_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 3:
        raise InputError(f"the mesh needs (V, 3) vertices, got shape {vertices.shape}; check the model file")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise InputError(f"the mesh needs (F, 3) triangle faces, got shape {faces.shape}; check the model file")
    if not np.isfinite(vertices).all():
        raise InputError("the mesh has non-finite vertex coordinates; repair the model file")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError("the mesh has face indices outside its vertex list; repair the model file")
    extent = float((vertices.max(axis=0) - vertices.min(axis=0)).max())
    if extent <= 0.0:
        raise InputError("the mesh has zero extent (all vertices coincide); check the model file")
    return vertices, faces.astype(np.int32)


def orient_outward(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces with the winding flipped if the mesh as a whole is inside out (negative signed volume).

    Only the whole mesh is flipped: a separate shell facing inwards may be a cavity on purpose.
    """
    v = vertices - vertices.mean(axis=0)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    signed_volume = float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0
    return faces[:, ::-1].copy() if signed_volume < 0.0 else faces


def make_mesh(vertices: np.ndarray, faces: np.ndarray, sign: str, device: str) -> wp.Mesh:
    """A ``wp.Mesh`` of the triangles (winding-number data only when ``sign == "winding"``)."""
    return wp.Mesh(points=wp.array(vertices.astype(np.float32), dtype=wp.vec3, device=device),
                   indices=wp.array(faces.reshape(-1), dtype=wp.int32, device=device),
                   support_winding_number=(sign == "winding"))


def _query_args(settings: VoxelizeSettings, voxel: float) -> tuple[int, float, float, float]:
    """(sign_mode, half_thickness m, accuracy, threshold) for the kernels."""
    half = 0.5 * settings.sheet_thickness * voxel if settings.sign == "unsigned" else 0.0
    return SIGN_MODES[settings.sign], half, settings.winding_accuracy, settings.winding_threshold


def compute_sdf(vertices: np.ndarray, faces: np.ndarray, settings: VoxelizeSettings, device: str,
                progress=None) -> SdfGrid:
    """Narrow-band signed distance and normal field of a triangle mesh.

    vertices: (V, 3) float sim frame, m; faces: (F, 3) int.  The grid is the mesh's bounding
    box padded by ``settings.pad`` with ``settings.resolution`` voxels on its longest axis.
    Within ``band`` voxels of the surface the distance and normal are exact (closest point);
    beyond, the distance reads ±``band * voxel`` (= ``grid.far``) with the right sign and the
    normal is 0.  ``progress(fraction, note)`` is called as the work advances.
    """
    report = progress or (lambda fraction, note=None: None)
    vertices, faces = _check_mesh(vertices, faces)
    faces = orient_outward(vertices, faces)
    spec = grid_for(vertices, settings)
    voxel = spec.voxel_size
    far = settings.band * voxel
    sign_mode, half_thickness, accuracy, threshold = _query_args(settings, voxel)
    origin = wp.vec3(*[float(v) for v in spec.origin])

    with wp.ScopedDevice(device):
        mesh = make_mesh(vertices, faces, settings.sign, device)
        report(0.02, "bricks")

        counts = brick_counts(spec.shape)
        n_bricks = int(np.prod(counts))
        near = wp.zeros(n_bricks, dtype=wp.int32)
        far_sign = wp.zeros(n_bricks, dtype=wp.int32)
        brick_reach = far + half_thickness + 0.5 * (BRICK_EDGE - 1) * math.sqrt(3.0) * voxel
        wp.launch(k.classify_bricks, dim=n_bricks,
                  inputs=[mesh.id, origin, voxel, wp.vec3i(*counts), brick_reach, sign_mode, accuracy, threshold],
                  outputs=[near, far_sign])
        near_np = near.numpy().astype(bool).reshape(counts)
        table = np.where(far_sign.numpy().reshape(counts) < 0, int(k.INSIDE), int(k.OUTSIDE)).astype(np.int32)
        slots = int(near_np.sum())
        table[near_np] = np.arange(slots, dtype=np.int32)
        report(0.1, f"{slots} of {n_bricks} bricks near the surface")

        b = BRICK_EDGE
        if slots == 0:
            return SdfGrid(spec, far=far, bricks=(table, np.zeros((0, b, b, b), np.float32),
                                                   np.zeros((0, b, b, b, 3), np.float32)))
        slot_brick = wp.array(np.argwhere(near_np).astype(np.int32), dtype=wp.vec3i)
        n_voxels = slots * int(BRICK_VOXELS)
        sdf = wp.zeros(n_voxels, dtype=wp.float32)
        normal = wp.zeros(n_voxels, dtype=wp.vec3)
        state = wp.zeros(n_voxels, dtype=wp.int32)
        chunk = max(int(BRICK_VOXELS), -(-n_voxels // 16))
        for first in range(0, n_voxels, chunk):
            wp.launch(k.band_distances, dim=min(chunk, n_voxels - first),
                      inputs=[mesh.id, slot_brick, first, origin, voxel, far + half_thickness, sign_mode,
                              half_thickness, accuracy, threshold],
                      outputs=[sdf, normal, state])
            report(0.1 + 0.8 * (first + chunk) / n_voxels, "band distances")

        bricks_wp = wp.array(table, dtype=wp.int32)
        other = wp.empty_like(state)
        changed = wp.zeros(1, dtype=wp.int32)
        for _ in range(n_voxels):  # each sweep settles >= 1 voxel or stops
            changed.zero_()
            wp.launch(k.spread_sign, dim=n_voxels, inputs=[bricks_wp, slot_brick, state, other, changed])
            state, other = other, state
            if int(changed.numpy()[0]) == 0:
                break
        wp.launch(k.fill_beyond_band, dim=n_voxels, inputs=[state, far], outputs=[sdf])
        report(1.0, "done")
        return SdfGrid(spec, far=far, bricks=(table, sdf.numpy().reshape(slots, b, b, b),
                                              normal.numpy().reshape(slots, b, b, b, 3)))


def brute_force_sdf(vertices: np.ndarray, faces: np.ndarray, settings: VoxelizeSettings, device: str,
                    spec: GridSpec | None = None) -> tuple[GridSpec, np.ndarray, np.ndarray]:
    """Reference: every voxel of the dense grid queried against the whole mesh (no band, no clamp).

    Returns (spec, sdf (nx, ny, nz) float32 m, normal (nx, ny, nz, 3) float32).
    """
    vertices, faces = _check_mesh(vertices, faces)
    faces = orient_outward(vertices, faces)
    spec = spec or grid_for(vertices, settings)
    sign_mode, half_thickness, accuracy, threshold = _query_args(settings, spec.voxel_size)
    n = int(np.prod(spec.shape))
    with wp.ScopedDevice(device):
        mesh = make_mesh(vertices, faces, settings.sign, device)
        sdf = wp.zeros(n, dtype=wp.float32)
        normal = wp.zeros(n, dtype=wp.vec3)
        wp.launch(k.dense_distances, dim=n,
                  inputs=[mesh.id, wp.vec3(*[float(v) for v in spec.origin]), spec.voxel_size,
                          wp.vec3i(*spec.shape), sign_mode, half_thickness, accuracy, threshold],
                  outputs=[sdf, normal])
        return spec, sdf.numpy().reshape(spec.shape), normal.numpy().reshape(*spec.shape, 3)
