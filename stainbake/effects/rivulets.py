"""Effect ``rivulets``: the rain's runoff continued as drops running on the mesh, at texel scale.

The SPH water resolves about a particle (10-20 mm); a streak below a car's mirror is ~2 mm on a
1 m model.  This effect seeds surface drops (:mod:`stainbake.drops`) where the SPH rain reaches
the surface (in proportion to its arrival per area), in waves, so later drops find the film of
earlier ones; they run under gravity against contact-angle hysteresis, gather in concave
corners and drain along them, cross edges, detach at lower edges and undersides and land below,
and after the last wave run on until they stop (docs/physics.md 5.5).  Every step each attached
drop adds to the fine stain store (:mod:`stainbake.fine`, cells of a texel): its contact area x
time (``streak_wet``) and its water x distance (``streak_flow``), over the width its water runs
(its contact, or its sampling share until paths meet), scaled so the drops carry the SPH's
arrival rate.  ``streak_flow`` per area is the drops' runoff per width q_f (kg/(m s), as the
coarse flow channel's q).

The drops carry the insoluble dirt: the fine store's entries start with its pre-deposit, each
drop picks up the grime under it (at the pick-up rate times the water it stands for over the
exposure) and lays its load down with the water it leaves behind (a closed dirt ledger in the
report).  The look's ratio r (``streak_num`` / ``streak_den``) is the dirt the
drops left at a texel over its mean at the water's resolution (:func:`concentration_terms`): the
texel's insoluble deposit is its cell's times r.  The ``streak`` channel, 1 - exp(-q_f / (rain
rate x 0.1 m)) (the flow channel's curve), is the ``_streak.png`` map and raises the flow channel
where it is higher.

Acts in the expose stage (after the rain; its parameters never rerun the SPH); the fine cell is
``world.object_size / bake.texture_size``, so a new texture size reruns it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from stainbake.effects import dust
from stainbake.effects.base import Effect
from stainbake.kernels.fine import LAYERS, FineGrid, entry_centre, splat_column
from stainbake.params import param


@dataclass(frozen=True)
class Params:
    """How many drops run, for how long, and their size."""

    drops: int = param(10000, lo=0, hi=100_000_000, unit="",
                       doc="surface drops seeded (in waves) where the rain reaches the surface")
    waves: int = param(10, lo=1, hi=1000, unit="", doc="seeding waves: later drops follow earlier drops' film")
    duration: float = param(2.0, lo=0.0, hi=60.0, unit="s", doc="drop time over which the waves are seeded")
    lifetime: float = param(30.0, lo=0.0, hi=600.0, unit="s",
                            doc="after the last wave the drops run on until none moves (advances half a fine cell in 0.25 s), at most this long")
    drop_volume: float = param(30.0, lo=1.0, hi=1000.0, unit="uL",
                               doc="volume of a seeded drop (14 uL just runs on a vertical wall at k_w 2500)")
    seed: int = param(0, lo=0, hi=2**31 - 1, unit="", doc="drop seeding stream")


@wp.struct
class StreakSink:
    grid: FineGrid
    wet: wp.array(dtype=float)           # (K,) m^2 s: drop contact area x time
    flow: wp.array(dtype=float)          # (K,) kg m: drop water x distance
    rho: float                           # kg/m^3
    max_width: float                     # m: the widest drop contact (DropParams.max_width)


def make_streak_sink(store, params, device) -> StreakSink:
    """A :class:`StreakSink` over the fine store ``store`` on ``device``, its channels at zero,
    for drops of :class:`~stainbake.drops.DropParams` ``params``."""
    sink = StreakSink()
    sink.grid = store.to_warp(device)
    sink.wet = wp.zeros(store.entries, dtype=float, device=device)
    sink.flow = wp.zeros(store.entries, dtype=float, device=device)
    sink.rho = params.rho
    sink.max_width = params.max_width
    return sink


#: Points a drop's footprint is splatted at, across its contact width (a streak is as wide as
#: the drops that run it, not one cell).
FOOTPRINT = wp.constant(9)


#: The footprint across a drop's way is a Gaussian of standard deviation width / 2, cut at
#: +-width: exp(-GAUSS t^2), t = offset / width (a trail with soft edges, no box profile).
GAUSS = wp.constant(2.0)

#: Most points a drop's step is splatted at along its way (a fast drop moves more than a cell
#: a step: without them its trail would be a ladder of footprints).
ALONG = wp.constant(4)


@wp.func
def streak_sink(x: wp.vec3, n: wp.vec3, face: int, mass: float, speed: float, width: float, dt: float,
                weight: float, state: StreakSink, lane: int, lanes: int):
    """What a moving attached drop leaves in the fine store over dt (a step, or the steps since
    it last did, DropParams.footprint_distance): contact area x dt and m |v| dt, times
    ``weight`` (the share of the water a sampled drop stands for gathered under it: less than 1
    over the first spread of its way), spread over FOOTPRINT or more points (at most a cell
    apart) across the width w its water runs over (its contact width, or its sampling spread:
    :meth:`stainbake.drops.DropSim.seed`) with Gaussian weights (sigma w / 2, cut at +-w),
    perpendicular to the downhill direction in the face's plane, and, where the step is longer
    than half a cell, over up to ALONG points back along it (the downhill way it came); each
    point goes to its column's entries (:func:`stainbake.kernels.fine.splat_column`: it lies in
    the face's plane, off a curved surface).  Lane ``lane`` of ``lanes`` splats points lane,
    lane + lanes, ... of the along x across points."""
    if speed <= 0.0:
        return                                          # at rest: no runoff (and no dot of wet time)
    w = wp.min(2.0 * wp.pow(3.0 * mass / (2.0 * wp.pi * state.rho), 1.0 / 3.0), state.max_width)
    contact = 0.25 * wp.pi * w * w                     # its contact area, m^2
    w = width                                           # the width its water runs over
    down = wp.vec3(0.0, 0.0, -1.0)
    downhill = down - wp.dot(down, n) * n
    across = wp.cross(n, downhill)
    if wp.length(across) < 1.0e-6:                     # a level face: any direction in it
        across = wp.cross(n, wp.vec3(1.0, 0.0, 0.0))
        if wp.length(across) < 1.0e-6:
            across = wp.cross(n, wp.vec3(0.0, 1.0, 0.0))
    across = wp.normalize(across)
    back = wp.vec3(0.0, 0.0, 0.0)
    if wp.length(downhill) > 1.0e-6:
        back = -wp.normalize(downhill)
    step = speed * dt
    along = wp.clamp(int(wp.ceil(2.0 * step * state.grid.inv_cell)), 1, ALONG)
    points = wp.clamp(int(wp.ceil(2.0 * w * state.grid.inv_cell)), FOOTPRINT, 8 * FOOTPRINT)
    total = float(0.0)
    for k in range(points):
        t = 2.0 * (float(k) + 0.5) / float(points) - 1.0
        total += wp.exp(-GAUSS * t * t)
    for q in range(lane, along * points, lanes):           # point k across at point j along
        j = q // points
        k = q - j * points
        pj = x + ((float(j) + 0.5) / float(along) - 0.5) * step * back
        t = 2.0 * (float(k) + 0.5) / float(points) - 1.0           # -1 .. 1 across
        share = weight * wp.exp(-GAUSS * t * t) / (total * float(along))
        p = pj + (t * w) * across
        splat_column(state.grid, state.wet, state.flow, p, n, share * contact * dt, share * mass * speed * dt)


@wp.func
def ratio_at(top: wp.array4d(dtype=float), bottom: wp.array4d(dtype=float), lower: wp.vec3d,
             voxel: wp.float64, p: wp.vec3d, s: int) -> wp.float64:
    """The trilinear read of ``top`` over that of ``bottom`` (two-sided fields (SIDES, nx, ny,
    nz), cell centres at lower + voxel (i, j, k)) at p (m) on side s; 0 where ``bottom`` reads 0
    or p lies outside the grid (as :func:`stainbake.grid.trilinear` with outside 0, in the same
    float64 arithmetic)."""
    shape = wp.vec3i(top.shape[1], top.shape[2], top.shape[3])
    base = wp.vec3i()
    frac = wp.vec3d()
    for a in range(3):
        idx = (p[a] - lower[a]) / voxel
        last = wp.float64(shape[a] - 1)
        if idx < wp.float64(0.0) or idx > last:
            return wp.float64(0.0)
        idx = wp.min(idx, last - wp.float64(1.0e-9))
        b = wp.min(int(wp.floor(idx)), shape[a] - 2)
        base[a] = b
        frac[a] = idx - wp.float64(b)
    num = wp.float64(0.0)
    den = wp.float64(0.0)
    for c in range(8):
        dx = c >> 2
        dy = (c >> 1) & 1
        dz = c & 1
        wx = wp.where(dx == 1, frac[0], wp.float64(1.0) - frac[0])
        wy = wp.where(dy == 1, frac[1], wp.float64(1.0) - frac[1])
        wz = wp.where(dz == 1, frac[2], wp.float64(1.0) - frac[2])
        w = wx * wy * wz
        num += w * wp.float64(top[s, base[0] + dx, base[1] + dy, base[2] + dz])
        den += w * wp.float64(bottom[s, base[0] + dx, base[1] + dy, base[2] + dz])
    return wp.where(den > wp.float64(0.0), num / wp.max(den, wp.float64(1.0e-30)), wp.float64(0.0))


@wp.struct
class EntryLattice:
    """The fine store's entries (block directory, keys, origin and cell in float64) and the
    stain grid they are read on (lower, voxel, shape); see :func:`entry_slots`."""

    block_start: wp.array(dtype=int)
    local: wp.array(dtype=int)
    by: int
    bz: int
    origin: wp.vec3d
    cell: wp.float64
    lower: wp.vec3d
    voxel: wp.float64
    shape: wp.vec3i


@wp.kernel(enable_backward=False)
def entry_slots(g: EntryLattice, reference: wp.array(dtype=wp.vec3d), sided: int, slot: wp.array(dtype=int)):
    """(blocks,): each entry's two-sided slot of the stain grid: the cell nearest its cell's
    centre (clipped to the grid) + ncell x its side (1 where its layer's axis points against the
    cell's ``reference`` normal (ncell,), when ``sided``)."""
    b = wp.tid()
    ncell = g.shape[0] * g.shape[1] * g.shape[2]
    for e in range(g.block_start[b], g.block_start[b + 1]):
        p = entry_centre(g.origin, g.cell, g.by, g.bz, b, g.local[e])
        ijk = wp.vec3i()
        for a in range(3):
            ijk[a] = wp.clamp(int(wp.rint((p[a] - g.lower[a]) / g.voxel)), 0, g.shape[a] - 1)
        c = (ijk[0] * g.shape[1] + ijk[1]) * g.shape[2] + ijk[2]
        side = int(0)
        if sided != 0:
            layer = g.local[e] % LAYERS
            along = reference[c][layer // 2]
            if layer % 2 == 1:
                along = -along
            side = wp.where(along < wp.float64(0.0), 1, 0)
        slot[e] = c + side * ncell


@wp.kernel(enable_backward=False)
def entry_ratio(g: EntryLattice, top: wp.array4d(dtype=float), bottom: wp.array4d(dtype=float),
                slot: wp.array(dtype=int), out: wp.array(dtype=wp.float64)):
    """(blocks,): :func:`ratio_at` at each entry's cell centre on its slot's side."""
    b = wp.tid()
    ncell = g.shape[0] * g.shape[1] * g.shape[2]
    for e in range(g.block_start[b], g.block_start[b + 1]):
        p = entry_centre(g.origin, g.cell, g.by, g.bz, b, g.local[e])
        out[e] = ratio_at(top, bottom, g.lower, g.voxel, p, slot[e] // ncell)


#: The prior of :func:`concentration`, as a share of the drops' mean runoff per area.
PRIOR_SHARE = 0.05


def concentration_terms(store, flow: np.ndarray, spec, reference: np.ndarray | None,
                        sigma: float, base: np.ndarray | None = None, device="cpu") -> tuple[np.ndarray, np.ndarray]:
    """The amounts per entry (K,) whose per-area reads give r's numerator and denominator, so a
    texel reads r as the ratio of two reads with the same weights (the entries' sampled areas
    cancel): (flow + prior area, (mean + prior) area).

    r: the drops' runoff per area over its mean at the water's resolution.

    The mean: the entries' runoff and area summed into the stain grid's two-sided slots (the slot
    of the entry's cell centre, the side of its layer against the cell's reference normal),
    blurred within each side with sigma ``sigma`` m, their ratio read trilinearly at the entry;
    r = (q + prior) / (mean + prior), the prior PRIOR_SHARE of the drops' mean runoff (r = 1 where
    no drop ran near).  The area-weighted mean of r over a stain cell is about 1: the drops say
    where the cell's runoff goes, not how much there is."""
    from stainbake.grid import SIDES, sided_shape
    from stainbake.stain import _masked_blur

    shape = tuple(spec.shape)
    ncell = int(np.prod(shape))
    lattice = EntryLattice()
    lattice.block_start = wp.array(store.block_start.astype(np.int32), dtype=int, device=device)
    lattice.local = wp.array(store.local.astype(np.int32), dtype=int, device=device)
    _, lattice.by, lattice.bz = store.blocks
    lattice.origin = wp.vec3d(*[float(v) for v in store.origin])
    lattice.cell = float(store.cell)
    lattice.lower = wp.vec3d(*[float(v) for v in spec.lower])
    lattice.voxel = float(spec.voxel_size)
    lattice.shape = wp.vec3i(*shape)
    blocks = len(store.block_start) - 1
    normals = np.zeros((1, 3)) if reference is None else np.asarray(reference, np.float64).reshape(-1, 3)
    slot_wp = wp.empty(store.entries, dtype=int, device=device)
    wp.launch(entry_slots, dim=blocks, device=device, inputs=[
        lattice, wp.array(normals, dtype=wp.vec3d, device=device), int(reference is not None), slot_wp])
    slot = slot_wp.numpy()
    area = store.area.astype(np.float64) if base is None else np.asarray(base, np.float64)
    slot_flow = np.bincount(slot, weights=flow, minlength=SIDES * ncell).reshape(sided_shape(spec))
    slot_area = np.bincount(slot, weights=area, minlength=SIDES * ncell).reshape(sided_shape(spec))
    mask = slot_area > 0
    cells = sigma / spec.voxel_size
    blurred_flow = _masked_blur(slot_flow.astype(np.float32), mask, cells)
    blurred_area = _masked_blur(slot_area.astype(np.float32), mask, cells)
    # read as a ratio of two reads (cells off the surface count in neither), on ``device``
    q_mean = wp.zeros(store.entries, dtype=wp.float64, device=device)
    wp.launch(entry_ratio, dim=blocks, device=device, inputs=[
        lattice, wp.array(blurred_flow, dtype=float, device=device), wp.array(blurred_area, dtype=float, device=device),
        slot_wp, q_mean])
    q_mean = q_mean.numpy()
    # where few drops ran the sample says little: shrink r toward 1 with a prior of PRIOR_SHARE of
    # the drops' mean runoff (r -> 1 smoothly where the local mean falls below it, no edge where
    # the blur's reach ends)
    wetted = q_mean > 0
    prior = PRIOR_SHARE * (float(np.average(q_mean[wetted], weights=area[wetted])) if wetted.any() else 0.0)
    return flow + prior * area, (q_mean + prior) * area


def concentration(store, flow: np.ndarray, spec, reference: np.ndarray | None, sigma: float,
                  base: np.ndarray | None = None, device="cpu") -> np.ndarray:
    """r per fine entry (K,) (see :func:`concentration_terms`): numerator over denominator."""
    num, den = concentration_terms(store, flow, spec, reference, sigma, base, device)
    return num / np.maximum(den, 1e-30)


def pre_deposit(store, density: float, upward_gain: float) -> np.ndarray:
    """The insoluble pre-deposit per fine entry (K,) kg, as the exposure's per stain cell:
    density x area x (1 + upward_gain max(n_z, 0)), n_z of the entry's layer axis (the +z
    layer holds the up-facing share of the surface's area: n_z is 1 there, <= 0 elsewhere)."""
    from stainbake.fine import LAYERS, UP_LAYER

    up = (store.local % LAYERS == UP_LAYER).astype(np.float64)
    return density * store.area.astype(np.float64) * (1.0 + upward_gain * up)


def rain_directions(effects: dict) -> np.ndarray:
    """The unit directions (K, 3) the rain falls along, one per wind direction, as the emitter
    sends it (``sim.emitter.rain_velocities``: the wind effect's drift included)."""
    from stainbake.effects import enabled
    from stainbake.sim.emitter import rain_velocities

    rain = effects.get("rain")
    if rain is None:
        return np.array([[0.0, 0.0, -1.0]])
    velocity = rain_velocities(rain, enabled(effects), math.inf)
    return velocity / np.linalg.norm(velocity, axis=1, keepdims=True)


def rain_exposure(normals: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """How much of the rain falling along ``directions`` (K, 3) unit, equal shares, a surface of
    unit ``normals`` (P, 3) faces: mean over k of max(0, -d_k . n), (P,) (the projected area per
    area: 1 for a roof under vertical rain, sin(lean) for a wall leaning back)."""
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    return np.maximum(-(np.asarray(normals, np.float64) @ d.T), 0.0).mean(axis=1)


def arrival_per_area(cells: np.ndarray, arrival: np.ndarray, area: np.ndarray, spec):
    """The rain's arrival per area at points: a function (P, 3) m -> (P,) kg/(m^2 s).  The
    arrival (K,) kg/s and the surface area (K,) m^2 of the stain cells ``cells`` (K,) (flat
    indices into ``spec``'s grid, repeats summed) are each read trilinearly and divided (cells
    off the surface count in neither; 0 where no surface is near): the nearest cell's value would
    start the drops' trails at the cells' edges, a staircase where a shelter ends."""
    from stainbake.grid import trilinear

    shape = tuple(spec.shape)
    ncell = int(np.prod(shape))
    kg = np.bincount(cells, weights=arrival, minlength=ncell).reshape(shape)
    m2 = np.bincount(cells, weights=area, minlength=ncell).reshape(shape)

    def at(points):
        num, den = trilinear(kg, spec, points), trilinear(m2, spec, points)
        return np.where(den > 0, num / np.maximum(den, 1e-300), 0.0)
    return at


def within_cell_share(cell: np.ndarray, exposure: np.ndarray) -> np.ndarray:
    """A cell's rain shared among its area-uniform samples (cell (P,) their cells, exposure (P,)
    :func:`rain_exposure`) as their exposure over the cell's mean exposure, (P,): the rain lands
    on the faces that face it (a stain cell holding a roof's edge and the wall under it gives the
    wall its lean's share, not the roof's), the cell's total kept; 1 (area-uniform) in a cell
    facing away from all of it (its arrival came another way: splashes, the water's smoothing)."""
    cell = np.asarray(cell)
    _, slot, count = np.unique(cell, return_inverse=True, return_counts=True)
    mean = np.bincount(slot, weights=exposure) / count
    own = mean[slot]
    return np.where(own > 0, exposure / np.maximum(own, 1e-300), 1.0)


def seed_points(vertices: np.ndarray, faces: np.ndarray, weight_at, count: int,
                rng: np.random.Generator, waves: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points on the mesh drawn in proportion to area x ``weight_at(points, normals)`` (P,) ->
    (points (count, 3), faces (count,)); (0-size arrays when the weight is zero everywhere).

    A stratified draw: 4 ``count`` candidates uniform by area, ordered along a Morton curve
    (:func:`stainbake.drops.spatial_order`), one taken each 1/count of their cumulative weight
    from a random start (systematic resampling), so the points cover the surface evenly and none
    is taken twice unless it alone holds more than 1/count of the weight (independent draws with
    replacement put ~1/8 of the drops on another's point: pairs that merge where they start and
    run as one narrow rivulet, a streak the rain did not make, beside gaps no drop washes).
    Returned so that ``np.array_split(..., waves)`` gives ``waves`` groups that are each a
    stratified draw (every ``waves``-th point along the curve)."""
    from stainbake.drops import spatial_order
    from stainbake.mesh import face_geometry, points_on_faces

    tri, area, normals = face_geometry(vertices, faces)
    if count <= 0 or area.sum() <= 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    candidates = 4 * count
    face = rng.choice(len(area), size=candidates, p=area / area.sum())
    points = points_on_faces(tri, face, rng.random(candidates), rng.random(candidates))
    w = np.maximum(np.asarray(weight_at(points, normals[face]), np.float64), 0.0)
    if w.sum() <= 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    order = spatial_order(points)
    cumulative = np.cumsum(w[order])
    at = (rng.random() + np.arange(count)) * (cumulative[-1] / count)
    pick = order[np.minimum(np.searchsorted(cumulative, at, side="right"), candidates - 1)]
    groups = max(int(waves), 1)
    pick = pick[np.concatenate([np.arange(j, count, groups) for j in range(groups)])]
    return points[pick], face[pick]


#: Steps between the checks of whether any drop still moves once every wave is seeded.
SETTLE_CHUNK = 250


def moving(sim, since: np.ndarray | None = None, rest: float = 0.0) -> int:
    """Drops still on their way: airborne, or attached and advanced more than ``rest`` m since
    positions ``since`` (N, 3) (a drop jittering in a corner advances nothing); without
    ``since``, attached with a non-zero speed (a pinned drop's speed is exactly 0,
    :func:`stainbake.kernels.drops.new_velocity`)."""
    st = sim.state()
    if since is None:
        on_way = np.linalg.norm(st.velocity, axis=1) > 0
    else:
        on_way = np.linalg.norm(st.position - since, axis=1) > rest
    return int(((st.status == 1) | ((st.status == 0) & on_way)).sum())


class Rivulets(Effect):
    name = "rivulets"
    Params = Params
    stage = "expose"
    channel_names = ("streak",)
    expose_in_thread = False          # drives the device for tens of seconds: the bake's thread

    def expose(self, p: Params, context) -> dict:
        from stainbake.drops import DropMesh, DropParams, DropSim, spatial_order

        clock = time.perf_counter()
        phases = {}                                     # s: where the effect's time goes

        def lap(name):
            nonlocal clock
            now = time.perf_counter()
            phases[name] = round(now - clock, 3)
            clock = now

        vertices, faces = context.mesh
        store = context.fine_store()
        lap("fine_store")
        water = context.water
        arrival = water.arrival                        # kg/s per slot
        ncell = int(np.prod(water.spec.shape))
        spec = water.spec
        per_area = arrival_per_area(water.cells % ncell, arrival, water.area, spec)
        directions = rain_directions(context.effects)

        def arrival_at(points, normals):
            ijk = np.clip(np.rint((points - spec.lower) / spec.voxel_size).astype(np.int64), 0,
                          np.asarray(spec.shape) - 1)
            cell = np.ravel_multi_index(ijk.T, spec.shape)
            return per_area(points) * within_cell_share(cell, rain_exposure(normals, directions))

        rng = np.random.default_rng(p.seed)
        total_arrival = float(arrival.sum())            # kg/s of rain reaching the surface
        points, face = seed_points(vertices, faces, arrival_at, p.drops, rng, p.waves)
        report = {"drops": int(len(points)), "fine_cell_m": store.cell, "fine_entries": store.entries}
        if len(points) == 0 or p.duration <= 0 or total_arrival <= 0:
            store.channels.setdefault("streak_flow", np.zeros(store.entries, np.float32))
            return {"report": report}
        k_w = getattr(context.effects.get("adhesion"), "k_w", 2500.0)
        # a drop's footprint is done each half fine cell it runs, not each step (drops move
        # a median 0.075 mm a 1 ms step on the bunny, a sixth of a cell at 2048 px: the steps
        # between splat the same cells)
        params = DropParams(k_w=k_w, footprint_distance=0.5 * store.cell)

        device = context.device
        sink = make_streak_sink(store, params, device)
        mass = p.drop_volume * 1e-9 * params.rho
        # faces of at most two contact widths: a face is the drops' memory of wetted ground and
        # the neighbourhood they merge in, so it must be about a drop's size, not the model's
        from stainbake.drops import contact_width

        mesh = DropMesh(vertices, faces, max_edge=2.0 * float(contact_width(mass, params.rho)))
        # the water a simulated drop stands for over the exposure: the rain's arrival x the
        # exposure's seconds over the drops' water
        represents = total_arrival * context.seconds / max(len(points) * mass, 1e-30)
        dirt_params = context.effects.get("insoluble_dirt")
        initial = None
        dirt = None
        if dirt_params is not None and represents > 0:
            from stainbake.drops import make_dirt

            # the ground holds the pre-deposit and the dust landed over the exposure (effect dust;
            # as if it had all landed first: the drops say where a cell's dirt goes, not how much)
            landed = dust.density(context.effects, context.world)
            initial = pre_deposit(store, dirt_params.initial_density + landed, dirt_params.upward_gain)
            dirt = make_dirt(store, initial, dirt_params.pickup_rate * represents, device)
        sim = DropSim(mesh, params, device=device, sink=streak_sink, sink_state=sink, dirt=dirt)
        lap("setup")
        # each seeded drop stands for the rain on its share of the wetted surface: until paths
        # meet (merge, corner) its water runs spread over that share's width, not in one trail
        # (the trails of independent drops are a sampling of the rain, not streaks)
        from stainbake.mesh import face_geometry

        _, face_area, _ = face_geometry(vertices, faces)
        wetted = float(face_area.sum())
        spread = math.sqrt(wetted / max(len(points), 1))
        steps = max(int(math.ceil(p.duration / params.dt / p.waves)), 1)
        for wave in np.array_split(np.arange(len(points)), p.waves):
            wave = wave[spatial_order(points[wave])]    # neighbouring threads, neighbouring drops
            if len(wave):
                sim.seed(points[wave], np.full(len(wave), mass), spread=spread)
            sim.run(steps)
        # a trail ends where its drop stops (pinned, dried, fallen off), not where the clock does;
        # a drop that advanced less than its footprint distance in a chunk is at rest (it draws
        # nothing new: its footprint waits for that advance)
        settle = 0
        before = None
        while settle * params.dt < p.lifetime and moving(sim, before, params.footprint_distance) > 0:
            before = sim.state().position
            sim.run(SETTLE_CHUNK)
            settle += SETTLE_CHUNK
        seconds = (steps * p.waves + settle) * params.dt
        lap("drops")
        # the drops stand for the rain's arrival: scale their water to it, per second of drop time
        scale = total_arrival / max(len(points) * mass / seconds, 1e-30) / seconds
        flow = sink.flow.numpy().astype(np.float64) * scale
        store.channels["streak_flow"] = flow.astype(np.float32)
        store.channels["streak_wet"] = (sink.wet.numpy() * scale).astype(np.float32)
        dirt_ledger = sim.dirt_ledger()
        if dirt is not None:
            final = dirt.ground.numpy()                  # the ground after the drops, kg per entry
            num, den = concentration_terms(store, final, spec, context.reference, context.sigma, base=initial,
                                           device=device)
            store.channels["streak_num"], store.channels["streak_den"] = num.astype(np.float32), den.astype(np.float32)
            report["dirt_kg"] = dirt_ledger
            report["dirt_ledger_relative_error"] = dirt_ledger["relative"]
        lap("concentration")
        ledger = sim.ledger()
        report["drop_faces"] = int(len(mesh.faces))
        report["drop_spread_m"] = spread
        report.update({"steps": int(steps * p.waves + settle), "seconds": seconds,
                       "still_moving": moving(sim, before, params.footprint_distance), "drop_mass_kg": mass,
                       "scale": scale, "counters": sim.counters(),
                       "water_ledger_relative_error": ledger["relative"], "water_kg": {
                           k: ledger[k] for k in ("seeded", "attached", "airborne", "film", "lost")},
                       "phase_seconds": phases})
        return {"report": report}

    def map_names(self):
        return {"streak": "streak"}


EFFECT = Rivulets()
