"""load: read the model file into a validated :class:`~stainbake.mesh.Model`."""

from __future__ import annotations

from pathlib import Path

from stainbake.errors import InputError
from stainbake.pipeline import Stage
from stainbake.stages.codec import decode_model, encode_model

VERSION = 6   # 6: an OBJ material's Pr, Pm, map_Pr, map_Pm as the source's roughness and metal; 5: a glTF base colour read through the UV set its texCoord names; 4: an OBJ material's transparency (d, Tr, map_d) as the base colour's alpha and its alphaMode; 3: glTF read from its own JSON (source kept for export), PBR factors, repaired normals; 2: vertex colours


def udim_digest(model: Path, allow_outside: bool) -> str:
    """SHA-256 over the other tiles of every UDIM tile set an OBJ's map_Kd names (the source
    digest covers the file it names, not the tiles beside it); '' when there are none."""
    import hashlib

    from stainbake.asset import refs
    from stainbake.asset.load import udim_tile_refs

    if Path(model).suffix.lower() != ".obj":
        return ""
    h, any_tiles = hashlib.sha256(), False
    for ref in refs.find_refs(model, allow_outside):
        if ref.kind == "texture":
            for tile, tile_ref in sorted(udim_tile_refs(model, ref, allow_outside).items()):
                h.update(f"{tile}\0".encode() + refs.read_ref(model, tile_ref))
                any_tiles = True
    return h.hexdigest() if any_tiles else ""


def _params(job) -> dict:
    if not Path(job.model).is_file():
        raise InputError(f"model file {job.model} does not exist; check the path")
    from stainbake.asset.refs import digest

    return {"source": digest(job.model, job.base_texture, job.allow_outside_refs), "up": job.up,
            "object_size": job.scene.world.object_size, "uv_mode": job.uv_mode,
            "outside_refs": job.allow_outside_refs, "udim_tiles": udim_digest(job.model, job.allow_outside_refs)}


def _run(job, inputs, progress):
    from stainbake.asset.load import load_model

    return load_model(job.model, up=job.up, object_size=job.scene.world.object_size,
                      base_texture=job.base_texture, uv_mode=job.uv_mode,
                      allow_outside_refs=job.allow_outside_refs)


STAGE = Stage("load", VERSION, (), _params, _run, encode_model, decode_model,
              reads=("model", "base_texture", "allow_outside_refs", "up", "uv_mode", "scene.world.object_size"))
