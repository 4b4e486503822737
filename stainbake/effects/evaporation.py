"""Effect ``evaporation``: particles lose water at a constant rate and respawn when nearly dry."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import warp as wp

from stainbake.effects.base import Effect
from stainbake.kernels import sph
from stainbake.params import param


@dataclass(frozen=True)
class Params:
    """dw/dt = -rate * w0 (w0: a fresh particle's water)."""

    rate: float = param(0.5, lo=0.0, hi=100.0, unit="1/s",
                        doc="fraction of a fresh particle's water evaporating per second")
    min_fraction: float = param(0.05, lo=0.0, hi=1.0, unit="",
                                doc="a particle with less than this fraction of w0 deposits and respawns")


@wp.struct
class EvaporationState:
    rate: float                              # kg/s per particle
    w_min: float                             # kg
    evaporated: wp.array(dtype=wp.float64)   # per particle, kg, booked lost at death


@wp.func
def _emit(i: int, water: wp.float64, fx: Any):
    fx.evaporation.evaporated[i] = wp.float64(0.0)


@wp.func
def _lose_water(i: int, w: wp.float64, dt: float, fx: Any) -> wp.float64:
    loss = wp.min(w, wp.float64(fx.evaporation.rate * dt))
    fx.evaporation.evaporated[i] = fx.evaporation.evaporated[i] + loss
    return w - loss


@wp.func
def _dies(i: int, w: wp.float64, fx: Any) -> bool:
    return w < wp.float64(fx.evaporation.w_min)


@wp.func
def _die(i: int, c: int, book: wp.array(dtype=wp.float64), fx: Any):
    wp.atomic_add(book, sph.BOOK_WATER_LOST, fx.evaporation.evaporated[i])
    fx.evaporation.evaporated[i] = wp.float64(0.0)


class Evaporation(Effect):
    name = "evaporation"
    Params = Params
    State = EvaporationState
    particle_bytes = 8

    def kernel_pieces(self, enabled):
        return {"emit": _emit, "lose_water": _lose_water, "dies": _dies, "die": _die}

    def allocate(self, p: Params, sim):
        s = EvaporationState()
        s.rate = p.rate * sim.model.mass
        s.w_min = p.min_fraction * sim.model.mass
        s.evaporated = sim.zeros("evaporated", sim.n, wp.float64)
        return s

    def particle_arrays(self, state):
        return [state.evaporated]

    def ledger(self, state, sim, live, ledgers):
        """Water evaporated from live particles is lost already (booked at their death)."""
        ledgers["water"]["lost"] += float(state.evaporated.numpy()[live].sum())


EFFECT = Evaporation()
