"""UV layouts for baking: keep a part's own UVs when they can hold a unique texture, else unwrap
it with xatlas.

A bake needs every surface point to own its texels, so UVs that overlap (mirrored halves),
tile (coordinates outside [0, 1]) or collapse (palette swatches) are replaced by a fresh xatlas
layout; the file's UVs then survive as ``Part.base_uv`` to look the base colour texture up.
xatlas splits vertices along chart seams; its ``vmapping`` (new vertex -> old vertex) carries
positions, normals and old UVs over, so indices stay consistent.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from stainbake.asset.load import weld_positions
from stainbake.errors import BakeError
from stainbake.mesh import Model, Part

UNWRAP_MODES = ("keep", "auto")

#: Creases sharper than this (degrees) keep separate normals on each side (computed normals).
CREASE_ANGLE_DEG = 40.0

#: xatlas' cost on one CPU core, s per face (69k-face bunny: ~31 s), for progress messages.
#: xatlas holds the GIL and has no callback, so progress moves between parts only.
XATLAS_SECONDS_PER_FACE = 4.5e-4


def unwrap_model(model: Model, *, mode: str = "keep", progress: Callable[[float, str], None] | None = None,
                 texture_size: int = 1024, padding_px: int = 8, atlas: bool = False) -> Model:
    """A copy of ``model`` whose every part has a bake-ready UV layout.

    mode: "keep" keeps usable file UVs and unwraps the other parts; "auto" unwraps every part.
    texture_size: texels per side of the target texture (xatlas packs for it).
    padding_px: texels between charts (so bilinear and mip-mapped lookups stay inside a chart).
    atlas: pack all parts into one shared layout (every part is unwrapped, jointly).
    progress: called as ``progress(fraction_done, message)``.
    Every part comes out with vertex normals: the file's, else crease-aware ones (:func:`with_normals`).
    """
    if mode not in UNWRAP_MODES:
        raise ValueError(f"unwrap mode {mode!r}; use one of {UNWRAP_MODES}")
    report = progress or (lambda fraction, message: None)
    notes = list(model.warnings)
    todo = []
    for i, part in enumerate(model.parts):
        if atlas and len(model.parts) > 1:
            todo.append(i)
            continue
        if part.uv is None or mode == "auto":
            todo.append(i)
            continue
        problem = uv_layout_problem(part.uv, part.faces)
        if problem:
            notes.append(f"part {part.name!r}: its UVs {problem}, so it was re-unwrapped for baking "
                         "(the base texture still uses the original UVs)")
            todo.append(i)
    parts = list(model.parts)
    if atlas and len(model.parts) > 1:
        faces = sum(len(p.faces) for p in parts)
        report(0.0, f"unwrapping {len(parts)} parts into one atlas ({faces} faces, ~{_estimate(faces)})")
        parts = _unwrap_parts(model, parts, list(range(len(parts))), texture_size, padding_px)
    else:
        total_faces = max(sum(len(parts[i].faces) for i in todo), 1)
        done = 0
        for i in todo:
            faces = len(parts[i].faces)
            report(done / total_faces, f"unwrapping {parts[i].name!r} ({faces} faces, ~{_estimate(faces)})")
            parts[i] = _unwrap_parts(model, parts, [i], texture_size, padding_px)[i]
            done += len(parts[i].faces)
    parts = [with_normals(p) for p in parts]       # kept parts without file normals
    report(1.0, f"unwrapped {len(todo)} of {len(parts)} parts")
    return dataclasses.replace(model, parts=parts, warnings=notes)


def _estimate(faces: int) -> str:
    seconds = faces * XATLAS_SECONDS_PER_FACE
    return f"{seconds:.0f} s" if seconds >= 1 else "<1 s"


def uv_layout_problem(uv: np.ndarray, faces: np.ndarray, resolution: int = 512) -> str | None:
    """Why ``uv`` cannot hold a unique bake (a short phrase), or None when it can.

    uv: (N, 2); faces: (M, 3).  Checks: coordinates outside [0, 1] (tiling), total UV area below
    0.5 % of the square (collapsed), and overlap: the summed triangle area exceeding the covered
    area (rasterised at ``resolution``^2) by more than 10 %.
    """
    from PIL import Image, ImageDraw

    uv = np.asarray(uv, dtype=np.float64)
    corners = uv[faces]
    area = 0.5 * np.abs((corners[:, 1, 0] - corners[:, 0, 0]) * (corners[:, 2, 1] - corners[:, 0, 1])
                        - (corners[:, 2, 0] - corners[:, 0, 0]) * (corners[:, 1, 1] - corners[:, 0, 1]))
    total = float(area.sum())
    outside = (corners < -1e-3) | (corners > 1 + 1e-3)
    outside_area = float(area[outside.any(axis=(1, 2))].sum())
    if outside_area > 0.0:
        return "reach outside [0, 1] (tiled)"
    if total < 5e-3:
        return f"cover only {100 * total:.2g} % of the texture (collapsed)"
    mask = Image.new("1", (resolution, resolution))
    draw = ImageDraw.Draw(mask)
    pixels = corners * resolution
    pixels[..., 1] = resolution - pixels[..., 1]
    for tri in pixels:
        draw.polygon([tuple(p) for p in tri], fill=1)
    covered = float(np.asarray(mask).mean())
    if total > 1.1 * covered + 4.0 / resolution:
        return f"overlap (triangle area {total:.2f} on {covered:.2f} of the texture: mirrored or shared)"
    return None


def _unwrap_parts(model: Model, parts: list[Part], which: list[int], texture_size: int,
                  padding_px: int) -> list[Part]:
    """Unwrap ``parts[which]`` together in one xatlas atlas; returns ``parts`` with those replaced."""
    import xatlas

    atlas = xatlas.Atlas()
    for i in which:
        part = parts[i]
        positions = model.sim_vertices(part).astype(np.float32)   # sim metres: same density for all
        atlas.add_mesh(positions, part.faces.astype(np.uint32))
    chart_options = xatlas.ChartOptions()
    pack_options = xatlas.PackOptions()
    pack_options.resolution = int(texture_size)
    pack_options.padding = int(padding_px)
    pack_options.bilinear = True
    try:
        atlas.generate(chart_options, pack_options)
    except Exception as exc:
        raise BakeError(f"xatlas failed to unwrap {', '.join(parts[i].name for i in which)}: {exc}; "
                        "try uv_mode='keep' with UVs made in your modelling tool") from None
    if atlas.atlas_count > 1:
        raise BakeError(f"the UV layout needs {atlas.atlas_count} textures at {texture_size} px; "
                        "raise texture_size or lower padding_px")
    # xatlas packs charts up to the texture's edge; keep a padding-wide border too, so repeat-
    # wrapping samplers (the glTF default) never blend in the opposite edge
    border = min(float(padding_px), 0.25 * texture_size) / texture_size
    out = list(parts)
    for slot, i in enumerate(which):
        vmapping, indices, uvs = atlas.get_mesh(slot)
        uvs = border + (1.0 - 2.0 * border) * np.asarray(uvs, dtype=np.float64)
        out[i] = _remap(parts[i], vmapping.astype(np.int64), indices.astype(np.int64).reshape(-1, 3),
                        uvs.astype(np.float32))
    return out


def _remap(part: Part, vmapping: np.ndarray, faces: np.ndarray, uv: np.ndarray) -> Part:
    """The part on xatlas' split vertices: positions/normals/old UVs carried through ``vmapping``."""
    old_uv = part.base_uv if part.base_uv is not None else part.uv
    remapped = dataclasses.replace(
        part, vertices=part.vertices[vmapping], faces=faces, uv=uv,
        normals=None if part.normals is None else part.normals[vmapping],
        colors=None if part.colors is None else part.colors[vmapping],
        base_uv=None if old_uv is None else np.asarray(old_uv, dtype=np.float32)[vmapping])
    return with_normals(remapped)


def with_normals(part: Part) -> Part:
    """The part with vertex normals: its own, else crease-aware ones.

    Corner normals are computed on the mesh welded by position (so UV seams do not show in the
    shading) and a vertex whose corners disagree (it spans a crease) is split, so hard edges stay
    hard; UVs, base UVs and vertex colours are carried to the new vertices.
    """
    if part.normals is not None:
        return part
    welded, welded_faces, _ = weld_positions(part.vertices, part.faces)
    keep, faces, normals = split_by_normals(part.faces, corner_normals(welded, welded_faces))
    return dataclasses.replace(
        part, vertices=part.vertices[keep], faces=faces, normals=normals,
        uv=None if part.uv is None else part.uv[keep],
        base_uv=None if part.base_uv is None else part.base_uv[keep],
        colors=None if part.colors is None else part.colors[keep])


def corner_normals(vertices: np.ndarray, faces: np.ndarray, crease_deg: float = CREASE_ANGLE_DEG) -> np.ndarray:
    """Crease-aware normal of every face corner: smooth across gentle edges, sharp at creases.

    vertices (N, 3), faces (M, 3) of the welded mesh.  Corner (f, j) averages (area-weighted)
    the faces around vertex ``faces[f, j]`` whose normal is within ``crease_deg`` of face f's.
    Returns (M, 3, 3) float64 unit normals.
    """
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])            # 2 * area * unit normal
    face_u = face_n / np.maximum(np.linalg.norm(face_n, axis=1, keepdims=True), 1e-30)
    # faces around each vertex, as CSR over the corners sorted by vertex
    vertex_of_corner = faces.reshape(-1)
    face_of_corner = np.repeat(np.arange(len(faces)), 3)
    order = np.argsort(vertex_of_corner, kind="stable")
    counts = np.bincount(vertex_of_corner, minlength=len(vertices))
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    # every (corner, candidate face around its vertex) pair
    valence = counts[vertex_of_corner]
    corner_ids = np.repeat(np.arange(len(vertex_of_corner)), valence)
    offsets = np.arange(valence.sum()) - np.repeat(np.cumsum(valence) - valence, valence)
    candidate = face_of_corner[order[np.repeat(starts[vertex_of_corner], valence) + offsets]]
    own = face_of_corner[corner_ids]
    keep = np.einsum("ij,ij->i", face_u[candidate], face_u[own]) >= np.cos(np.radians(crease_deg)) - 1e-9
    normals = np.zeros((len(vertex_of_corner), 3))
    np.add.at(normals, corner_ids[keep], face_n[candidate[keep]])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 1e-30, normals / np.maximum(length, 1e-30), np.repeat(face_u, 3, axis=0))
    return normals.reshape(-1, 3, 3)


def split_by_normals(faces: np.ndarray, corner: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split vertices whose corners carry different normals.

    faces (M, 3); corner (M, 3, 3) corner normals.  Returns ``keep`` (K,) old vertex of each new
    vertex, the new faces (M, 3) and the new vertex normals (K, 3).
    """
    flat = corner.reshape(-1, 3)
    keys = np.c_[faces.reshape(-1), np.round(flat * 1e6).astype(np.int64)]
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    keep = faces.reshape(-1)[first]
    return keep, inverse.reshape(-1, 3), flat[first]
