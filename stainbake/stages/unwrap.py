"""unwrap: UVs for every part (the model's own kept by default, xatlas otherwise)."""

from __future__ import annotations

from stainbake.pipeline import Stage
from stainbake.stages.codec import decode_model, encode_model

VERSION = 4   # 4: glTF instances share a layout, UDIM tiles, vertices split by source vertex, albedo_px; 3: large parts are charted in pieces, in parallel
PACK_REFERENCE_SIZE = 1024   # px: padding_px is given at this size (BakeSettings.padding_px)


def _params(job) -> dict:
    bake = job.preset.bake
    return {"uv_mode": job.uv_mode, "atlas": bake.atlas, "padding_px": bake.padding_px,
            "pack_size": PACK_REFERENCE_SIZE, "albedo_max_size": bake.albedo_max_size}


def _run(job, inputs, progress):
    from stainbake.asset.unwrap import unwrap_model

    # Charts are packed for a fixed reference size with padding scaled to it, so the layout (and
    # this stage's key) does not depend on the texture size: changing it reruns resample only.
    bake = job.preset.bake
    return unwrap_model(inputs["load"], mode=job.uv_mode, progress=progress,
                        texture_size=PACK_REFERENCE_SIZE, padding_px=bake.padding_px,
                        atlas=bake.atlas, albedo_max_px=bake.albedo_max_size)


# xatlas holds the GIL for seconds on large meshes (its own threads chart the pieces): overlap
# it with the simulation.
STAGE = Stage("unwrap", VERSION, ("load",), _params, _run, encode_model, decode_model,
              reads=("uv_mode", "preset.bake.atlas", "preset.bake.padding_px", "preset.bake.albedo_max_size"),
              background=True)
