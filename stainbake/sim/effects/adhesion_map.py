"""Effect ``adhesion_map``: k_w varying over the surface (surface_inputs["kw_multiplier"]).

The multiplier comes from per-part/material values, a greyscale texture on the model's UVs, or
the model's vertex colours (see :class:`stainbake.surface_maps.MapSource`).
"""

from __future__ import annotations

from dataclasses import dataclass

from stainbake.params import param

NAME = "adhesion_map"
REQUIRES = ("adhesion",)
SURFACE_INPUTS = ("kw_multiplier",)


@dataclass(frozen=True)
class Params:
    """How strongly the map modulates k_w, and where the map comes from."""

    strength: float = param(1.0, lo=0.0, hi=1.0, unit="",
                            doc="effective multiplier = 1 + strength * (map - 1)")
    default: float = param(1.0, lo=0.0, hi=100.0, unit="",
                           doc="multiplier where no material, texture or colour applies")
    materials: tuple[tuple[str, float], ...] = param(
        (), lo=0.0, hi=100.0, doc='[["glass*", 0.2], ["stone*", 1.5]]: part/material name patterns and their multiplier')
    texture: str = param("", doc="greyscale image on the model's UVs (path relative to the scene file); white = texture_scale")
    texture_scale: float = param(2.0, lo=0.0, hi=100.0, unit="", doc="multiplier at a white texel / full vertex colour")
    vertex_colors: bool = param(False, doc="take the multiplier from the luminance of the model's vertex colours")


def map_sources(params: Params) -> dict:
    """The surface inputs this effect reads and where each comes from."""
    from stainbake.surface_maps import MapSource

    return {"kw_multiplier": MapSource(default=params.default, materials=params.materials,
                                       texture=params.texture, texture_scale=params.texture_scale,
                                       vertex_colors=params.vertex_colors)}
