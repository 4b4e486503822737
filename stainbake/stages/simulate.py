"""simulate: the SPH rain run over the wall field; surface ledgers on the stain grid."""

from __future__ import annotations

from pathlib import Path

from stainbake.grid import GridSpec
from stainbake.params import as_dict
from stainbake.pipeline import Stage
from stainbake.sim import simulate
from stainbake.effects import in_stage
from stainbake.sim.result import SimResult
from stainbake.surface_maps import sources_for, texture_digests

VERSION = 5   # 5: spin-up to steady wall flow, then a window of surface water statistics; no dirt (4: device clock)


def surface_grid(wall_spec: GridSpec, resolution: int) -> GridSpec:
    """The stain grid: the wall grid's box with ``resolution`` cells along its longest axis."""
    return GridSpec.around(wall_spec.lower, wall_spec.upper, resolution, pad=0.0)


def scene_dir(job) -> Path:
    """The folder paths in the scene are relative to."""
    return Path(job.scene.source).parent if job.scene.source else Path.cwd()


def _params(job) -> dict:
    # Only enabled effects are in job.scene.effects, so a disabled effect's parameters never
    # reach this key; effects of later stages enter those stages' keys instead.
    return {"settings": as_dict(job.preset.simulate),
            "effects": {name: as_dict(p) for name, p in sorted(in_stage(job.scene.effects, "simulate").items())},
            "surface_resolution": job.preset.accumulate.resolution,
            "textures": texture_digests(sources_for(job.scene.effects, "simulate"), scene_dir(job)),
            "seed": job.seed}


def _run(job, inputs, progress):
    from stainbake.stain import surface_distance
    from stainbake.surface_maps import paint

    wall, model = inputs["voxelize"], inputs["load"]
    surface = surface_grid(wall.spec, job.preset.accumulate.resolution)
    sources = sources_for(job.scene.effects, "simulate")
    surface_inputs = {}
    if sources:
        distance = surface_distance(wall, surface, job.device)
        surface_inputs = {name: paint(model, source, surface, distance, job.device, scene_dir(job))
                          for name, source in sources.items()}
    return simulate(wall, surface, job.preset.simulate, job.scene.effects, job.seed,
                    job.device, progress, surface_inputs=surface_inputs)


def _encode(result: SimResult):
    return result.to_arrays()


def _decode(arrays, info):
    return SimResult.from_arrays(arrays, info)


STAGE = Stage("simulate", VERSION, ("voxelize", "load"), _params, _run, _encode, _decode,
              reads=("preset.simulate", "preset.accumulate.resolution", "scene.effects", "scene.source", "seed"))
