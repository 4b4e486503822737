"""accumulate: the simulator's surface ledgers become a normalised stain volume."""

from __future__ import annotations

from stainbake.grid import GridSpec
from stainbake.pipeline import Stage
from stainbake.stages.codec import decode_channels, encode_volume
from stainbake.stain import StainVolume, build_stain_volume, surface_distance

VERSION = 3   # 3: surface cells = cells the surface passes through; 2: soluble channel scales what stays on sources and what the water carried apart


def _params(job) -> dict:
    return {"blur": job.preset.accumulate.blur,
            "particle_spacing": job.preset.simulate.particle_spacing}


def _run(job, inputs, progress):
    sim, wall = inputs["simulate"], inputs["voxelize"]
    distance = surface_distance(wall, sim.spec, job.device)
    progress(0.3)
    blur_cells = job.preset.accumulate.blur * job.preset.simulate.particle_spacing / sim.spec.voxel_size
    return build_stain_volume(sim.fields, sim.spec, distance, blur_cells)


def _encode(volume: StainVolume):
    return encode_volume(volume.spec, volume.channels)


def _decode(arrays, info):
    return StainVolume(GridSpec.from_dict(info["spec"]), decode_channels(arrays))


STAGE = Stage("accumulate", VERSION, ("simulate", "voxelize"), _params, _run, _encode, _decode,
              reads=("preset.accumulate.blur", "preset.simulate.particle_spacing"))
