"""The grey data maps as images: written 16-bit, read by one reader.

The data maps (dirt, wetness, flow, drip, roughness and the effects' own: dirt_insoluble,
dirt_soluble, moss, ...) are smooth linear fields; at 8 bits a gentle gradient over a plate
steps every 1/255 and shows bands, so they are 16-bit greyscale images (PIL mode ``I;16``,
``round(65535 * value)``) and PNGs.  The albedo (sRGB colour) and the maps the glb embeds
(albedo, metallic_roughness: glTF viewers expect 8-bit PNG) stay 8-bit; the embedded
metallic_roughness's G is the roughness map rounded to 8 bits (:func:`metallic_roughness`).

:func:`read_data_map` is the one way to read any of them back (or a user's grey texture).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

#: The 16-bit code of value 1.
DATA_MAX = 65535


def to_16bit(values: np.ndarray) -> np.ndarray:
    """[0, 1] floats -> uint16 (``round(65535 * value)``, clamped)."""
    return np.clip(np.rint(np.asarray(values, dtype=np.float64) * DATA_MAX), 0, DATA_MAX).astype(np.uint16)


def data_image(values: np.ndarray) -> Image.Image:
    """A 16-bit grey data map (mode ``I;16``) of (H, W) values: floats in [0, 1], or uint16
    codes as they are."""
    values = np.asarray(values)
    codes = values if values.dtype == np.uint16 else to_16bit(values)
    return Image.fromarray(np.ascontiguousarray(codes, dtype=np.uint16))


def metallic_roughness(roughness: np.ndarray, metallic: np.ndarray | None = None) -> Image.Image:
    """The glb's 8-bit glTF metallic-roughness image (R unused, G roughness, B metallic) from the
    16-bit roughness codes and the uint8 metallic (None: 0): G is the roughness map rounded to
    8 bits, so the glb and ``_roughness.png`` agree to 1/255."""
    g = np.clip(np.rint(np.asarray(roughness, dtype=np.float64) * (255.0 / DATA_MAX)), 0, 255).astype(np.uint8)
    zero = np.zeros_like(g)
    return Image.fromarray(np.dstack([zero, g, zero if metallic is None else np.asarray(metallic, np.uint8)]), "RGB")


def read_data_map(source: Image.Image | str | Path) -> np.ndarray:
    """A grey map (a PIL image or an image file) as (H, W) float64 in [0, 1].

    16-bit grey (``I;16``, ``I;16B``; ``I``, as Pillow opens some 16-bit PNGs) / 65535; 8-bit
    grey (``L``, ``LA``: its grey) / 255; 32-bit float (``F``) as it is; colour and palette
    images (RGB, RGBA, P, ...) by their luma / 255, as ``convert("L")``.  Clamped to [0, 1].
    """
    if isinstance(source, Image.Image):
        return _values(source)
    with Image.open(source) as image:
        image.load()
        return _values(image)


def _values(image: Image.Image) -> np.ndarray:
    mode = image.mode
    if mode.startswith("I;16") or mode == "I":
        pixels = np.asarray(image).astype(np.float64) / DATA_MAX
    elif mode == "F":
        pixels = np.asarray(image, dtype=np.float64)
    elif mode in ("L", "LA"):
        pixels = np.asarray(image.getchannel(0), dtype=np.float64) / 255.0
    else:
        rgb = image if mode in ("RGB", "RGBA", "P", "1") else image.convert("RGBA")
        pixels = np.asarray(rgb.convert("L"), dtype=np.float64) / 255.0
    return np.clip(pixels, 0.0, 1.0)


__all__ = ["DATA_MAX", "data_image", "metallic_roughness", "read_data_map", "to_16bit"]
