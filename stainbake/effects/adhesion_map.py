"""Effect ``adhesion_map``: k_w varying over the surface (surface input ``kw_multiplier``).

The multiplier comes from per-part/material values, a greyscale texture on the model's UVs, or
the model's vertex colours (see :class:`stainbake.surface_maps.MapSource`).  Its kernel piece is
:func:`kw_factor`, which effect ``adhesion`` calls when both are enabled.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from stainbake.effects.base import Effect
from stainbake.kernels import sph
from stainbake.params import param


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


@wp.struct
class AdhesionMapState:
    multiplier: wp.array(dtype=float)   # per surface cell, dimensionless
    strength: float


@wp.func
def kw_factor(surf: sph.Surface, x: wp.vec3, d: float, n: wp.vec3, fx: Any) -> float:
    """1 + strength (m - 1) with m the multiplier of the surface cell below x (1 off the grid)."""
    c = sph.surface_cell(surf, x - d * n)
    if c >= 0:
        return 1.0 + fx.adhesion_map.strength * (fx.adhesion_map.multiplier[c] - 1.0)
    return 1.0


class AdhesionMap(Effect):
    name = "adhesion_map"
    Params = Params
    requires = ("adhesion",)
    State = AdhesionMapState
    cell_bytes = 4

    def surface_inputs(self, p: Params):
        from stainbake.surface_maps import MapSource

        return {"kw_multiplier": MapSource(default=p.default, materials=p.materials,
                                           texture=p.texture, texture_scale=p.texture_scale,
                                           vertex_colors=p.vertex_colors)}

    def allocate(self, p: Params, sim):
        m = sim.surface_input("kw_multiplier", 1.0)
        sim.kw_multiplier_max = float(np.max(m)) if np.size(m) else 1.0
        s = AdhesionMapState()
        s.multiplier = sim.alloc("kw_multiplier", m)
        s.strength = p.strength
        return s


EFFECT = AdhesionMap()
