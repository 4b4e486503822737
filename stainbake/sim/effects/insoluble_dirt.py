"""Effect ``insoluble_dirt``: pre-deposited grime picked up, carried and redeposited by water."""

from __future__ import annotations

from dataclasses import dataclass

from stainbake.params import param

NAME = "insoluble_dirt"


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
