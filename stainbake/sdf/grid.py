"""SdfGrid: the signed distance + normal field, stored as sparse bricks (see docs/sdf.md)."""

from __future__ import annotations

import numpy as np
import warp as wp

from stainbake.grid import GridSpec
from stainbake.kernels.field import BRICK, INSIDE, OUTSIDE, WallField

BRICK_EDGE = int(BRICK)
BRICK_CODES = {"outside": int(OUTSIDE), "inside": int(INSIDE)}


def brick_counts(shape) -> tuple[int, int, int]:
    """Bricks per axis needed to cover ``shape`` voxels."""
    return tuple(-(-int(s) // BRICK_EDGE) for s in shape)


class SdfGrid:
    """Signed distance (m, positive outside) and unit outward normal on a :class:`GridSpec`.

    Stored sparsely: ``table`` (bx, by, bz) int32 holds each brick's slot in ``brick_sdf``
    (slots, B, B, B) float32 and ``brick_normal`` (slots, B, B, B, 3) float32, or
    ``OUTSIDE`` (-1) / ``INSIDE`` (-2) for a brick beyond the narrow band whose voxels all read
    ``+far`` / ``-far`` with a zero normal.  ``far`` (m) is also what a sample outside the grid
    returns.  B = ``BRICK_EDGE`` (8).

    Build it from dense arrays, ``SdfGrid(spec, sdf, normal, far)`` (sdf (nx, ny, nz), normal
    (nx, ny, nz, 3)), or from bricks with ``SdfGrid(spec, far=far, bricks=(table, brick_sdf,
    brick_normal))``.  ``grid.sdf`` / ``grid.normal`` give the dense view (memory heavy at high
    resolution; meant for tests and small grids).
    """

    def __init__(self, spec: GridSpec, sdf: np.ndarray | None = None, normal: np.ndarray | None = None,
                 far: float = 0.0, *, bricks: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None):
        self.spec = spec
        self.far = float(far)
        if bricks is None:
            if sdf is None or normal is None:
                raise ValueError("SdfGrid needs either dense sdf and normal arrays or bricks")
            bricks = _bricks_from_dense(spec, np.asarray(sdf, np.float32), np.asarray(normal, np.float32), self.far)
        table, brick_sdf, brick_normal = bricks
        self.table = np.ascontiguousarray(table, dtype=np.int32)
        self.brick_sdf = np.ascontiguousarray(brick_sdf, dtype=np.float32)
        self.brick_normal = np.ascontiguousarray(brick_normal, dtype=np.float32)
        n = len(self.brick_sdf)
        if self.table.shape != brick_counts(spec.shape):
            raise ValueError(f"brick table shape {self.table.shape} does not cover grid {spec.shape}")
        if self.brick_sdf.shape != (n, BRICK_EDGE, BRICK_EDGE, BRICK_EDGE) or \
                self.brick_normal.shape != (n, BRICK_EDGE, BRICK_EDGE, BRICK_EDGE, 3):
            raise ValueError("brick arrays must be (slots, 8, 8, 8) and (slots, 8, 8, 8, 3)")
        self._dense: tuple[np.ndarray, np.ndarray] | None = None

    # --- views -------------------------------------------------------------------------------
    @property
    def brick_count(self) -> int:
        """Number of stored bricks."""
        return len(self.brick_sdf)

    @property
    def nbytes(self) -> int:
        """Bytes held by the sparse storage."""
        return self.table.nbytes + self.brick_sdf.nbytes + self.brick_normal.nbytes

    def dense(self) -> tuple[np.ndarray, np.ndarray]:
        """Dense (sdf (nx, ny, nz), normal (nx, ny, nz, 3)) float32 arrays."""
        if self._dense is None:
            bx, by, bz = self.table.shape
            b = BRICK_EDGE
            sdf = np.empty((bx, by, bz, b, b, b), np.float32)
            normal = np.zeros((bx, by, bz, b, b, b, 3), np.float32)
            sdf[self.table == OUTSIDE] = self.far
            sdf[self.table == INSIDE] = -self.far
            stored = self.table >= 0
            sdf[stored] = self.brick_sdf[self.table[stored]]
            normal[stored] = self.brick_normal[self.table[stored]]
            nx, ny, nz = self.spec.shape
            sdf = sdf.transpose(0, 3, 1, 4, 2, 5).reshape(bx * b, by * b, bz * b)[:nx, :ny, :nz]
            normal = normal.transpose(0, 3, 1, 4, 2, 5, 6).reshape(bx * b, by * b, bz * b, 3)[:nx, :ny, :nz]
            self._dense = (np.ascontiguousarray(sdf), np.ascontiguousarray(normal))
        return self._dense

    @property
    def sdf(self) -> np.ndarray:
        """Dense signed distance, (nx, ny, nz) float32 m."""
        return self.dense()[0]

    @property
    def normal(self) -> np.ndarray:
        """Dense unit normal, (nx, ny, nz, 3) float32 (0 beyond the band)."""
        return self.dense()[1]

    # --- device and cache --------------------------------------------------------------------
    def to_warp(self, device: str) -> WallField:
        """Upload as the :class:`WallField` struct the simulator samples (``sample_wall``)."""
        field = WallField()
        field.bricks = wp.array(self.table, dtype=wp.int32, device=device)
        if self.brick_count:
            field.sdf = wp.array(self.brick_sdf.reshape(-1), dtype=wp.float32, device=device)
            field.normal = wp.array(self.brick_normal.reshape(-1, 3), dtype=wp.vec3, device=device)
        else:
            field.sdf = wp.zeros(1, dtype=wp.float32, device=device)
            field.normal = wp.zeros(1, dtype=wp.vec3, device=device)
        field.shape = wp.vec3i(*[int(s) for s in self.spec.shape])
        field.origin = wp.vec3(*[float(v) for v in self.spec.origin])
        field.inv_voxel = float(1.0 / self.spec.voxel_size)
        field.far = float(self.far)
        return field

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays for the cache (npz): the sparse storage plus the grid and ``far``."""
        return {
            "origin": np.asarray(self.spec.origin, np.float64),
            "voxel_size": np.asarray(self.spec.voxel_size, np.float64),
            "shape": np.asarray(self.spec.shape, np.int64),
            "far": np.asarray(self.far, np.float64),
            "table": self.table,
            "brick_sdf": self.brick_sdf,
            "brick_normal": self.brick_normal,
        }

    @staticmethod
    def from_arrays(d: dict) -> "SdfGrid":
        """Inverse of :meth:`to_arrays`."""
        spec = GridSpec(tuple(float(v) for v in np.asarray(d["origin"])), float(d["voxel_size"]),
                        tuple(int(v) for v in np.asarray(d["shape"])))
        return SdfGrid(spec, far=float(d["far"]),
                       bricks=(np.asarray(d["table"]), np.asarray(d["brick_sdf"]), np.asarray(d["brick_normal"])))

    def __repr__(self) -> str:
        return (f"SdfGrid(shape={self.spec.shape}, voxel={self.spec.voxel_size:.4g} m, far={self.far:.4g} m, "
                f"bricks={self.brick_count}/{self.table.size}, {self.nbytes / 1e6:.1f} MB)")


def _bricks_from_dense(spec: GridSpec, sdf: np.ndarray, normal: np.ndarray, far: float):
    """Cut dense arrays into bricks; a brick whose voxels all read +far (or all -far) with zero
    normal is not stored (sampling is unchanged)."""
    nx, ny, nz = spec.shape
    if sdf.shape != (nx, ny, nz) or normal.shape != (nx, ny, nz, 3):
        raise ValueError(f"dense sdf/normal must be {(nx, ny, nz)} / {(nx, ny, nz, 3)}, "
                         f"got {sdf.shape} / {normal.shape}")
    bx, by, bz = brick_counts(spec.shape)
    b = BRICK_EDGE
    # pad by edge replication: padded voxels are never sampled, and replication keeps an
    # all-far brick all-far
    pad = ((0, bx * b - nx), (0, by * b - ny), (0, bz * b - nz))
    sdf_p = np.pad(sdf, pad, mode="edge")
    normal_p = np.pad(normal, pad + ((0, 0),), mode="edge")
    sdf_b = sdf_p.reshape(bx, b, by, b, bz, b).transpose(0, 2, 4, 1, 3, 5)
    normal_b = normal_p.reshape(bx, b, by, b, bz, b, 3).transpose(0, 2, 4, 1, 3, 5, 6)
    no_normal = ~normal_b.any(axis=(3, 4, 5, 6))
    outside = (sdf_b == far).all(axis=(3, 4, 5)) & no_normal
    inside = (sdf_b == -far).all(axis=(3, 4, 5)) & no_normal & ~outside
    stored = ~(outside | inside)
    table = np.where(outside, OUTSIDE, INSIDE).astype(np.int32)
    table[stored] = np.arange(int(stored.sum()), dtype=np.int32)
    return table, sdf_b[stored], normal_b[stored]
