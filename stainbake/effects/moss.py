"""Effect ``moss``: green growth where water lingers: surfaces long wet by slow water.

Moss and algae need a surface that stays damp, and running water scours them off.  From the
rain's contact fields on each surface cell (wetness W = sum of m dt in contact, kg s; flow
F = sum of m |v| dt, kg m) the mean speed of the water in contact is u = F / W (m/s); water
lingers where u is small against a scour speed u_s.  The moss amount is

    moss = clip(coverage * wetness * u_s / (u_s + u), 0, 1)

with ``wetness`` the normalised wetness channel.  It acts in the accumulate stage: changing its
parameters reruns accumulate, resample and export, never the rain.  It tints the albedo toward
``color`` and does not count as dirt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stainbake.effects.base import Effect, Tint
from stainbake.params import param


@dataclass(frozen=True)
class Params:
    """Where moss grows and its colour."""

    coverage: float = param(1.0, lo=0.0, hi=10.0, unit="",
                            doc="moss amount per unit of normalised wetness where water is still")
    scour_speed: float = param(0.05, lo=1e-4, hi=10.0, unit="m/s",
                               doc="u_s: water running faster than this on average keeps the surface bare")
    color: tuple[float, float, float] = param((0.20, 0.27, 0.10), lo=0.0, hi=1.0, unit="sRGB",
                                              doc="colour the albedo tints toward under full moss")


class Moss(Effect):
    name = "moss"
    Params = Params
    stage = "accumulate"
    channel_names = ("moss",)

    def channels(self, p: Params, smooth, surface, channels):
        wetness = smooth.get("wetness")
        if wetness is None:
            return {"moss": np.zeros(surface.shape, np.float32)}
        flow = smooth.get("flow", np.zeros_like(wetness))
        speed = np.where(wetness > 0, flow / np.maximum(wetness, 1e-30), np.inf)    # m/s
        linger = p.scour_speed / (p.scour_speed + speed)
        moss = np.clip(p.coverage * channels["wetness"] * linger, 0.0, 1.0)
        return {"moss": np.where(surface, moss, 0.0).astype(np.float32)}

    def tints(self, p: Params, look):
        return [Tint("moss", tuple(p.color), dirt=False)]

    def map_names(self):
        return {"moss": "moss"}


EFFECT = Moss()
