"""Turning stage artifacts into cacheable (arrays, info) pairs and back.

Images travel as PNG bytes in uint8 arrays, so they round-trip losslessly with their mode.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from stainbake.grid import GridSpec
from stainbake.mesh import Model, Part


#: Part arrays that may be absent (None): UVs, vertex normals, the file's UVs kept for the base
#: texture, vertex colours, the source glTF vertex of each vertex.
OPTIONAL_PART_ARRAYS = ("uv", "normals", "base_uv", "colors", "source_index")
#: Part images that may be absent; parts sharing one image store it once.
PART_IMAGES = ("base_color", "roughness_texture")


def image_to_array(image: Image.Image) -> np.ndarray:
    buf = io.BytesIO()
    image.save(buf, format="PNG", compress_level=1)
    return np.frombuffer(buf.getvalue(), dtype=np.uint8)


def array_to_image(data: np.ndarray) -> Image.Image:
    image = Image.open(io.BytesIO(data.tobytes()))
    image.load()
    return image


def encode_model(model: Model) -> tuple[dict, dict]:
    arrays: dict[str, np.ndarray] = {"to_sim": model.to_sim}
    parts = []
    images: dict[int, int] = {}          # id(PIL image) -> stored index
    for i, part in enumerate(model.parts):
        arrays[f"p{i}.vertices"] = part.vertices
        arrays[f"p{i}.faces"] = part.faces
        arrays[f"p{i}.transform"] = part.transform
        for name in OPTIONAL_PART_ARRAYS:
            value = getattr(part, name, None)
            if value is not None:
                arrays[f"p{i}.{name}"] = value
        entry = {"name": part.name, "factor": list(part.base_color_factor), "material": part.material_name,
                 "roughness": part.roughness_factor, "metallic": part.metallic_factor,
                 "source": None if part.source is None else [int(v) for v in part.source],
                 "udim": int(part.udim), "albedo_px": int(part.albedo_px)}
        named = {name: getattr(part, name) for name in PART_IMAGES}
        named.update({f"map.{slot}": image for slot, image in part.maps.items()})
        for name, image in named.items():
            if image is not None:
                if id(image) not in images:
                    images[id(image)] = len(images)
                    arrays[f"img{images[id(image)]}"] = image_to_array(image)
                entry[name] = images[id(image)]
        parts.append(entry)
    info = {"parts": parts, "scale": model.scale, "up": model.up, "source": model.source,
            "warnings": list(getattr(model, "warnings", []) or [])}
    if model.gltf is not None:
        info["gltf"] = {"doc": model.gltf.doc, "images": sorted(model.gltf.image_files)}
        for k, blob in enumerate(model.gltf.buffers):
            arrays[f"gltf.buffer{k}"] = np.frombuffer(blob, dtype=np.uint8)
        for k, blob in model.gltf.image_files.items():
            arrays[f"gltf.image{k}"] = np.frombuffer(blob, dtype=np.uint8)
    return arrays, info


def decode_model(arrays: dict, info: dict) -> Model:
    from stainbake.asset.gltf import GltfSource

    parts = []
    images: dict[int, Image.Image] = {}
    for i, p in enumerate(info["parts"]):
        decoded, maps = {}, {}
        for name in [*PART_IMAGES, *(k for k in p if k.startswith("map."))]:
            if p.get(name) is not None:
                if p[name] not in images:
                    images[p[name]] = array_to_image(arrays[f"img{p[name]}"])
                if name.startswith("map."):
                    maps[name[4:]] = images[p[name]]
                else:
                    decoded[name] = images[p[name]]
        parts.append(Part(
            name=p["name"], vertices=arrays[f"p{i}.vertices"], faces=arrays[f"p{i}.faces"],
            transform=arrays[f"p{i}.transform"], base_color_factor=tuple(p["factor"]), material_name=p["material"],
            roughness_factor=p.get("roughness"), metallic_factor=p.get("metallic"),
            source=None if p.get("source") is None else tuple(p["source"]), udim=int(p.get("udim", 0)),
            albedo_px=int(p.get("albedo_px", 0)), maps=maps, **decoded,
            **{name: arrays.get(f"p{i}.{name}") for name in OPTIONAL_PART_ARRAYS}))
    gltf = None
    if "gltf" in info:
        count = sum(1 for k in arrays if k.startswith("gltf.buffer"))
        gltf = GltfSource(doc=info["gltf"]["doc"],
                          buffers=[arrays[f"gltf.buffer{k}"].tobytes() for k in range(count)],
                          image_files={int(k): arrays[f"gltf.image{k}"].tobytes() for k in info["gltf"]["images"]})
    model = Model(parts=parts, to_sim=arrays["to_sim"], scale=info["scale"], up=info["up"],
                  source=info["source"], gltf=gltf)
    model.warnings = list(info.get("warnings", []))
    return model


def encode_volume(spec: GridSpec, channels: dict[str, np.ndarray]) -> tuple[dict, dict]:
    return {f"ch.{k}": v for k, v in channels.items()}, {"spec": spec.to_dict()}


def decode_channels(arrays: dict) -> dict[str, np.ndarray]:
    return {k[3:]: v for k, v in arrays.items() if k.startswith("ch.")}
