"""UV layouts for baking: keep a part's own UVs when they can hold a unique texture, else unwrap
it with xatlas.

A bake needs every surface point to own its texels, so UVs that overlap (mirrored halves),
tile (coordinates outside [0, 1]) or collapse (palette swatches) are replaced by a fresh xatlas
layout; the file's UVs then survive as ``Part.base_uv`` to look the base colour texture up.
xatlas splits vertices along chart seams; its ``vmapping`` (new vertex -> old vertex) carries
positions, normals and old UVs over, so indices stay consistent.

xatlas charts each connected piece of a mesh on one thread of its own pool, and its cost grows
faster than the piece's face count, so large parts are first cut into pieces of at most
``FACES_PER_PIECE`` faces (:func:`cut_pieces`, at narrow places, where a seam costs little).
The pieces go into one atlas: they are charted in parallel and packed together.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Callable

import numpy as np

from stainbake.asset.load import weld_positions
from stainbake.errors import BakeError
from stainbake.mesh import Model, Part

UNWRAP_MODES = ("keep", "auto")

#: Creases sharper than this (degrees) keep separate normals on each side (computed normals).
CREASE_ANGLE_DEG = 40.0

#: Parts with more faces than this are cut into pieces that xatlas charts in parallel.
SPLIT_FACES = 30_000
#: Most faces in one piece of a cut part (the bunny: 20 pieces of 1.7k-5.7k faces, each < 1 s on
#: one core).
FACES_PER_PIECE = 6_000
#: Each cut lies within this fraction of the faces around the balanced position.
CUT_WINDOW = 0.2

#: xatlas' rough cost on one CPU core, s per face, for progress messages (divided by the cores
#: that chart pieces in parallel).  xatlas holds the GIL and has no callback, so progress moves
#: between parts only.
XATLAS_SECONDS_PER_FACE = 2e-4


def unwrap_model(model: Model, *, mode: str = "keep", progress: Callable[[float, str], None] | None = None,
                 texture_size: int = 1024, padding_px: int = 8, atlas: bool = False,
                 albedo_max_px: int = 8192) -> Model:
    """A copy of ``model`` whose every part has a bake-ready UV layout.

    mode: "keep" keeps usable file UVs (UVs over several UDIM tiles are cut into one part per
    tile) and unwraps the other parts; "auto" unwraps every part.
    texture_size: texels per side of the target texture (xatlas packs for it).
    padding_px: texels between charts (so bilinear and mip-mapped lookups stay inside a chart).
    atlas: pack all parts into one shared layout (every part is unwrapped, jointly).
    albedo_max_px: most texels per side of an albedo; a part whose base texture needs more to
    keep its texel density (``Part.albedo_px``) gets a warning.
    progress: called as ``progress(fraction_done, message)``.
    Instances of one glTF primitive share one layout (the file keeps one mesh for them).  Parts
    that are not from a glTF come out with vertex normals: the file's, else crease-aware ones
    (:func:`with_normals`).
    """
    if mode not in UNWRAP_MODES:
        raise ValueError(f"unwrap mode {mode!r}; use one of {UNWRAP_MODES}")
    report = progress or (lambda fraction, message: None)
    notes = list(model.warnings)
    parts = list(model.parts)
    first: dict[tuple, int] = {}                   # (mesh, primitive) -> its first instance
    copies: dict[int, int] = {}                    # later instance -> first instance
    for i, part in enumerate(parts):
        if part.source is not None:
            key = tuple(part.source[1:])
            if key in first:
                copies[i] = first[key]
            else:
                first[key] = i
    own = [i for i in range(len(parts)) if i not in copies]
    todo, tiles = [], {}
    for i in own:
        part = parts[i]
        if (atlas and len(model.parts) > 1) or part.uv is None or mode == "auto":
            todo.append(i)
            continue
        # one base texture over UVs in several tiles repeats (tiling); tiles are UDIM without
        # one, with a texture per tile, or when the material's texture transform moves the
        # tile onto the texture (a glTF primitive per tile, as Blender writes UDIM)
        per_tile = part.base_color is None or any(k.startswith("base.") for k in part.maps) or (
            part.base_uv is not None and part.base_uv.min() >= -1e-3 and part.base_uv.max() <= 1 + 1e-3)
        tile_of_face = udim_tiles(part.uv, part.faces) if per_tile else None
        if tile_of_face is not None:
            tiles[i] = tile_of_face
            continue
        problem = uv_layout_problem(part.uv, part.faces)
        if problem:
            notes.append(f"part {part.name!r}: its UVs {problem}, so it was re-unwrapped for baking "
                         "(the base texture still uses the original UVs)")
            todo.append(i)
    if atlas and len(model.parts) > 1:
        faces = sum(len(parts[i].faces) for i in todo)
        report(0.0, f"unwrapping {len(todo)} parts into one atlas ({faces} faces, ~{_estimate(faces)})")
        parts = _unwrap_parts(model, parts, todo, texture_size, padding_px)
    else:
        total_faces = max(sum(len(parts[i].faces) for i in todo), 1)
        done = 0
        for i in todo:
            faces = len(parts[i].faces)
            report(done / total_faces, f"unwrapping {parts[i].name!r} ({faces} faces, ~{_estimate(faces)})")
            parts[i] = _unwrap_parts(model, parts, [i], texture_size, padding_px)[i]
            done += len(parts[i].faces)
    for i, j in copies.items():                    # instances take their primitive's layout
        parts[i] = dataclasses.replace(parts[j], name=parts[i].name, transform=parts[i].transform)
    parts = [p if p.source is not None else with_normals(p) for p in parts]   # kept, non-glTF parts
    out: list[Part] = []
    for i, part in enumerate(parts):
        key = copies.get(i, i)
        out.extend(split_udim(part, tiles[key]) if key in tiles else [part])
    if tiles:
        notes.append(f"{len(tiles)} part(s) have UVs over UDIM tiles; each tile is baked as its own texture "
                     f"({', '.join(str(p.udim) for p in out if p.udim)})")
    out = [dataclasses.replace(p, albedo_px=albedo_texels(p)) for p in out]
    for part in out:
        if part.albedo_px > albedo_max_px:
            notes.append(f"part {part.name!r}: keeping its texture's texel density needs a {part.albedo_px} px albedo; "
                         f"capped at {albedo_max_px} px (bake.albedo_max_size), "
                         f"{albedo_max_px / part.albedo_px:.2f}x the source density")
    report(1.0, f"unwrapped {len(todo)} of {len(parts)} parts")
    return dataclasses.replace(model, parts=out, warnings=notes)


def albedo_texels(part: Part) -> int:
    """Texels per side an albedo on ``part.uv`` needs to hold the base texture at its own texel
    density (sqrt of: base texels covered by the base UVs / square-fraction of the layout), or
    0 without a base texture."""
    if part.base_color is None or part.uv is None or len(part.faces) == 0:
        return 0
    width, height = part.base_color.size
    layout = _uv_area(part.uv, part.faces)
    source = _uv_area(part.base_uv if part.base_uv is not None else part.uv, part.faces)
    if layout <= 0:
        return 0
    return int(math.ceil(math.sqrt(width * height * source / layout) - 1e-6))


def _uv_area(uv: np.ndarray, faces: np.ndarray) -> float:
    c = np.asarray(uv, dtype=np.float64)[faces]
    return float(0.5 * np.abs((c[:, 1, 0] - c[:, 0, 0]) * (c[:, 2, 1] - c[:, 0, 1])
                              - (c[:, 2, 0] - c[:, 0, 0]) * (c[:, 1, 1] - c[:, 0, 1])).sum())


def udim_tiles(uv: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """Each face's UDIM tile number (1001 + u + 10 v) when the UVs are a UDIM layout: every
    face inside one unit tile, tiles u in 0..9 and v >= 0, more than tile 1001 used, and no
    overlap inside a tile.  None otherwise (ordinary or tiling UVs)."""
    corners = np.asarray(uv, dtype=np.float64)[faces]
    eps = 1e-4
    low = np.floor(corners.min(axis=1) + eps)
    if not np.all(corners.max(axis=1) <= low + 1.0 + eps):
        return None
    tu, tv = low[:, 0].astype(np.int64), low[:, 1].astype(np.int64)
    if tu.min() < 0 or tu.max() > 9 or tv.min() < 0 or tv.max() > 99:
        return None
    tile = 1001 + tu + 10 * tv
    if np.all(tile == 1001):
        return None
    for t in np.unique(tile):
        local = corners[tile == t] - np.array([(t - 1001) % 10, (t - 1001) // 10], dtype=np.float64)
        flat = local.reshape(-1, 2)
        problem = uv_layout_problem(flat, np.arange(len(flat)).reshape(-1, 3))
        if problem and "collapsed" not in problem:
            return None
    return tile


def split_udim(part: Part, tile_of_face: np.ndarray) -> list[Part]:
    """One part per UDIM tile: that tile's faces and vertices, ``uv`` moved into [0, 1]
    (``base_uv`` keeps the file's UVs for the base texture, the tile's own texture from
    ``maps["base.<tile>"]`` when the file has one per tile), named ``<name>.<tile>``."""
    out = []
    for tile in np.unique(tile_of_face):
        used, local = np.unique(part.faces[tile_of_face == tile], return_inverse=True)
        offset = np.array([(tile - 1001) % 10, (tile - 1001) // 10], dtype=np.float32)

        def pick(a):
            return None if a is None else a[used]

        file_uv = part.base_uv if part.base_uv is not None else part.uv
        maps = {k: v for k, v in part.maps.items() if not k.startswith("base.")}
        out.append(dataclasses.replace(
            part, name=f"{part.name}.{int(tile)}", vertices=part.vertices[used], faces=local.reshape(-1, 3),
            uv=(part.uv[used] - offset).astype(np.float32), base_uv=np.asarray(file_uv[used], dtype=np.float32),
            normals=pick(part.normals), colors=pick(part.colors), source_index=pick(part.source_index),
            udim=int(tile), maps=maps,
            base_color=part.maps.get(f"base.{int(tile)}", part.base_color)))   # a tile's own texture repeats onto it
    return out


def _estimate(faces: int) -> str:
    parallel = 1 if faces <= SPLIT_FACES else min(math.ceil(faces / FACES_PER_PIECE), os.cpu_count() or 1)
    seconds = faces * XATLAS_SECONDS_PER_FACE / parallel
    return f"{seconds:.0f} s" if seconds >= 1 else "<1 s"


def cut_pieces(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> list[np.ndarray]:
    """Split a mesh by recursive plane cuts into pieces of at most ``max_faces`` faces; returns
    each piece's face indices.

    A group that needs n pieces is cut by a plane normal to x, y or z into two parts of about
    floor(n/2) : ceil(n/2) faces (by centroid), give or take ``CUT_WINDOW`` of its faces; of those
    planes it takes the one whose cut crosses the least edge length, so cuts fall at necks and
    narrow parts, where the extra seam is short.  Depends on the geometry only (deterministic).
    """
    centroids = vertices[faces].mean(axis=1)
    pairs, edges = _face_pairs(faces)
    edge_length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    member = np.zeros(len(faces), dtype=bool)

    def split(group: np.ndarray) -> list[np.ndarray]:
        count = math.ceil(len(group) / max_faces)
        if count <= 1:
            return [group]
        member[:] = False
        member[group] = True
        inside = member[pairs[:, 0]] & member[pairs[:, 1]]
        cuts = [_shortest_cut(centroids[group, axis], centroids[pairs[inside], axis],
                              edge_length[inside], (count // 2) / count) for axis in range(3)]
        axis = int(np.argmin([length for length, _ in cuts]))
        left = centroids[group, axis] < cuts[axis][1]
        if left.all() or not left.any():          # degenerate (all centroids equal): by order
            left = np.zeros(len(group), dtype=bool)
            left[np.argsort(centroids[group, axis], kind="stable")[:len(group) // 2]] = True
        return split(group[left]) + split(group[~left])

    return split(np.arange(len(faces)))


def _face_pairs(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces that share an edge, (P, 2), and that edge's vertices, (P, 2)."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    face = np.repeat(np.arange(len(faces)), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    edges, face = edges[order], face[order]
    same = (edges[1:] == edges[:-1]).all(axis=1)
    return np.c_[face[:-1][same], face[1:][same]], edges[:-1][same]


def _shortest_cut(x: np.ndarray, pair_x: np.ndarray, weight: np.ndarray,
                  fraction: float) -> tuple[float, float]:
    """(cut length, position) of the plane ``x = t`` crossing the least ``weight``.

    x: the faces' centroid coordinates; pair_x (P, 2): those of faces sharing an edge of length
    ``weight``; t is a quantile of x within ``CUT_WINDOW`` of ``fraction``.  A face is on the
    left when x < t, so an edge is cut when its faces' coordinates ``lo < t <= hi``.
    """
    quantiles = np.linspace(fraction - CUT_WINDOW, fraction + CUT_WINDOW, 41)
    candidates = np.quantile(x, quantiles[(quantiles > 0.05) & (quantiles < 0.95)])
    lo, hi = np.sort(pair_x, axis=1).T
    lo_order, hi_order = np.argsort(lo), np.argsort(hi)
    below_lo = np.r_[0.0, np.cumsum(weight[lo_order])][np.searchsorted(lo[lo_order], candidates)]
    below_hi = np.r_[0.0, np.cumsum(weight[hi_order])][np.searchsorted(hi[hi_order], candidates)]
    cut = below_lo - below_hi
    best = int(np.argmin(cut))
    return float(cut[best]), float(candidates[best])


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
    """Unwrap ``parts[which]`` together in one xatlas atlas; returns ``parts`` with those replaced.

    Each part is one xatlas mesh, or several when it has more than ``SPLIT_FACES`` faces
    (:func:`cut_pieces`).
    """
    import xatlas

    atlas = xatlas.Atlas()
    slots = []   # per xatlas mesh: (part index, its faces in the part, its vertices in the part)
    welded_faces = {}
    for i in which:
        part = parts[i]
        # xatlas sees the surface welded by position (a hard edge or an old seam is no new seam)
        keep, faces_w = _weld_map(part.vertices, part.faces)
        welded_faces[i] = faces_w
        positions = model.sim_vertices(dataclasses.replace(part, vertices=part.vertices[keep])).astype(np.float32)
        if len(part.faces) <= SPLIT_FACES:
            atlas.add_mesh(positions, faces_w.astype(np.uint32))
            slots.append((i, np.arange(len(part.faces)), np.arange(len(positions))))
            continue
        for faces in cut_pieces(positions.astype(np.float64), faces_w, FACES_PER_PIECE):
            used, local = np.unique(faces_w[faces], return_inverse=True)
            atlas.add_mesh(positions[used], local.reshape(-1, 3).astype(np.uint32))
            slots.append((i, faces, used))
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
    layouts = {i: ([], np.empty((len(parts[i].faces), 3), dtype=np.int64), []) for i in which}
    for slot, (i, faces, used) in enumerate(slots):   # a part's pieces: vertices appended in turn
        vmapping, indices, uvs = atlas.get_mesh(slot)
        mapping, part_faces, part_uvs = layouts[i]
        part_faces[faces] = indices.astype(np.int64).reshape(-1, 3) + sum(len(m) for m in mapping)
        mapping.append(used[vmapping.astype(np.int64)])
        part_uvs.append(np.asarray(uvs, dtype=np.float64))
    out = list(parts)
    for i, (mapping, faces, uvs) in layouts.items():
        uv = border + (1.0 - 2.0 * border) * np.concatenate(uvs)
        out[i] = _remap(parts[i], faces, uv.astype(np.float32))
    return out


def _weld_map(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first vertex of each welded position (W,), faces on the welded vertices (M, 3))."""
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
    quantum = extent * 1e-9 if extent > 0 else 1.0
    keys = np.round(vertices / quantum).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)[faces]


def _remap(part: Part, faces: np.ndarray, uv: np.ndarray) -> Part:
    """The part on xatlas' layout: ``faces`` (M, 3) index xatlas' vertices, ``uv`` theirs.

    A new vertex is one (xatlas vertex, part vertex) pair of a face corner, so vertices split
    where the new layout has seams and stay split where the part's own (normals, old UVs, the
    source glTF vertex) differ; every per-vertex array is carried from the part's vertex.
    """
    corners_new, corners_old = faces.reshape(-1), part.faces.reshape(-1)
    keys = corners_new.astype(np.int64) * (len(part.vertices) + 1) + corners_old
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    old = corners_old[first]
    old_uv = part.base_uv if part.base_uv is not None else part.uv

    def pick(a):
        return None if a is None else np.asarray(a)[old]

    remapped = dataclasses.replace(
        part, vertices=part.vertices[old], faces=inverse.reshape(-1, 3).astype(np.int64),
        uv=uv[corners_new[first]], normals=pick(part.normals), colors=pick(part.colors),
        source_index=pick(part.source_index),
        base_uv=None if old_uv is None else np.asarray(old_uv, dtype=np.float32)[old])
    return remapped if part.source is not None else with_normals(remapped)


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
        colors=None if part.colors is None else part.colors[keep],
        source_index=None if part.source_index is None else part.source_index[keep])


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
