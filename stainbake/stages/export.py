"""export: the textured glTF binary and the maps as PNG, ready to publish.

The artifact is ``{file suffix: bytes}``: ``.glb`` and ``_<map>.png`` for a single texture set,
``_<part>_<map>.png`` per part when parts have their own textures.
"""

from __future__ import annotations

import re

import numpy as np

from stainbake.effects import REGISTRY
from stainbake.pipeline import Stage

VERSION = 2   # 2: PNGs encoded once, zlib run-length (data maps) / level 4 (albedo)

#: Maps written beside the .glb (the glb embeds albedo and metallic_roughness): the core maps and
#: every effect's own (``dirt_insoluble``, ``dirt_soluble``, ``moss``, ...) where the bake has them.
PNG_MAPS = ("albedo", "dirt", "wetness", "flow", "drip", "roughness") + tuple(
    name for effect in REGISTRY.values() for name in effect.map_names().values())


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_") or "part"


def _params(job) -> dict:
    return {}


def _run(job, inputs, progress):
    from stainbake.asset.export import GLB_MAPS, build_glb, encode_pngs

    model, maps = inputs["unwrap"], inputs["resample"]
    pngs = encode_pngs(maps, PNG_MAPS + GLB_MAPS)     # each map once: the glb reuses the bytes
    progress(0.7)
    files = {".glb": build_glb(model, maps, pngs)}
    for (k, name), data in pngs.items():
        if name not in PNG_MAPS:
            continue
        if len(maps.images) == 1:
            prefix = ""
        else:
            owners = [model.parts[i].name for i, img in enumerate(maps.part_image) if img == k]
            prefix = f"_{_safe(owners[0] if owners else str(k))}"
        files[f"{prefix}_{name}.png"] = data
    return files


def _encode(files: dict):
    names = sorted(files)
    return {f"f{i}": np.frombuffer(files[n], dtype=np.uint8) for i, n in enumerate(names)}, {"names": names}


def _decode(arrays, info):
    return {n: arrays[f"f{i}"].tobytes() for i, n in enumerate(info["names"])}


STAGE = Stage("export", VERSION, ("unwrap", "resample"), _params, _run, _encode, _decode,
              reads=())
