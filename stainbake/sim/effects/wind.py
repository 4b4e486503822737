"""Effect ``wind``: slanted rain and a drag toward the wind velocity on airborne drops."""

from __future__ import annotations

from dataclasses import dataclass

from stainbake.params import param

NAME = "wind"


@dataclass(frozen=True)
class Params:
    """Uniform wind."""

    velocity: tuple[float, float, float] = param((1.0, 0.0, 0.0), lo=-30.0, hi=30.0, unit="m/s",
                                                 doc="wind velocity (added to the rain's emission velocity)")
    drag_time: float = param(0.2, lo=1e-3, hi=100.0, unit="s",
                             doc="relaxation time of an airborne drop's velocity toward the wind")
