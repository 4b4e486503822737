"""Effect ``soluble_dirt``: dirt dissolved in the rain or in source regions, left where water flows."""

from __future__ import annotations

from dataclasses import dataclass

from stainbake.params import param

NAME = "soluble_dirt"
SURFACE_INPUTS = ("soluble_source",)


@dataclass(frozen=True)
class Params:
    """Dorsey-style soluble deposit S (cells) and dissolved load s (particles)."""

    rain_concentration: float = param(0.001, lo=0.0, hi=1.0, unit="kg/kg",
                                      doc="dissolved dirt per kg of rain water at emission")
    source_density: float = param(0.05, lo=0.0, hi=100.0, unit="kg/m^2",
                                  doc="initial soluble deposit where surface_inputs['soluble_source'] = 1")
    dissolve_rate: float = param(1.0, lo=0.0, hi=1000.0, unit="1/s",
                                 doc="k_sol: ds/dt = k_sol S_cell - k_ad s while in contact")
    deposit_rate: float = param(0.5, lo=0.0, hi=1000.0, unit="1/s",
                                doc="k_ad at rest; scaled by v_s / (v_s + |v|)")
    settle_speed: float = param(0.5, lo=1e-4, hi=100.0, unit="m/s",
                                doc="v_s: slower water leaves more of its load")
    source_materials: tuple[tuple[str, float], ...] = param(
        (), lo=0.0, hi=1.0, doc='[["*metal*", 1.0]]: part/material name patterns that are sources, with strength 0..1')
    source_texture: str = param("", doc="greyscale source mask on the model's UVs (path relative to the scene file)")
    source_facing_up: float = param(0.0, lo=0.0, hi=1.0, unit="",
                                    doc="up-facing surfaces (sills, ledges, flashing) are sources with this strength")


def map_sources(params: Params) -> dict:
    """The surface inputs this effect reads and where each comes from."""
    from stainbake.surface_maps import MapSource

    return {"soluble_source": MapSource(default=0.0, materials=params.source_materials,
                                        texture=params.source_texture, texture_scale=1.0,
                                        facing_up=params.source_facing_up)}
