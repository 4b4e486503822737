"""accumulate: the rain's water statistics and the exposure's deposits become the stain volume."""

from __future__ import annotations

from dataclasses import asdict

from stainbake.effects import enabled, in_stage
from stainbake.effects.base import TexelDeposit
from stainbake.exposure import particle_film
from stainbake.grid import GridSpec
from stainbake.params import as_dict
from stainbake.pipeline import Stage
from stainbake.stages.codec import decode_channels, encode_volume
from stainbake.stain import RUNOFF_LENGTH, StainVolume, WaterScale, build_stain_volume, surface_geometry

VERSION = 12  # 12: the fine store stays in the expose artifact (resample reads it there: not written twice); 11: the texel pre-deposit includes the dust landed over the exposure; 10: no insoluble_kept (the drops carry the dirt); 9: wetness as coverage per area; 8: the insoluble pre-deposit evaluated at the texel (survived / settled channels); 7: insoluble_kept for the streaks; 6: the fine stain store of the rivulets; 5: two-sided slots, area-true read (area and reference normals kept); 4: absolute channels (wet fraction, runoff flux, kg/m^2 through the area); 3: surface cells = cells the surface passes through


def _params(job) -> dict:
    return {"blur": job.preset.accumulate.blur,
            "particle_spacing": job.preset.simulate.particle_spacing,
            "rain_rate": job.scene.effects["rain"].rate,
            "rain_mm": job.scene.world.rain_mm,          # the texel pre-deposit holds the dust landed over it
            "effects": {name: as_dict(p) for name, p in sorted(in_stage(job.scene.effects, "accumulate").items())}}


def _run(job, inputs, progress):
    sim, exposure, wall = inputs["simulate"], inputs["expose"], inputs["voxelize"]
    distance, reference = surface_geometry(wall, sim.spec, job.device)
    progress(0.3)
    blur_cells = job.preset.accumulate.blur * job.preset.simulate.particle_spacing / sim.spec.voxel_size
    water = WaterScale(window=float(sim.diagnostics.get("window_s", 0.0)), rain_rate=job.scene.effects["rain"].rate,
                       film=particle_film(sim.diagnostics.get("particle_mass", 0.0)))
    fields = dict(sim.fields, **exposure.fields)
    volume = build_stain_volume(fields, sim.spec, distance, blur_cells, enabled(job.scene.effects), water,
                                reference=reference, device=job.device)
    volume.texel_deposits = [d for d in (effect.texel_deposit(p, job.scene) for effect, p in enabled(job.scene.effects))
                             if d is not None]
    if exposure.fine is not None and "rivulets" in job.scene.effects:   # the store stays the expose's
        volume.fine_look = {"reference": job.scene.effects["rain"].rate * RUNOFF_LENGTH}
    return volume


def _encode(volume: StainVolume):
    arrays, info = encode_volume(volume.spec, volume.channels)
    for name in ("area", "reference"):
        if getattr(volume, name) is not None:
            arrays[name] = getattr(volume, name)
    if volume.fine_look:
        info["fine_look"] = volume.fine_look
    info["texel_deposits"] = [asdict(d) for d in volume.texel_deposits]
    return arrays, info


def _decode(arrays, info):
    return StainVolume(GridSpec.from_dict(info["spec"]), decode_channels(arrays),
                       area=arrays.get("area"), reference=arrays.get("reference"),
                       fine_look=info.get("fine_look", {}),
                       texel_deposits=[TexelDeposit(**d) for d in info.get("texel_deposits", [])])


STAGE = Stage("accumulate", VERSION, ("simulate", "expose", "voxelize"), _params, _run, _encode, _decode,
              reads=("preset.accumulate.blur", "preset.simulate.particle_spacing", "scene.effects",
                     "scene.world.rain_mm"))
