"""The in-memory model: parts with their geometry, UVs, materials and node transforms.

A :class:`Model` keeps each part in its own local coordinates with its node's world transform,
so export can write parts, names and transforms back as they came.  ``to_sim`` maps model
(world) coordinates into the simulation frame (:mod:`stainbake.grid`: z up, metres, centred,
largest extent ``object_size``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Part:
    """One mesh of the asset.

    vertices: (N, 3) float64 local coordinates; faces: (M, 3) int64 indices into vertices;
    transform: (4, 4) float64 local -> model world; uv: (N, 2) float32 or None;
    base_color: PIL.Image (sRGB) or None; base_color_factor: (4,) float linear RGBA.
    normals: (N, 3) float64 unit vertex normals from the file, or None (export computes them);
    base_uv: (N, 2) float32 UVs that look up ``base_color`` when they differ from ``uv`` (after a
    re-unwrap ``uv`` is the bake layout and ``base_uv`` keeps the file's UVs), else None;
    colors: (N, 4) float32 per-vertex RGBA in [0, 1] as stored in the file, or None (surface
    inputs such as a k_w map can read them).
    roughness_factor, metallic_factor: the file's PBR factors (glTF; an OBJ's MTL ``Pr``, ``Pm``),
    or None when the file has none (PLY, STL, an OBJ without them: the look's roughness_clean
    applies);
    roughness_texture: PIL image (glTF metallicRoughness layout: G roughness, B metallic) or None.
    maps: {"normal" | "emissive": PIL image} other maps an OBJ's material names (on the file's
    UVs, ``base_uv`` when set, else ``uv``), and {"base.<tile>": PIL image} per UDIM tile when
    its map_Kd is a tile set; a glTF keeps its maps in ``Model.gltf`` instead.
    source: (node, mesh, primitive) indices of the glTF primitive instance this part is, or None;
    source_index: (N,) int64, the source primitive's vertex each vertex copies (glTF), or None.
    udim: the UDIM tile (1001, 1002, ...) this part's UVs came from, or 0 (``uv`` is then the
    tile-local layout and ``base_uv`` the file's UVs).
    albedo_px: texels per side the albedo needs on ``uv`` to keep the base texture's texel
    density (0: no base texture).
    alpha_mode: the glTF alphaMode an OBJ part's MTL asks for (d, Tr, map_d; the alpha is then
    in ``base_color`` and ``base_color_factor``): "OPAQUE", "MASK" (cutoff 0.5) or "BLEND"; a
    glTF part keeps its material's in ``Model.gltf`` (this stays "OPAQUE").
    UVs follow the OpenGL/trimesh convention: v = 0 at the bottom row of the image.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))
    uv: np.ndarray | None = None
    base_color: object | None = None
    base_color_factor: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    material_name: str = ""
    normals: np.ndarray | None = None
    base_uv: np.ndarray | None = None
    colors: np.ndarray | None = None
    roughness_factor: float | None = None
    metallic_factor: float | None = None
    roughness_texture: object | None = None
    maps: dict = field(default_factory=dict)
    source: tuple[int, int, int] | None = None
    source_index: np.ndarray | None = None
    udim: int = 0
    albedo_px: int = 0
    alpha_mode: str = "OPAQUE"

    def world_vertices(self) -> np.ndarray:
        """(N, 3) float64 vertices in model world coordinates."""
        v = np.c_[self.vertices, np.ones(len(self.vertices))]
        return (v @ self.transform.T)[:, :3]


@dataclass
class Model:
    """A loaded asset: its parts and the map into the simulation frame.

    to_sim: (4, 4) float64, model world -> simulation frame (rotation for the up axis, centring,
    uniform scale ``scale`` sim metres per model unit).
    warnings: one-line notes from loading/unwrapping the user may want to see (open mesh, ...).
    gltf: the source glTF (:class:`stainbake.asset.gltf.GltfSource`) when the file was glTF/GLB:
    export rewrites its materials instead of building a new scene; None for other formats.
    """

    parts: list[Part]
    to_sim: np.ndarray
    scale: float
    up: str = "y"
    source: str = ""
    warnings: list[str] = field(default_factory=list)
    gltf: object | None = None

    def sim_vertices(self, part: Part) -> np.ndarray:
        """(N, 3) float64 vertices of ``part`` in the simulation frame."""
        v = np.c_[part.world_vertices(), np.ones(len(part.vertices))]
        return (v @ self.to_sim.T)[:, :3]

    def sim_mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The whole assembly in the simulation frame, less the walls two touching parts share
        (:func:`shared_walls`: inside the assembly, where no rain reaches).

        Returns vertices (V, 3) float64, faces (F, 3) int64 and part_of_face (F,) int32.
        """
        verts, faces, owner, base = [], [], [], 0
        for i, part in enumerate(self.parts):
            verts.append(self.sim_vertices(part))
            faces.append(part.faces + base)
            owner.append(np.full(len(part.faces), i, dtype=np.int32))
            base += len(part.vertices)
        vertices, faces, owner = np.concatenate(verts), np.concatenate(faces), np.concatenate(owner)
        inside = shared_walls(vertices, faces)
        return vertices, faces[~inside], owner[~inside]


def shared_walls(vertices: np.ndarray, faces: np.ndarray, weld: float = 1e-6) -> np.ndarray:
    """Faces of the walls two closed parts share where they touch, (F,) bool: a flat patch of
    faces and a patch of the opposite winding in the same plane with the same outline (the
    storeys of a stacked building, a kit's modules; each side may be triangulated its own way).

    Both patches lie inside the assembly: no rain reaches them.  Kept, they cut a groove into
    the wall's distance field (inside voxels near the shared plane read ~0 instead of their depth
    below the outer face, so the interpolated wall recedes there and its normal tilts toward the
    plane) and add unwashable area to the stain cells along the seam: on the shared 3-storey
    building the walls showed a band at each storey and 40 % less water.  Two patches with one
    outline and opposite windings cover the same region, so their contributions to the winding
    number cancel exactly and leaving both out changes no inside test; a pair is left out only
    where every outline edge keeps two faces (the parts' walls), so no hole opens (a face
    duplicated with its winding reversed inside one surface stays).  Vertices are welded at
    ``weld`` of the mesh's extent; a patch is the faces of one plane and winding connected by
    their edges, its outline the edges used once."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(faces)
    out = np.zeros(len(faces), bool)
    if len(faces) < 2:
        return out
    lower = vertices.min(axis=0)
    extent = max(float((vertices.max(axis=0) - lower).max()), 1e-300)
    cell = np.round((vertices - lower) / (weld * extent)).astype(np.int64)
    _, welded = np.unique(cell, axis=0, return_inverse=True)
    fw = welded.reshape(-1)[faces]
    _, area, normal = face_geometry(vertices, faces)
    ok = (area > 0) & (fw[:, 0] != fw[:, 1]) & (fw[:, 1] != fw[:, 2]) & (fw[:, 0] != fw[:, 2])
    offset = np.einsum("ij,ij->i", normal, vertices[faces[:, 0]] - lower)
    plane = np.c_[np.round(normal * 1e4), np.round(offset / (1e3 * weld * extent))].astype(np.int64)
    plane[~ok] = np.iinfo(np.int64).min                          # never matched
    _, plane_id = np.unique(plane, axis=0, return_inverse=True)
    plane_id = plane_id.reshape(-1)
    # only faces whose plane has faces of the opposite winding can be in a shared wall
    as_rows = lambda a: np.ascontiguousarray(a).view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).ravel()
    opposite = np.c_[-plane[:, :3], -plane[:, 3]]
    candidate = ok & np.isin(as_rows(opposite), as_rows(plane))
    if not candidate.any():
        return out
    # patches: faces of one plane joined by a shared (welded) edge
    edges = np.sort(np.stack([fw[:, [0, 1]], fw[:, [1, 2]], fw[:, [2, 0]]], axis=1), axis=2)   # (F, 3, 2)
    n_v = int(welded.max()) + 1
    edge_key = (edges[..., 0] * n_v + edges[..., 1]).reshape(-1)
    edge_plane = np.repeat(plane_id, 3)
    edge_face = np.repeat(np.arange(len(faces)), 3)
    _, e_id = np.unique(np.c_[edge_key, edge_plane], axis=0, return_inverse=True)
    e_id = e_id.reshape(-1)
    order = np.argsort(e_id, kind="stable")
    same = e_id[order][1:] == e_id[order][:-1]
    a, b = edge_face[order][1:][same], edge_face[order][:-1][same]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(len(faces), len(faces)))
    _, patch = connected_components(graph, directed=False)
    # a patch's outline: its edges used once, as a sorted tuple of edge keys
    uses = np.bincount(e_id, minlength=int(e_id.max()) + 1)
    outline_edges = uses[e_id] == 1
    outlines: dict[int, list[int]] = {}
    for k in np.flatnonzero(outline_edges & candidate[edge_face]):
        outlines.setdefault(int(patch[edge_face[k]]), []).append(int(edge_key[k]))
    by_outline: dict[tuple, list[int]] = {}
    for p, keys in outlines.items():
        by_outline.setdefault(tuple(sorted(keys)), []).append(p)
    patch_normal = {int(patch[f]): normal[f] for f in np.flatnonzero(candidate)}
    # how many faces use each edge: a pair is left out only if its outline stays closed (each
    # outline edge keeps >= 2 faces: the walls of the two parts), never to open a hole (a face
    # duplicated with its winding reversed inside one surface, as a messy scan has)
    all_keys, all_uses = np.unique(edge_key, return_counts=True)
    for outline, members in by_outline.items():
        if len(members) < 2:
            continue
        uses = all_uses[np.searchsorted(all_keys, np.asarray(outline))]
        if uses.min() < 4:
            continue
        ups = [p for p in members if patch_normal[p] @ patch_normal[members[0]] > 0]
        downs = [p for p in members if patch_normal[p] @ patch_normal[members[0]] < 0]
        for p, q in zip(ups, downs):                              # one of each winding per pair
            out |= (patch == p) | (patch == q)
    return out if not out.all() else np.zeros(len(faces), bool)   # a shell and its inside-out copy: kept


def face_geometry(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangles (F, 3, 3), areas (F,) and unit normals by winding (F, 3; 0 for degenerate faces)."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    normals = np.where(area[:, None] > 0, cross / np.maximum(2 * area, 1e-300)[:, None], 0.0)
    return tri, area, normals


def uniform_barycentric(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Barycentric weights (P, 3) of points uniform by area on a triangle, from two uniforms in [0, 1)."""
    s = np.sqrt(r1)
    return np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)


def points_on_faces(tri: np.ndarray, face: np.ndarray, r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Points (P, 3) on triangles ``tri[face]`` (tri: (F, 3, 3)) from two uniforms each (uniform by area)."""
    return np.einsum("pk,pkc->pc", uniform_barycentric(r1, r2), tri[face])


#: Faces meeting at a vertex at more than this angle (degrees) keep their own normals there: a
#: crease (a box's edge) stays sharp, a curved surface's facets blend.
CREASE_ANGLE = 30.0
#: A vertex shared by more faces than this (a fan's hub) blends all of them that are within the
#: crease angle of its mean normal, instead of pair by pair (bounded cost on any mesh).
PAIRWISE_VALENCE = 64


def corner_normals(vertices: np.ndarray, faces: np.ndarray, crease_deg: float = CREASE_ANGLE) -> np.ndarray:
    """Unit normals of the smooth surface the facets stand for, at each face corner: (F, 3, 3)
    float64, corner k of face f at [f, k].

    The normal at corner (f, v) is the area-weighted mean of the normals of the faces that share
    v's position (vertices split at UV seams count as one) and lie within ``crease_deg`` of face
    f's normal; so it is continuous across smooth edges and seams and sharp at creases, and a flat
    face keeps its own normal exactly.  Degenerate faces get 0.
    """
    _, area, normals = face_geometry(vertices, faces)
    faces = np.asarray(faces, np.int64)
    _, weld = np.unique(np.asarray(vertices, np.float64), axis=0, return_inverse=True)
    corner_vertex = weld.reshape(-1)[faces.reshape(-1)]              # (3F,) welded vertex of each corner
    corner_face = np.repeat(np.arange(len(faces)), 3)
    cos_limit = np.cos(np.radians(crease_deg))
    weighted = normals * area[:, None]
    out = np.zeros((len(corner_face), 3))
    order = np.argsort(corner_vertex, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(corner_vertex[order]) != 0])
    sizes = np.diff(np.r_[starts, len(order)])
    # each corner sums over the corners of its vertex group (pairs), for groups up to PAIRWISE_VALENCE
    small = np.repeat(sizes <= PAIRWISE_VALENCE, sizes)
    group_start = np.repeat(starts, sizes)[small]
    group_size = np.repeat(sizes, sizes)[small]
    mine = order[small]
    a = np.repeat(mine, group_size)
    offset = np.arange(len(a)) - np.repeat(np.cumsum(group_size) - group_size, group_size)
    b = order[np.repeat(group_start, group_size) + offset]
    fa, fb = corner_face[a], corner_face[b]
    close = np.einsum("ij,ij->i", normals[fa], normals[fb]) >= cos_limit
    for axis in range(3):
        out[:, axis] = np.bincount(a[close], weights=weighted[fb[close], axis], minlength=len(out))
    # hubs: the faces within the limit of the hub's mean normal
    for start, size in zip(starts[sizes > PAIRWISE_VALENCE], sizes[sizes > PAIRWISE_VALENCE]):
        group = order[start:start + size]
        mean = weighted[corner_face[group]].sum(axis=0)
        mean /= max(np.linalg.norm(mean), 1e-300)
        near = normals[corner_face[group]] @ mean >= cos_limit
        blended = weighted[corner_face[group[near]]].sum(axis=0)
        out[group] = np.where(near[:, None], blended, weighted[corner_face[group]])
    length = np.linalg.norm(out, axis=1, keepdims=True)
    out = np.where(length > 0, out / np.maximum(length, 1e-300), 0.0)
    return out.reshape(len(faces), 3, 3)
