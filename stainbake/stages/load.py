"""load: read the model file into a validated :class:`~stainbake.mesh.Model`."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

from stainbake.errors import InputError
from stainbake.pipeline import Stage
from stainbake.stages.codec import decode_model, encode_model

VERSION = 3   # 3: glTF read from its own JSON (source kept for export), PBR factors, repaired normals; 2: vertex colours


def referenced_files(path: Path) -> list[Path]:
    """Files a model pulls in beside itself (MTL libraries, textures, glTF buffers/images)."""
    path = Path(path)
    found: list[Path] = []
    try:
        if path.suffix.lower() == ".obj":
            text = path.read_text(errors="replace")
            for mtl in re.findall(r"^\s*mtllib\s+(.+?)\s*$", text, re.M):
                mtl_path = path.parent / mtl
                found.append(mtl_path)
                if mtl_path.exists():
                    mtl_text = mtl_path.read_text(errors="replace")
                    for tex in re.findall(r"^\s*map_\w+\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", mtl_text, re.M):
                        found.append(mtl_path.parent / tex)
        elif path.suffix.lower() in (".gltf", ".glb"):
            data = path.read_bytes()
            if path.suffix.lower() == ".glb" and len(data) >= 20:
                length = int.from_bytes(data[12:16], "little")
                data = data[20:20 + length]
            doc = json.loads(data.decode("utf-8", errors="replace"))
            for item in doc.get("buffers", []) + doc.get("images", []):
                uri = item.get("uri", "")
                if uri and not uri.startswith("data:"):
                    found.append(path.parent / uri)
    except (OSError, ValueError, AttributeError):
        pass   # a damaged file is the loader's to report; the digest just covers what it can
    return found


def udim_siblings(files: list[Path]) -> list[Path]:
    """The other tiles on disk of every UDIM tile texture (``*.1001.png``) in ``files``."""
    out = []
    for f in files:
        if re.search(r"(\.|_)1001\.", f.name):
            out += [f.with_name(re.sub(r"(\.|_)1001\.", rf"\g<1>{t}.", f.name, count=1)) for t in range(1002, 1100)]
    return [f for f in out if f.is_file()]


def source_digest(path: Path, base_texture: Path | None) -> str:
    """SHA-256 over the model file and every file it references (so an edited texture is a miss)."""
    h = hashlib.sha256()
    files = referenced_files(Path(path))
    for p in [Path(path), *files, *udim_siblings(files)] + ([Path(base_texture)] if base_texture else []):
        h.update(str(p.name).encode())
        try:
            h.update(p.read_bytes())
        except OSError:
            h.update(b"<missing>")
    return h.hexdigest()


def _params(job) -> dict:
    if not Path(job.model).is_file():
        raise InputError(f"model file {job.model} does not exist; check the path")
    return {"source": source_digest(job.model, job.base_texture), "up": job.up,
            "object_size": job.scene.world.object_size, "uv_mode": job.uv_mode}


def _run(job, inputs, progress):
    from stainbake.asset.load import load_model

    return load_model(job.model, up=job.up, object_size=job.scene.world.object_size,
                      base_texture=job.base_texture, uv_mode=job.uv_mode)


STAGE = Stage("load", VERSION, (), _params, _run, encode_model, decode_model, label="load")
