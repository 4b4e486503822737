"""Effect ``wind``: slanted rain and a drag toward the wind velocity on airborne drops."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import warp as wp

from stainbake.effects.base import Effect
from stainbake.params import param


@dataclass(frozen=True)
class Params:
    """Uniform wind."""

    velocity: tuple[float, float, float] = param((1.0, 0.0, 0.0), lo=-30.0, hi=30.0, unit="m/s",
                                                 doc="wind velocity (added to the rain's emission velocity)")
    drag_time: float = param(0.2, lo=1e-3, hi=100.0, unit="s",
                             doc="relaxation time of an airborne drop's velocity toward the wind")


@wp.struct
class WindState:
    velocity: wp.vec3                   # m/s
    inv_tau: float                      # 1/s


@wp.func
def wind_drag(v: wp.vec3, wind_velocity: wp.vec3, inv_tau: float) -> wp.vec3:
    """Linear drag of an airborne drop toward the wind velocity (m/s^2)."""
    return (wind_velocity - v) * inv_tau


@wp.func
def _accel(v: wp.vec3, in_contact: bool, fx: Any) -> wp.vec3:
    if in_contact:
        return wp.vec3(0.0, 0.0, 0.0)
    return wind_drag(v, fx.wind.velocity, fx.wind.inv_tau)


class Wind(Effect):
    name = "wind"
    Params = Params
    State = WindState

    def kernel_pieces(self, enabled):
        return {"accel": _accel}

    def allocate(self, p: Params, sim):
        s = WindState()
        s.velocity = wp.vec3(*p.velocity)
        s.inv_tau = 1.0 / p.drag_time
        return s

    def rain_velocity(self, p: Params, velocity):
        """The emission velocity with the wind added (m/s)."""
        import numpy as np

        return velocity + np.asarray(p.velocity, float)


EFFECT = Wind()
