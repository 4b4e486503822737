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


def rain_velocities(rain, effects: list, speed_cap: float) -> np.ndarray:
    """Emission velocities (azimuths, 3) m/s, one per wind direction of the rain
    (``rain.directions()``): ``rain.speed`` along it, changed by the effects
    (``Effect.rain_velocity``, e.g. wind), kept falling and capped at ``speed_cap``.
    effects: [(Effect, Params)]."""
    out = []
    for direction in rain.directions():
        velocity = direction * rain.speed
        for effect, params in effects:
            velocity = effect.rain_velocity(params, velocity)
        if velocity[2] >= -1e-3:
            velocity[2] = -max(rain.speed, 0.1)
        speed = float(np.linalg.norm(velocity))
        if speed > speed_cap:
            velocity *= speed_cap / speed
        out.append(velocity)
    return np.array(out)


def emission_faces(velocity: np.ndarray, lo, hi, foot_lo, foot_hi, z: float, z_top: float,
                   z_bottom: float, margin: float) -> list:
    """Faces where rain of ``velocity`` (3,) m/s enters the emission box [lo, hi] (its top at
    ``z``): the top rectangle over the footprint (+ ``margin``) shifted upwind by the drift of
    slanted rain, and the two upwind side faces.  Returns [(origin, u, v, area)] with ``area`` the
    face's area projected perpendicular to the rain (m^2; 0 for a face the rain does not cross)."""
    unit = velocity / np.linalg.norm(velocity)
    slope = -velocity[:2] / abs(velocity[2])               # horizontal shift per metre of fall
    drifts = [slope * max(z - z_top, 0.0), slope * max(z - z_bottom, 0.0)]
    top_lo = np.maximum(np.minimum(*(foot_lo + dr for dr in drifts)) - margin, lo[:2])
    top_hi = np.minimum(np.maximum(*(foot_hi + dr for dr in drifts)) + margin, hi[:2])
    size = np.maximum(top_hi - top_lo, 0.0)
    faces = [(np.array([top_lo[0], top_lo[1], z]), np.array([size[0], 0, 0]),
              np.array([0, size[1], 0]), abs(unit[2]) * size[0] * size[1])]
    height = z - lo[2]
    for axis in (0, 1):
        other = 1 - axis
        origin = lo.copy()
        if unit[axis] < 0:
            origin[axis] = hi[axis]
        u = np.zeros(3)
        u[other] = hi[other] - lo[other]
        w = np.array([0.0, 0.0, height])
        faces.append((origin, u, w, abs(unit[axis]) * u[other] * height))
    return faces


def make_rain(model, params, velocities: np.ndarray, seed: int, distance: np.ndarray, alloc):
    """The emitter of ``params`` (effect ``rain``) for ``model``: returns (sph.Rain, drops per
    second, a JSON-able description).

    Per wind direction (a row of ``velocities``, (azimuths, 3) m/s, each an equal share of the
    rain), the faces of :func:`emission_faces` on the emission box (the domain inset by l0/2, its
    top lowered to ``emit_height`` above the object).  ``rate`` is the flux through a plane
    perpendicular to the rain, so face f receives rate |v.n_f| / |v| / azimuths per m^2.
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
    velocities = np.atleast_2d(np.asarray(velocities, float))
    faces, face_velocity = [], []
    for velocity in velocities:
        for origin, u, v, area in emission_faces(velocity, lo, hi, foot_lo, foot_hi, z, z_top,
                                                 z_bottom, params.margin):
            if area > 1e-12:                      # m^2: not the round-off of a face the rain runs along
                faces.append((origin, u, v, area / len(velocities)))
                face_velocity.append(velocity)
    area = np.array([f[3] for f in faces])                # perpendicular-flux areas, m^2
    cdf = np.cumsum(area) / max(area.sum(), 1e-30)
    cdf[-1] = 1.0
    def vec(name, rows):
        return alloc(name, np.asarray(rows, np.float32).reshape(-1, 3), dtype=wp.vec3)

    rain = sph.Rain()
    rain.face_origin = vec("rain_face_origin", [f[0] for f in faces])
    rain.face_u = vec("rain_face_u", [f[1] for f in faces])
    rain.face_v = vec("rain_face_v", [f[2] for f in faces])
    rain.face_velocity = vec("rain_face_velocity", face_velocity)
    rain.face_cdf = alloc("rain_face_cdf", cdf.astype(np.float32), dtype=float)
    rain.face_count = len(faces)
    rain.seed = seed
    rain.drop_particles = params.drop_particles
    rain.offsets = alloc("drop_offsets", cluster_offsets(l0), dtype=wp.vec3)
    drops_per_second = params.rate * float(area.sum()) / (model.mass * params.drop_particles)
    rain.drops_per_second = max(drops_per_second, 1e-30)
    rain.water = model.mass
    info = {"z": z, "faces": [{"origin": f[0].tolist(), "u": f[1].tolist(), "v": f[2].tolist(),
                               "area_m2": float(f[3])} for f in faces],
            "face_areas_m2": area.tolist(), "velocities": velocities.tolist(),
            "drops_per_second": drops_per_second}
    return rain, drops_per_second, info
