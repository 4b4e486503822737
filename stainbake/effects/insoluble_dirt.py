"""Effect ``insoluble_dirt``: pre-deposited grime picked up, carried and redeposited by water."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import warp as wp

from stainbake.effects import dirt
from stainbake.effects.base import Effect, Tint
from stainbake.params import param

KIND = "insoluble"


@dataclass(frozen=True)
class Params:
    """Dorsey-style insoluble deposit U (cells) and suspended load u (particles)."""

    initial_density: float = param(0.01, lo=0.0, hi=10.0, unit="kg/m^2",
                                   doc="pre-deposit on a vertical, exposed surface")
    upward_gain: float = param(1.0, lo=0.0, hi=20.0, unit="",
                               doc="extra pre-deposit on upward-facing cells: x (1 + gain * max(n_z, 0))")
    shelter_gain: float = param(2.0, lo=0.0, hi=20.0, unit="",
                                doc="extra pre-deposit on cells sheltered from the rain: + gain")
    pickup_rate: float = param(2.0, lo=0.0, hi=1000.0, unit="1/s",
                               doc="k_pick: du/dt = k_pick U_cell - k_dep u while in contact")
    deposit_rate: float = param(1.0, lo=0.0, hi=1000.0, unit="1/s",
                                doc="k_dep at rest; scaled by v_s / (v_s + |v|)")
    settle_speed: float = param(0.2, lo=1e-4, hi=100.0, unit="m/s",
                                doc="v_s: water slower than this redeposits much of its load")


@wp.func
def _emit(i: int, water: wp.float64, fx: Any):
    dirt.start_clean(fx.insoluble_dirt, i)


@wp.func
def _contact(i: int, c: int, speed: float, dt: float, fx: Any):
    dirt.request(fx.insoluble_dirt, i, c, speed, dt)


@wp.func
def _exchange(i: int, c: int, fx: Any):
    dirt.apply(fx.insoluble_dirt, i, c)


@wp.func
def _settle(i: int, c: int, fx: Any):
    dirt.settle(fx.insoluble_dirt, i, c)


@wp.func
def _die(i: int, c: int, book: wp.array(dtype=wp.float64), fx: Any):
    dirt.die(fx.insoluble_dirt, i, c)


class InsolubleDirt(Effect):
    name = "insoluble_dirt"
    Params = Params
    State = dirt.Dirt
    particle_bytes = dirt.PARTICLE_BYTES
    cell_bytes = dirt.CELL_BYTES
    channel_names = (KIND,)
    dirt = True

    def kernel_pieces(self, enabled):
        return {"emit": _emit, "contact": _contact, "exchange": _exchange, "settle": _settle,
                "die": _die}

    def allocate(self, p: Params, sim):
        e = dirt.exposure(sim)
        voxel2 = sim.model.surface.voxel_size ** 2
        initial = p.initial_density * voxel2 * e["shell"] * (1.0 + p.upward_gain * e["up"]
                                                             + p.shelter_gain * e["sheltered"])
        return dirt.allocate(sim, KIND, initial, p.pickup_rate, p.deposit_rate, p.settle_speed)

    def particle_arrays(self, state):
        return [state.carried]

    def ledger(self, state, sim, live, ledgers):
        ledgers[KIND] = dirt.ledger(state, sim, KIND, live)

    def fields(self, state, sim):
        return dirt.fields(state, sim, KIND)

    def channels(self, p, smooth, surface, channels):
        from stainbake.stain import scale_to_unit

        ref = dirt.initial_reference(smooth.get(f"{KIND}_initial"), surface)
        return {KIND: scale_to_unit(smooth[KIND], surface, ref, 99)}

    def tints(self, p, look):
        return [Tint(KIND, tuple(look.insoluble_color))]

    def map_names(self):
        return {KIND: "dirt_insoluble"}


EFFECT = InsolubleDirt()
