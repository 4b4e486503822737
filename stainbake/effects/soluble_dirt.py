"""Effect ``soluble_dirt``: dirt dissolved in the rain or in source regions, left where water flows."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from stainbake.effects import dirt
from stainbake.effects.base import Effect, Tint
from stainbake.params import param

KIND = "soluble"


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


@wp.func
def _emit(i: int, water: wp.float64, fx: Any):
    dirt.start_dissolved(fx.soluble_dirt, i, water)


@wp.func
def _contact(i: int, c: int, speed: float, dt: float, fx: Any):
    dirt.request(fx.soluble_dirt, i, c, speed, dt)


@wp.func
def _exchange(i: int, c: int, fx: Any):
    dirt.apply(fx.soluble_dirt, i, c)


@wp.func
def _settle(i: int, c: int, fx: Any):
    dirt.settle(fx.soluble_dirt, i, c)


@wp.func
def _die(i: int, c: int, book: wp.array(dtype=wp.float64), fx: Any):
    dirt.die(fx.soluble_dirt, i, c)


def soluble_channel(deposit: np.ndarray, initial: np.ndarray | None, surface: np.ndarray) -> np.ndarray:
    """Soluble dirt in [0, 1]: what is left on the source regions (relative to their initial
    load) and what the water carried away and left elsewhere (the square root of it relative to
    its own 99th percentile: thin streaks stay visible beside the spots where drops dried),
    whichever is larger.  Scaling the two apart keeps a streak visible below a
    source that holds a hundred times more."""
    from stainbake.stain import scale_to_unit

    ref = dirt.initial_reference(initial, surface)
    if ref is None:
        return scale_to_unit(deposit, surface, None, 99)
    remaining = scale_to_unit(np.minimum(deposit, initial), surface, ref, 95)
    carried = np.sqrt(scale_to_unit(np.maximum(deposit - initial, 0.0), surface, None, 99))
    return np.maximum(remaining, carried)


class SolubleDirt(Effect):
    name = "soluble_dirt"
    Params = Params
    State = dirt.Dirt
    particle_bytes = dirt.PARTICLE_BYTES
    cell_bytes = dirt.CELL_BYTES
    channel_names = (KIND,)
    dirt = True

    def surface_inputs(self, p: Params):
        from stainbake.surface_maps import MapSource

        return {"soluble_source": MapSource(default=0.0, materials=p.source_materials,
                                            texture=p.source_texture, texture_scale=1.0,
                                            facing_up=p.source_facing_up)}

    def kernel_pieces(self, enabled):
        return {"emit": _emit, "contact": _contact, "exchange": _exchange, "settle": _settle,
                "die": _die}

    def allocate(self, p: Params, sim):
        e = dirt.exposure(sim)
        source = sim.surface_input("soluble_source", 0.0)
        initial = (p.source_density * sim.model.surface.voxel_size ** 2 * e["shell"]
                   * np.clip(source, 0.0, 1.0))
        return dirt.allocate(sim, KIND, initial, p.dissolve_rate, p.deposit_rate, p.settle_speed,
                             p.rain_concentration)

    def particle_arrays(self, state):
        return [state.carried]

    def ledger(self, state, sim, live, ledgers):
        ledgers[KIND] = dirt.ledger(state, sim, KIND, live)

    def fields(self, state, sim):
        return dirt.fields(state, sim, KIND)

    def channels(self, p, smooth, surface, channels):
        return {KIND: soluble_channel(smooth[KIND], smooth.get(f"{KIND}_initial"), surface)}

    def tints(self, p, look):
        return [Tint(KIND, tuple(look.soluble_color))]

    def map_names(self):
        return {KIND: "dirt_soluble"}


EFFECT = SolubleDirt()
