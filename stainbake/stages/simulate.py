"""simulate: the SPH rain run over the wall field; surface ledgers on the stain grid."""

from __future__ import annotations

import hashlib
from pathlib import Path

from stainbake.grid import GridSpec
from stainbake.params import as_dict
from stainbake.pipeline import Stage
from stainbake.sim import simulate
from stainbake.sim.effects import EFFECT_MODULES
from stainbake.sim.result import SimResult

VERSION = 4   # 4: device clock, particles sorted by cell (3: WCSPH symmetric pressure, Monaghan, NaN quarantine)


def surface_grid(wall_spec: GridSpec, resolution: int) -> GridSpec:
    """The stain grid: the wall grid's box with ``resolution`` cells along its longest axis."""
    return GridSpec.around(wall_spec.lower, wall_spec.upper, resolution, pad=0.0)


def map_sources(job) -> dict:
    """{surface input name: MapSource} asked for by the enabled effects."""
    sources = {}
    for name, params in job.scene.effects.items():
        hook = getattr(EFFECT_MODULES[name], "map_sources", None)
        if hook is not None:
            sources.update(hook(params))
    return sources


def _scene_dir(job) -> Path:
    return Path(job.scene.source).parent if job.scene.source else Path.cwd()


def _texture_digests(job) -> dict:
    """Content hashes of the textures the surface inputs read (an edited mask is a miss)."""
    out = {}
    for name, source in sorted(map_sources(job).items()):
        if source.texture:
            path = _scene_dir(job) / source.texture
            out[name] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "missing"
    return out


def _params(job) -> dict:
    # Only enabled effects are in job.scene.effects, so a disabled effect's parameters never
    # reach this key.
    return {"settings": as_dict(job.preset.simulate),
            "effects": {name: as_dict(p) for name, p in sorted(job.scene.effects.items())},
            "surface_resolution": job.preset.accumulate.resolution,
            "textures": _texture_digests(job),
            "seed": job.seed}


def _run(job, inputs, progress):
    from stainbake.stain import surface_distance
    from stainbake.surface_maps import paint

    wall, model = inputs["voxelize"], inputs["load"]
    surface = surface_grid(wall.spec, job.preset.accumulate.resolution)
    sources = map_sources(job)
    surface_inputs = {}
    if sources:
        distance = surface_distance(wall, surface, job.device)
        surface_inputs = {name: paint(model, source, surface, distance, job.device, _scene_dir(job))
                          for name, source in sources.items()}
    return simulate(wall, surface, job.preset.simulate, job.scene.effects, job.seed,
                    job.device, progress, surface_inputs=surface_inputs)


def _encode(result: SimResult):
    return result.to_arrays()


def _decode(arrays, info):
    return SimResult.from_arrays(arrays, info)


STAGE = Stage("simulate", VERSION, ("voxelize", "load"), _params, _run, _encode, _decode,
              reads=("preset.simulate", "preset.accumulate.resolution", "scene.effects", "scene.source", "seed"))
