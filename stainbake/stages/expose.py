"""expose: the dirt effects over the scene's exposure, on the rain's steady water paths.

Reads the simulate stage's surface water statistics and the model's surface (its area per stain
cell), runs each enabled effect of this stage (:meth:`stainbake.effects.base.Effect.expose`),
and keeps their fields (kg per stain cell), the cells' surface ``area`` (m^2) and ledgers.
Changing a dirt parameter or the exposure reruns this stage onward, never the rain.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from stainbake.effects import enabled, in_stage, surface_sources
from stainbake.grid import GridSpec
from stainbake.params import as_dict
from stainbake.pipeline import Stage
from stainbake.stages.simulate import scene_dir
from stainbake.surface_maps import texture_digests

VERSION = 23  # 23: the rivulets seed by the arrival per area read trilinearly (no staircase at the stain cells' edges); 22: a sampled drop washes (and its streak sink records) in proportion to the way it has run over the first spread of it (its share's sheet of rain grows down the share: no square trail tops at the seeds); 21: slow drops do their footprints on every 8th step (DropParams.footprint_gather), never further apart; 20: the rivulets seed each wave along a Morton curve (neighbouring threads, neighbouring drops; other random streams per drop); 19: a drop caught in a notch (its way used up max_crossings and went nowhere) rests instead of keeping its speed; 18: the rivulets keep only the fine channels the maps read (no streak_dirt, streak_dirt_initial); 17: a drop's footprint waits for half a fine cell of net advance, and the drops settle until none advances half a cell in a chunk (drops jittering in corners drew and washed in place); 16: the rivulets' drops do their footprint (dirt, streak) each half fine cell they run, not each step; 15: Gibbs pinning only at convex edges sharper than edge_angle (not at the facets of a curved surface); 14: the drops wash and mark every cell a curved surface is split between along its normal (no unwashed slivers); 13: the rivulets' ground holds the dust too; 12: the walls two touching parts share are left out (mesh.shared_walls); 11: effect dust (grime landing through the exposure); <kind>_initial is what a cell holds with no rain; 10: the rivulets: corners under an overhang hold drops and drip at the Rayleigh-Taylor spacing; 9: the rivulets: Gibbs pinning at convex edges; 8: rain_mm read as gauge millimetres (slanted rain); 7: the rivulets: drops carry the dirt, corners gather and drain water, drops run until they stop; 6: pick-up by the water's coverage per area (was: time some water touched the cell); 5: the dirt's survived / settled parts (the texel's pre-deposit); 4: the rivulets write their concentration to the fine store; 3: two-sided slots (a thin feature's faces apart); 2: water statistics averaged at the particle spacing


@dataclass
class Exposure:
    """Two-sided fields on ``spec`` ((2, nx, ny, nz) float32, :data:`stainbake.grid.SIDES`):
    ``area`` (m^2 of surface per slot) and each effect's (e.g. ``insoluble``,
    ``insoluble_initial``, kg per slot); closed ledgers and a report per effect (bake.json);
    ``fine``: the fine stain store (:class:`stainbake.fine.FineStore`) when an effect wrote one."""

    spec: GridSpec
    fields: dict[str, np.ndarray]
    ledgers: dict[str, dict] = field(default_factory=dict)
    report: dict = field(default_factory=dict)
    fine: object = None


@dataclass
class Context:
    """What an effect's ``expose`` reads: the steady water, the exposure's length in seconds of
    the simulation's rain, its surface inputs on the water's cells; the mesh in the sim frame
    (vertices (V, 3) m, faces (F, 3)), the Warp device, the scene's effect parameters, and the
    fine stain store at ``fine_cell`` m (:meth:`fine_store`, made on first use)."""

    water: object
    seconds: float
    inputs: dict
    mesh: tuple = ()
    device: str = "cpu"
    effects: dict = field(default_factory=dict)
    fine_cell: float = 0.0
    seed: int = 0
    reference: object = None          # (nx, ny, nz, 3) the stain cells' reference normals
    sigma: float = 0.0                # m: the water statistics' resolution (statistics_sigma)
    world: object = None              # the scene's WorldSettings (the exposure's rain_mm)
    fine: object = None
    _fine_lock: object = field(default_factory=threading.Lock, repr=False, compare=False)

    def fine_store(self):
        """The fine stain store of this bake's mesh (one for every effect that writes one; made
        once even when effects expose at once)."""
        with self._fine_lock:
            if self.fine is None:
                from stainbake.fine import FineStore

                vertices, faces = self.mesh
                self.fine = FineStore.from_mesh(vertices, faces, self.fine_cell, seed=self.seed, device=self.device)
        return self.fine

    def surface_input(self, name: str, default: float) -> np.ndarray:
        """Surface input ``name`` on the water's cells, (K,) float64 (``default`` if absent)."""
        values = self.inputs.get(name)
        if values is None:
            return np.full(len(self.water.cells), default, np.float64)
        cell = self.water.cells % int(np.prod(self.water.spec.shape))      # both sides read their cell
        return np.asarray(values, np.float64).reshape(-1)[cell]


def exposure_seconds(job) -> float:
    """The exposure in seconds of the simulation's rain: rain_mm (what a rain gauge reads, the
    flux through a horizontal plane) / (rate |cos theta|) mm/s, theta the rain's angle from the
    vertical (``rate`` is the flux across the rain)."""
    rain = job.scene.effects["rain"]
    gauge_rate = rain.rate * abs(float(rain.directions()[0, 2]))
    return job.scene.world.rain_mm / gauge_rate if gauge_rate > 0 else 0.0


def statistics_sigma(job) -> float:
    """The water statistics' filter (m): ``accumulate.blur`` particle spacings, the same
    particle-scale filter the stain channels get."""
    return job.preset.accumulate.blur * job.preset.simulate.particle_spacing


def fine_cell(job) -> float:
    """The fine stain store's cell (m): a texel of the bake's texture on the model as simulated."""
    return job.scene.world.object_size / job.preset.bake.texture_size


def _params(job) -> dict:
    fine = {"fine_cell": fine_cell(job)} if "rivulets" in job.scene.effects else {}
    return {"effects": {name: as_dict(p) for name, p in sorted(in_stage(job.scene.effects, "expose").items())},
            **fine,
            "rain_mm": job.scene.world.rain_mm,
            "statistics_sigma": statistics_sigma(job),
            "seed": job.seed,                      # the surface-area samples
            "textures": texture_digests(surface_sources(job.scene.effects, "expose"), scene_dir(job))}


def _run(job, inputs, progress):
    from stainbake.exposure import SurfaceWater, particle_film, surface_area
    from stainbake.sim.diagnostics import close
    from stainbake.surface_maps import paint_all

    from stainbake.stain import surface_geometry

    sim, wall, model = inputs["simulate"], inputs["voxelize"], inputs["load"]
    spec = sim.spec
    vertices, faces, _ = model.sim_mesh()
    _, reference = surface_geometry(wall, spec, job.device)
    area, up = surface_area(vertices, faces, spec, reference, seed=job.seed)
    progress(0.2)
    window = float(sim.diagnostics.get("window_s", 0.0))
    film = particle_film(sim.diagnostics.get("particle_mass", 0.0))
    water = SurfaceWater.from_statistics(sim.fields, sim.drips, spec, window, area, up, film,
                                         resolution=statistics_sigma(job), reference=reference)
    painted = paint_all(surface_sources(job.scene.effects, "expose"), job, model, wall, spec)
    context = Context(water=water, seconds=exposure_seconds(job), inputs=painted, mesh=(vertices, faces),
                      device=job.device, effects=job.scene.effects, fine_cell=fine_cell(job), seed=job.seed,
                      reference=reference, sigma=statistics_sigma(job), world=job.scene.world)
    progress(0.4)
    out = Exposure(spec=spec, fields={"area": area.astype(np.float32)},
                   report={"seconds_of_simulated_rain": context.seconds, "rain_mm": job.scene.world.rain_mm,
                           "cells": int(len(water.cells)), "window_s": window})
    effects = enabled(in_stage(job.scene.effects, "expose"))
    beside = str(job.device).startswith("cuda")       # on a CPU the drops' kernels need the cores
    for (effect, params), result in zip(effects, expose_effects(effects, context, beside)):
        out.fields.update(result.get("fields", {}))
        for kind, terms in ([(effect.channel_names[0], result["ledger"])] if "ledger" in result else []):
            out.ledgers[kind] = close(terms)
        out.report[effect.name] = result.get("report", {})
    out.fine = context.fine
    progress(1.0)
    return out


def expose_effects(effects: list, context: Context, beside: bool = True) -> list[dict]:
    """Each effect's :meth:`~stainbake.effects.base.Effect.expose` result, in order.  With
    ``beside``, those that may (``expose_in_thread``) run in worker threads while this thread
    runs the others (the dirt effects' host solves beside the rivulets' device loop, which
    waits on the GPU; on a 2-core CPU the same took the drops' kernels 3.8 s longer for 1 s of
    dirt: the bake passes beside on CUDA only): the same results as one after the other, as
    no effect reads another's."""
    from concurrent.futures import ThreadPoolExecutor

    from stainbake.sim.threads import cpu_threads

    threaded = [i for i, (effect, _) in enumerate(effects) if beside and effect.expose_in_thread]
    results: list = [None] * len(effects)
    with ThreadPoolExecutor(max(1, min(len(threaded), cpu_threads()))) as pool:
        futures = {i: pool.submit(effects[i][0].expose, effects[i][1], context) for i in threaded}
        for i, (effect, params) in enumerate(effects):
            if i not in futures:
                results[i] = effect.expose(params, context)
        for i, future in futures.items():
            results[i] = future.result()
    return results


def _encode(exposure: Exposure):
    arrays = {f"field_{k}": np.asarray(v, np.float32) for k, v in exposure.fields.items()}
    if exposure.fine is not None:
        arrays.update(exposure.fine.to_arrays())
    return arrays, {"spec": exposure.spec.to_dict(), "ledgers": exposure.ledgers, "report": exposure.report}


def _decode(arrays, info):
    from stainbake.fine import FineStore

    fields = {k[len("field_"):]: v for k, v in arrays.items() if k.startswith("field_")}
    return Exposure(GridSpec.from_dict(info["spec"]), fields, info.get("ledgers", {}), info.get("report", {}),
                    fine=FineStore.from_arrays(arrays))


STAGE = Stage("expose", VERSION, ("simulate", "voxelize", "load"), _params, _run, _encode, _decode,
              reads=("scene.effects", "scene.world.rain_mm", "scene.source", "preset.accumulate.blur",
                     "preset.simulate.particle_spacing", "seed", "scene.world.object_size",
                     "preset.bake.texture_size"))
