"""The resample stage: bake the stain volume into per-part texture maps an artist can ship.

:class:`BakeSettings` is the preset's ``[bake]`` table, :class:`LookSettings` the scene's
``[look]`` table; :func:`bake_maps` turns a model with bake-ready UVs
(:func:`stainbake.asset.unwrap.unwrap_model`) and a :class:`~stainbake.stain.StainVolume` into
:class:`BakedMaps`.  The colour model is documented in docs/maps.md and :mod:`.maps`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stainbake.errors import ConfigError
from stainbake.params import param


@dataclass(frozen=True)
class BakeSettings:
    """How the maps are rasterised (preset ``[bake]`` table)."""

    texture_size: int = param(1024, lo=64, hi=8192, unit="px",
                              doc="texels per side of each baked texture (a power of 2)")
    supersample: int = param(2, lo=1, hi=4, unit="samples/axis",
                             doc="sub-samples per texel along each axis, averaged in linear space")
    padding_px: int = param(8, lo=1, hi=64, unit="px at 1024",
                            doc="gap between UV charts in texels of a 1024 texture, scaled with texture_size; "
                                "2^k texels keep mip levels below k seam-free")
    atlas: bool = param(False, doc="pack all parts into one shared texture instead of one texture per part")
    albedo_size: int = param(0, lo=0, hi=16384, unit="px",
                             doc="albedo texels per side; 0: follow the base texture's texel density "
                                 "(at least texture_size, at most albedo_max_size)")
    albedo_max_size: int = param(4096, lo=256, hi=16384, unit="px",
                                 doc="largest automatic albedo (about 40 bytes of memory per texel while baking: 4096 px ~ 0.7 GB); "
                                     "a capped part is named in bake.json's warnings")

    def validate(self, where: str) -> None:
        if self.texture_size & (self.texture_size - 1):
            raise ConfigError(f"{where}.texture_size = {self.texture_size} is not a power of 2; "
                              "use 256, 512, 1024, 2048 or 4096")

    @property
    def padding_texels(self) -> int:
        """Chart gap in texels of this texture size (at least 2, so bilinear taps stay inside)."""
        return max(2, round(self.padding_px * self.texture_size / 1024))


@dataclass(frozen=True)
class LookSettings:
    """How stains change the surface (scene ``[look]`` table).  Colours are sRGB in [0, 1]."""

    insoluble_color: tuple[float, float, float] = param(
        (0.16, 0.14, 0.12), lo=0.0, hi=1.0, unit="sRGB",
        doc="colour insoluble dirt (soot, grime) tints toward")
    soluble_color: tuple[float, float, float] = param(
        (0.46, 0.27, 0.13), lo=0.0, hi=1.0, unit="sRGB",
        doc="colour soluble deposits (rust, minerals) tint toward")
    strength: float = param(1.0, lo=0.0, hi=4.0, unit="",
                            doc="multiplier on dirt amounts before compositing (0: no stains)")
    wet_darkening: float = param(0.25, lo=0.0, hi=1.0, unit="fraction",
                                 doc="how much fully wet (long-damp) areas darken the albedo")
    wash_lightening: float = param(0.12, lo=0.0, hi=1.0, unit="fraction",
                                   doc="how much clean washed streaks lighten the albedo toward white")
    roughness_clean: float = param(0.7, lo=0.0, hi=1.0, unit="", doc="roughness of clean surface")
    roughness_dirty: float = param(0.9, lo=0.0, hi=1.0, unit="", doc="roughness under full dirt")
    roughness_wet: float = param(0.35, lo=0.0, hi=1.0, unit="", doc="roughness of fully wet marks")


@dataclass
class BakedMaps:
    """Baked textures: ``images[k]`` maps name -> PIL image; part ``i`` uses
    ``images[part_image[i]]``.

    Map names: "albedo" (RGB, 8-bit sRGB), "metallic_roughness" (RGB, 8-bit, glTF layout: G =
    roughness, B = metallic = 0), and the 16-bit linear data maps (I;16,
    :mod:`stainbake.asset.images`): "roughness", "dirt", "wetness", "flow" (amounts in [0, 1]),
    "drip" and the effects' own ("dirt_soluble", "dirt_insoluble", ...) when the volume has
    those channels.
    ``coverage[k]``: (H, W) bool, texels inside a UV triangle (before padding).
    """

    images: list[dict[str, object]]
    part_image: list[int]
    coverage: list[np.ndarray] = field(default_factory=list)

    def for_part(self, index: int) -> dict[str, object]:
        return self.images[self.part_image[index]]


def bake_maps(model, volume, bake: BakeSettings, look: LookSettings, device: str, progress=None,
              layers=None) -> BakedMaps:
    """Bake ``volume`` onto ``model``'s UVs; see :func:`stainbake.bake.maps.bake_maps`."""
    from stainbake.bake.maps import bake_maps as _bake

    return _bake(model, volume, bake, look, device, progress, layers)


__all__ = ["BakeSettings", "BakedMaps", "LookSettings", "bake_maps"]
