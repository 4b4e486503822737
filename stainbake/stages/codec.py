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
#: texture, vertex colours.
OPTIONAL_PART_ARRAYS = ("uv", "normals", "base_uv", "colors")


def image_to_array(image: Image.Image) -> np.ndarray:
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    return np.frombuffer(buf.getvalue(), dtype=np.uint8)


def array_to_image(data: np.ndarray) -> Image.Image:
    image = Image.open(io.BytesIO(data.tobytes()))
    image.load()
    return image


def encode_model(model: Model) -> tuple[dict, dict]:
    arrays: dict[str, np.ndarray] = {"to_sim": model.to_sim}
    parts = []
    for i, part in enumerate(model.parts):
        arrays[f"p{i}.vertices"] = part.vertices
        arrays[f"p{i}.faces"] = part.faces
        arrays[f"p{i}.transform"] = part.transform
        for name in OPTIONAL_PART_ARRAYS:
            value = getattr(part, name, None)
            if value is not None:
                arrays[f"p{i}.{name}"] = value
        if part.base_color is not None:
            arrays[f"p{i}.base_color"] = image_to_array(part.base_color)
        parts.append({"name": part.name, "factor": list(part.base_color_factor),
                      "material": part.material_name})
    info = {"parts": parts, "scale": model.scale, "up": model.up, "source": model.source,
            "warnings": list(getattr(model, "warnings", []) or [])}
    return arrays, info


def decode_model(arrays: dict, info: dict) -> Model:
    parts = []
    for i, p in enumerate(info["parts"]):
        base = arrays.get(f"p{i}.base_color")
        parts.append(Part(
            name=p["name"], vertices=arrays[f"p{i}.vertices"], faces=arrays[f"p{i}.faces"],
            transform=arrays[f"p{i}.transform"],
            base_color=None if base is None else array_to_image(base),
            base_color_factor=tuple(p["factor"]), material_name=p["material"],
            **{name: arrays.get(f"p{i}.{name}") for name in OPTIONAL_PART_ARRAYS}))
    model = Model(parts=parts, to_sim=arrays["to_sim"], scale=info["scale"], up=info["up"],
                  source=info["source"])
    model.warnings = list(info.get("warnings", []))
    return model


def encode_volume(spec: GridSpec, channels: dict[str, np.ndarray]) -> tuple[dict, dict]:
    return {f"ch.{k}": v for k, v in channels.items()}, {"spec": spec.to_dict()}


def decode_channels(arrays: dict) -> dict[str, np.ndarray]:
    return {k[3:]: v for k, v in arrays.items() if k.startswith("ch.")}
