"""Effect ``rain`` (always on): where, how much and how fast rain is emitted."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stainbake.effects.base import Effect
from stainbake.errors import ConfigError
from stainbake.params import param

NAME = "rain"


@dataclass(frozen=True)
class Params:
    """Rain emitted above the object (its footprint plus a margin) and through the upwind sides,
    falling at its terminal velocity; from one direction or several (a wind rose)."""

    rate: float = param(30.0, lo=0.0, hi=1000.0, unit="kg/(m^2 s)",
                        doc="water flux through a plane perpendicular to the rain (= mm per "
                            "simulated second; simulated time is compressed, so far above real "
                            "rain); a rain gauge reads rate x cos(angle from the vertical)")
    speed: float = param(2.0, lo=0.0, hi=20.0, unit="m/s",
                         doc="fall speed along `direction`: a drop keeps it (its terminal velocity, "
                             "gravity balanced by air drag) until it first meets the object or "
                             "other water, then moves under gravity (capped by speed_cap)")
    direction: tuple[float, float, float] = param((0.0, 0.0, -1.0), lo=-1.0, hi=1.0, unit="",
                                                  doc="fall direction (normalised; must point down)")
    azimuths: int = param(1, lo=1, hi=16, unit="",
                          doc="wind directions the rain comes from over the exposure: `direction` "
                              "turned about the vertical in equal steps, each bringing an equal "
                              "share of the rain (1: `direction` only; no effect on vertical rain)")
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

    def directions(self) -> np.ndarray:
        """Unit fall directions (azimuths, 3): ``direction`` turned about z by 2 pi k / azimuths."""
        d = np.asarray(self.direction, float)
        d = d / np.linalg.norm(d)
        turns = 2.0 * np.pi * np.arange(self.azimuths) / self.azimuths
        c, s = np.cos(turns), np.sin(turns)
        return np.stack([c * d[0] - s * d[1], s * d[0] + c * d[1], np.full_like(c, d[2])], axis=1)


class Rain(Effect):
    """Always on: the emitter (:mod:`stainbake.sim.emitter`) reads these parameters."""

    name = NAME
    Params = Params


EFFECT = Rain()
