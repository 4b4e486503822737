"""Regular grids in the simulation frame, and the fields stored on them.

The simulation frame: right-handed, **z up**, metres.  The loader maps every model into it
(centred, uniformly scaled so its largest extent is ``world.object_size`` metres) and keeps the
inverse so outputs stay in the model's own coordinates.

Voxel convention: voxel ``(i, j, k)`` has its *centre* at ``origin + voxel_size * (i, j, k)``.
Trilinear sampling at a point ``x`` uses the continuous index ``(x - origin) / voxel_size``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridSpec:
    """A regular grid: ``shape`` voxels of edge ``voxel_size`` (m), voxel centre 0 at ``origin`` (m)."""

    origin: tuple[float, float, float]
    voxel_size: float
    shape: tuple[int, int, int]

    @staticmethod
    def around(lo: np.ndarray, hi: np.ndarray, resolution: int, pad: float) -> "GridSpec":
        """Grid over the box ``[lo - pad, hi + pad]`` whose longest axis has ``resolution`` voxels."""
        lo = np.asarray(lo, dtype=np.float64) - pad
        hi = np.asarray(hi, dtype=np.float64) + pad
        voxel = float((hi - lo).max()) / max(resolution - 1, 1)
        shape = tuple(int(np.ceil((hi[a] - lo[a]) / voxel)) + 1 for a in range(3))
        return GridSpec(origin=tuple(float(v) for v in lo), voxel_size=voxel, shape=shape)

    @property
    def lower(self) -> np.ndarray:
        """Centre of the first voxel, (3,) m."""
        return np.asarray(self.origin, dtype=np.float64)

    @property
    def upper(self) -> np.ndarray:
        """Centre of the last voxel, (3,) m."""
        return self.lower + self.voxel_size * (np.asarray(self.shape) - 1)

    def centres(self) -> np.ndarray:
        """All voxel centres, (nx, ny, nz, 3) float64 m."""
        axes = [self.origin[a] + self.voxel_size * np.arange(self.shape[a]) for a in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def to_dict(self) -> dict:
        return {"origin": list(self.origin), "voxel_size": self.voxel_size, "shape": list(self.shape)}

    @staticmethod
    def from_dict(d: dict) -> "GridSpec":
        return GridSpec(tuple(float(v) for v in d["origin"]), float(d["voxel_size"]),
                        tuple(int(v) for v in d["shape"]))


#: Sides of a surface grid cell: 0 where the surface's normal agrees with the cell's reference
#: normal (the wall normal at its centre), 1 where it opposes it (the far face of a feature
#: thinner than a cell, e.g. the underside of a thin sill).  Surface fields on a grid are
#: two-sided, shaped (SIDES, nx, ny, nz).
SIDES = 2


def sided_shape(spec: GridSpec) -> tuple[int, int, int, int]:
    """The shape of a two-sided surface field on ``spec``: (SIDES, nx, ny, nz)."""
    return (SIDES,) + tuple(int(v) for v in spec.shape)


def as_sided(values: np.ndarray, spec: GridSpec) -> np.ndarray:
    """A surface field as two-sided: (nx, ny, nz) values go to side 0 (side 1 empty); an
    already two-sided array is returned as is."""
    values = np.asarray(values)
    if values.shape == sided_shape(spec):
        return values
    if values.shape != tuple(spec.shape):
        raise ValueError(f"surface field of shape {values.shape} on a grid of shape {tuple(spec.shape)}")
    return np.stack([values, np.zeros_like(values)])


def side_of(normals: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Side (0 or 1, int) of surface points with unit ``normals`` (P, 3) in cells whose
    reference normals are ``reference`` (P, 3): 1 where they oppose."""
    return (np.einsum("ij,ij->i", normals, reference) < 0.0).astype(np.int64)


def trilinear(values: np.ndarray, spec: GridSpec, points: np.ndarray, outside: float = 0.0) -> np.ndarray:
    """Sample a grid field trilinearly at points (host reference, used by tests and resampling).

    values: (nx, ny, nz) or (nx, ny, nz, C); points: (P, 3) m.  Returns (P,) or (P, C).
    Points outside the grid get ``outside``.
    """
    idx = (np.asarray(points, dtype=np.float64) - spec.lower) / spec.voxel_size
    shape = np.asarray(spec.shape)
    inside = np.all((idx >= 0) & (idx <= shape - 1), axis=1)
    idx = np.clip(idx, 0, shape - 1 - 1e-9)
    i0 = np.floor(idx).astype(np.int64)
    i0 = np.minimum(i0, shape - 2)
    f = idx - i0
    # gathers from the flattened field at one base index plus each corner's offset
    flat = values.reshape(int(np.prod(shape)), -1) if values.ndim == 4 else values.reshape(-1)
    stride = np.array([shape[1] * shape[2], shape[2], 1], np.int64)
    base = i0 @ stride
    out = 0.0
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1 - f[:, 0]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1 - f[:, 1]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1 - f[:, 2]
                w = wx * wy * wz
                v = flat[base + (dx * stride[0] + dy * stride[1] + dz)]
                out = out + (w[:, None] * v if v.ndim == 2 else w * v)
    out = np.asarray(out)
    out[~inside] = outside
    return out
