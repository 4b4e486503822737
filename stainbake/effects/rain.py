"""Effect ``rain`` (always on): where, how much and how fast rain is emitted."""

from __future__ import annotations

from dataclasses import dataclass

from stainbake.effects.base import Effect
from stainbake.errors import ConfigError
from stainbake.params import param

NAME = "rain"


@dataclass(frozen=True)
class Params:
    """Rain emitted from a rectangle above the object (its footprint plus a margin)."""

    rate: float = param(30.0, lo=0.0, hi=1000.0, unit="kg/(m^2 s)",
                        doc="water flux through a plane perpendicular to the rain (= mm per "
                            "simulated second; simulated time is compressed, so far above real rain)")
    speed: float = param(2.0, lo=0.0, hi=20.0, unit="m/s",
                         doc="emission speed along `direction` (then gravity; capped by speed_cap)")
    direction: tuple[float, float, float] = param((0.0, 0.0, -1.0), lo=-1.0, hi=1.0, unit="",
                                                  doc="fall direction (normalised; must point down)")
    drop_particles: int = param(1, lo=1, hi=27, unit="",
                                doc="SPH particles per drop, emitted as a compact cluster")
    margin: float = param(0.1, lo=0.0, hi=10.0, unit="m", doc="emitter extends the footprint by this")
    emit_height: float = param(0.1, lo=0.0, hi=10.0, unit="m",
                               doc="emitter height above the object's top (kept inside the grid); "
                                   "slanted rain also enters through the upwind side faces")

    def validate(self, where: str) -> None:
        length = sum(c * c for c in self.direction) ** 0.5
        if length < 1e-6 or self.direction[2] / length > -0.1:
            raise ConfigError(f"{where}.direction = {self.direction} must point downward "
                              "(z component < 0, at most ~84 degrees from vertical)")


class Rain(Effect):
    """Always on: the emitter (:mod:`stainbake.sim.emitter`) reads these parameters."""

    name = NAME
    Params = Params


EFFECT = Rain()
