"""Surface drops: water that runs on the triangle mesh as drops (issue 19, fine streaks).

SPH at 10 mm spacing cannot draw a 2 mm streak; a drop that moves on the faces of the mesh,
with no neighbour search, can, and millions of them fit a GPU.  This module builds the mesh
tables (:class:`DropMesh`), holds the model's constants (:class:`DropParams`), seeds drops and
runs the step loop on a Warp device (:class:`DropSim`, :func:`run_drops`).  The kernels are in
:mod:`stainbake.kernels.drops` (its docstring gives the drop state, its units and the water
ledger).

The model (per drop of mass m, volume V = m / rho, contact width w = 2 (3 V / (2 pi))^(1/3), a
hemispherical cap; k = k_w / 2500 with k_w the SPH adhesion coefficient, 2500 N/m^3 in our scenes):

- retention (contact-angle hysteresis, Furmidge): F_r = c_r gamma w, c_r = hysteresis k
  (lowered to wet_retention c_r on a face holding its residual film): a drop moves only when
  the tangential gravity m |g_t| exceeds F_r, which then opposes the motion;
- drag: linear, F_d = c_d mu w v (viscous dissipation in the contact-line wedge, de Gennes
  1985: c_d ~ 3 ln(L / a) / theta, a few hundred), so tau = m / (c_d mu w) and the steady speed
  on an incline is v* = (|g_t| - F_r / m) tau (:func:`steady_speed`);
- detachment: adhesion holds up to F_a = c_a gamma w, c_a = adhesion k; the drop leaves the
  surface when the pull off it, m max(0, g . n), exceeds F_a (undersides), or when crossing a
  convex edge of bend angle beta > edge_angle, m (|v|^2 beta / w + max(0, g . n')) does (the
  turn over a radius ~ w / beta, plus the pull off the next face); always at an open boundary.
  Airborne drops fall ballistically and land where their path meets the mesh;
- wetted paths: a moving drop leaves a residual film of thickness h_f on the area it sweeps
  (and takes up film above that), per face; a wetted face holds drops less (wet_retention) and
  pulls drops straddling wet and dry ground toward the wet side (trail_pull), so later drops
  follow earlier paths; drops on the same face that touch merge (one resident per face elected
  with an atomic, no neighbour search).

Scaling c_r and c_a linearly with k_w is our modelling choice (high k_w: water clings and
spreads, more retention and adhesion; low k_w: it beads and rolls off); at k_w = 2500 the
defaults give a critical volume of ~14 uL on a vertical wall and ~39 uL under a ceiling.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import warp as wp

from stainbake.kernels import drops as K

#: k_w (N/m^3) at which the coefficients take their nominal values (the scenes' default).
KW_NOMINAL = 2500.0
STATUS_NAMES = {0: "attached", 1: "airborne", 2: "lost", 3: "spent"}


@dataclass(frozen=True)
class DropParams:
    """Constants of the drop model (SI).  See the module docstring for the formulas."""

    gravity: tuple = (0.0, 0.0, -9.81)   # m/s^2 (the simulation frame is z up)
    gamma: float = 0.072                 # surface tension of water, N/m
    rho: float = 1000.0                  # water density, kg/m^3
    mu: float = 1.0e-3                   # dynamic viscosity, Pa s
    k_w: float = 2500.0                  # SPH adhesion coefficient, N/m^3: scales c_r and c_a
    hysteresis: float = 0.5              # c_r at k_w = 2500: cos(theta_r) - cos(theta_a), -
    adhesion: float = 1.0                # c_a at k_w = 2500, -
    drag: float = 300.0                  # contact-line drag coefficient c_d, -
    wet_retention: float = 0.3           # retention on a wetted face / on a dry one, -
    trail_pull: float = 1.0              # strength of the pull toward wetter faces (0: off), -
    film_thickness: float = 2.0e-6       # residual film h_f, m (0: no film, no path memory)
    evaporation: float = 0.0             # kg / (m^2 s) of contact area (pi w^2 / 4)
    edge_angle: float = 30.0             # convex edges sharper than this pin contact lines and can throw drops off, deg
    advancing_angle: float = 90.0        # advancing contact angle theta_a, deg (with hysteresis 0.5:
                                         # receding theta_r = 60 deg, cos theta_r - cos theta_a = 0.5)
    edge_pinning: bool = True            # Gibbs pinning of contact lines at convex edges (sharper than edge_angle)
    overhang_drips: bool = True          # level corners under an overhang shed their water at
                                         # drip points drip_spacing apart (Rayleigh-Taylor)
    corner_capture: float = 1.0          # concave corners hold drops with corner_capture c_a gamma w (0: off), -
    corner_angle: float = 30.0           # concave edges sharper than this are corners, deg
    corner_resistance: float = 50.0      # viscous resistance per length of water flowing along a
                                         # corner, in units of mu v (Ransohoff & Radke 1988: ~10-100
                                         # for a 90 deg corner, by its meniscus), -
    detach: bool = True                  # False: adhesion always holds (open boundaries still shed)
    air_drag: float = 0.0                # linear air drag of airborne drops, 1/s
    wander: float = 0.0                  # random tangential acceleration of moving drops
                                         # (stick-slip on surface heterogeneity), m/s^1.5
    merge: bool = True                   # touching drops on one face merge
    max_crossings: int = 8               # edges a drop may cross in one step
    eps: float = 1.0e-5                  # stand-off of a detaching drop from the surface, m
    min_mass: float = 1.0e-9             # lighter drops dry into the film, kg (1 uL = 1e-6 kg)
    footprint_distance: float = 0.0      # m: a drop's footprint (dirt, sink) is done once it has
                                         # advanced this far (net: jitter in place does not count),
                                         # standing for the steps since (0: each step)
    footprint_gather: int = 8            # steps: every this many, a drop whose footprint would be
                                         # due before the next such step does it then (slow drops'
                                         # footprints on the same steps, never further apart; 1: off)
    box_pad: float = 0.1                 # airborne drops are lost this far outside the mesh's box, m
    dt: float = 1.0e-3                   # step, s
    seed: int = 0                        # random streams (wander)

    @property
    def c_r(self) -> float:
        """Retention coefficient on a dry face: hysteresis k_w / 2500."""
        return self.hysteresis * self.k_w / KW_NOMINAL

    @property
    def max_width(self) -> float:
        """The widest contact of a drop, 2 l_c (l_c = sqrt(gamma / (rho g)), the capillary length,
        2.7 mm for water): a larger drop is flattened and drawn out by gravity and runs as a
        rivulet about that wide (sliding drops elongate instead of widening, Podgorski, Flesselles
        & Limat 2001), m."""
        g = float(np.linalg.norm(self.gravity))
        return 2.0 * math.sqrt(self.gamma / (self.rho * max(g, 1e-30)))

    @property
    def drip_spacing(self) -> float:
        """The drip spacing of water hanging under an overhang, the fastest-growing wavelength of
        the Rayleigh-Taylor instability of a hanging film, 2 pi sqrt(2) l_c (24.1 mm for water;
        Fermigier, Limat, Wesfreid, Boudinet & Quilliet 1992), m."""
        return 2.0 * math.pi * math.sqrt(2.0) * 0.5 * self.max_width

    @property
    def c_a(self) -> float:
        """Adhesion coefficient: adhesion k_w / 2500."""
        return self.adhesion * self.k_w / KW_NOMINAL

    def physics(self) -> K.Physics:
        """The device struct."""
        p = K.Physics()
        p.gravity = wp.vec3(*self.gravity)
        p.gamma, p.rho, p.mu = self.gamma, self.rho, self.mu
        p.c_r, p.c_a, p.c_d = self.c_r, self.c_a, self.drag
        p.wet_retention = self.wet_retention
        p.pull = self.trail_pull * self.c_r * (1.0 - self.wet_retention)
        p.corner = self.corner_capture * self.c_a
        p.corner_angle = math.radians(self.corner_angle)
        g = float(np.linalg.norm(self.gravity))
        p.corner_section = (1.0 - math.pi / 4.0) * self.gamma / (self.rho * max(g, 1e-30))
        p.max_width = self.max_width
        p.corner_resistance = self.corner_resistance
        p.film_thickness = self.film_thickness
        p.evaporation = self.evaporation
        p.edge_angle = math.radians(self.edge_angle)
        p.pinning = (self.k_w / KW_NOMINAL) if self.edge_pinning else 0.0
        p.advancing = math.radians(self.advancing_angle)
        p.cos_advancing = math.cos(p.advancing)
        p.detach = int(self.detach)
        p.air_drag = self.air_drag
        p.wander = self.wander
        p.max_crossings = int(self.max_crossings)
        p.eps, p.min_mass = self.eps, self.min_mass
        p.footprint_distance = self.footprint_distance
        return p


# --- closed forms (the tests' references) -----------------------------------------------------

def contact_width(mass, rho: float = 1000.0, max_width: float = np.inf):
    """w = 2 (3 V / (2 pi))^(1/3) of a hemispherical cap of V = mass / rho, at most max_width (m)."""
    return np.minimum(2.0 * np.cbrt(3.0 * np.asarray(mass, float) / (2.0 * np.pi * rho)), max_width)


def steady_speed(params: DropParams, mass: float, slope_deg: float) -> float:
    """Steady speed (m/s) on a dry plane at slope_deg from horizontal: (g sin a - F_r / m) tau,
    tau = m / (c_d mu w); 0 for a pinned drop."""
    g = float(np.linalg.norm(params.gravity))
    w = float(contact_width(mass, params.rho, params.max_width))
    drive = g * math.sin(math.radians(slope_deg)) - params.c_r * params.gamma * w / mass
    return max(drive, 0.0) * mass / (params.drag * params.mu * w)


def pinning_mass(params: DropParams, slope_deg: float) -> float:
    """The largest drop (kg) that stays put on a dry plane at slope_deg: m g sin a = c_r gamma w(m)."""
    g = float(np.linalg.norm(params.gravity)) * math.sin(math.radians(slope_deg))
    c = params.c_r * params.gamma * 2.0 * (3.0 / (2.0 * math.pi * params.rho)) ** (1 / 3)
    return (c / g) ** 1.5


def edge_pinning_force(params: DropParams, phi_deg: float, w: float) -> float:
    """Gibbs pinning's extra hold at a convex edge turning by phi_deg (N) for contact width w (m):
    k gamma w (cos theta_a - cos(min(theta_a + phi, pi))), k = k_w / 2500 (0 when off, and at
    an edge no sharper than ``edge_angle``: a facet of a curved surface, not an edge)."""
    if not params.edge_pinning or phi_deg <= params.edge_angle:
        return 0.0
    a = math.radians(params.advancing_angle)
    turned = min(a + math.radians(phi_deg), math.pi)
    return params.k_w / KW_NOMINAL * params.gamma * w * (math.cos(a) - math.cos(turned))


def edge_pinned_mass(params: DropParams, phi_deg: float, drive: float | None = None) -> float:
    """The largest drop (kg) a convex edge of turning angle phi_deg holds on a dry face when
    gravity pulls it straight over the edge with ``drive`` m/s^2 (default |g|: down a vertical
    face): m drive = c_r gamma w(m) + pinning (Gibbs: k gamma w (cos theta_r - cos(theta_a + phi)),
    theta_a + phi at most pi), w(m) the hemispherical cap's contact width, at most 2 l_c."""
    g = float(np.linalg.norm(params.gravity)) if drive is None else float(drive)
    lo, hi = 1e-12, 1e-2
    for _ in range(200):                      # bisection: hold / m falls as m grows
        mid = math.sqrt(lo * hi)
        w = float(contact_width(mid, params.rho, params.max_width))
        hold = params.c_r * params.gamma * w + edge_pinning_force(params, phi_deg, w)
        lo, hi = (mid, hi) if hold >= mid * g else (lo, mid)
    return lo


def hanging_mass(params: DropParams) -> float:
    """The largest drop (kg) a horizontal underside holds: m g = c_a gamma w(m)."""
    g = float(np.linalg.norm(params.gravity))
    c = params.c_a * params.gamma * 2.0 * (3.0 / (2.0 * math.pi * params.rho)) ** (1 / 3)
    return (c / g) ** 1.5


# --- the mesh ---------------------------------------------------------------------------------

def _spread_bits(q: np.ndarray) -> np.ndarray:
    """The low 10 bits of each int64 in ``q`` spread to every third bit (bit b -> bit 3 b)."""
    q = q & 0x3FF
    q = (q | (q << 16)) & 0x030000FF
    q = (q | (q << 8)) & 0x0300F00F
    q = (q | (q << 4)) & 0x030C30C3
    return (q | (q << 2)) & 0x09249249


def spatial_order(points: np.ndarray) -> np.ndarray:
    """A permutation of ``points`` (N, 3) m along a Morton (Z-order) curve over their bounding
    box, 1024 cells an axis: seeded in this order, neighbouring threads step neighbouring drops,
    whose faces and films share cache lines (the drop step is bound by those gathers: on an H100,
    4 M drops on the bunny step 1.65x faster than in random order).  Stable for equal codes."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, np.int64)
    lo, extent = p.min(axis=0), max(float(np.ptp(p, axis=0).max()), 1e-30)
    q = np.clip(((p - lo) / extent * 1024).astype(np.int64), 0, 1023)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << 1) | (_spread_bits(q[:, 2]) << 2)
    return np.argsort(code, kind="stable")


def refine(vertices: np.ndarray, faces: np.ndarray, max_edge: float, max_rounds: int = 40):
    """Split triangles until no edge is longer than ``max_edge`` (m), conformingly: an edge that
    is too long is split at its midpoint in both faces that share it, and each face is split by
    how many of its edges were (3: into four; 2: into three; 1: in two, from the midpoint to the
    opposite corner).  Orientation is kept.  (V', 3), (F', 3)."""
    v = [np.asarray(vertices, np.float64)]
    f = np.asarray(faces, np.int64)
    count = len(v[0])
    for _ in range(max_rounds):
        points = np.concatenate(v) if len(v) > 1 else v[0]
        v = [points]
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        ends = np.stack([np.c_[a, b], np.c_[b, c], np.c_[c, a]], axis=1)       # (F, 3, 2) edge k: k -> k+1
        length = np.linalg.norm(points[ends[..., 1]] - points[ends[..., 0]], axis=2)
        long = length > max_edge
        if not long.any():
            break
        key = np.sort(ends[long], axis=1)
        unique, inverse = np.unique(key, axis=0, return_inverse=True)
        mids = 0.5 * (points[unique[:, 0]] + points[unique[:, 1]])
        mid = np.full(f.shape, -1, np.int64)
        mid[long] = count + inverse.reshape(-1)
        v.append(mids)
        count += len(mids)
        out = [f[~long.any(axis=1)]]
        n_long = long.sum(axis=1)
        # one edge split: corner opposite it to its midpoint
        for k in range(3):
            sel = (n_long == 1) & long[:, k]
            p0, p1, p2 = f[sel, k], f[sel, (k + 1) % 3], f[sel, (k + 2) % 3]
            m = mid[sel, k]
            out += [np.c_[p0, m, p2], np.c_[m, p1, p2]]
        # two edges split (edge k kept): a corner triangle and a quad cut along its shorter diagonal
        for k in range(3):
            sel = (n_long == 2) & ~long[:, k]
            p0, p1, p2 = f[sel, k], f[sel, (k + 1) % 3], f[sel, (k + 2) % 3]
            m12, m20 = mid[sel, (k + 1) % 3], mid[sel, (k + 2) % 3]
            out.append(np.c_[m20, m12, p2])
            pts = np.concatenate(v)
            short = (np.linalg.norm(pts[p0] - pts[m12], axis=1) <= np.linalg.norm(pts[p1] - pts[m20], axis=1))
            out += [np.where(short[:, None], np.c_[p0, p1, m12], np.c_[p0, p1, m20]),
                    np.where(short[:, None], np.c_[p0, m12, m20], np.c_[p1, m12, m20])]
        # all three: four
        sel = n_long == 3
        p0, p1, p2 = f[sel, 0], f[sel, 1], f[sel, 2]
        m01, m12, m20 = mid[sel, 0], mid[sel, 1], mid[sel, 2]
        out += [np.c_[p0, m01, m20], np.c_[m01, p1, m12], np.c_[m20, m12, p2], np.c_[m01, m12, m20]]
        f = np.concatenate(out)
    return np.concatenate(v) if len(v) > 1 else v[0], f


class DropMesh:
    """A triangle mesh and the tables drops need: face normals, edge adjacency, edge frames.

    vertices (V, 3) float, m; faces (F, 3) int, wound counter-clockwise about the outward normal
    (consistently: drops use the normal's side).  Exactly equal vertices are welded first
    (``weld``) so that faces of an unindexed (STL-like) mesh share edges; face indices are kept.
    Edge k of a face runs from its vertex k to vertex k+1.  Arrays (numpy):

    - ``normals`` (F, 3), ``areas`` (F,) m^2, ``centroids`` (F, 3) m, ``plane`` (F,) n . x, m;
    - ``edge_normals`` (F, 3, 3): row k, the in-plane unit normal of edge k pointing into the face;
      ``edge_offsets`` (F, 3): its offset (a point p is inside iff all edge_normals p >= offsets);
    - ``neighbours`` (F, 3): the face across edge k, -1 on a boundary, a non-manifold edge (shared
      by more than two faces) or next to a degenerate face; ``neighbour_edges`` (F, 3): that face's
      index of the shared edge;
    - ``bend`` (F, 3) rad: the angle between the normals across edge k, > 0 where the surface
      turns away (convex), < 0 concave;
    - ``lower``, ``upper`` (3,): bounding box, m.
    """

    def __init__(self, vertices, faces, weld: bool = True, max_edge: float = 0.0):
        v = np.asarray(vertices, np.float64).reshape(-1, 3)
        f = np.asarray(faces, np.int64).reshape(-1, 3)
        if len(f) == 0:
            raise ValueError("DropMesh needs at least one face")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError("face indices out of range")
        if weld:
            v, inverse = np.unique(v, axis=0, return_inverse=True)
            f = inverse.reshape(-1)[f]
        if max_edge > 0:
            v, f = refine(v, f, max_edge)
        self.vertices, self.faces = v, f
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        cross = np.cross(b - a, c - a)
        double_area = np.linalg.norm(cross, axis=1)
        scale = max(float(np.ptp(v, axis=0).max()), 1e-12)
        degenerate = double_area <= 1e-12 * scale * scale
        self.degenerate = int(degenerate.sum())
        self.normals = np.where(degenerate[:, None], [0.0, 0.0, 1.0],
                                cross / np.maximum(double_area, 1e-300)[:, None])
        self.areas = 0.5 * double_area
        self.centroids = (a + b + c) / 3.0
        self.plane = np.einsum("ij,ij->i", self.normals, a)
        corners = np.stack([a, b, c], axis=1)                      # (F, 3, 3)
        edges = np.roll(corners, -1, axis=1) - corners              # edge k: corner k -> k+1
        inward = np.cross(self.normals[:, None, :], edges)
        inward /= np.maximum(np.linalg.norm(inward, axis=2, keepdims=True), 1e-300)
        self.edge_normals = inward
        self.edge_offsets = np.einsum("fkj,fkj->fk", inward, corners)
        self.perimeters = np.linalg.norm(edges, axis=2).sum(axis=1)
        self._adjacency(f, degenerate)
        self._bends()
        self.lower, self.upper = v.min(axis=0), v.max(axis=0)
        self._device: dict = {}

    @classmethod
    def from_trimesh(cls, mesh, weld: bool = True) -> "DropMesh":
        return cls(mesh.vertices, mesh.faces, weld)

    def _adjacency(self, f: np.ndarray, degenerate: np.ndarray) -> None:
        """Neighbour across each edge from the sorted list of undirected edges."""
        n_faces = len(f)
        start = f.reshape(-1)
        end = np.roll(f, -1, axis=1).reshape(-1)
        lo, hi = np.minimum(start, end), np.maximum(start, end)
        key = lo * (int(f.max()) + 1) + hi
        order = np.argsort(key, kind="stable")
        sorted_key = key[order]
        _, first, count = np.unique(sorted_key, return_index=True, return_counts=True)
        pairs = first[count == 2]
        h1, h2 = order[pairs], order[pairs + 1]                     # half-edges face*3 + edge
        keep = ~(degenerate[h1 // 3] | degenerate[h2 // 3])
        h1, h2 = h1[keep], h2[keep]
        nb = np.full(3 * n_faces, -1, np.int64)
        nb_edge = np.full(3 * n_faces, -1, np.int64)
        nb[h1], nb[h2] = h2 // 3, h1 // 3
        nb_edge[h1], nb_edge[h2] = h2 % 3, h1 % 3
        self.neighbours = nb.reshape(-1, 3)
        self.neighbour_edges = nb_edge.reshape(-1, 3)
        #: shared edges run the same way in both faces: the winding is inconsistent there
        self.inconsistent_edges = int((start[h1] == start[h2]).sum())
        self.nonmanifold_edges = int((count > 2).sum())
        self.boundary_edges = int((self.neighbours < 0).sum())

    def _bends(self) -> None:
        nb = self.neighbours
        ok = nb >= 0
        g = np.where(ok, nb, 0)
        cos = np.clip(np.einsum("fj,fkj->fk", self.normals, self.normals[g]), -1.0, 1.0)
        angle = np.arccos(cos)
        mid = 0.5 * (self.vertices[self.faces] + self.vertices[np.roll(self.faces, -1, axis=1)])
        # convex where the neighbour's centroid lies below this face's plane
        below = np.einsum("fj,fkj->fk", self.normals, self.centroids[g] - mid) < 0.0
        self.bend = np.where(ok, np.where(below, angle, -angle), 0.0)

    def corner_runs(self, angle: float, down=(0.0, 0.0, -1.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Level corner lines: chains of concave edges (bend < -angle, rad) within ``angle`` of
        level (``down``: gravity's direction) that go on straight (within 30 deg) from one to the
        next at their shared vertex.  For each half-edge k of each face (F, 3): the length (m) of
        its line beyond its vertex k (``back``) and beyond its vertex k+1 (``ahead``), to the
        line's end where the water can leave it, 1e3 (never reached) at an end where the corner
        goes on *up* (a valley's bottom: the line's water stays); 0 for edges that are not level
        corners; and the index of its line (``chain``, -1 for edges that are not level corners).
        A line's end drains where the corner goes on down from it (a sloping corner takes the
        water on) or stops (a gutter's end: the surface falls away)."""
        f = self.faces
        back, ahead = np.zeros(f.shape), np.zeros(f.shape)
        chain = np.full(f.shape, -1, np.int64)
        down = np.asarray(down, np.float64) / np.linalg.norm(down)
        direction = self.vertices[np.roll(f, -1, axis=1)] - self.vertices[f]
        direction /= np.maximum(np.linalg.norm(direction, axis=2, keepdims=True), 1e-300)
        concave_all = (self.neighbours >= 0) & (self.bend < -angle)
        level = np.abs(direction @ down) < math.sin(angle)
        concave = concave_all & level
        if not concave.any():
            return back, ahead, chain
        # where a sloping corner goes on from a vertex: down (the water goes on) or up
        goes_down, goes_up = set(), set()
        for fi_, ki_ in zip(*np.nonzero(concave_all & ~level)):
            p, q = int(f[fi_, ki_]), int(f[fi_, (ki_ + 1) % 3])
            lower = float((self.vertices[q] - self.vertices[p]) @ down) > 0      # q is below p
            (goes_down if lower else goes_up).add(p)
            (goes_up if lower else goes_down).add(q)
        fi, ki = np.nonzero(concave)
        a, b = f[fi, ki], f[fi, (ki + 1) % 3]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        edges, inverse = np.unique(np.c_[lo, hi], axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        length = np.linalg.norm(self.vertices[edges[:, 1]] - self.vertices[edges[:, 0]], axis=1)
        # at every vertex, pair the edges that go on straight through it (most opposite first)
        link = {}                                     # (edge, vertex) -> the edge it goes on to
        at: dict[int, list[int]] = {}
        for e, (p, q) in enumerate(edges):
            at.setdefault(int(p), []).append(e)
            at.setdefault(int(q), []).append(e)
        for vtx, es in at.items():
            if len(es) < 2:
                continue
            dirs = []
            for e in es:
                other = edges[e, 1] if edges[e, 0] == vtx else edges[e, 0]
                d = self.vertices[other] - self.vertices[vtx]
                dirs.append(d / max(np.linalg.norm(d), 1e-300))
            dirs = np.asarray(dirs)
            cos = dirs @ dirs.T
            pairs = sorted((cos[i, j], i, j) for i in range(len(es)) for j in range(i + 1, len(es))
                           if cos[i, j] < -math.cos(math.radians(30.0)))
            used = set()
            for _, i, j in pairs:
                if i not in used and j not in used:
                    used |= {i, j}
                    link[(es[i], vtx)] = es[j]
                    link[(es[j], vtx)] = es[i]

        def beyond(e: int, vtx: int) -> float:
            total, seen = 0.0, {e}
            while (e, vtx) in link:
                e = link[(e, vtx)]
                if e in seen:                         # a closed ring of corners: no end
                    return 1.0e3
                seen.add(e)
                total += float(length[e])
                vtx = int(edges[e, 1] if edges[e, 0] == vtx else edges[e, 0])
            if vtx in goes_up and vtx not in goes_down:
                return 1.0e3                          # the corner rises on: the water stays
            return total

        # the lines: edges joined by their links (union-find)
        parent = np.arange(len(edges))

        def root(e: int) -> int:
            while parent[e] != e:
                parent[e] = parent[parent[e]]
                e = parent[e]
            return int(e)

        for (e, _), e2 in link.items():
            parent[root(e)] = root(e2)
        line = np.unique([root(e) for e in range(len(edges))], return_inverse=True)[1].reshape(-1)
        for row, e in enumerate(inverse):
            back[fi[row], ki[row]] = beyond(int(e), int(a[row]))
            ahead[fi[row], ki[row]] = beyond(int(e), int(b[row]))
            chain[fi[row], ki[row]] = line[e]
        self._corner_lines = dict(edges=edges, link=link, line=line, fi=fi, ki=ki, a=a, b=b, length=length,
                                  inverse=inverse, down=down, angle=angle)
        return back, ahead, chain

    def overhang_cells(self, spacing: float, first_slot: int = 0):
        """The drip cells of the level corner lines under an overhang (call :meth:`corner_runs`
        first).  A line is under an overhang where, along most of its length, one of its two
        faces is an underside (its normal more than ``corner_angle`` below level) and the other
        goes on down from it (a wall below: its in-plane normal into the face points more than
        ``corner_angle`` below level).  Such a line of length l is cut into n = max(1, round(l /
        spacing)) equal cells of l / n; the water of a cell gathers into one bead at its middle
        (the Rayleigh-Taylor drip spacing of a hanging film, docs/physics.md 5.5).  For each
        half-edge k of each face (F, 3): the positions (m) of its vertices k and k+1 along its
        line (``s0``, ``s1``), its line's cell length (``cell``, 0 where the line is not under an
        overhang, or is a closed ring) and the merge slot of its line's first cell (``slot``,
        ``first_slot`` + a running index, -1 where none); and the number of cells in all."""
        f = self.faces
        s0, s1, cell = np.zeros(f.shape), np.zeros(f.shape), np.zeros(f.shape)
        slot = np.full(f.shape, -1, np.int64)
        info = getattr(self, "_corner_lines", None)
        if info is None or spacing <= 0:
            return s0, s1, cell, slot, 0
        edges, link, line, length = info["edges"], info["link"], info["line"], info["length"]
        fi, ki, a, b, inverse, down = info["fi"], info["ki"], info["a"], info["b"], info["inverse"], info["down"]
        level = math.sin(info["angle"])
        # which edges are under an overhang: one face an underside, the other a wall going down
        g = self.neighbours[fi, ki]
        n1, n2 = self.normals[fi], self.normals[g]
        in1 = self.edge_normals[fi, ki]
        in2 = self.edge_normals[g, self.neighbour_edges[fi, ki]]
        over = ((n1 @ down > level) & (in2 @ down > level)) | ((n2 @ down > level) & (in1 @ down > level))
        edge_over = np.zeros(len(edges), bool)
        edge_over[inverse[over]] = True
        # positions along each line, walked from one of its ends
        pos = {}
        total = 0
        cells = {}
        for ln in np.unique(line):
            members = np.flatnonzero(line == ln)
            ends = [(int(e), int(v)) for e in members for v in edges[e] if (int(e), int(v)) not in link]
            if not ends:
                continue                                  # a closed ring: no ends, no cells
            e, v = ends[0]
            run, seen = 0.0, set()
            while e not in seen:
                seen.add(e)
                other = int(edges[e, 1] if edges[e, 0] == v else edges[e, 0])
                pos[(e, v)], pos[(e, other)] = run, run + float(length[e])
                run += float(length[e])
                if (e, other) not in link:
                    break
                e, v = link[(e, other)], other
            if length[members][edge_over[members]].sum() < 0.5 * length[members].sum():
                continue
            count = max(1, int(round(run / spacing)))
            cells[ln] = (run / count, first_slot + total)
            total += count
        for row, e in enumerate(inverse):
            ln = line[e]
            if ln in cells and (int(e), int(a[row])) in pos:
                s0[fi[row], ki[row]] = pos[(int(e), int(a[row]))]
                s1[fi[row], ki[row]] = pos[(int(e), int(b[row]))]
                cell[fi[row], ki[row]], slot[fi[row], ki[row]] = cells[ln]
        return s0, s1, cell, slot, total

    # --- device side ---

    def surface(self, device) -> tuple[K.Surface, wp.Mesh]:
        """The Surface struct (film arrays left unset) and its wp.Mesh on ``device`` (cached)."""
        key = str(wp.get_device(device))
        if key not in self._device:
            s = K.Surface()
            points = wp.array(self.vertices.astype(np.float32), dtype=wp.vec3, device=device)
            mesh = wp.Mesh(points=points, indices=wp.array(self.faces.astype(np.int32).reshape(-1),
                                                           dtype=int, device=device))
            s.mesh = mesh.id
            s.vertices = points
            s.faces = wp.array(self.faces.astype(np.int32), dtype=wp.vec3i, device=device)
            s.normal = wp.array(self.normals.astype(np.float32), dtype=wp.vec3, device=device)
            s.plane = wp.array(self.plane.astype(np.float32), dtype=float, device=device)
            s.edge_normal = wp.array(self.edge_normals.astype(np.float32), dtype=wp.mat33, device=device)
            s.edge_offset = wp.array(self.edge_offsets.astype(np.float32), dtype=wp.vec3, device=device)
            s.neighbour = wp.array(self.neighbours.astype(np.int32), dtype=wp.vec3i, device=device)
            s.neighbour_edge = wp.array(self.neighbour_edges.astype(np.int32), dtype=wp.vec3i, device=device)
            s.bend = wp.array(self.bend.astype(np.float32), dtype=wp.vec3, device=device)
            self._device[key] = (s, mesh)
        return self._device[key]

    def locate(self, points, device="cpu", max_dist: float = 1.0e3) -> tuple[np.ndarray, np.ndarray]:
        """The closest face (-1 beyond max_dist, m) and closest point of the mesh to each point:
        (N,) int, (N, 3) float."""
        _, mesh = self.surface(device)
        p = wp.array(np.asarray(points, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)
        face = wp.empty(len(p), dtype=int, device=device)
        closest = wp.empty(len(p), dtype=wp.vec3, device=device)
        wp.launch(K.closest_faces, dim=len(p), inputs=[mesh.id, p, max_dist], outputs=[face, closest], device=device)
        return face.numpy(), closest.numpy()

    def settle(self, faces, points, device="cpu") -> np.ndarray:
        """Each point moved to the closest point of its face (on the plane, inside): (N, 3)."""
        s, _ = self.surface(device)
        p = wp.array(np.asarray(points, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)
        f = wp.array(np.asarray(faces, np.int32).reshape(-1), dtype=int, device=device)
        out = wp.empty(len(p), dtype=wp.vec3, device=device)
        wp.launch(K.settle_points, dim=len(p), inputs=[s.vertices, s.faces, f, p], outputs=[out], device=device)
        return out.numpy().astype(np.float64)


# --- the simulation ---------------------------------------------------------------------------

@dataclass
class DropState:
    """Drops on the host: face (N,) int, position (N, 3) m, velocity (N, 3) m/s, mass (N,) kg,
    status (N,) int (0 attached, 1 airborne, 2 lost, 3 spent)."""

    face: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    mass: np.ndarray
    status: np.ndarray

    def count(self, status: int) -> int:
        return int((self.status == status).sum())


@dataclass
class DropResult:
    """What :func:`run_drops` returns.  faces: per-face statistics (F,) — ``film`` kg,
    ``detached`` kg, ``landed`` kg, and the default sink's ``wet_time`` s and ``water`` kg;
    trajectory: (K, N, 3) positions and (K, N) status every ``record_every`` steps (or None)."""

    state: DropState
    faces: dict
    ledger: dict
    counters: dict
    trajectory: np.ndarray | None = None
    trajectory_status: np.ndarray | None = None
    params: dict = field(default_factory=dict)


#: The drops' arrays of footprint work not done yet (DropParams.footprint_distance).
PENDING = {"pending_dt": float, "pending_move": wp.vec3, "pending_lay": float, "pending_pick": float}


class DropSim:
    """Drops on a :class:`DropMesh` on one Warp device.

    ``sink``: a wp.func (see :func:`stainbake.kernels.drops.make_drop_kernels`) and its state
    struct ``sink_state``; by default :func:`~stainbake.kernels.drops.face_water_sink` with a
    :class:`~stainbake.kernels.drops.FaceWater` of its own.  Seed with :meth:`seed` (any time),
    step with :meth:`run`; the film (the wetted-path memory) and the statistics persist across
    runs.  The step loop launches kernels only (no host reads).  ``lanes``: threads each drop's
    footprint work (dirt exchange, sink) is shared among, by default GPU_LANES on a GPU, 1 on the
    CPU; the results do not depend on it beyond float summation order."""

    def __init__(self, mesh: DropMesh, params: DropParams | None = None, device="cpu", sink=None,
                 sink_state=None, dirt=None, lanes: int | None = None):
        self.mesh = mesh
        self.params = params or DropParams()
        self.device = wp.get_device(device)
        self.lanes = int(lanes) if lanes else (K.GPU_LANES if self.device.is_cuda else 1)
        self.kernels = K.make_drop_kernels(sink)
        if sink is not None and sink_state is None:
            raise ValueError("a custom sink needs its sink_state")
        n_faces = len(mesh.faces)
        base, self._wp_mesh = mesh.surface(self.device)
        s = K.Surface()
        for name in ("mesh", "vertices", "faces", "normal", "plane", "edge_normal", "edge_offset",
                     "neighbour", "neighbour_edge", "bend"):
            setattr(s, name, getattr(base, name))
        p = self.params
        s.film_cap = wp.array((p.rho * p.film_thickness * mesh.areas).astype(np.float32), dtype=float,
                              device=self.device)
        s.film = wp.zeros(n_faces, dtype=wp.float64, device=self.device)
        back, ahead, chain = mesh.corner_runs(math.radians(p.corner_angle), p.gravity)
        s.corner_back = wp.array(back.astype(np.float32), dtype=wp.vec3, device=self.device)
        s.corner_ahead = wp.array(ahead.astype(np.float32), dtype=wp.vec3, device=self.device)
        s.corner_chain = wp.array(chain.astype(np.int32), dtype=wp.vec3i, device=self.device)
        lines = int(chain.max()) + 1 if chain.size else 0
        s0, s1, cell, slot0, cells = mesh.overhang_cells(p.drip_spacing if p.overhang_drips else 0.0,
                                                        n_faces + lines)
        s.corner_s0 = wp.array(s0.astype(np.float32), dtype=wp.vec3, device=self.device)
        s.corner_s1 = wp.array(s1.astype(np.float32), dtype=wp.vec3, device=self.device)
        s.corner_cell = wp.array(cell.astype(np.float32), dtype=wp.vec3, device=self.device)
        s.corner_slot = wp.array(slot0.astype(np.int32), dtype=wp.vec3i, device=self.device)
        self.drip_cells = cells
        s.lower = wp.vec3(*(mesh.lower - p.box_pad))
        s.upper = wp.vec3(*(mesh.upper + p.box_pad))
        self.surface = s
        self.phys = p.physics()
        led = K.Ledger()
        led.book = wp.zeros(K.BOOK_SIZE, dtype=wp.float64, device=self.device)
        led.counters = wp.zeros(K.COUNT_SIZE, dtype=int, device=self.device)
        led.detached = wp.zeros(n_faces, dtype=wp.float64, device=self.device)
        led.landed = wp.zeros(n_faces, dtype=wp.float64, device=self.device)
        self.ledger_arrays = led
        self._default_sink = sink is None
        if sink_state is None:
            sink_state = K.FaceWater()
            sink_state.wet_time = wp.zeros(n_faces, dtype=float, device=self.device)
            sink_state.water = wp.zeros(n_faces, dtype=wp.float64, device=self.device)
            chord = np.pi * mesh.areas / np.maximum(mesh.perimeters, 1e-300)
            sink_state.inv_chord = wp.array(np.where(chord > 0, 1.0 / np.maximum(chord, 1e-300), 0.0)
                                            .astype(np.float32), dtype=float, device=self.device)
        self.sink_state = sink_state
        self.dirt = dirt if dirt is not None else no_dirt(self.device)
        self.dirt_initial = float(self.dirt.ground.numpy().sum()) if self.dirt.on else 0.0
        self.resident = wp.full(n_faces + lines + cells, -1, dtype=int, device=self.device)
        self.seeded = 0.0            # kg (float64 sum of the float32 masses)
        self.steps_done = 0
        self._allocate(0)

    def _allocate(self, n: int) -> None:
        d = K.Drops()
        dev = self.device
        d.face = wp.zeros(n, dtype=int, device=dev)
        d.x = wp.zeros(n, dtype=wp.vec3, device=dev)
        d.v = wp.zeros(n, dtype=wp.vec3, device=dev)
        d.mass = wp.zeros(n, dtype=float, device=dev)
        d.status = wp.zeros(n, dtype=int, device=dev)
        d.rng = wp.zeros(n, dtype=wp.uint32, device=dev)
        d.wet = wp.zeros(n, dtype=float, device=dev)
        d.load = wp.zeros(n, dtype=wp.float64, device=dev)
        d.span = wp.zeros(n, dtype=float, device=dev)
        d.slot = wp.zeros(n, dtype=int, device=dev)
        d.drain = wp.zeros(n, dtype=wp.vec3, device=dev)
        d.spread = wp.zeros(n, dtype=float, device=dev)
        d.lead = wp.zeros(n, dtype=float, device=dev)
        for name, dtype in PENDING.items():
            setattr(d, name, wp.zeros(n, dtype=dtype, device=dev))
        self.drops = d
        f = K.Footprint()
        f.lanes = self.lanes
        for name, dtype in [("on", int), ("x", wp.vec3), ("n", wp.vec3), ("v", wp.vec3), ("face", int),
                            ("mass", float), ("dt", float), ("speed", float), ("width", float), ("weight", float),
                            ("lay", float), ("pick", float), ("covered", float), ("laid", wp.float64),
                            ("picked", wp.float64)]:
            setattr(f, name, wp.zeros(n, dtype=dtype, device=dev))
        self.footprint = f
        self.gain_l = wp.zeros(n, dtype=wp.float64, device=dev)
        self.gain_m = wp.zeros(n, dtype=wp.float64, device=dev)
        self.gain_p = wp.zeros(n, dtype=wp.vec3, device=dev)
        self._launches = None

    def add_film(self, film) -> None:
        """Put water on the faces (film (F,) kg, e.g. what the SPH stage left); it counts as seeded."""
        film = np.asarray(film, np.float64).reshape(-1)
        if film.shape != (len(self.mesh.faces),) or (film < 0).any():
            raise ValueError("film: one non-negative mass (kg) per face")
        self.surface.film.assign(wp.array(self.surface.film.numpy() + film, dtype=wp.float64, device=self.device))
        self.seeded += float(film.sum())

    @property
    def n(self) -> int:
        return self.drops.x.shape[0]

    def seed(self, positions, masses, faces=None, velocities=None, spread=0.0) -> np.ndarray:
        """Add drops, attached: positions (N, 3) m (moved onto their faces), masses (N,) or one
        value, kg; faces (N,) int (default: the closest face); velocities (N, 3) m/s (made
        tangent; default 0); spread (N,) or one value, m: the width the water each stands for
        runs over (a sampled drop standing for many: its share of the surface; the sink and
        the dirt see max(contact width, spread) until it merges or a corner takes it).  Returns
        the new drops' indices, in the order given (many drops step faster given in
        :func:`spatial_order`)."""
        positions = np.asarray(positions, np.float64).reshape(-1, 3)
        count = len(positions)
        masses = np.broadcast_to(np.asarray(masses, np.float32), (count,)).copy()
        if (masses <= 0).any() or not np.isfinite(masses).all():
            raise ValueError("drop masses must be positive and finite")
        if faces is None:
            faces, _ = self.mesh.locate(positions, self.device)
            if (faces < 0).any():
                raise ValueError("some seed points are too far from the mesh")
        faces = np.asarray(faces, np.int64).reshape(-1)
        pos = self.mesh.settle(faces, positions, self.device)
        vel = np.zeros((count, 3)) if velocities is None else np.asarray(velocities, np.float64).reshape(-1, 3)
        n = self.mesh.normals[faces]
        vel = vel - np.einsum("ij,ij->i", vel, n)[:, None] * n
        old = self.state() if self.n else None
        old_rng = self.drops.rng.numpy() if self.n else None
        old_wet = self.drops.wet.numpy() if self.n else None
        old_load = self.drops.load.numpy() if self.n else None
        old_slot = self.drops.slot.numpy() if self.n else None
        old_spread = self.drops.spread.numpy() if self.n else None
        old_lead = self.drops.lead.numpy() if self.n else None
        old_pending = {name: getattr(self.drops, name).numpy() for name in PENDING} if self.n else {}
        first = self.n
        self._allocate(first + count)
        d = self.drops

        def put(array, new, old_values, dtype):
            values = new if old_values is None else np.concatenate([old_values, new])
            array.assign(wp.array(np.ascontiguousarray(values), dtype=dtype, device=self.device))

        put(d.face, faces.astype(np.int32), None if old is None else old.face, int)
        put(d.slot, faces.astype(np.int32), None if old is None else old_slot, int)
        put(d.x, pos.astype(np.float32), None if old is None else old.position, wp.vec3)
        put(d.v, vel.astype(np.float32), None if old is None else old.velocity, wp.vec3)
        put(d.mass, masses, None if old is None else old.mass, float)
        put(d.status, np.zeros(count, np.int32), None if old is None else old.status, int)
        cap = self.surface.film_cap.numpy()[faces]
        wet = np.clip(self.surface.film.numpy()[faces] / np.maximum(cap, 1e-30), 0.0, 1.0) * (cap > 0)
        put(d.wet, wet.astype(np.float32), None if old_wet is None else old_wet, float)
        put(d.load, np.zeros(count), None if old_load is None else old_load, wp.float64)
        spread = np.broadcast_to(np.asarray(spread, np.float32), (count,)).copy()
        put(d.spread, spread, None if old_spread is None else old_spread, float)
        put(d.lead, spread, None if old_lead is None else old_lead, float)
        for name, dtype in PENDING.items():
            zeros = np.zeros((count, 3) if dtype is wp.vec3 else count, np.float32)
            put(getattr(d, name), zeros, old_pending.get(name), dtype)
        if old is not None:
            d.rng.assign(wp.array(np.concatenate([old_rng, np.zeros(count, np.uint32)]),
                                  dtype=wp.uint32, device=self.device))
        wp.launch(K.init_rng, dim=count, inputs=[d.rng, int(self.params.seed), first], device=self.device)
        self.seeded += float(masses.astype(np.float64).sum())
        return np.arange(first, first + count)

    def _record_launches(self, dt: float, gather: int = 0) -> list:
        """The kernels of one step, recorded once (replayed without re-packing arguments);
        ``gather`` > 0: a step on which footprints due within that many steps are done
        (DropParams.footprint_gather)."""
        dev, n, d, led = self.device, self.n, self.drops, self.ledger_arrays
        foot = self.footprint
        launches = [wp.launch(self.kernels["step"], dim=n,
                              inputs=[self.surface, self.phys, d, led, float(dt), self.dirt, foot, int(gather)],
                              device=dev, record_cmd=True)]
        lanes = (n, foot.lanes)
        if self.dirt.on:                     # each drop's footprint shared among foot.lanes threads
            launches += [wp.launch(kernel, dim=dims, inputs=[self.dirt, d, foot], device=dev, record_cmd=True)
                         for kernel, dims in ((K.dirt_cover, lanes), (K.dirt_exchange, lanes), (K.dirt_settle, n))]
        launches.append(wp.launch(self.kernels["footprint"], dim=lanes,
                                  inputs=[foot, self.sink_state], device=dev, record_cmd=True))
        if self.params.merge:
            launches += [
                wp.launch(K.claim_faces, dim=n, inputs=[d, self.resident], device=dev, record_cmd=True),
                wp.launch(K.merge_into_residents, dim=n,
                          inputs=[self.phys, d, self.resident, self.gain_m, self.gain_p, led, self.gain_l],
                          device=dev, record_cmd=True),
                wp.launch(K.apply_merges, dim=n, inputs=[d, self.resident, self.gain_m, self.gain_p, led, self.gain_l],
                          device=dev, record_cmd=True)]
        return launches

    def run(self, steps: int, dt: float | None = None, record_every: int = 0):
        """Advance ``steps`` steps of dt (s; default params.dt).  With record_every > 0, returns
        positions (K, N, 3) and status (K, N) before the first step and every record_every steps
        (recorded on the device; read back once at the end); else None."""
        dt = float(self.params.dt if dt is None else dt)
        if self.n == 0 or steps <= 0:
            return None
        every = max(int(self.params.footprint_gather), 1)
        if self._launches is None or self._launches[0] != dt:
            self._launches = (dt, self._record_launches(dt, every if every > 1 else 0), self._record_launches(dt, 0))
        rows = 1 + steps // record_every if record_every > 0 else 0
        if rows:
            hist_x = wp.zeros((rows, self.n), dtype=wp.vec3, device=self.device)
            hist_s = wp.zeros((rows, self.n), dtype=int, device=self.device)
            wp.launch(K.record, dim=self.n, inputs=[self.drops, 0, hist_x, hist_s], device=self.device)
        for k in range(1, steps + 1):
            for launch in self._launches[1 if (self.steps_done + k) % every == 0 else 2]:
                launch.launch()
            if rows and k % record_every == 0:
                wp.launch(K.record, dim=self.n, inputs=[self.drops, k // record_every, hist_x, hist_s],
                          device=self.device)
        self.steps_done += steps
        if rows:
            return hist_x.numpy(), hist_s.numpy()
        return None

    # --- read-back ---

    def state(self) -> DropState:
        d = self.drops
        return DropState(d.face.numpy().astype(np.int64), d.x.numpy().astype(np.float64),
                         d.v.numpy().astype(np.float64), d.mass.numpy(), d.status.numpy())

    def ledger(self) -> dict:
        """Water ledger (kg): seeded = attached + airborne + film + lost + evaporated + roundoff
        + residual; ``relative`` = |residual| / seeded."""
        st = self.state()
        book = self.ledger_arrays.book.numpy()
        mass = st.mass.astype(np.float64)
        out = {"seeded": self.seeded,
               "attached": float(mass[st.status == 0].sum()),
               "airborne": float(mass[st.status == 1].sum()),
               "film": float(self.surface.film.numpy().sum()),
               "lost": float(book[K.BOOK_LOST]),
               "evaporated": float(book[K.BOOK_EVAPORATED]),
               "roundoff": float(book[K.BOOK_ROUNDOFF])}
        out["residual"] = out["seeded"] - sum(out[k] for k in ("attached", "airborne", "film", "lost",
                                                                "evaporated", "roundoff"))
        out["relative"] = abs(out["residual"]) / max(out["seeded"], 1e-300)
        return out

    def dirt_ledger(self) -> dict:
        """Dirt ledger (kg): initial ground = ground + carried (attached and airborne drops) +
        lost + residual; ``picked`` and ``laid`` are the gross exchanges; ``relative`` =
        |residual| / initial."""
        if not self.dirt.on:
            return {"initial": 0.0, "ground": 0.0, "carried": 0.0, "lost": 0.0, "picked": 0.0, "laid": 0.0,
                    "residual": 0.0, "relative": 0.0}
        st = self.state()
        load = self.drops.load.numpy()
        book = self.dirt.book.numpy()
        out = {"initial": self.dirt_initial, "ground": float(self.dirt.ground.numpy().sum()),
               "carried": float(load[(st.status == 0) | (st.status == 1)].sum()),
               "lost": float(book[K.DIRT_LOST]), "picked": float(book[K.DIRT_PICKED]),
               "laid": float(book[K.DIRT_LAID])}
        out["residual"] = out["initial"] - out["ground"] - out["carried"] - out["lost"]
        out["relative"] = abs(out["residual"]) / max(out["initial"], 1e-300)
        return out

    def counters(self) -> dict:
        return dict(zip(K.COUNT_NAMES, (int(c) for c in self.ledger_arrays.counters.numpy())))

    def face_stats(self) -> dict:
        """Per-face arrays (F,): film, detached, landed (kg) and, with the default sink,
        wet_time (s) and water (kg)."""
        out = {"film": self.surface.film.numpy(), "detached": self.ledger_arrays.detached.numpy(),
               "landed": self.ledger_arrays.landed.numpy()}
        if self._default_sink:
            out["wet_time"] = self.sink_state.wet_time.numpy()
            out["water"] = self.sink_state.water.numpy()
        return out


def make_dirt(store, ground, pickup: float, device) -> K.Dirt:
    """The ground the drops wash: a :class:`stainbake.fine.FineStore` ``store`` and its dirt per
    entry ``ground`` (K,) kg; ``pickup`` (1/s) the rate at which a drop takes up the dirt under
    it, per contact area and per area of dirt (already multiplied by the water the drop stands
    for, see :mod:`stainbake.effects.rivulets`)."""
    d = K.Dirt()
    d.on = 1
    d.grid = store.to_warp(device)
    d.ground = wp.array(np.asarray(ground, np.float64), dtype=wp.float64, device=device)
    d.pickup = float(pickup)
    d.book = wp.zeros(K.DIRT_BOOK_SIZE, dtype=wp.float64, device=device)
    return d


def no_dirt(device) -> K.Dirt:
    """A :class:`~stainbake.kernels.drops.Dirt` that is off (drops carry nothing)."""
    from stainbake.fine import empty_grid

    d = K.Dirt()
    d.on = 0
    d.grid = empty_grid(str(device))
    d.ground = wp.zeros(1, dtype=wp.float64, device=device)
    d.pickup = 0.0
    d.book = wp.zeros(K.DIRT_BOOK_SIZE, dtype=wp.float64, device=device)
    return d


def run_drops(mesh: DropMesh, positions, masses, faces=None, params: DropParams | None = None,
              steps: int = 1000, dt: float | None = None, device="cpu", record_every: int = 0,
              velocities=None, sink=None, sink_state=None) -> DropResult:
    """Seed drops (positions (N, 3) m on or near the mesh, masses (N,) kg, optional faces (N,))
    and run ``steps`` steps of dt (s) on ``device``; the drops' state, per-face statistics,
    ledger and counters (see :class:`DropResult`)."""
    sim = DropSim(mesh, params, device, sink, sink_state)
    sim.seed(positions, masses, faces, velocities)
    recorded = sim.run(steps, dt, record_every)
    traj, traj_status = recorded if recorded is not None else (None, None)
    return DropResult(sim.state(), sim.face_stats(), sim.ledger(), sim.counters(), traj, traj_status,
                      asdict(sim.params))
