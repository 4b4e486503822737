"""Effect ``rivulets``: the rain's runoff continued as drops running on the mesh, at texel scale.

The SPH water resolves about a particle (10-20 mm); a streak below a car's mirror is ~2 mm on a
1 m model.  This effect seeds surface drops (:mod:`stainbake.drops`) where the SPH rain reaches
the surface (in proportion to its arrival per area), in waves, so later drops find the film of
earlier ones and follow their paths into rivulets; they run under gravity against contact-angle
hysteresis, cross edges, detach at lower edges and undersides and land below.  Every step each
attached drop adds to the fine stain store (:mod:`stainbake.fine`, cells of a texel): its
contact area x time (``streak_wet``) and its water x distance (``streak_flow``), scaled so the
drops carry the SPH's arrival rate.  ``streak_flow`` per area is the drops' runoff per width
q_f (kg/(m s), as the coarse flow channel's q).

The look (resample): the ``streak`` channel is 1 - exp(-q_f / (rain rate x 0.1 m)), the flow
channel's curve; where streaks run, dirt is washed (each dirt channel x (1 - wash x streak)) and
the surface reads as flowed over (flow = max(flow, streak)); the ``_streak.png`` map is written.
**Choice** (v1): the drops wash but do not yet carry dirt to where they stop.

Acts in the expose stage (after the rain; its parameters never rerun the SPH); the fine cell is
``world.object_size / bake.texture_size``, so a new texture size reruns it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from stainbake.effects.base import Effect
from stainbake.kernels.fine import FineGrid, splat
from stainbake.params import param


@dataclass(frozen=True)
class Params:
    """How many drops run, how long, their size, and how much their streaks wash."""

    drops: int = param(10000, lo=0, hi=100_000_000, unit="",
                       doc="surface drops seeded (in waves) where the rain reaches the surface")
    waves: int = param(10, lo=1, hi=1000, unit="", doc="seeding waves: later drops follow earlier drops' film")
    duration: float = param(2.0, lo=0.0, hi=60.0, unit="s", doc="drop time simulated")
    drop_volume: float = param(30.0, lo=1.0, hi=1000.0, unit="uL",
                               doc="volume of a seeded drop (14 uL just runs on a vertical wall at k_w 2500)")
    wash: float = param(0.8, lo=0.0, hi=1.0, unit="",
                        doc="dirt removed under a full streak (the look: dirt x (1 - wash x streak))")
    seed: int = param(0, lo=0, hi=2**31 - 1, unit="", doc="drop seeding stream")


@wp.struct
class StreakSink:
    grid: FineGrid
    wet: wp.array(dtype=float)           # (K,) m^2 s: drop contact area x time
    flow: wp.array(dtype=float)          # (K,) kg m: drop water x distance
    rho: float                           # kg/m^3


#: Points a drop's footprint is splatted at, across its contact width (a streak is as wide as
#: the drops that run it, not one cell).
FOOTPRINT = wp.constant(5)


@wp.func
def streak_sink(x: wp.vec3, n: wp.vec3, face: int, mass: float, speed: float, dt: float,
                state: StreakSink):
    """What an attached drop leaves each step in the fine store: contact area x dt and m |v| dt,
    spread evenly over FOOTPRINT points across its contact width w (perpendicular to the
    downhill direction, in the face's plane)."""
    w = 2.0 * wp.pow(3.0 * mass / (2.0 * wp.pi * state.rho), 1.0 / 3.0)
    down = wp.vec3(0.0, 0.0, -1.0)
    downhill = down - wp.dot(down, n) * n
    across = wp.cross(n, downhill)
    if wp.length(across) < 1.0e-6:                     # a level face: any direction in it
        across = wp.cross(n, wp.vec3(1.0, 0.0, 0.0))
        if wp.length(across) < 1.0e-6:
            across = wp.cross(n, wp.vec3(0.0, 1.0, 0.0))
    across = wp.normalize(across)
    share = 1.0 / float(FOOTPRINT)
    for k in range(FOOTPRINT):
        offset = (float(k) + 0.5) * share - 0.5           # -0.4 .. 0.4 of the width
        p = x + (offset * w) * across
        splat(state.grid, state.wet, p, n, share * 0.25 * wp.pi * w * w * dt)
        splat(state.grid, state.flow, p, n, share * mass * speed * dt)


def seed_points(vertices: np.ndarray, faces: np.ndarray, weight_at, count: int,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points on the mesh drawn in proportion to area x ``weight_at(points)`` (P,) ->
    (points (count, 3), faces (count,)); (0-size arrays when the weight is zero everywhere)."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if count <= 0 or area.sum() <= 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    candidates = 4 * count
    face = rng.choice(len(area), size=candidates, p=area / area.sum())
    r1, r2 = rng.random(candidates), rng.random(candidates)
    s = np.sqrt(r1)
    points = (tri[face, 0] * (1 - s)[:, None] + tri[face, 1] * (s * (1 - r2))[:, None]
              + tri[face, 2] * (s * r2)[:, None])
    w = np.maximum(np.asarray(weight_at(points), np.float64), 0.0)
    if w.sum() <= 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    pick = rng.choice(candidates, size=count, p=w / w.sum())
    return points[pick], face[pick]


class Rivulets(Effect):
    name = "rivulets"
    Params = Params
    stage = "expose"
    channel_names = ("streak",)

    def expose(self, p: Params, context) -> dict:
        from stainbake.drops import DropMesh, DropParams, DropSim

        vertices, faces = context.mesh
        store = context.fine_store()
        water = context.water
        arrival = water.arrival                        # kg/s per slot
        ncell = int(np.prod(water.spec.shape))
        per_area = np.zeros(ncell)
        np.add.at(per_area, water.cells % ncell, arrival)
        area = np.zeros(ncell)
        np.add.at(area, water.cells % ncell, water.area)
        per_area = np.where(area > 0, per_area / np.maximum(area, 1e-30), 0.0)     # kg/(m^2 s)
        spec = water.spec

        def arrival_at(points):
            ijk = np.clip(np.rint((points - spec.lower) / spec.voxel_size).astype(np.int64), 0,
                          np.asarray(spec.shape) - 1)
            return per_area[np.ravel_multi_index(ijk.T, spec.shape)]

        rng = np.random.default_rng(p.seed)
        total_arrival = float(arrival.sum())            # kg/s of rain reaching the surface
        points, face = seed_points(vertices, faces, arrival_at, p.drops, rng)
        report = {"drops": int(len(points)), "fine_cell_m": store.cell, "fine_entries": store.entries}
        if len(points) == 0 or p.duration <= 0 or total_arrival <= 0:
            store.channels.setdefault("streak_flow", np.zeros(store.entries, np.float32))
            return {"report": report}
        k_w = getattr(context.effects.get("adhesion"), "k_w", 2500.0)
        params = DropParams(k_w=k_w)
        mesh = DropMesh(vertices, faces)
        device = context.device
        sink = StreakSink()
        sink.grid = store.to_warp(device)
        sink.wet = wp.zeros(store.entries, dtype=float, device=device)
        sink.flow = wp.zeros(store.entries, dtype=float, device=device)
        sink.rho = params.rho
        sim = DropSim(mesh, params, device=device, sink=streak_sink, sink_state=sink)
        mass = p.drop_volume * 1e-9 * params.rho
        steps = max(int(math.ceil(p.duration / params.dt / p.waves)), 1)
        for wave in np.array_split(np.arange(len(points)), p.waves):
            if len(wave):
                sim.seed(points[wave], np.full(len(wave), mass), faces=face[wave])
            sim.run(steps)
        seconds = steps * p.waves * params.dt
        # the drops stand for the rain's arrival: scale their water to it, per second of drop time
        scale = total_arrival / max(len(points) * mass / seconds, 1e-30) / seconds
        store.channels["streak_flow"] = (sink.flow.numpy() * scale).astype(np.float32)
        store.channels["streak_wet"] = (sink.wet.numpy() * scale).astype(np.float32)
        ledger = sim.ledger()
        report.update({"steps": int(steps * p.waves), "seconds": seconds, "drop_mass_kg": mass,
                       "scale": scale, "counters": sim.counters(),
                       "water_ledger_relative_error": ledger["relative"], "water_kg": {
                           k: ledger[k] for k in ("seeded", "attached", "airborne", "film", "lost")}})
        return {"report": report}

    def map_names(self):
        return {"streak": "streak"}


EFFECT = Rivulets()
