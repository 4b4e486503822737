"""Per-surface-cell inputs of the simulation, painted from the model.

Effects can read values that vary over the surface (``kw_multiplier`` for ``adhesion_map``,
``soluble_source`` for ``soluble_dirt``).  A :class:`MapSource` says where the values come from:
per part or material name (glob patterns, case-insensitive), a greyscale texture on the model's
UVs, the model's vertex colours, or how much a surface faces up.  :func:`paint` evaluates it on
every stain-grid cell that touches the surface by finding the cell's closest triangle.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stainbake.errors import InputError
from stainbake.grid import GridSpec
from stainbake.mesh import Model


@dataclass(frozen=True)
class MapSource:
    """Where a surface input comes from; the value is ``default`` where nothing else applies.

    materials: ((pattern, value), ...) matched against part and material names;
    texture: path of a greyscale image on the model's UVs, scaled to [0, texture_scale];
    vertex_colors: use the luminance of the model's vertex colours, scaled likewise;
    facing_up: weight of the up-facing term, value += facing_up * max(n_z, 0).
    """

    default: float = 1.0
    materials: tuple[tuple[str, float], ...] = ()
    texture: str = ""
    texture_scale: float = 1.0
    vertex_colors: bool = False
    facing_up: float = 0.0

    @property
    def is_constant(self) -> bool:
        return not (self.materials or self.texture or self.vertex_colors or self.facing_up)


def part_values(model: Model, source: MapSource) -> np.ndarray:
    """(parts,) value of each part from the name patterns (first match wins), else default."""
    out = np.full(len(model.parts), source.default, dtype=np.float64)
    for i, part in enumerate(model.parts):
        names = [part.name.lower(), (part.material_name or "").lower()]
        for pattern, value in source.materials:
            if any(fnmatch.fnmatchcase(n, pattern.lower()) for n in names if n):
                out[i] = value
                break
    return out


def _texture(path: Path) -> np.ndarray:
    from PIL import UnidentifiedImageError

    from stainbake.asset.images import read_data_map

    try:
        return read_data_map(path)           # 8- or 16-bit grey, or a colour image's luma
    except (OSError, UnidentifiedImageError) as exc:
        raise InputError(f"surface map texture {path} cannot be read ({type(exc).__name__}); "
                         "give a PNG or JPEG on the model's UVs") from None


def paint(model: Model, source: MapSource, spec: GridSpec, distance: np.ndarray, device: str,
          base_dir: Path | None = None) -> np.ndarray:
    """The surface input on ``spec``: (nx, ny, nz) float32, ``default`` off the surface.

    distance: signed wall distance at the cell centres (m); cells within one cell diagonal of
    the surface take the value of their closest triangle.
    """
    out = np.full(spec.shape, source.default, dtype=np.float32)
    if source.is_constant:
        return out
    import warp as wp

    from stainbake.kernels.sample import closest_faces

    vertices, faces, owner = model.sim_mesh()
    near = np.abs(distance) <= spec.voxel_size * np.sqrt(3.0)
    points = spec.centres()[near].astype(np.float32)
    if len(points) == 0:
        return out
    mesh = wp.Mesh(points=wp.array(vertices.astype(np.float32), dtype=wp.vec3, device=device),
                   indices=wp.array(faces.astype(np.int32).reshape(-1), dtype=wp.int32, device=device))
    face = wp.zeros(len(points), dtype=wp.int32, device=device)
    bary = wp.zeros(len(points), dtype=wp.vec2, device=device)
    wp.launch(closest_faces, dim=len(points), device=device,
              inputs=[mesh.id, wp.array(points, dtype=wp.vec3, device=device),
                      float(2 * spec.voxel_size), face, bary])
    face, bary = face.numpy(), bary.numpy()
    hit = face >= 0
    value = np.full(len(points), source.default, dtype=np.float64)
    f = face[hit]
    value[hit] = part_values(model, source)[owner[f]]
    w = np.c_[bary[hit], 1.0 - bary[hit].sum(axis=1)]          # weights of the face's 3 vertices
    if source.texture or source.vertex_colors:
        value[hit] = _sampled(model, source, owner[f], faces[f], w, base_dir, value[hit])
    if source.facing_up:
        tri = vertices[faces[f]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nz = n[:, 2] / np.maximum(np.linalg.norm(n, axis=1), 1e-30)
        value[hit] += source.facing_up * np.maximum(nz, 0.0)
    out[near] = value.astype(np.float32)
    return out


def _sampled(model: Model, source: MapSource, part_index: np.ndarray, tri: np.ndarray,
             weights: np.ndarray, base_dir: Path | None, fallback: np.ndarray) -> np.ndarray:
    """Texture or vertex-colour values at the closest points (global vertex indices ``tri``)."""
    starts = np.cumsum([0] + [len(p.vertices) for p in model.parts])
    result = fallback.copy()
    image = _texture((base_dir or Path.cwd()) / source.texture) if source.texture else None
    for i, part in enumerate(model.parts):
        sel = part_index == i
        if not sel.any():
            continue
        local = tri[sel] - starts[i]
        if image is not None:
            uv = part.base_uv if getattr(part, "base_uv", None) is not None else part.uv
            if uv is None:
                raise InputError(f"surface map texture {source.texture}: part {part.name!r} has no UVs; "
                                 "use per-material values instead")
            p = (uv[local] * weights[sel][:, :, None]).sum(axis=1)
            h, w = image.shape
            px = np.clip((np.mod(p[:, 0], 1.0) * w).astype(int), 0, w - 1)
            py = np.clip(((1.0 - np.mod(p[:, 1], 1.0)) * h).astype(int), 0, h - 1)
            result[sel] = image[py, px] * source.texture_scale
        elif getattr(part, "colors", None) is not None:
            rgb = np.asarray(part.colors, dtype=np.float64)[:, :3]
            lum = rgb @ np.array([0.2126, 0.7152, 0.0722])
            result[sel] = (lum[local] * weights[sel]).sum(axis=1) * source.texture_scale
    return result


def texture_digests(sources: dict[str, MapSource], base_dir: Path) -> dict[str, str]:
    """Content hashes of the textures ``sources`` read (an edited mask is a cache miss)."""
    import hashlib

    out = {}
    for name, source in sorted(sources.items()):
        if source.texture:
            path = base_dir / source.texture
            out[name] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "missing"
    return out


def paint_all(sources: dict[str, MapSource], job, model: Model, wall, spec: GridSpec) -> dict[str, np.ndarray]:
    """Every surface input of ``sources`` painted on ``spec`` ({name: (nx, ny, nz) float32};
    empty when there are none); paths are relative to the job's scene file."""
    from stainbake.stain import surface_distance

    if not sources:
        return {}
    distance = surface_distance(wall, spec, job.device)
    base = Path(job.scene.source).parent if job.scene.source else Path.cwd()
    return {name: paint(model, source, spec, distance, job.device, base) for name, source in sources.items()}
