"""Effect ``evaporation``: particles lose water at a constant rate and respawn when nearly dry."""

from __future__ import annotations

from dataclasses import dataclass

from stainbake.params import param

NAME = "evaporation"


@dataclass(frozen=True)
class Params:
    """dw/dt = -rate * w0 (w0: a fresh particle's water)."""

    rate: float = param(0.5, lo=0.0, hi=100.0, unit="1/s",
                        doc="fraction of a fresh particle's water evaporating per second")
    min_fraction: float = param(0.05, lo=0.0, hi=1.0, unit="",
                                doc="a particle with less than this fraction of w0 deposits and respawns")
