"""export: the textured glTF binary and the maps as PNG, ready to publish.

The artifact is ``{file suffix: bytes}``: ``.glb`` and ``_<map>.png`` for a single texture set,
``_<part>_<map>.png`` per part when parts have their own textures, ``..._<map>.<tile>.png`` for
UDIM tiles.  The output sets are made by :func:`stainbake.asset.materials.output_sets` (albedo
at the source's texel density, roughness relative to the source's, instances merged).
"""

from __future__ import annotations

import re

import numpy as np

from stainbake.effects import REGISTRY, enabled, in_stage, look_layers
from stainbake.params import as_dict
from stainbake.pipeline import Stage

VERSION = 5   # 5: OBJ, PLY and STL materials double-sided, alphaMode from the MTL; 4: the data maps and roughness PNGs 16-bit; 3: the source glTF rewritten in place, albedo at source density, roughness relative to the source; 2: PNGs encoded once

#: Maps written beside the .glb (the glb embeds albedo and metallic_roughness): the core maps and
#: every effect's own (``dirt_insoluble``, ``dirt_soluble``, ``moss``, ...) where the bake has them;
#: the albedo is 8-bit sRGB, the others 16-bit linear (:mod:`stainbake.asset.images`).
PNG_MAPS = ("albedo", "dirt", "wetness", "flow", "drip", "roughness") + tuple(
    name for effect in REGISTRY.values() for name in effect.map_names().values())


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_") or "part"


def _params(job) -> dict:
    bake = job.preset.bake
    # the look is recomposited here (albedo at the source's density, roughness on the source's)
    return {"look": as_dict(job.scene.look), "supersample": bake.supersample,
            "albedo_size": bake.albedo_size, "albedo_max_size": bake.albedo_max_size,
            "effects": {name: as_dict(p) for name, p in sorted(in_stage(job.scene.effects, "resample").items())}}


def _run(job, inputs, progress):
    from stainbake.asset.export import GLB_MAPS, build_glb, encode_pngs
    from stainbake.asset.materials import output_sets

    model, maps = inputs["unwrap"], inputs["resample"]
    layers = look_layers(enabled(job.scene.effects), job.scene.look)
    sets, part_set = output_sets(model, maps, job.scene.look, job.preset.bake, job.device, layers)
    progress(0.5)
    pngs = encode_pngs(sets, PNG_MAPS + GLB_MAPS)     # each map once: the glb reuses the bytes
    progress(0.8)
    files = {".glb": build_glb(model, sets, part_set, pngs)}
    names = {s.name for s in sets}
    for (k, name), data in pngs.items():
        if name not in PNG_MAPS:
            continue
        prefix = "" if len(names) == 1 else f"_{_safe(sets[k].name)}"
        tile = f".{sets[k].tile}" if sets[k].tile else ""
        files[f"{prefix}_{name}{tile}.png"] = data
    return files


def _encode(files: dict):
    names = sorted(files)
    return {f"f{i}": np.frombuffer(files[n], dtype=np.uint8) for i, n in enumerate(names)}, {"names": names}


def _decode(arrays, info):
    return {n: arrays[f"f{i}"].tobytes() for i, n in enumerate(info["names"])}


STAGE = Stage("export", VERSION, ("unwrap", "resample"), _params, _run, _encode, _decode,
              reads=("scene.look", "scene.effects", "preset.bake.supersample", "preset.bake.albedo_size",
                     "preset.bake.albedo_max_size"))
