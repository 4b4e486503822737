"""Stain patterns, measured: numbers that say whether a baked map was made by the rain.

Definitions (docs/patterns.md has the same with the sign conventions and caveats):

* :func:`correlation_lengths`: e-folding lengths (m) of a map's autocorrelation along height and
  along a vertical face; their ratio > 1 means vertical streaks.
* :func:`contrast`: (below - beside) / (below + beside) of mean map values, in [-1, 1];
  the denominator at least ``floor``;
  > 0 means the region below a protrusion is darker (dirtier) than beside it.
* :func:`washed_share`: 1 - sum(final) / sum(initial) of a deposit (kg) over sample points.
* :func:`edge_share`: share of a deposit within a distance of an edge, and the area share.
* :func:`r_squared`: R^2 of the least-squares line y ~ a + b x.

The metrics are pure numpy/scipy on arrays.  The readers at the bottom get those arrays from a
bake: :func:`read_baked` (geometry and UVs of the .glb, model coordinates; or
:func:`surface_of_model`, the same from an unwrapped Model), :func:`read_map` (a map PNG),
:func:`sample_surface` (random points by area) and :func:`vertical_face_grids` (regular grids on
the planar vertical faces).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

E_FOLD = float(np.exp(-1.0))


# ----------------------------------------------------------------------------------- metrics

def masked_autocovariance(values: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sums of products and pair counts of a masked 2D field at every lag (FFT, zero padded).

    values, mask: (H, W); the mean over the mask is subtracted first.  Returns (products, pairs),
    each (2H, 2W) indexed by lag (dy, dx) with negative lags wrapped (numpy FFT order):
    products[l] = sum_x m(x) m(x+l) f(x) f(x+l), pairs[l] = sum_x m(x) m(x+l).
    """
    m = mask.astype(np.float64)
    f = np.where(mask, values - values[mask].mean(), 0.0) if mask.any() else np.zeros_like(m)
    shape = (2 * m.shape[0], 2 * m.shape[1])
    F, M = np.fft.rfft2(f, shape), np.fft.rfft2(m, shape)
    products = np.fft.irfft2(F * np.conj(F), shape)
    pairs = np.fft.irfft2(M * np.conj(M), shape)
    return products, np.rint(pairs)


def e_folding_length(correlation: np.ndarray, spacing: float) -> tuple[float, bool]:
    """Lag (m) where a 1D correlation (lag 0, 1, 2, ... x ``spacing``) first falls to 1/e,
    linearly interpolated.  Returns (length, reached); if it never falls that far, the last lag
    and False (the length is then a lower bound)."""
    below = np.flatnonzero(correlation <= E_FOLD)
    if below.size == 0:
        return (len(correlation) - 1) * spacing, False
    i = int(below[0])
    if i == 0:
        return 0.0, True
    c0, c1 = correlation[i - 1], correlation[i]
    return (i - 1 + (c0 - E_FOLD) / (c0 - c1)) * spacing, True


@dataclass
class Correlation:
    """Correlation lengths (m) of a map on vertical faces; ``*_reached`` False marks a lower
    bound (the correlation stayed above 1/e over the lags measured)."""

    vertical: float
    horizontal: float
    vertical_reached: bool
    horizontal_reached: bool

    @property
    def ratio(self) -> float:
        """vertical / horizontal (> 1: vertical streaks); nan if the horizontal length is 0."""
        return self.vertical / self.horizontal if self.horizontal > 0 else float("nan")


def correlation_lengths(grids: list[tuple[np.ndarray, np.ndarray]], spacing: float,
                        min_overlap: float = 0.25) -> Correlation:
    """Correlation lengths of a map along height (axis 0) and along the face (axis 1).

    grids: [(values (H, W), mask (H, W) bool)], one per vertical face, rows going up, all at
    the same ``spacing`` (m).  Each face has its own mean subtracted; the faces are pooled as if
    laid side by side in one masked image: C(l) = sum products(l) / sum pairs(l), divided by its
    value at lag 0.  Lags where the pairs fall below ``min_overlap`` x the pairs at lag 0 are not
    used.  A field with no variance gives lengths of 0.
    """
    ny = max(v.shape[0] for v, _ in grids)
    nx = max(v.shape[1] for v, _ in grids)
    prod_v, pair_v, prod_h, pair_h = (np.zeros(n) for n in (ny, ny, nx, nx))
    for values, mask in grids:
        products, pairs = masked_autocovariance(values, mask)
        h, w = values.shape
        prod_v[:h] += products[:h, 0]
        pair_v[:h] += pairs[:h, 0]
        prod_h[:w] += products[0, :w]
        pair_h[:w] += pairs[0, :w]
    lengths = []
    for prod, pair in ((prod_v, pair_v), (prod_h, pair_h)):
        if pair[0] <= 0 or prod[0] <= 1e-12 * pair[0]:
            lengths.append((0.0, True))
            continue
        keep = pair >= min_overlap * pair[0]
        n = int(np.argmin(keep)) if not keep.all() else len(keep)   # first lag with too few pairs
        cov = prod[:n] / pair[:n]
        lengths.append(e_folding_length(cov / cov[0], spacing))
    (lv, rv), (lh, rh) = lengths
    return Correlation(lv, lh, rv, rh)


def contrast(values: np.ndarray, below: np.ndarray, beside: np.ndarray, floor: float = 0.0) -> float:
    """(mean below - mean beside) / max(mean below + mean beside, floor), in [-1, 1] for
    values >= 0.

    values: (N,) map values (dirt: 1 = full grime) at sample points; below, beside: (N,) bool
    regions; floor: the smallest denominator, so that two means too faint to see (an 8-bit map:
    2/255, one grey level each) give a contrast near 0, not +-1.  > 0: the region below is
    dirtier.  nan if a region is empty or the denominator is 0.
    """
    if not below.any() or not beside.any():
        return float("nan")
    a, b = float(values[below].mean()), float(values[beside].mean())
    return (a - b) / max(a + b, floor) if max(a + b, floor) > 0 else float("nan")


def washed_share(final: np.ndarray, initial: np.ndarray, where: np.ndarray) -> float:
    """1 - sum(final) / sum(initial) over ``where``: the share of the initial deposit the rain
    took away there (0: none, 1: all; < 0: more was left than was there).

    final, initial: (N,) deposits (kg per cell, or any common unit) at sample points; where:
    (N,) bool.  nan if there was nothing there to wash.
    """
    total = float(initial[where].sum())
    return 1.0 - float(final[where].sum()) / total if total > 0 else float("nan")


def edge_share(deposit: np.ndarray, distance: np.ndarray, where: np.ndarray,
               within: float) -> tuple[float, float]:
    """Share of a deposit near an edge: (deposit share, area share) of the points of ``where``
    whose ``distance`` (m) to the edge is < ``within`` (m).

    deposit, distance: (N,) at sample points spread uniformly by area, so the area share is the
    deposit share a uniform deposit would have; a deposit share above it means the deposit
    gathers at the edge.  (nan, nan) if ``where`` is empty; deposit share nan if it holds none.
    """
    if not where.any():
        return float("nan"), float("nan")
    near = where & (distance < within)
    area = near.sum() / where.sum()
    total = float(deposit[where].sum())
    return (float(deposit[near].sum()) / total if total > 0 else float("nan")), float(area)


def r_squared(y: np.ndarray, x: np.ndarray) -> float:
    """R^2 of the least-squares fit y ~ a + b x: 1 - SS_res / SS_tot = corr(x, y)^2.

    y, x: (N,).  0 when x is constant (it explains nothing), nan when y is constant.
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    sx, sy = x.std(), y.std()
    if sy == 0:
        return float("nan")
    if sx == 0:
        return 0.0
    r = float(np.mean((x - x.mean()) * (y - y.mean())) / (sx * sy))
    return r * r


# ----------------------------------------------------------------------------------- readers

@dataclass
class BakedSurface:
    """A baked model's triangles in model coordinates: vertices (V, 3) float64, faces (F, 3)
    int64, uv (V, 2) float64 (v = 0 at the image's bottom row)."""

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) corner positions."""
        return self.vertices[self.faces]

    def normals_areas(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit face normals (F, 3) and areas (F,) in m^2."""
        t = self.triangles
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        length = np.linalg.norm(n, axis=1)
        return n / np.maximum(length, 1e-30)[:, None], 0.5 * length


def read_baked(glb: Path) -> BakedSurface:
    """Every textured geometry of a baked .glb, with its node transform applied, as one surface.
    The parts must share one texture (a single-part model, or a bake with ``bake.atlas``)."""
    import trimesh

    scene = trimesh.load(str(glb), force="scene", process=False)
    verts, faces, uvs, base = [], [], [], 0
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geom = scene.geometry[name]
        uv = getattr(geom.visual, "uv", None)
        if uv is None or len(uv) != len(geom.vertices):
            raise ValueError(f"{glb}: geometry {name!r} has no UVs")
        v = np.c_[geom.vertices, np.ones(len(geom.vertices))] @ np.asarray(transform).T
        verts.append(v[:, :3])
        faces.append(np.asarray(geom.faces) + base)
        uvs.append(np.asarray(uv, dtype=np.float64))
        base += len(geom.vertices)
    return BakedSurface(np.concatenate(verts), np.concatenate(faces), np.concatenate(uvs))


def surface_of_model(model, parts=None) -> BakedSurface:
    """The UV-carrying parts of a :class:`stainbake.mesh.Model` (an unwrapped one, e.g. the
    ``unwrap`` stage's artifact) as one surface in model coordinates, as :func:`read_baked`
    reads the same parts from the baked .glb.  parts: indices of the parts to take (default
    all); the parts must share one texture."""
    verts, faces, uvs, base = [], [], [], 0
    for i in range(len(model.parts)) if parts is None else parts:
        part = model.parts[i]
        if part.uv is None or len(part.uv) != len(part.vertices):
            raise ValueError(f"part {part.name!r} has no UVs")
        verts.append(part.world_vertices())
        faces.append(np.asarray(part.faces, dtype=np.int64) + base)
        uvs.append(np.asarray(part.uv, dtype=np.float64))
        base += len(part.vertices)
    return BakedSurface(np.concatenate(verts), np.concatenate(faces), np.concatenate(uvs))


def read_map(png: Path) -> np.ndarray:
    """A baked grey map (16- or 8-bit) as (H, W) float64 in [0, 1] (row 0 at the top of the image)."""
    from stainbake.asset.images import read_data_map

    return read_data_map(png)


def map_at(surface: BakedSurface, image: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Bilinear map values (N,) at points given by triangle ``face`` (N,) and barycentric
    weights ``bary`` (N, 3)."""
    from scipy.ndimage import map_coordinates

    uv = np.einsum("nk,nkc->nc", bary, surface.uv[surface.faces[face]])
    h, w = image.shape
    rows = (1.0 - uv[:, 1]) * h - 0.5           # texel centres at half-integers
    cols = uv[:, 0] * w - 0.5
    return map_coordinates(image, [rows, cols], order=1, mode="nearest")


@dataclass
class Samples:
    """Random surface points, uniform by area: points (N, 3) model coordinates, normals (N, 3)
    unit face normals, face (N,) triangle index, bary (N, 3) barycentric weights."""

    points: np.ndarray
    normals: np.ndarray
    face: np.ndarray
    bary: np.ndarray


def sample_surface(surface: BakedSurface, count: int, seed: int = 7) -> Samples:
    """``count`` points spread uniformly by area over ``surface``."""
    rng = np.random.default_rng(seed)
    normals, areas = surface.normals_areas()
    face = rng.choice(len(areas), size=count, p=areas / areas.sum())
    from stainbake.mesh import uniform_barycentric

    bary = uniform_barycentric(rng.random(count), rng.random(count))
    points = np.einsum("nk,nkc->nc", bary, surface.triangles[face])
    return Samples(points, normals[face], face, bary)


def open_to_sky(surface: BakedSurface, points: np.ndarray, normals: np.ndarray,
                up: np.ndarray, offset: float = 1e-4) -> np.ndarray:
    """(N,) bool: a ray from each point (lifted ``offset`` m along its normal) straight up along
    ``up`` hits no triangle: vertical rain reaches it directly."""
    import trimesh

    mesh = trimesh.Trimesh(surface.vertices, surface.faces, process=False)
    origins = points + offset * normals
    hit = mesh.ray.intersects_any(origins, np.broadcast_to(up, points.shape))
    return ~np.asarray(hit, dtype=bool)


@dataclass
class FaceGrid:
    """A regular grid on one planar vertical face: rows go up.  face (H, W) triangle index
    (-1 off the face), bary (H, W, 3), origin (3,) model point of cell (0, 0), up, along (3,)
    unit axes of the rows and columns, normal (3,), spacing (m)."""

    face: np.ndarray
    bary: np.ndarray
    origin: np.ndarray
    up: np.ndarray
    along: np.ndarray
    normal: np.ndarray
    spacing: float

    @property
    def mask(self) -> np.ndarray:
        return self.face >= 0

    def values(self, surface: BakedSurface, image: np.ndarray) -> np.ndarray:
        """(H, W) map values on the grid, 0 off the face."""
        out = np.zeros(self.face.shape)
        m = self.mask
        out[m] = map_at(surface, image, self.face[m], self.bary[m])
        return out


def vertical_face_grids(surface: BakedSurface, up, spacing: float, min_area: float = 0.01,
                        facing=None, tolerance: float = 0.02) -> list[FaceGrid]:
    """Grids of ``spacing`` (m) on every planar vertical face of at least ``min_area`` m^2.

    A face is the set of triangles with the same normal (within ``tolerance``) in the same plane
    whose normal is horizontal (|n . up| < tolerance); ``facing``: keep only faces whose normal
    is within ``tolerance`` of this direction.  Grid points take the triangle containing them.
    """
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    normals, areas = surface.normals_areas()
    tri = surface.triangles
    vertical = np.abs(normals @ up) < tolerance
    if facing is not None:
        facing = np.asarray(facing, np.float64) / np.linalg.norm(facing)
        vertical &= normals @ facing > 1.0 - tolerance
    scale = float(np.ptp(surface.vertices, axis=0).max())
    key = np.c_[np.round(normals / tolerance), np.round(np.einsum("fc,fc->f", normals, tri[:, 0]) / (1e-3 * scale))]
    grids = []
    for k in np.unique(key[vertical], axis=0):
        ids = np.flatnonzero(vertical & (key == k).all(axis=1))
        if areas[ids].sum() < min_area:
            continue
        n = normals[ids].mean(axis=0)
        n /= np.linalg.norm(n)
        along = np.cross(up, n)
        corners = tri[ids]                                       # (T, 3, 3)
        h, s = corners @ up, corners @ along                     # (T, 3) each
        hs = np.arange(h.min() + 0.5 * spacing, h.max(), spacing)
        ss = np.arange(s.min() + 0.5 * spacing, s.max(), spacing)
        gh, gs = np.meshgrid(hs, ss, indexing="ij")
        face, bary = _locate(np.c_[gs.ravel(), gh.ravel()], np.stack([s, h], axis=-1))
        origin = n * float(np.mean(corners @ n)) + hs[0] * up + ss[0] * along
        grids.append(FaceGrid(np.where(face >= 0, ids[np.maximum(face, 0)], -1).reshape(gh.shape),
                              bary.reshape(gh.shape + (3,)), origin, up, along, n, spacing))
    return grids


def _locate(points: np.ndarray, triangles: np.ndarray, chunk: int = 2_000_000) -> tuple[np.ndarray, np.ndarray]:
    """The first 2D triangle (T, 3, 2) containing each point (P, 2): (index (P,) or -1,
    barycentric weights (P, 3))."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = b - a, c - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = np.abs(det) > 1e-20
    face = np.full(len(points), -1)
    bary = np.zeros((len(points), 3))
    step = max(1, chunk // max(len(triangles), 1))
    for start in range(0, len(points), step):
        p = points[start:start + step, None, :] - a[None]                # (p, T, 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = (p[..., 0] * e2[:, 1] - p[..., 1] * e2[:, 0]) / det
            v = (e1[:, 0] * p[..., 1] - e1[:, 1] * p[..., 0]) / det
        inside = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
        found = inside.any(axis=1)
        first = np.argmax(inside, axis=1)
        rows = np.arange(len(p))
        idx = start + np.flatnonzero(found)
        face[idx] = first[found]
        uu, vv = u[rows, first][found], v[rows, first][found]
        bary[idx] = np.c_[1.0 - uu - vv, uu, vv]
    return face, bary
