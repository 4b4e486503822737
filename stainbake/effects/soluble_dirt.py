"""Effect ``soluble_dirt``: minerals and rust dissolved from source regions (and carried by the
rain), left where the water that carries them slows or dries: streaks below the sources."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stainbake.effects import dirt
from stainbake.effects.base import Effect, Tint
from stainbake.exposure import DirtRates
from stainbake.params import param

KIND = "soluble"


@dataclass(frozen=True)
class Params:
    """Sources of soluble dirt and how water dissolves, carries and leaves it."""

    rain_concentration: float = param(2e-5, lo=0.0, hi=1.0, unit="kg/kg",
                                      doc="dissolved dirt per kg of rain water arriving (rain "
                                          "carries ~10-50 mg/L of dissolved solids: 1e-5-5e-5)")
    source_density: float = param(0.05, lo=0.0, hi=100.0, unit="kg/m^2",
                                  doc="soluble deposit on the sources (surface input soluble_source = 1)")
    dissolve_rate: float = param(1.0, lo=0.0, hi=1000.0, unit="1/s",
                                 doc="k_sol: fraction of a wet source's deposit its water dissolves per "
                                     "second of (simulated) rain, times the fraction of its surface under water")
    deposit_rate: float = param(0.5, lo=0.0, hi=1000.0, unit="1/s",
                                doc="k_ad: the load settles at this rate at rest, slowed by v_s / (v_s + speed)")
    settle_speed: float = param(0.5, lo=1e-4, hi=100.0, unit="m/s",
                                doc="v_s: slower water leaves more of its load")
    look_density: float = param(0.01, lo=1e-6, hi=100.0, unit="kg/m^2",
                                doc="deposit that covers 63 % of the surface in the look")
    source_materials: tuple[tuple[str, float], ...] = param(
        (), lo=0.0, hi=1.0, doc='[["*metal*", 1.0]]: part/material name patterns that are sources, with strength 0..1')
    source_texture: str = param("", doc="greyscale source mask on the model's UVs (path relative to the scene file)")
    source_facing_up: float = param(0.0, lo=0.0, hi=1.0, unit="",
                                    doc="up-facing surfaces (sills, ledges, flashing) are sources with this strength")


class SolubleDirt(Effect):
    name = "soluble_dirt"
    Params = Params
    stage = "expose"
    channel_names = (KIND,)
    dirt = True

    def surface_inputs(self, p: Params):
        from stainbake.surface_maps import MapSource

        return {"soluble_source": MapSource(default=0.0, materials=p.source_materials,
                                            texture=p.source_texture, texture_scale=1.0,
                                            facing_up=p.source_facing_up)}

    def expose(self, p: Params, context) -> dict:
        water = context.water
        source = np.clip(context.surface_input("soluble_source", 0.0), 0.0, 1.0)
        initial = p.source_density * water.area * source
        rates = DirtRates(pickup=p.dissolve_rate, settle=p.deposit_rate, settle_speed=p.settle_speed,
                          rain_concentration=p.rain_concentration)
        return dirt.run(KIND, initial, rates, context)

    def channels(self, p: Params, smooth, surface, channels):
        return {KIND: dirt.density_channel(smooth, KIND, surface, p.look_density)}

    def tints(self, p, look):
        return [Tint(KIND, tuple(look.soluble_color))]

    def map_names(self):
        return {KIND: "dirt_soluble"}


EFFECT = SolubleDirt()
