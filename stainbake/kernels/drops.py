"""Surface-drop kernels: water drops that run on a triangle mesh (issue 19, fine streaks).

One thread per drop, no neighbour search.  A drop lives on one face at a time; when a step takes
it over an edge it moves to the face across (the mesh's adjacency), so it can neither enter a
closed mesh nor leave a hole-free surface.  :func:`make_drop_kernels` builds the step kernels
around a caller's ``sink`` (a ``wp.func`` called for every attached drop each step), the way
:func:`stainbake.kernels.sph.make_kernels` composes the effects' hooks.  Orchestration (mesh
tables, seeding, the step loop, ledgers): :mod:`stainbake.drops`.

Units SI (m, s, kg, N).  Drop state (one entry per drop, :class:`Drops`):

- ``face`` (int): the face it is on (airborne: the face it left or last touched);
- ``x`` (vec3, m): attached: a point of that face (on its plane, inside the triangle);
  airborne: a point in the air outside the surface;
- ``v`` (vec3, m/s): attached: tangent to the face (``v . n = 0``); airborne: any;
- ``mass`` (float, kg): water it holds (0 once spent);
- ``status`` (int): ATTACHED, AIRBORNE, LOST (left the bounding box; keeps its mass for
  inspection, booked as lost) or SPENT (merged into another drop or dried into the film; mass 0);
- ``rng`` (uint32): its random stream (the ``wander`` noise);
- ``wet`` (float, 0..1): the wetness of its face when it arrived there (what earlier drops left;
  its own deposit on the face it is on does not count, so a drop never follows itself).

Water ledger (float64 kg): seeded = sum(mass of attached + airborne drops) + sum(film) +
book[BOOK_LOST] + book[BOOK_EVAPORATED] + book[BOOK_ROUNDOFF].  Every transfer books the exact
float64 difference of the float32 masses, so the ledger closes to float64 round-off; the float32
round-off of a merge or a film pick-up goes to BOOK_ROUNDOFF.
"""

import functools
import itertools

import warp as wp

from stainbake.kernels.fine import COLUMN, FineGrid, column_or_near, layer_total, layer_weight

# drop status
ATTACHED = wp.constant(0)
AIRBORNE = wp.constant(1)
LOST = wp.constant(2)
SPENT = wp.constant(3)

# slots of the float64 book (kg)
BOOK_LOST = wp.constant(0)          # airborne drops that left the bounding box (or went non-finite)
BOOK_EVAPORATED = wp.constant(1)
BOOK_ROUNDOFF = wp.constant(2)      # float32 round-off of merges and film pick-ups (signed)
BOOK_SIZE = 3

# event counters
COUNT_DETACH_UNDERSIDE = wp.constant(0)   # gravity pulled it off the face
COUNT_DETACH_EDGE = wp.constant(1)        # thrown off a sharp convex edge
COUNT_DETACH_BOUNDARY = wp.constant(2)    # ran over an open boundary edge
COUNT_LANDED = wp.constant(3)
COUNT_LANDED_BACK = wp.constant(4)        # landings on the back of a face (open sheets)
COUNT_LOST = wp.constant(5)
COUNT_MERGED = wp.constant(6)
COUNT_DRIED = wp.constant(7)
COUNT_CROSSINGS = wp.constant(8)          # edges crossed
COUNT_STUCK = wp.constant(9)              # steps that used up max_crossings (motion cut short)
COUNT_NONFINITE = wp.constant(10)
COUNT_CORNER_TURN = wp.constant(11)       # held by a corner's other face where one face fell away
COUNT_PINNED = wp.constant(12)            # drop-steps held at a convex edge (Gibbs pinning)
COUNT_SIZE = 13
COUNT_NAMES = ("detach_underside", "detach_edge", "detach_boundary", "landed", "landed_back", "lost",
               "merged", "dried", "crossings", "stuck", "nonfinite", "corner_turns", "pinned")


# --- structs ----------------------------------------------------------------------------------

@wp.struct
class Surface:
    """The mesh, per face (F faces).  Edge k of a face runs from its vertex k to vertex k+1."""

    mesh: wp.uint64                             # wp.Mesh id (landing ray casts)
    vertices: wp.array(dtype=wp.vec3)           # (V,) m
    faces: wp.array(dtype=wp.vec3i)             # (F,) vertex indices, counter-clockwise about n
    normal: wp.array(dtype=wp.vec3)             # (F,) unit outward normal
    plane: wp.array(dtype=float)                # (F,) n . x on the face, m
    edge_normal: wp.array(dtype=wp.mat33)       # (F,) row k: in-plane unit normal of edge k, inward
    edge_offset: wp.array(dtype=wp.vec3)        # (F,) component k: edge_normal[k] . vertex k, m
    neighbour: wp.array(dtype=wp.vec3i)         # (F,) face across edge k, -1 on a boundary
    neighbour_edge: wp.array(dtype=wp.vec3i)    # (F,) that face's index of the shared edge
    bend: wp.array(dtype=wp.vec3)               # (F,) angle between the normals across edge k, rad:
                                                #      > 0 convex, < 0 concave
    film_cap: wp.array(dtype=float)             # (F,) kg: residual film of one face, rho h_f area
    film: wp.array(dtype=wp.float64)            # (F,) kg: water left on the face
    corner_back: wp.array(dtype=wp.vec3)        # (F,) component k: length of edge k's corner line
                                                #      beyond its vertex k, m (0: not a corner)
    corner_ahead: wp.array(dtype=wp.vec3)       # (F,) ... beyond its vertex k+1, m
    corner_chain: wp.array(dtype=wp.vec3i)      # (F,) component k: edge k's corner line, -1 if none
    corner_s0: wp.array(dtype=wp.vec3)          # (F,) component k: position of vertex k along its line
                                                #      (lines under an overhang), m
    corner_s1: wp.array(dtype=wp.vec3)          # (F,) ... of vertex k+1, m
    corner_cell: wp.array(dtype=wp.vec3)        # (F,) drip cell length of edge k's line, m (0: none)
    corner_slot: wp.array(dtype=wp.vec3i)       # (F,) merge slot of the line's first drip cell (-1)
    lower: wp.vec3                              # bounding box for airborne drops, m
    upper: wp.vec3


@wp.struct
class Physics:
    """Constants of the drop model (see :class:`stainbake.drops.DropParams` for their meaning)."""

    gravity: wp.vec3        # m/s^2
    gamma: float            # surface tension, N/m
    rho: float              # water density, kg/m^3
    mu: float               # dynamic viscosity, Pa s
    c_r: float              # retention coefficient on a dry face (k_w applied), -
    c_a: float              # adhesion (hold-on) coefficient (k_w applied), -
    c_d: float              # contact-line drag coefficient, -
    wet_retention: float    # retention on a fully wetted face / on a dry one, -
    pull: float             # trail pull coefficient, trail_pull c_r (1 - wet_retention), -
    corner: float           # concave-corner capture coefficient, corner_capture c_a, -
    corner_angle: float     # concave edges sharper than this capture drops, rad
    corner_section: float   # cross-section of the water filling a corner, (1 - pi/4) l_c^2, m^2
    max_width: float        # widest contact of a drop (a rivulet beyond), 2 l_c, m
    corner_resistance: float  # resistance per length to flow along a corner, in mu v, -
    film_thickness: float   # residual film thickness h_f, m
    evaporation: float      # kg / (m^2 s) of contact area
    edge_angle: float       # convex edges sharper than this can throw drops off, rad
    pinning: float          # Gibbs pinning at convex edges: k_w / 2500 (0: off), -
    advancing: float        # advancing contact angle theta_a, rad
    cos_advancing: float    # cos(theta_a), -
    detach: int             # 0: adhesion always holds (detachment off, except open boundaries)
    air_drag: float         # linear air drag of airborne drops, 1/s
    wander: float           # random tangential acceleration of moving drops, m/s^1.5
    max_crossings: int      # edges one drop may cross in one step
    eps: float              # stand-off of a detaching drop from the surface, m
    min_mass: float         # lighter drops dry into the film, kg
    footprint_distance: float  # m: a drop's footprint (dirt, sink) is done once it has advanced this far (0: each step)


@wp.struct
class Drops:
    """Per-drop state (N drops); see the module docstring."""

    face: wp.array(dtype=int)
    x: wp.array(dtype=wp.vec3)
    v: wp.array(dtype=wp.vec3)
    mass: wp.array(dtype=float)
    status: wp.array(dtype=int)
    rng: wp.array(dtype=wp.uint32)
    wet: wp.array(dtype=float)
    load: wp.array(dtype=wp.float64)     # kg of dirt carried (0 without a Dirt ground)
    span: wp.array(dtype=float)          # m: length along a level corner it fills (0 elsewhere)
    slot: wp.array(dtype=int)            # where it merges: its face, or F + its level corner line
    drain: wp.array(dtype=wp.vec3)       # the way a filament drains along its corner (0: not drawn)
    spread: wp.array(dtype=float)        # m: width over which the real water it stands for runs
                                         # (its sampling share; 0 once it merged or a corner took it)
    lead: wp.array(dtype=float)          # m: of the first ``spread`` of its way, what it has still to run
    # what its footprint has not done yet (Physics.footprint_distance > 0): s moving, m advanced
    # (the sum of its steps' displacements: a drop jittering in place advances nothing), share of
    # its load to lay, m^2 s of contact to pick up over
    pending_dt: wp.array(dtype=float)
    pending_move: wp.array(dtype=wp.vec3)
    pending_lay: wp.array(dtype=float)
    pending_pick: wp.array(dtype=float)


#: Threads a drop's footprint work is shared among each step on a GPU (its dirt exchange and
#: its sink run across up to 8 x DIRT_POINTS points, the sink's up to ALONG times that, each
#: point a chain of dependent lookups in the fine store: one thread a drop walking them all
#: leaves the card waiting on memory behind the slowest drop; on an H100, 16 lanes still left
#: the bunny's drop-step at ~1.6 ms, all of it in these kernels).  On the CPU, which runs
#: threads one after another, one lane (more would only repeat each drop's set-up).
GPU_LANES = 64

#: Footprint.on bits: what the footprint kernels do for a drop this step.
FOOT_DIRT = wp.constant(1)
FOOT_SINK = wp.constant(2)


@wp.struct
class Footprint:
    """What a drop's step leaves for the footprint kernels (N drops): where and how it touches
    the ground this step, and the sums its ``lanes`` threads gather."""

    lanes: int                           # threads per drop (the footprint kernels' 2nd dim)
    on: wp.array(dtype=int)              # FOOT_DIRT | FOOT_SINK bits (0: nothing this step)
    x: wp.array(dtype=wp.vec3)           # m: its centre after the step
    n: wp.array(dtype=wp.vec3)           # its face's normal
    v: wp.array(dtype=wp.vec3)           # m/s: its velocity (the footprint lies across it)
    face: wp.array(dtype=int)
    mass: wp.array(dtype=float)          # kg after the step
    dt: wp.array(dtype=float)            # s: the time the sink's footprint stands for
    speed: wp.array(dtype=float)         # m/s
    width: wp.array(dtype=float)         # m: the width its water runs over
    weight: wp.array(dtype=float)        # share of the water it stands for gathered under it (0..1)
    lay: wp.array(dtype=float)           # share of its load it lays down (0..1)
    pick: wp.array(dtype=float)          # m^2 s: contact area x dt it picks up over (0: none)
    covered: wp.array(dtype=float)       # m^2: its footprint's weighted ground area (gathered)
    laid: wp.array(dtype=wp.float64)     # kg laid this step (gathered)
    picked: wp.array(dtype=wp.float64)   # kg picked up this step (gathered)


@wp.struct
class Ledger:
    """Books and counters of a run."""

    book: wp.array(dtype=wp.float64)        # (BOOK_SIZE,) kg
    counters: wp.array(dtype=int)           # (COUNT_SIZE,)
    detached: wp.array(dtype=wp.float64)    # (F,) kg of water that left the surface from the face
    landed: wp.array(dtype=wp.float64)      # (F,) kg of water that landed on the face


# slots of the dirt book (float64 kg)
DIRT_LOST = wp.constant(0)          # carried off by drops that left the bounding box
DIRT_PICKED = wp.constant(1)        # taken from the ground (gross)
DIRT_LAID = wp.constant(2)          # laid back on the ground (gross)
DIRT_BOOK_SIZE = 3


@wp.struct
class Dirt:
    """The ground the drops wash: dirt per fine-store entry (:mod:`stainbake.kernels.fine`).
    ``on`` 0: no dirt (the arrays are placeholders)."""

    on: int
    grid: FineGrid
    ground: wp.array(dtype=wp.float64)  # (K,) kg of dirt per entry
    pickup: float                       # 1/s: a wetted texel's dirt is taken up at pickup x its dirt per area
    book: wp.array(dtype=wp.float64)    # (DIRT_BOOK_SIZE,) kg


@wp.struct
class FaceWater:
    """State of the default sink :func:`face_water_sink`."""

    wet_time: wp.array(dtype=float)         # (F,) s: drop residence time (sum over drops)
    water: wp.array(dtype=wp.float64)       # (F,) kg: water passed over the face
    inv_chord: wp.array(dtype=float)        # (F,) 1/m: perimeter / (pi area), the mean chord's inverse


@wp.func
def face_water_sink(x: wp.vec3, n: wp.vec3, face: int, mass: float, speed: float, width: float,
                    dt: float, weight: float, state: FaceWater, lane: int, lanes: int):
    """Default sink: per face, drop residence time (s; equals the wet time while the face holds at
    most one drop) and water passed, sum of m |v| dt / mean chord (kg: a drop crossing the face
    adds about its mass; the drop's own water: ``weight``, the share of a sampled drop's
    water gathered under it, is not applied).  On lane 0 only."""
    if lane != 0:
        return
    wp.atomic_add(state.wet_time, face, dt)
    wp.atomic_add(state.water, face, wp.float64(mass * speed * dt * state.inv_chord[face]))


# --- functions --------------------------------------------------------------------------------

@wp.func
def contact_width(mass: float, phys: Physics) -> float:
    """Contact width of a hemispherical cap of the drop's volume V = m / rho, w = 2 (3 V / (2 pi))^(1/3),
    at most max_width (a drop larger than the capillary length runs as a rivulet that long,
    not wider), m."""
    return wp.min(2.0 * wp.pow(3.0 * mass / (2.0 * wp.pi * phys.rho), 1.0 / 3.0), phys.max_width)


@wp.func
def wetness(surf: Surface, f: int) -> float:
    """Film on face f over its residual film, clamped to [0, 1] (0 when the film model is off)."""
    cap = surf.film_cap[f]
    if cap <= 0.0:
        return 0.0
    return wp.clamp(float(surf.film[f]) / cap, 0.0, 1.0)


@wp.func
def closest_on_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> wp.vec3:
    """Closest point to p of triangle abc (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return a + (d1 / (d1 - d3)) * ab
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return a + (d2 / (d2 - d6)) * ac
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        return b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b)
    denom = 1.0 / (va + vb + vc)
    return a + (vb * denom) * ab + (vc * denom) * ac


@wp.func
def settle_on_face(surf: Surface, f: int, p: wp.vec3) -> wp.vec3:
    """The point of face f closest to p (on its plane, inside the triangle)."""
    t = surf.faces[f]
    return closest_on_triangle(p, surf.vertices[t[0]], surf.vertices[t[1]], surf.vertices[t[2]])


@wp.func
def unfold(u: wp.vec3, edge: wp.vec3, out1: wp.vec3, in2: wp.vec3) -> wp.vec3:
    """A vector tangent to face 1 carried over the shared edge onto face 2 (rotated about the
    edge by the bend angle; its length is kept): edge, the edge's unit direction; out1, face 1's
    in-plane normal out through the edge; in2, face 2's in-plane normal into face 2."""
    return wp.dot(u, edge) * edge + wp.dot(u, out1) * in2


@wp.func
def trail_accel(surf: Surface, phys: Physics, f: int, x: wp.vec3, heading: wp.vec3, s: float, w: float,
                m: float) -> wp.vec3:
    """Pull toward wetter ground (m/s^2).  Where the drop (contact width w, centre x on face f of
    wetness s) straddles edge k, the part of its contact line over the neighbour is held
    differently: F = pull gamma w sum_k (s_k - s) overlap_k u_k, with u_k the in-plane unit
    normal out through edge k, overlap_k = max(0, 1 - 2 d_k / w) (d_k: distance to the edge) and
    pull = trail_pull c_r (1 - wet_retention) the dry-to-wet retention step.  Only the component
    across ``heading`` (the way the drop moves or would move) is kept, and edges behind it are
    skipped: along its path the hysteresis already tells wet from dry, and a drop's own fresh
    trail must not steer it."""
    e = wp.vec3(0.0, 0.0, 0.0)
    lh = wp.length(heading)
    if lh > 0.0:
        e = heading / lh
    planes = surf.edge_normal[f]
    offsets = surf.edge_offset[f]
    nb = surf.neighbour[f]
    total = wp.vec3(0.0, 0.0, 0.0)
    for k in range(3):
        g = nb[k]
        out = -planes[k]
        if g >= 0 and wp.dot(out, e) >= 0.0:
            overlap = 1.0 - 2.0 * wp.max(wp.dot(planes[k], x) - offsets[k], 0.0) / w
            if overlap > 0.0:
                total += ((wetness(surf, g) - s) * overlap) * (out - wp.dot(out, e) * e)
    return (phys.pull * phys.gamma * w / m) * total


@wp.func
def corner_near(surf: Surface, phys: Physics, f: int, x: wp.vec3, w: float) -> wp.vec3i:
    """The concave edge (a corner sharper than corner_angle) the drop (centre x on face f, contact
    width w) reaches over (distance < w/2), the nearest, among the edges of face f and of its
    three neighbours (a corner one triangle away is still under a drop larger than a triangle):
    (face, edge, 1 if the face is f) or (-1, -1, 0)."""
    best = wp.vec3i(-1, -1, 0)
    nearest = float(1.0)
    nbf = surf.neighbour[f]
    for j in range(4):
        g = f
        if j > 0:
            g = nbf[j - 1]
        if g >= 0:
            planes = surf.edge_normal[g]
            offsets = surf.edge_offset[g]
            nb = surf.neighbour[g]
            for k in range(3):
                if nb[k] >= 0 and surf.bend[g][k] < -phys.corner_angle:
                    u = 2.0 * wp.max(wp.dot(planes[k], x) - offsets[k], 0.0) / w
                    if u < nearest:
                        nearest = u
                        best = wp.vec3i(g, k, wp.where(j == 0, 1, 0))
    return best


@wp.func
def corner_accel(surf: Surface, phys: Physics, f: int, c: wp.vec3i, x: wp.vec3, w: float, m: float) -> wp.vec3:
    """Capture by a concave corner (m/s^2).  Where the drop (contact width w, centre x on face f)
    reaches over a concave edge c (:func:`corner_near`), its contact line wets the face rising
    from that edge and holds to it as to any face, with the adhesion c_a gamma per length of
    contact line: F = corner gamma w 4 s (1 - s) u (s = 2 d / w < 1, d the distance to the edge,
    u the in-plane direction to the edge on face f): at most c_a gamma w half-way, nothing once its
    centre is on the corner line (where the wetted shares of both faces balance), so it settles
    on the line.  A drop that reaches a corner stays in it while F beats gravity's pull away from
    it (a pendant drop at the corner of an underside and a wall up to the hanging mass, as on
    the underside alone), and runs along it where the corner slopes: the corner is a gutter."""
    g = c[0]
    k = c[1]
    t = surf.faces[g]
    va = surf.vertices[t[k]]
    e = wp.normalize(surf.vertices[t[(k + 1) % 3]] - va)
    r = (x - va) - wp.dot(x - va, e) * e                # from the corner line to the drop
    u = 2.0 * wp.length(r) / w
    n = surf.normal[f]
    # toward the line in the drop's own face (the corner's edge may be that of the face across:
    # its in-plane normal would point along this face's normal, e.g. for a drop on the wall
    # below an overhang's corner)
    toward = -r + wp.dot(r, n) * n
    lt = wp.length(toward)
    if lt < 1.0e-9 or u >= 1.0:
        return wp.vec3(0.0, 0.0, 0.0)
    return (phys.corner * phys.gamma * w / m * 4.0 * u * (1.0 - u) / lt) * toward


@wp.func
def filament_accel(surf: Surface, phys: Physics, f: int, c: int, x: wp.vec3, m: float, drops: Drops,
                   i: int) -> wp.vec3:
    """A drop held in a near-level corner (edge c of face f) lies along it as a filament of
    cross-section corner_section, length L = V / section.  Where the corner line ends within L/2
    of the drop's centre the part beyond the end hangs over it (a level corner's end is where
    the surface falls away: a gutter's end), and its weight pulls the filament along the line
    toward that end: a = |g| overhang / L (m/s^2).  A filament that hangs over both ends drains
    at both; a drop cannot split, so it drains toward one, drawn once with the odds of the two
    overhangs (``drops.drain``, kept while it stays in the corner): over many filaments each
    end gets its share."""
    t = surf.faces[f]
    va = surf.vertices[t[c]]
    vb = surf.vertices[t[(c + 1) % 3]]
    e = wp.normalize(vb - va)
    g = wp.length(phys.gravity)
    if wp.abs(wp.dot(e, phys.gravity)) > g * wp.sin(phys.corner_angle):
        drops.drain[i] = wp.vec3(0.0, 0.0, 0.0)
        return wp.vec3(0.0, 0.0, 0.0)                   # a sloping corner: gravity runs it
    along = wp.dot(x - va, e)
    cell = surf.corner_cell[f][c]
    if cell > 0.0:
        # under an overhang: the hanging water gathers into the bead of its drip cell (the
        # Rayleigh-Taylor instability of the hanging film, wavelength ~ the cell), drawn along
        # the corner by the hanging film's head, |g|, toward the cell's middle (ramped to 0 over
        # half a contact width there, where it settles); the bead leaves down the wall when the
        # corner can no longer hold it
        drops.drain[i] = wp.vec3(0.0, 0.0, 0.0)
        s0 = surf.corner_s0[f][c]
        s1 = surf.corner_s1[f][c]
        span = s1 - s0
        s = wp.clamp(s0 + wp.sign(span) * along, wp.min(s0, s1) + 1.0e-6, wp.max(s0, s1) - 1.0e-6)
        j = wp.floor(s / cell)
        gap = ((j + 0.5) * cell - s) * wp.sign(span)        # along e, m
        w = contact_width(m, phys)
        return (g * wp.clamp(gap / (0.5 * w), -1.0, 1.0)) * e
    L = m / (phys.rho * phys.corner_section)
    o_ahead = wp.max(0.5 * L - (wp.length(vb - va) - along + surf.corner_ahead[f][c]), 0.0)
    o_back = wp.max(0.5 * L - (along + surf.corner_back[f][c]), 0.0)
    if o_ahead <= 0.0 and o_back <= 0.0:
        drops.drain[i] = wp.vec3(0.0, 0.0, 0.0)
        return wp.vec3(0.0, 0.0, 0.0)
    way = wp.dot(drops.drain[i], e)
    if o_ahead > 0.0 and o_back > 0.0:
        if way == 0.0:                                  # draw which end it drains at
            state = drops.rng[i]
            way = wp.where(wp.randf(state) * (o_ahead + o_back) < o_ahead, 1.0, -1.0)
            drops.rng[i] = state
    else:
        way = wp.where(o_ahead > 0.0, 1.0, -1.0)
    way = wp.where(way > 0.0, 1.0, -1.0)
    drops.drain[i] = way * e
    return (g * wp.where(way > 0.0, o_ahead, o_back) / L * way) * e


@wp.func
def filament_span(surf: Surface, phys: Physics, f: int, c: int, m: float) -> float:
    """L = V / corner_section of a drop in a near-level corner (edge c of face f), else 0, m."""
    t = surf.faces[f]
    e = wp.normalize(surf.vertices[t[(c + 1) % 3]] - surf.vertices[t[c]])
    if wp.abs(wp.dot(e, phys.gravity)) > wp.length(phys.gravity) * wp.sin(phys.corner_angle):
        return 0.0
    return m / (phys.rho * phys.corner_section)


@wp.func
def edge_pinning(phys: Physics, bend: float, w: float) -> float:
    """Gibbs pinning at a convex edge of bend (turning) angle phi (rad), N: the extra force a
    contact line takes to advance over the edge, k gamma w (cos theta_a - cos(min(theta_a + phi,
    pi))).  Gibbs' inequality (Oliver, Huh & Mason 1977): a contact line at an edge stays put
    while its apparent angle on the face it leaves is below theta_a + phi, so the Furmidge
    retention k gamma w (cos theta_r - cos theta_a) of the line's advancing side becomes k gamma w
    (cos theta_r - cos(theta_a + phi)) there (theta_a + phi at most pi: beyond, the line cannot
    be held more, the edge is a knife edge).  0 at a bend no sharper than edge_angle: a facet of a
    curved surface, not an edge."""
    if phys.pinning <= 0.0 or bend <= phys.edge_angle:
        return 0.0
    turned = wp.min(phys.advancing + bend, wp.pi)
    return phys.pinning * phys.gamma * w * (phys.cos_advancing - wp.cos(turned))


@wp.func
def new_velocity(phys: Physics, v: wp.vec3, a: wp.vec3, a_r: float, inv_tau: float, dt: float) -> wp.vec3:
    """One implicit step of dv/dt = a - a_r v/|v| - v / tau (m/s): the drive a, Coulomb-like
    retention a_r (static when at rest: the drop stays put while |a| <= a_r) and linear drag.
    The steady speed (|a| - a_r) tau is exact for any dt."""
    u = v + dt * a
    lu = wp.length(u)
    if lu <= dt * a_r:
        return wp.vec3(0.0, 0.0, 0.0)
    return (u - (dt * a_r / lu) * u) / (1.0 + dt * inv_tau)


@wp.func
def book_detach(drops: Drops, led: Ledger, i: int, f: int, x: wp.vec3, v: wp.vec3, m: float, why: int):
    drops.status[i] = AIRBORNE
    drops.pending_dt[i] = 0.0           # a footprint shorter than footprint_distance is not done
    drops.pending_move[i] = wp.vec3(0.0, 0.0, 0.0)
    drops.pending_lay[i] = 0.0
    drops.pending_pick[i] = 0.0
    drops.face[i] = f
    drops.x[i] = x
    drops.v[i] = v
    wp.atomic_add(led.detached, f, wp.float64(m))
    wp.atomic_add(led.counters, why, 1)


@wp.func
def in_box(surf: Surface, x: wp.vec3) -> bool:
    return (x[0] >= surf.lower[0] and x[1] >= surf.lower[1] and x[2] >= surf.lower[2]
            and x[0] <= surf.upper[0] and x[1] <= surf.upper[1] and x[2] <= surf.upper[2])


@wp.func
def exchange_film(surf: Surface, phys: Physics, led: Ledger, f: int, m: float, w: float, speed: float,
                  dt: float) -> float:
    """Film exchange of a drop of mass m (kg) moving at ``speed`` over face f; the new mass.
    The swept area w |v| dt relaxes to the residual film h_f: the drop leaves
    e = rho h_f w |v| dt (1 - film / film_cap) (kg), or picks up -e where the film is thicker."""
    cap = surf.film_cap[f]
    if cap <= 0.0 or speed <= 0.0:
        return m
    ratio = float(surf.film[f]) / cap
    e = phys.rho * phys.film_thickness * w * speed * dt * (1.0 - ratio)
    if e > 0.0:
        m_new = wp.max(m - e, 0.0)
        wp.atomic_add(surf.film, f, wp.float64(m) - wp.float64(m_new))
        return m_new
    if e < 0.0:
        want = wp.float64(-e)
        old = wp.atomic_add(surf.film, f, -want)
        taken = wp.min(want, wp.max(old - wp.float64(cap), wp.float64(0.0)))
        if taken < want:
            wp.atomic_add(surf.film, f, want - taken)       # give back what was not there
        m_new = float(wp.float64(m) + taken)
        wp.atomic_add(led.book, BOOK_ROUNDOFF, taken - (wp.float64(m_new) - wp.float64(m)))
        return m_new
    return m


@wp.func
def across_of(n: wp.vec3, v: wp.vec3) -> wp.vec3:
    """Unit direction in the face's plane (normal n) across the drop's way: across its velocity v,
    else across the downhill direction, else any in-plane direction."""
    along = v
    if wp.length_sq(along) == 0.0:
        down = wp.vec3(0.0, 0.0, -1.0)
        along = down - wp.dot(down, n) * n
    c = wp.cross(n, along)
    if wp.length(c) < 1.0e-6:
        c = wp.cross(n, wp.vec3(1.0, 0.0, 0.0))
        if wp.length(c) < 1.0e-6:
            c = wp.cross(n, wp.vec3(0.0, 1.0, 0.0))
    return wp.normalize(c)


#: Points across a drop's contact width at which it exchanges dirt with the ground.
DIRT_POINTS = wp.constant(9)


@wp.func
def take_dirt(dirt: Dirt, e: int, want: wp.float64) -> wp.float64:
    """Take up to ``want`` kg from entry e (never below 0, safe under concurrent takers); nothing
    for want <= 0 (a want read off an entry another taker holds below 0 for a moment: taking a
    negative amount would add dirt the drop's pick-up never books)."""
    if want <= wp.float64(0.0):
        return wp.float64(0.0)
    old = wp.atomic_add(dirt.ground, e, -want)
    taken = wp.min(want, wp.max(old, wp.float64(0.0)))
    if taken < want:
        wp.atomic_add(dirt.ground, e, want - taken)       # give back what was not there
    return taken


@wp.func
def footprint_point(x: wp.vec3, across: wp.vec3, w: float, k: int, points: int, norm: float):
    """Point k of ``points`` across +-w of a drop's footprint and its Gaussian share
    exp(-2 t^2) / norm (t = offset / w)."""
    t = 2.0 * (float(k) + 0.5) / float(points) - 1.0          # -1 .. 1 across
    return x + (t * w) * across, wp.exp(-2.0 * t * t) / norm


@wp.func
def exchange_entry(dirt: Dirt, e: int, put_per_area: wp.float64, frac: wp.float64):
    """Lay ``put_per_area`` (kg/m^2) x entry e's area on it, then take ``frac`` of its dirt: (laid, taken) kg."""
    put = put_per_area * wp.float64(dirt.grid.area[e])
    if put > wp.float64(0.0):
        wp.atomic_add(dirt.ground, e, put)
    taken = wp.float64(0.0)
    if frac > wp.float64(0.0):
        taken = take_dirt(dirt, e, frac * wp.max(dirt.ground[e], wp.float64(0.0)))
    return put, taken


@wp.func
def footprint_norm(points: int) -> float:
    """The sum of a footprint's Gaussian weights exp(-2 t^2) over its ``points``."""
    norm = float(0.0)
    for k in range(points):
        t = 2.0 * (float(k) + 0.5) / float(points) - 1.0
        norm += wp.exp(-2.0 * t * t)
    return norm


@wp.func
def dirt_points(dirt: Dirt, w: float) -> int:
    """Points across +-w a drop exchanges dirt at: DIRT_POINTS or more, at most a cell apart."""
    return wp.clamp(int(wp.ceil(2.0 * w * dirt.grid.inv_cell)), DIRT_POINTS, 8 * DIRT_POINTS)


@wp.func
def cover_lane(dirt: Dirt, x: wp.vec3, n: wp.vec3, v: wp.vec3, w: float, lane: int, lanes: int) -> float:
    """Lane ``lane``'s share (points lane, lane + lanes, ...) of a drop's covered ground: sum of
    Gaussian share x layer weight x column area over its footprint points (m^2), what the load
    it lays is spread in proportion to (the same amount per area all across the footprint's
    Gaussian: a sliver of an entry gets a sliver, not a dot)."""
    across = across_of(n, v)
    points = dirt_points(dirt, w)
    norm = footprint_norm(points)
    total_w = layer_total(n)
    covered = float(0.0)
    for k in range(lane, points, lanes):
        p, gauss = footprint_point(x, across, w, k, points, norm)
        for layer in range(6):
            wl = layer_weight(n, layer)
            if wl > 0.0:
                entries, a = column_or_near(dirt.grid, p, n, layer)
                covered += gauss * wl / total_w * a
    return covered


@wp.func
def exchange_lane(dirt: Dirt, x: wp.vec3, n: wp.vec3, v: wp.vec3, w: float, laid_total: wp.float64,
                  covered: float, pick_area_time: float, lane: int, lanes: int):
    """Lane ``lane``'s share of a drop's dirt exchange this step (centre x, normal n, velocity v,
    its water running over width w): at each of its footprint points it lays laid_total kg x
    the point's share of ``covered`` and picks up pickup x (ground's dirt / ground's area) x
    pick_area_time (m^2 s, its contact area x dt x the water it stands for) x the point's
    Gaussian share, at the point's layers (:mod:`stainbake.kernels.fine`).  The ground under a
    point is its column's entries (the cells the surface is split between along its normal,
    :func:`stainbake.kernels.fine.column_or_near`): each is picked at the same fraction and laid
    on in proportion to its area, so how the surface cuts the lattice leaves no unwashed sliver
    beside a washed cell.  Returns (laid, picked) kg."""
    across = across_of(n, v)
    points = dirt_points(dirt, w)
    norm = footprint_norm(points)
    total_w = layer_total(n)
    picked = wp.float64(0.0)
    laid = wp.float64(0.0)
    for k in range(lane, points, lanes):
        p, gauss = footprint_point(x, across, w, k, points, norm)
        for layer in range(6):
            wl = layer_weight(n, layer)
            if wl > 0.0:
                weight = gauss * wl / total_w
                entries, a = column_or_near(dirt.grid, p, n, layer)
                if a > 0.0:
                    put_per_area = wp.float64(0.0)
                    if covered > 0.0:
                        put_per_area = laid_total * wp.float64(weight / covered)
                    frac = wp.float64(0.0)
                    if pick_area_time > 0.0:
                        frac = wp.float64(wp.min(dirt.pickup * pick_area_time * weight / a, 1.0))
                    for c in range(COLUMN):
                        e = entries[c]
                        if e >= 0:
                            put, taken = exchange_entry(dirt, e, put_per_area, frac)
                            laid += put
                            picked += taken
    return laid, picked


# --- kernels that do not depend on the sink ---------------------------------------------------

@wp.kernel(enable_backward=False)
def dirt_cover(dirt: Dirt, drops: Drops, foot: Footprint):
    """(N, lanes): each drop's covered ground, gathered from its lanes (before its exchange)."""
    i, lane = wp.tid()
    if (foot.on[i] & FOOT_DIRT) == 0 or foot.lay[i] <= 0.0 or drops.load[i] <= wp.float64(0.0):
        return
    c = cover_lane(dirt, foot.x[i], foot.n[i], foot.v[i], foot.width[i], lane, foot.lanes)
    if c > 0.0:
        wp.atomic_add(foot.covered, i, c)


@wp.kernel(enable_backward=False)
def dirt_exchange(dirt: Dirt, drops: Drops, foot: Footprint):
    """(N, lanes): each drop lays down and picks up dirt along its footprint, lanes sharing the points."""
    i, lane = wp.tid()
    if (foot.on[i] & FOOT_DIRT) == 0:
        return
    laid, picked = exchange_lane(dirt, foot.x[i], foot.n[i], foot.v[i], foot.width[i],
                                 wp.float64(foot.lay[i]) * drops.load[i], foot.covered[i], foot.pick[i], lane,
                                 foot.lanes)
    if laid > wp.float64(0.0):
        wp.atomic_add(foot.laid, i, laid)
    if picked > wp.float64(0.0):
        wp.atomic_add(foot.picked, i, picked)


@wp.kernel(enable_backward=False)
def dirt_settle(dirt: Dirt, drops: Drops, foot: Footprint):
    """(N,): each drop's load after its exchange (load - laid + picked), booked; sums cleared."""
    i = wp.tid()
    if (foot.on[i] & FOOT_DIRT) != 0:
        laid = foot.laid[i]
        picked = foot.picked[i]
        drops.load[i] = drops.load[i] - laid + picked
        wp.atomic_add(dirt.book, DIRT_PICKED, picked)
        wp.atomic_add(dirt.book, DIRT_LAID, laid)
    foot.covered[i] = 0.0
    foot.laid[i] = wp.float64(0.0)
    foot.picked[i] = wp.float64(0.0)


@wp.kernel(enable_backward=False)
def init_rng(rng: wp.array(dtype=wp.uint32), seed: int, first: int):
    """Random streams of drops first.. (keyed by seed and drop index)."""
    i = wp.tid()
    rng[first + i] = wp.rand_init(seed, first + i)


@wp.kernel(enable_backward=False)
def closest_faces(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), max_dist: float,
                  face: wp.array(dtype=int), closest: wp.array(dtype=wp.vec3)):
    """The face of the mesh closest to each point (-1 beyond max_dist, m) and the closest point."""
    i = wp.tid()
    q = wp.mesh_query_point_no_sign(mesh, points[i], max_dist)
    if q.result:
        face[i] = q.face
        closest[i] = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
    else:
        face[i] = -1
        closest[i] = points[i]


@wp.kernel(enable_backward=False)
def settle_points(vertices: wp.array(dtype=wp.vec3), faces: wp.array(dtype=wp.vec3i),
                  face: wp.array(dtype=int), points: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    """Each point moved to the closest point of its face."""
    i = wp.tid()
    t = faces[face[i]]
    out[i] = closest_on_triangle(points[i], vertices[t[0]], vertices[t[1]], vertices[t[2]])


@wp.kernel(enable_backward=False)
def record(drops: Drops, row: int, x_out: wp.array2d(dtype=wp.vec3), status_out: wp.array2d(dtype=int)):
    """Row ``row`` of a trajectory: positions and status of every drop."""
    i = wp.tid()
    x_out[row, i] = drops.x[i]
    status_out[row, i] = drops.status[i]


@wp.kernel(enable_backward=False)
def claim_faces(drops: Drops, resident: wp.array(dtype=int)):
    """Each slot (a face, or a level corner line) with attached drops elects one resident (the
    highest index)."""
    i = wp.tid()
    if drops.status[i] == ATTACHED:
        wp.atomic_max(resident, drops.slot[i], i)


@wp.kernel(enable_backward=False)
def merge_into_residents(phys: Physics, drops: Drops, resident: wp.array(dtype=int),
                         gain_m: wp.array(dtype=wp.float64), gain_p: wp.array(dtype=wp.vec3),
                         led: Ledger, gain_l: wp.array(dtype=wp.float64)):
    """An attached drop that touches its face's resident (centres closer than the mean of their
    contact widths) hands it its water and momentum and is spent.  Residents never merge, so no
    chains; drops on different faces never merge."""
    i = wp.tid()
    if drops.status[i] != ATTACHED:
        return
    j = resident[drops.slot[i]]
    if j == i or j < 0:
        return
    mi = drops.mass[i]
    reach = 0.5 * wp.max(contact_width(mi, phys) + contact_width(drops.mass[j], phys),
                         drops.span[i] + drops.span[j])      # filaments in a corner touch end to end
    if wp.length_sq(drops.x[i] - drops.x[j]) >= reach * reach:
        return
    wp.atomic_add(gain_m, j, wp.float64(mi))
    wp.atomic_add(gain_p, j, mi * drops.v[i])
    wp.atomic_add(gain_l, j, drops.load[i])
    drops.load[i] = wp.float64(0.0)
    drops.status[i] = SPENT
    drops.mass[i] = 0.0
    drops.v[i] = wp.vec3(0.0, 0.0, 0.0)
    wp.atomic_add(led.counters, COUNT_MERGED, 1)


@wp.kernel(enable_backward=False)
def apply_merges(drops: Drops, resident: wp.array(dtype=int), gain_m: wp.array(dtype=wp.float64),
                 gain_p: wp.array(dtype=wp.vec3), led: Ledger, gain_l: wp.array(dtype=wp.float64)):
    """Residents take the water and momentum handed to them (the float32 round-off of the new
    mass is booked); every face's election is cleared for the next step."""
    i = wp.tid()
    status = drops.status[i]
    if status == ATTACHED:
        resident[drops.slot[i]] = -1
    gl = gain_l[i]
    if gl > wp.float64(0.0):
        drops.load[i] = drops.load[i] + gl
        gain_l[i] = wp.float64(0.0)
    gm = gain_m[i]
    if gm <= wp.float64(0.0):
        return
    drops.spread[i] = 0.0                               # paths that met: the water converged
    m = drops.mass[i]
    m_new = float(wp.float64(m) + gm)
    drops.v[i] = (m * drops.v[i] + gain_p[i]) / m_new
    drops.mass[i] = m_new
    wp.atomic_add(led.book, BOOK_ROUNDOFF, wp.float64(m) + gm - wp.float64(m_new))
    gain_m[i] = wp.float64(0.0)
    gain_p[i] = wp.vec3(0.0, 0.0, 0.0)


# --- the step, composed with the sink ---------------------------------------------------------

_modules = itertools.count()


@functools.lru_cache(maxsize=None)
def make_drop_kernels(sink=None) -> dict:
    """The drop-step kernel around ``sink`` (default :func:`face_water_sink`), in a Warp module of
    its own.

    ``sink`` is a ``wp.func`` with the signature ``(x: vec3, n: vec3, face: int, mass: float,
    speed: float, width: float, dt: float, weight: float, state: S, lane: int, lanes: int)``, called each step
    (each ``Physics.footprint_distance`` run, where that is > 0) by ``lanes`` threads (lane
    0..lanes-1) for every drop attached at the end of the step (position m, face normal, face,
    mass kg, speed m/s (its mean over dt), the width its water runs over m (its contact width,
    or its ``spread`` where wider), dt s: the step, or the time moving since the last call,
    weight: the share of the water a sampled drop stands for gathered under it, 0..1 over the
    first ``spread`` of its way, then 1):
    each lane does its share of the work
    (a sink of one atomic add does it on lane 0), where S is a ``wp.struct`` of the caller's
    (read from the annotation of the sink's ``state`` parameter) that carries the arrays it
    accumulates into.  Returns {"step": kernel, "footprint": kernel, "State": S}: the step
    kernel takes (surf: Surface, phys: Physics, drops: Drops, led: Ledger, dt: float, dirt:
    Dirt, foot: Footprint, gather: int), the footprint kernel (dim (N, lanes)) (foot, state: S).
    ``gather`` > 0 marks a step on which footprints are gathered, the steps until the next
    (see the step's docstring).
    """
    sink = face_water_sink if sink is None else sink
    State = list(sink.input_types.values())[-3]
    module = f"stainbake_drops_{sink.key}_{next(_modules)}"

    @wp.kernel(enable_backward=False, module=module)
    def step(surf: Surface, phys: Physics, drops: Drops, led: Ledger, dt: float, dirt: Dirt, foot: Footprint,
             gather: int):
        """One step of drop i (dt s).

        Attached: gravity along the face, retention F_r = c_r gamma w (lowered on wetted faces),
        trail pull and drag give the new velocity (:func:`new_velocity`); the drop moves, crossing
        edges to the neighbouring faces (velocity and the rest of the step rotated about the edge
        onto each new face, same speed: :func:`unfold`); it detaches (becomes airborne, eps off
        the surface) where adhesion F_a = c_a gamma w cannot hold it: the pull off the face, m max(0, g . n), or at
        a convex edge sharper than edge_angle the centripetal need m |v|^2 bend / w plus the pull
        off the next face; always at an open boundary.  Then it exchanges water with the film,
        evaporates, dries out below min_mass; what it lays down and picks up along its footprint,
        and what the sink sees, are left in ``foot`` for the footprint kernels (:func:`dirt_cover`,
        :func:`dirt_exchange`, :func:`dirt_settle`, and the sink's ``footprint``), which share each
        drop's points among ``foot.lanes`` threads.  With footprint_distance > 0 a drop's footprint
        is due once it has advanced that far; on a gather step (``gather`` > 0: the steps until
        the next) a slow drop (one that advances at most half that far until the next gather
        step, at its speed) does it already when it would be due before then: slow drops'
        footprints fall on the same steps, never further apart and hardly more often (each
        footprint costs its chain of fine-store reads in latency, whatever the number of drops
        doing one).

        Airborne: ballistic step (gravity, linear air drag); it lands where the step's segment
        meets the mesh (wp.mesh_query_ray), attached there with its tangential velocity, or is
        lost outside the bounding box.
        """
        i = wp.tid()
        foot.on[i] = 0
        status = drops.status[i]
        if status == AIRBORNE:
            x = drops.x[i]
            v = (drops.v[i] + dt * phys.gravity) / (1.0 + dt * phys.air_drag)
            seg = dt * v
            m = drops.mass[i]
            if not (wp.isfinite(x + seg)):
                drops.status[i] = LOST
                wp.atomic_add(led.book, BOOK_LOST, wp.float64(m))
                if dirt.on != 0:
                    wp.atomic_add(dirt.book, DIRT_LOST, drops.load[i])
                wp.atomic_add(led.counters, COUNT_NONFINITE, 1)
                return
            if wp.length_sq(seg) > 0.0:
                q = wp.mesh_query_ray(surf.mesh, x, seg, 1.0)
                if q.result:
                    g = q.face
                    n2 = surf.normal[g]
                    if wp.dot(seg, n2) > 0.0:
                        wp.atomic_add(led.counters, COUNT_LANDED_BACK, 1)
                    drops.x[i] = settle_on_face(surf, g, x + q.t * seg)
                    drops.v[i] = v - wp.dot(v, n2) * n2       # the impact takes the normal part
                    drops.face[i] = g
                    drops.slot[i] = g
                    drops.wet[i] = wetness(surf, g)
                    drops.status[i] = ATTACHED
                    wp.atomic_add(led.landed, g, wp.float64(m))
                    wp.atomic_add(led.counters, COUNT_LANDED, 1)
                    return
            x = x + seg
            drops.x[i] = x
            drops.v[i] = v
            if not in_box(surf, x):
                drops.status[i] = LOST
                wp.atomic_add(led.book, BOOK_LOST, wp.float64(m))
                if dirt.on != 0:
                    wp.atomic_add(dirt.book, DIRT_LOST, drops.load[i])
                wp.atomic_add(led.counters, COUNT_LOST, 1)
            return
        if status != ATTACHED:
            return

        f = drops.face[i]
        x = drops.x[i]
        start = x
        v = drops.v[i]
        m = drops.mass[i]
        n = surf.normal[f]
        w = contact_width(m, phys)
        hold = phys.c_a * phys.gamma * w                    # adhesion capacity F_a, N
        gn = wp.dot(phys.gravity, n)
        if phys.detach != 0 and m * gn > hold and phys.corner > 0.0:
            # an underside that cannot hold it, in a corner whose other face can (a wall below an
            # overhang): the water touches both, so it goes on on that face, as at a face's end
            cu = corner_near(surf, phys, f, x, w)
            if cu[0] >= 0:
                fa = cu[0]
                fb = surf.neighbour[fa][cu[1]]
                other = wp.where(wp.dot(phys.gravity, surf.normal[fb]) < wp.dot(phys.gravity, surf.normal[fa]), fb, fa)
                n_o = surf.normal[other]
                if other != f and m * wp.max(wp.dot(phys.gravity, n_o), 0.0) <= hold:
                    f = other
                    n = n_o
                    x = settle_on_face(surf, f, x)
                    v = v - wp.dot(v, n) * n
                    gn = wp.dot(phys.gravity, n)
                    drops.wet[i] = wetness(surf, f)
                    wp.atomic_add(led.counters, COUNT_CORNER_TURN, 1)
        if phys.detach != 0 and m * gn > hold:              # underside: gravity pulls it off
            book_detach(drops, led, i, f, x + phys.eps * n, v, m, COUNT_DETACH_UNDERSIDE)
            return
        g_t = phys.gravity - gn * n
        s = drops.wet[i]
        a_r = phys.c_r * (1.0 - (1.0 - phys.wet_retention) * s) * phys.gamma * w / m
        a = g_t
        if phys.pull > 0.0:
            heading = v
            if wp.length_sq(v) == 0.0:
                heading = g_t
            a = a + trail_accel(surf, phys, f, x, heading, s, w, m)
        if phys.corner > 0.0:
            cn = corner_near(surf, phys, f, x, w)
            if cn[0] >= 0:
                drops.spread[i] = 0.0                   # a corner gathers the water it stands for
                a = a + corner_accel(surf, phys, f, cn, x, w, m)
                a = a + filament_accel(surf, phys, cn[0], cn[1], x, m, drops, i)
            else:
                drops.drain[i] = wp.vec3(0.0, 0.0, 0.0)
        if phys.wander > 0.0 and wp.length_sq(v) > 0.0:
            state = drops.rng[i]
            e1 = wp.normalize(v)
            e2 = wp.cross(n, e1)
            kick = phys.wander / wp.sqrt(dt)                # white noise: dv ~ wander sqrt(dt)
            a = a + kick * (wp.randn(state) * e1 + wp.randn(state) * e2)
            drops.rng[i] = state
        # drag F = c_d mu w v at its contact line, plus, for a filament of length span along a
        # level corner, the viscous resistance of flow along a corner, corner_resistance mu span v
        # (1/tau, 1/s)
        inv_tau = phys.mu * (phys.c_d * w + phys.corner_resistance * drops.span[i]) / m
        v = new_velocity(phys, v, a, a_r, inv_tau, dt)

        # move, crossing edges
        d = dt * v
        skip = int(-1)
        done = bool(False)
        crossed = int(0)
        for _c in range(phys.max_crossings + 1):
            t_exit = float(2.0)
            k = int(-1)
            planes = surf.edge_normal[f]
            offsets = surf.edge_offset[f]
            for e in range(3):
                if e != skip:
                    rate = wp.dot(planes[e], d)
                    if rate < 0.0:
                        t = wp.max(wp.dot(planes[e], x) - offsets[e], 0.0) / (-rate)
                        if t < t_exit:
                            t_exit = t
                            k = e
            if k < 0 or t_exit >= 1.0:
                x = x + d
                done = True
                break
            if _c == phys.max_crossings:
                break                                       # out of crossings: stop at this edge
            xe = x + t_exit * d
            g = surf.neighbour[f][k]
            if g < 0:                                       # open boundary: it runs off
                out = wp.normalize(n - planes[k])
                book_detach(drops, led, i, f, xe + phys.eps * out, v, m, COUNT_DETACH_BOUNDARY)
                wp.atomic_add(led.counters, COUNT_CROSSINGS, crossed)
                return
            n2 = surf.normal[g]
            bend = surf.bend[f][k]
            target = int(-1)
            target_skip = int(-1)
            hangs = wp.dot(phys.gravity, n2) > 0.0            # beyond the edge it would hang (an underside)
            thrown = m * (wp.length_sq(v) * bend / w + wp.max(wp.dot(phys.gravity, n2), 0.0)) > hold
            if phys.corner > 0.0 and bend > phys.edge_angle and (hangs or thrown):
                cn = corner_near(surf, phys, f, xe, w)
                if cn[0] >= 0 and not (cn[0] == f and cn[1] == k):
                    # the corner's two faces: the drop goes on on the one that is not its own
                    fa = cn[0]
                    fb = surf.neighbour[fa][cn[1]]
                    target = fb
                    target_skip = surf.neighbour_edge[fa][cn[1]]
                    if wp.dot(surf.normal[fb], n) > wp.dot(surf.normal[fa], n):
                        target = fa
                        target_skip = cn[1]
            if target >= 0:
                # in a corner at the end of one of its faces, where the surface beyond would have
                # it hang or throw it off: it stays on the corner's other face (the water touches
                # both; where one falls away the other still holds it), with its velocity turned
                # into that face's plane (same speed)
                n2 = surf.normal[target]
                speed0 = wp.length(v)
                vt = v - wp.dot(v, n2) * n2
                lv = wp.length(vt)
                v = wp.where(lv > 1.0e-9, vt * (speed0 / wp.max(lv, 1.0e-9)), wp.vec3(0.0, 0.0, 0.0))
                rest = (1.0 - t_exit) * d
                rest = rest - wp.dot(rest, n2) * n2            # the rest of the step, on that face
                if drops.span[i] > 0.0:
                    # a filament pouring over its corner's end: its way along the corner was the
                    # corner's viscous flow, which ends with the corner; what pours over starts
                    # from rest under gravity
                    v = wp.vec3(0.0, 0.0, 0.0)
                    rest = wp.vec3(0.0, 0.0, 0.0)
                f = target
                n = n2
                s = wetness(surf, target)
                x = settle_on_face(surf, target, xe)
                d = rest
                skip = target_skip                              # not straight back over the corner
                crossed += 1
                wp.atomic_add(led.counters, COUNT_CORNER_TURN, 1)
                continue
            extra = edge_pinning(phys, bend, w)
            if extra > 0.0 and phys.corner > 0.0:
                if corner_near(surf, phys, f, xe, w)[0] >= 0:
                    extra = 0.0         # water in a corner: the corner's other face goes on past the edge
            if extra > 0.0:
                # Gibbs pinning: the drop's advancing contact line is held at the edge by the
                # extra force ``extra``.  What pushes it over is its surplus drive across the
                # edge, its drive's pull out over it (gravity's, and on the first face of the
                # step the corners' and trails' too) less its share of the retention, a . u -
                # a_r (v . u) / |v| (u the face's in-plane normal out through the edge; at
                # steady speed this is the drag c_d mu w (v . u) / m), and its kinetic energy
                # across the edge, which must pay the rest of the work over half a contact
                # width.  Pinned, it keeps only its way along the edge (none if the edge's
                # slope does not beat the retention): it waits there, and grows by merging.
                out = -planes[k]
                vo = wp.dot(v, out)
                lv = wp.length(v)
                share = float(1.0)
                if lv > 0.0:
                    share = wp.max(vo, 0.0) / lv
                drive = phys.gravity
                if crossed == 0:
                    drive = a                   # this face's drive (gravity, corners, trails), m/s^2
                surplus = wp.max(wp.dot(drive, out) - a_r * share, 0.0)
                short = extra / m - surplus                      # m/s^2 still needed to advance
                if short > 0.0 and vo * vo <= short * w:         # 1/2 vo^2 <= short w / 2
                    el = wp.normalize(wp.cross(planes[k], n))
                    ga = wp.dot(phys.gravity, el)
                    v = wp.where(wp.abs(ga) > a_r, wp.dot(v, el) * el, wp.vec3(0.0, 0.0, 0.0))
                    rest = (1.0 - t_exit) * d
                    d = wp.where(wp.abs(ga) > a_r, wp.dot(rest, el) * el, wp.vec3(0.0, 0.0, 0.0))
                    x = xe
                    skip = k
                    wp.atomic_add(led.counters, COUNT_PINNED, 1)
                    continue
                if short > 0.0:                                  # forced over by its momentum
                    vo2 = wp.sqrt(wp.max(vo * vo - short * w, 0.0))
                    v = v + (vo2 - vo) * out
            if phys.detach != 0 and bend > phys.edge_angle:
                need = wp.length_sq(v) * bend / w + wp.max(wp.dot(phys.gravity, n2), 0.0)
                if m * need > hold:                         # thrown off a sharp convex edge
                    out = wp.normalize(n + n2 - planes[k])
                    book_detach(drops, led, i, f, xe + phys.eps * out, v, m, COUNT_DETACH_EDGE)
                    wp.atomic_add(led.counters, COUNT_CROSSINGS, crossed)
                    return
            skip = surf.neighbour_edge[f][k]
            edge = wp.cross(planes[k], n)
            in2 = surf.edge_normal[g][skip]
            v = unfold(v, edge, -planes[k], in2)
            d = unfold((1.0 - t_exit) * d, edge, -planes[k], in2)
            if phys.corner > 0.0 and bend < -phys.corner_angle:
                # run into a concave corner: it stops against it but for its way along the
                # corner (its kinetic energy, ~1e-7 J, is a few % of the surface energy it would
                # take to pull it out of the corner, gamma w^2 ~ 2e-6 J)
                el = wp.normalize(edge)
                v = wp.dot(v, el) * el
                d = wp.dot(d, el) * el
            f = g
            n = n2
            s = wetness(surf, g)
            x = xe - (wp.dot(n2, xe) - surf.plane[g]) * n2
            crossed += 1
        if crossed > 0:
            wp.atomic_add(led.counters, COUNT_CROSSINGS, crossed)
        x = settle_on_face(surf, f, x)
        if not done:
            wp.atomic_add(led.counters, COUNT_STUCK, 1)
            # its way used up max_crossings and took it less than half as far as its speed would:
            # it ping-pongs between the faces of a notch (a corner turn, then a pin, ...), caught
            # there: it rests (v = 0), not run in place at its speed for ever
            if wp.length(x - start) < 0.5 * wp.length(v) * dt:
                v = wp.vec3(0.0, 0.0, 0.0)
        v = v - wp.dot(v, n) * n
        speed = wp.length(v)

        # water: film exchange, evaporation, drying
        m_new = exchange_film(surf, phys, led, f, m, w, speed, dt)
        if phys.evaporation > 0.0:
            r = 0.5 * w
            m_dry = wp.max(m_new - phys.evaporation * wp.pi * r * r * dt, 0.0)
            wp.atomic_add(led.book, BOOK_EVAPORATED, wp.float64(m_new) - wp.float64(m_dry))
            m_new = m_dry
        if not (wp.isfinite(x) and wp.isfinite(v)):
            drops.status[i] = LOST
            wp.atomic_add(led.book, BOOK_LOST, wp.float64(m_new))
            if dirt.on != 0:
                wp.atomic_add(dirt.book, DIRT_LOST, drops.load[i])
            wp.atomic_add(led.counters, COUNT_NONFINITE, 1)
            drops.mass[i] = m_new
            return
        drops.face[i] = f
        drops.x[i] = x
        drops.v[i] = v
        drops.wet[i] = s
        # dirt: the water it leaves behind (film, vapour) leaves its share of the load there
        # (a trail, never a dump where it stops); it takes up the grime it runs over
        # (a drop at rest exchanges nothing: what it stands for is rain on its way, and a
        # pinned drop that kept washing its footprint would draw a dot)
        lay = wp.where(m_new < phys.min_mass, 1.0, wp.clamp((m - m_new) / m, 0.0, 1.0))
        r2 = 0.5 * w
        pick = wp.where(m_new < phys.min_mass or speed <= 0.0, 0.0, wp.pi * r2 * r2 * dt)
        # a sampled drop stands for its share's rain, which runs down the share as a sheet whose
        # runoff grows from nothing at the share's top: over the first ``spread`` of its way it
        # washes in proportion to the way it has run (a trail does not start at full strength
        # at its seed, a square top where a shelter ends)
        gathered = float(1.0)
        lead = drops.lead[i]
        spread = drops.spread[i]                     # 0 once it merged or a corner took it
        if lead > 0.0 and spread > 0.0:
            ran = wp.length(x - start)
            gathered = wp.clamp(1.0 - (lead - 0.5 * ran) / spread, 0.0, 1.0)
            drops.lead[i] = wp.max(lead - ran, 0.0)
        pick = pick * gathered
        # with footprint_distance > 0 the footprint (dirt, sink) waits until the drop has advanced
        # that far (net; a fraction of a fine cell: the steps between lie on the same cells), and
        # then stands for the steps since: their time moving, advance, laid share, pick-up
        foot_dt = dt
        foot_speed = speed
        flush = True
        if phys.footprint_distance > 0.0:
            lay = 1.0 - (1.0 - drops.pending_lay[i]) * (1.0 - lay)
            pick = drops.pending_pick[i] + pick
            foot_dt = drops.pending_dt[i] + wp.where(speed > 0.0, dt, 0.0)
            move = drops.pending_move[i] + (x - start)
            foot_dist = wp.length(move)
            foot_speed = wp.where(foot_dt > 0.0, foot_dist / foot_dt, 0.0)   # its mean over foot_dt
            ahead = float(gather) * dt * speed           # its advance until the next gather step
            flush = (foot_dist >= phys.footprint_distance or m_new < phys.min_mass
                     or (ahead <= 0.5 * phys.footprint_distance and foot_dist + ahead >= phys.footprint_distance))
            keep = wp.where(flush, 0.0, 1.0)
            drops.pending_lay[i] = keep * lay
            drops.pending_pick[i] = keep * pick
            drops.pending_dt[i] = keep * foot_dt
            drops.pending_move[i] = keep * move
        if flush:                                    # where the footprint kernels work
            foot.x[i] = x
            foot.n[i] = n
            foot.v[i] = v
            foot.width[i] = wp.max(w, spread)
            foot.weight[i] = gathered
        if dirt.on != 0 and flush and (lay > 0.0 or pick > 0.0):   # done by the footprint kernels
            foot.on[i] = FOOT_DIRT
            foot.lay[i] = lay
            foot.pick[i] = pick
        if m_new < phys.min_mass:                            # dried: the rest stays on the face
            wp.atomic_add(surf.film, f, wp.float64(m_new))
            drops.mass[i] = 0.0
            drops.status[i] = SPENT
            wp.atomic_add(led.counters, COUNT_DRIED, 1)
            return
        drops.mass[i] = m_new
        drops.slot[i] = f
        if phys.corner > 0.0:
            cn = corner_near(surf, phys, f, x, w)
            span = float(0.0)
            if cn[0] >= 0:
                span = filament_span(surf, phys, cn[0], cn[1], m_new)
            drops.span[i] = span
            cell = surf.corner_cell[cn[0]][cn[1]]
            if span > 0.0 and cell > 0.0:
                # a bead of a drip cell: it merges with the water of its cell, not along the line
                ta = surf.faces[cn[0]]
                va = surf.vertices[ta[cn[1]]]
                line_dir = wp.normalize(surf.vertices[ta[(cn[1] + 1) % 3]] - va)
                s0 = surf.corner_s0[cn[0]][cn[1]]
                s1 = surf.corner_s1[cn[0]][cn[1]]
                sj = wp.clamp(s0 + wp.sign(s1 - s0) * wp.dot(x - va, line_dir), wp.min(s0, s1) + 1.0e-6,
                              wp.max(s0, s1) - 1.0e-6)
                span = wp.min(span, 0.5 * cell)
                drops.span[i] = span
                drops.slot[i] = surf.corner_slot[cn[0]][cn[1]] + wp.max(int(wp.floor(sj / cell)), 0)
            elif span > 0.0:
                drops.slot[i] = surf.faces.shape[0] + surf.corner_chain[cn[0]][cn[1]]
        if not flush:
            return
        foot.on[i] = foot.on[i] | FOOT_SINK                  # the sink sees it (footprint kernel)
        foot.face[i] = f
        foot.mass[i] = m_new
        foot.speed[i] = foot_speed
        foot.dt[i] = foot_dt

    @wp.kernel(enable_backward=False, module=module)
    def footprint(foot: Footprint, sink_state: State):
        """(N, lanes): the sink, for every drop attached at the end of its step, on each lane."""
        i, lane = wp.tid()
        if (foot.on[i] & FOOT_SINK) != 0:
            wp.static(sink)(foot.x[i], foot.n[i], foot.face[i], foot.mass[i], foot.speed[i], foot.width[i],
                            foot.dt[i], foot.weight[i], sink_state, lane, foot.lanes)

    return {"step": step, "footprint": footprint, "State": State, "module": module}
