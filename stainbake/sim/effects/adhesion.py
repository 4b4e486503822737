"""Effect ``adhesion``: attraction toward the wall, f = -k_w V n Z_w(d) (per particle)."""

from __future__ import annotations

from dataclasses import dataclass

from stainbake.params import param

NAME = "adhesion"


@dataclass(frozen=True)
class Params:
    """Interfacial tension coefficient of the surface (hydrophilicity)."""

    k_w: float = param(2500.0, lo=0.0, hi=1e5, unit="N/m^3",
                       doc="adhesion force density coefficient: a = k_w Z_w(d) / rho_water toward "
                           "the wall; ~1400 holds a lone particle under a ceiling at h/l0 = 2")
