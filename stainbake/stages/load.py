"""load: read the model file into a validated :class:`~stainbake.mesh.Model`."""

from __future__ import annotations

from pathlib import Path

from stainbake.errors import InputError
from stainbake.pipeline import Stage
from stainbake.stages.codec import decode_model, encode_model

VERSION = 2   # 2: parts carry vertex colours


def _params(job) -> dict:
    if not Path(job.model).is_file():
        raise InputError(f"model file {job.model} does not exist; check the path")
    from stainbake.asset.refs import digest

    return {"source": digest(job.model, job.base_texture, job.allow_outside_refs), "up": job.up,
            "object_size": job.scene.world.object_size, "uv_mode": job.uv_mode,
            "outside_refs": job.allow_outside_refs}


def _run(job, inputs, progress):
    from stainbake.asset.load import load_model

    return load_model(job.model, up=job.up, object_size=job.scene.world.object_size,
                      base_texture=job.base_texture, uv_mode=job.uv_mode,
                      allow_outside_refs=job.allow_outside_refs)


STAGE = Stage("load", VERSION, (), _params, _run, encode_model, decode_model,
              reads=("model", "base_texture", "allow_outside_refs", "up", "uv_mode", "scene.world.object_size"))
