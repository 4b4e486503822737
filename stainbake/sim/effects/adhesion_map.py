"""Effect ``adhesion_map``: per-surface-cell multiplier of k_w (surface_inputs["kw_multiplier"])."""

from __future__ import annotations

from dataclasses import dataclass

from stainbake.params import param

NAME = "adhesion_map"
REQUIRES = ("adhesion",)
SURFACE_INPUTS = ("kw_multiplier",)


@dataclass(frozen=True)
class Params:
    """How strongly the map modulates k_w."""

    strength: float = param(1.0, lo=0.0, hi=1.0, unit="",
                            doc="effective multiplier = 1 + strength * (map - 1)")
