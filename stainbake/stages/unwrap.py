"""unwrap: UVs for every part (the model's own kept by default, xatlas otherwise)."""

from __future__ import annotations

from stainbake.pipeline import Stage
from stainbake.stages.codec import decode_model, encode_model

VERSION = 1


def _params(job) -> dict:
    return {"uv_mode": job.uv_mode, "atlas": job.preset.bake.atlas}


def _run(job, inputs, progress):
    from stainbake.asset.unwrap import unwrap_model

    return unwrap_model(inputs["load"], mode=job.uv_mode, progress=progress)


STAGE = Stage("unwrap", VERSION, ("load",), _params, _run, encode_model, decode_model, label="unwrap")
