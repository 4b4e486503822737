"""resample: every texel's surface point reads the stain volume; albedo, dirt, wetness... maps."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from stainbake.bake import BakedMaps, bake_maps
from stainbake.effects import enabled, in_stage, look_layers
from stainbake.params import as_dict
from stainbake.pipeline import Stage
from PIL import Image

# 3: the data maps are 16-bit (I;16 images, uint16 arrays; an 8-bit entry would bake 8-bit PNGs);
# 2: images cached as raw pixel arrays (no PNG encoding on the hot path)
VERSION = 8   # 8: the fine store read from the expose artifact (accumulate no longer copies it); 7: the drops move a cell's survivors but no texel keeps more than landed on it (s r <= 1); 6: the streaks scale the insoluble deposit by the dirt the drops left (not f^r); 5: the insoluble pre-deposit at the texel's smooth normal; 4: two-sided area-true read and the streaks of the fine store; 3: 16-bit data maps


def _params(job) -> dict:
    return {"bake": as_dict(job.preset.bake), "look": as_dict(job.scene.look),
            "effects": {name: as_dict(p) for name, p in sorted(in_stage(job.scene.effects, "resample").items())}}


def _run(job, inputs, progress):
    layers = look_layers(enabled(job.scene.effects), job.scene.look)
    volume = inputs["accumulate"]
    if volume.fine_look:                       # the rivulets' fine store, as the expose stage wrote it
        volume = replace(volume, fine=inputs["expose"].fine)
    return bake_maps(inputs["unwrap"], volume, job.preset.bake, job.scene.look, job.device, progress, layers)


def _encode(maps: BakedMaps):
    arrays, names = {}, []
    for k, images in enumerate(maps.images):
        names.append({name: images[name].mode for name in sorted(images)})
        for name, image in images.items():
            arrays[f"img{k}.{name}"] = np.asarray(image)
    for k, cov in enumerate(maps.coverage):
        arrays[f"cov{k}"] = np.asarray(cov, dtype=np.uint8)
    return arrays, {"names": names, "part_image": list(maps.part_image)}


def _decode(arrays, info):
    images = [{name: _image(arrays[f"img{k}.{name}"], mode) for name, mode in names.items()}
              for k, names in enumerate(info["names"])]
    coverage = [arrays[f"cov{k}"].astype(bool) for k in range(len(images)) if f"cov{k}" in arrays]
    return BakedMaps(images=images, part_image=list(info["part_image"]), coverage=coverage)


STAGE = Stage("resample", VERSION, ("unwrap", "accumulate", "expose"), _params, _run, _encode, _decode,
              reads=("preset.bake", "scene.look", "scene.effects"))


def _image(pixels: np.ndarray, mode: str) -> Image.Image:
    """A PIL image from cached pixels; the mode follows from the array's shape and dtype (uint8:
    L, RGB, RGBA; uint16 (H, W): I;16, the 16-bit data maps)."""
    image = Image.fromarray(np.ascontiguousarray(pixels))
    return image if image.mode == mode else image.convert(mode)
