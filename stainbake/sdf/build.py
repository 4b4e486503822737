"""compute_sdf: the narrow-band signed distance + normal field of a triangle mesh, on CPU or CUDA.

The wall is the union of the *solid* part of the mesh (signed by winding number or pseudo-normal)
and slabs ``sheet_thickness`` voxels thick around its *sheet* part (open sheets and closed parts
thinner than that; ``sign = "auto"`` splits the mesh, see :func:`split_sheets`).

Steps (all Warp kernels in :mod:`stainbake.kernels.sdf`):

1. bricks of 8³ voxels: one bounded closest-point query at each brick centre keeps the bricks
   within ``band + brick half-diagonal`` of the surface; every other brick gets one sign query
   at its centre (winding number) and reads ±far;
2. every voxel of a kept brick: exact closest point within the band on the solid and sheet meshes
   (distance, normal from the closest point, the solid's sign by winding number / pseudo-normal);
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

#: sign mode -> how the solid part is signed (None: no solid part, everything is a sheet)
SOLID_SIGN = {"auto": int(k.SIGN_WINDING), "winding": int(k.SIGN_WINDING),
              "pseudonormal": int(k.SIGN_PSEUDONORMAL), "unsigned": None}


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
    sign: str = param("auto", choices=("auto", "winding", "pseudonormal", "unsigned"),
                      doc="inside/outside test: auto (winding number, with open sheets and parts thinner than "
                          "sheet_thickness made slabs), winding (winding number for every face: open, non-manifold, "
                          "self-intersecting meshes), pseudonormal (faster, watertight meshes only), "
                          "unsigned (every surface is a sheet)")
    sheet_thickness: float = param(1.0, lo=0.0, hi=16.0, unit="voxels",
                                   doc="sign = auto / unsigned: sheets become slabs this thick, d = |d| - thickness / 2")
    sheet_open_fraction: float = param(0.3, lo=0.0, hi=1.0,
                                       doc="sign = auto: an open piece is a sheet when the vector area of its holes "
                                           "exceeds this fraction of its area (flat sheet 1, hemisphere 0.5)")
    winding_accuracy: float = param(2.0, lo=1.0, hi=8.0,
                                    doc="sign = auto / winding: far-field accuracy (beta of Barill et al. 2018); "
                                        "higher is more exact and slower")
    winding_threshold: float = param(0.5, lo=0.05, hi=0.95,
                                     doc="sign = auto / winding: a point is inside where the winding number exceeds this")


#: settings read only by some sign modes
_SIGN_ONLY = {"sheet_thickness": ("auto", "unsigned"), "sheet_open_fraction": ("auto",),
              "winding_accuracy": ("auto", "winding"), "winding_threshold": ("auto", "winding")}


def sdf_cache_params(settings: VoxelizeSettings) -> dict:
    """Everything besides the mesh that changes the field: the settings the chosen sign mode reads,
    the algorithm/storage version and the brick size.  (The device does not enter: CPU and CUDA
    agree to float32 rounding.)"""
    used = {name: value for name, value in as_dict(settings).items()
            if settings.sign in _SIGN_ONLY.get(name, (settings.sign,))}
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


def split_sheets(vertices: np.ndarray, faces: np.ndarray, open_fraction: float, thickness: float) -> np.ndarray:
    """Which faces belong to sheets, (F,) bool.

    The mesh is welded by position (1e-6 of its extent) and cut into connected pieces.  A piece is
    a sheet if it is open (has boundary edges) and the vector area of its holes, |sum of face
    area vectors|, exceeds ``open_fraction`` of its area; or if it is closed but thinner than
    ``thickness`` (m), 2 |volume| / area < thickness.  Solid pieces keep the winding-number sign.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    lower = vertices.min(axis=0)
    extent = float((vertices.max(axis=0) - lower).max())
    cell = np.round((vertices - lower) / (1e-6 * extent)).astype(np.int64)      # each in [0, 1e6] < 2^20
    _, welded = np.unique((cell[:, 0] << 42) | (cell[:, 1] << 21) | cell[:, 2], return_inverse=True)
    fw = welded.reshape(-1)[faces]
    n = int(fw.max()) + 1
    rows = np.concatenate([fw[:, 0], fw[:, 1]])
    cols = np.concatenate([fw[:, 1], fw[:, 2]])
    _, vertex_piece = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)),
                                           directed=False)
    piece = vertex_piece[fw[:, 0]]
    pieces = int(piece.max()) + 1
    edges = np.sort(np.concatenate([fw[:, [0, 1]], fw[:, [1, 2]], fw[:, [2, 0]]]), axis=1).astype(np.int64)
    _, edge_id, edge_count = np.unique(edges[:, 0] * n + edges[:, 1], return_inverse=True, return_counts=True)
    boundary_face = (edge_count[edge_id.reshape(-1)] == 1).reshape(3, -1).any(axis=0)
    is_open = np.bincount(piece, weights=boundary_face, minlength=pieces) > 0

    centre = vertices.mean(axis=0)
    a, b, c = (vertices[faces[:, i]] - centre for i in range(3))
    area_vector = 0.5 * np.cross(b - a, c - a)
    area = np.bincount(piece, weights=np.linalg.norm(area_vector, axis=1), minlength=pieces)
    hole = np.linalg.norm(np.stack([np.bincount(piece, weights=area_vector[:, i], minlength=pieces)
                                    for i in range(3)], axis=1), axis=1)
    volume = np.abs(np.bincount(piece, weights=np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0, minlength=pieces))
    area = np.maximum(area, 1e-30)
    sheet = np.where(is_open, hole > open_fraction * area, 2.0 * volume / area < thickness)
    return sheet[piece]


def make_mesh(vertices: np.ndarray, faces: np.ndarray, winding: bool, device: str) -> wp.Mesh:
    """A ``wp.Mesh`` of the triangles (with winding-number data if ``winding``)."""
    return wp.Mesh(points=wp.array(vertices.astype(np.float32), dtype=wp.vec3, device=device),
                   indices=wp.array(np.ascontiguousarray(faces, dtype=np.int32).reshape(-1), dtype=wp.int32,
                                    device=device),
                   support_winding_number=winding)


@dataclass
class WallMeshes:
    """The solid and sheet ``wp.Mesh`` es of a wall (either may be None) and how to query them."""

    solid: wp.Mesh | None
    sheet: wp.Mesh | None
    solid_sign: int          # SIGN_WINDING or SIGN_PSEUDONORMAL
    half_thickness: float    # m, sheets' slab half-thickness
    accuracy: float
    threshold: float
    sheet_faces: int

    def args(self) -> list:
        """Leading kernel arguments: solid id, solid sign, sheet id, half thickness."""
        return [self.solid.id if self.solid else wp.uint64(0), self.solid_sign,
                self.sheet.id if self.sheet else wp.uint64(0), self.half_thickness]


def wall_meshes(vertices: np.ndarray, faces: np.ndarray, settings: VoxelizeSettings, voxel: float,
                device: str) -> WallMeshes:
    """Split the (checked) mesh into its solid and sheet parts for ``settings.sign`` and upload them."""
    thickness = settings.sheet_thickness * voxel
    if settings.sign == "auto":
        sheet_mask = split_sheets(vertices, faces, settings.sheet_open_fraction, thickness)
    else:
        sheet_mask = np.full(len(faces), settings.sign == "unsigned")
    solid_faces, sheet_faces = faces[~sheet_mask], faces[sheet_mask]
    solid_sign = SOLID_SIGN[settings.sign]
    solid = sheet = None
    if len(solid_faces):
        solid = make_mesh(vertices, orient_outward(vertices, solid_faces), solid_sign == int(k.SIGN_WINDING), device)
    if len(sheet_faces):
        sheet = make_mesh(vertices, sheet_faces, False, device)
    return WallMeshes(solid, sheet, int(k.SIGN_WINDING) if solid_sign is None else solid_sign, 0.5 * thickness,
                      settings.winding_accuracy, settings.winding_threshold, int(sheet_mask.sum()))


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
    spec = grid_for(vertices, settings)
    voxel = spec.voxel_size
    far = settings.band * voxel
    origin = wp.vec3(*[float(v) for v in spec.origin])

    with wp.ScopedDevice(device):
        walls = wall_meshes(vertices, faces, settings, voxel, device)
        report(0.02, f"bricks ({walls.sheet_faces} of {len(faces)} faces are sheets)")

        counts = brick_counts(spec.shape)
        n_bricks = int(np.prod(counts))
        near = wp.zeros(n_bricks, dtype=wp.int32)
        far_sign = wp.zeros(n_bricks, dtype=wp.int32)
        brick_reach = far + 0.5 * (BRICK_EDGE - 1) * math.sqrt(3.0) * voxel
        wp.launch(k.classify_bricks, dim=n_bricks,
                  inputs=[*walls.args(), origin, voxel, wp.vec3i(*counts), brick_reach, walls.accuracy,
                          walls.threshold],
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
                      inputs=[*walls.args(), slot_brick, first, origin, voxel, far, walls.accuracy,
                              walls.threshold],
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
    """Reference: every voxel of the dense grid queried against the whole mesh (same solid/sheet
    split and signs as :func:`compute_sdf`, no band, no clamp).

    Returns (spec, sdf (nx, ny, nz) float32 m, normal (nx, ny, nz, 3) float32).
    """
    vertices, faces = _check_mesh(vertices, faces)
    spec = spec or grid_for(vertices, settings)
    n = int(np.prod(spec.shape))
    with wp.ScopedDevice(device):
        walls = wall_meshes(vertices, faces, settings, spec.voxel_size, device)
        sdf = wp.zeros(n, dtype=wp.float32)
        normal = wp.zeros(n, dtype=wp.vec3)
        wp.launch(k.dense_distances, dim=n,
                  inputs=[*walls.args(), wp.vec3(*[float(v) for v in spec.origin]), spec.voxel_size,
                          wp.vec3i(*spec.shape), walls.accuracy, walls.threshold],
                  outputs=[sdf, normal])
        return spec, sdf.numpy().reshape(spec.shape), normal.numpy().reshape(*spec.shape, 3)
