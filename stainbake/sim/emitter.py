"""The rain emitter: where, how fast and how often rain enters the domain (effect ``rain``)."""

from __future__ import annotations

import numpy as np
import warp as wp

from stainbake.kernels import sph


def cluster_offsets(l0: float) -> np.ndarray:
    """27 offsets of a 3x3x3 lattice (spacing l0), nearest the centre first: (27, 3) m."""
    grid = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], float)
    order = np.argsort((grid ** 2).sum(1), kind="stable")
    return (grid[order] * l0).astype(np.float32)


def rain_velocity(rain, effects: list, speed_cap: float) -> np.ndarray:
    """Emission velocity (3,) m/s: ``rain.speed`` along ``rain.direction``, changed by the
    effects (``Effect.rain_velocity``, e.g. wind), kept falling and capped at ``speed_cap``.
    effects: [(Effect, Params)]."""
    velocity = np.asarray(rain.direction, float)
    velocity = velocity / np.linalg.norm(velocity) * rain.speed
    for effect, params in effects:
        velocity = effect.rain_velocity(params, velocity)
    if velocity[2] >= -1e-3:
        velocity[2] = -max(rain.speed, 0.1)
    speed = float(np.linalg.norm(velocity))
    if speed > speed_cap:
        velocity *= speed_cap / speed
    return velocity


def make_rain(model, params, velocity: np.ndarray, seed: int, distance: np.ndarray, alloc):
    """The emitter of ``params`` (effect ``rain``) for ``model``: returns (sph.Rain, drops per
    second, a JSON-able description).

    Faces of the emission box (the domain inset by l0/2, its top lowered to ``emit_height``
    above the object): the top rectangle over the footprint (+ margin), shifted upwind by the
    drift of slanted rain, and the upwind side faces.  ``rate`` is the flux through a plane
    perpendicular to the rain, so face f receives rate |v.n_f| / |v| per m^2.
    distance: wall distance at the surface cell centres (m), (ncell,), for the footprint.
    """
    surface, wall, l0 = model.surface, model.wall, model.l0
    centres = surface.centres().reshape(-1, 3)
    solid = centres[distance <= 0.5 * surface.voxel_size]
    inset = 0.5 * l0
    lo = wall.spec.lower + inset
    hi = wall.spec.upper - inset
    if len(solid) == 0:
        foot_lo, foot_hi, z_top, z_bottom = lo[:2], hi[:2], hi[2], lo[2]
    else:
        foot_lo, foot_hi = solid[:, :2].min(0), solid[:, :2].max(0)
        z_top, z_bottom = solid[:, 2].max(), solid[:, 2].min()
    z = float(np.clip(z_top + params.emit_height, lo[2] + inset, hi[2]))
    unit = velocity / np.linalg.norm(velocity)
    slope = -velocity[:2] / abs(velocity[2])               # horizontal shift per metre of fall
    drifts = [slope * max(z - z_top, 0.0), slope * max(z - z_bottom, 0.0)]
    top_lo = np.maximum(np.minimum(*(foot_lo + dr for dr in drifts)) - params.margin, lo[:2])
    top_hi = np.minimum(np.maximum(*(foot_hi + dr for dr in drifts)) + params.margin, hi[:2])
    size = np.maximum(top_hi - top_lo, 0.0)
    faces = [(np.array([top_lo[0], top_lo[1], z]), np.array([size[0], 0, 0]),
              np.array([0, size[1], 0]), abs(unit[2]) * size[0] * size[1])]
    height = z - lo[2]
    for axis in (0, 1):
        other = 1 - axis
        origin = lo.copy()
        origin[2] = lo[2]
        if unit[axis] < 0:
            origin[axis] = hi[axis]
        u = np.zeros(3)
        u[other] = hi[other] - lo[other]
        w = np.array([0.0, 0.0, height])
        faces.append((origin, u, w, abs(unit[axis]) * u[other] * height))
    area = np.array([f[3] for f in faces])                # perpendicular-flux areas, m^2
    cdf = np.cumsum(area) / max(area.sum(), 1e-30)
    rain = sph.Rain()
    rain.face_origin = wp.mat33(*np.stack([f[0] for f in faces]).ravel())
    rain.face_u = wp.mat33(*np.stack([f[1] for f in faces]).ravel())
    rain.face_v = wp.mat33(*np.stack([f[2] for f in faces]).ravel())
    rain.face_cdf = wp.vec3(*cdf)
    rain.velocity = wp.vec3(*velocity)
    rain.seed = seed
    rain.drop_particles = params.drop_particles
    rain.offsets = alloc("drop_offsets", cluster_offsets(l0), dtype=wp.vec3)
    drops_per_second = params.rate * float(area.sum()) / (model.mass * params.drop_particles)
    rain.drops_per_second = max(drops_per_second, 1e-30)
    rain.water = model.mass
    info = {"top_lo": top_lo.tolist(), "top_hi": top_hi.tolist(), "z": z,
            "face_areas_m2": area.tolist(), "velocity": velocity.tolist(),
            "drops_per_second": drops_per_second}
    return rain, drops_per_second, info
