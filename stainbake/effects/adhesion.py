"""Effect ``adhesion``: attraction toward the wall, f = -k_w V n Z_w(d) (per particle)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import warp as wp

from stainbake.effects.base import Effect
from stainbake.kernels import sph
from stainbake.params import param


@dataclass(frozen=True)
class Params:
    """Interfacial tension coefficient of the surface (hydrophilicity)."""

    k_w: float = param(2500.0, lo=0.0, hi=1e5, unit="N/m^3",
                       doc="adhesion force density coefficient: a = k_w Z_w(d) / rho_water toward "
                           "the wall; ~1400 holds a lone particle under a ceiling at h/l0 = 2")


@wp.struct
class AdhesionState:
    k_w: float                          # N/m^3


@wp.func
def adhesion_accel(k_w: float, z_w: float, n: wp.vec3, rho_water: float) -> wp.vec3:
    """Adhesion acceleration: per-particle force -k_w V Z_w n divided by m = rho_water V."""
    return (-k_w * z_w / rho_water) * n


@wp.func
def _wall_accel(tables: sph.Tables, surf: sph.Surface, x: wp.vec3, d: float, n: wp.vec3, fx: Any) -> wp.vec3:
    return adhesion_accel(fx.adhesion.k_w, sph.table_lookup(tables.adhesion, tables.inv_step, d), n,
                          sph.RHO_WATER)


def _mapped_wall_accel():
    """The same with k_w scaled by the surface map of effect ``adhesion_map``."""
    from stainbake.effects.adhesion_map import kw_factor

    @wp.func
    def wall_accel(tables: sph.Tables, surf: sph.Surface, x: wp.vec3, d: float, n: wp.vec3, fx: Any) -> wp.vec3:
        k_w = fx.adhesion.k_w * kw_factor(surf, x, d, n, fx)
        return adhesion_accel(k_w, sph.table_lookup(tables.adhesion, tables.inv_step, d), n,
                              sph.RHO_WATER)

    return wall_accel


class Adhesion(Effect):
    name = "adhesion"
    Params = Params
    State = AdhesionState

    def kernel_pieces(self, enabled):
        return {"wall_accel": _mapped_wall_accel() if "adhesion_map" in enabled else _wall_accel}

    def allocate(self, p: Params, sim):
        s = AdhesionState()
        s.k_w = p.k_w
        return s

    def accel_bound(self, p: Params, sim) -> float:
        """k_w Z_w(0) / rho_water, times the largest k_w multiplier of ``adhesion_map``."""
        from stainbake.sim.tables import RHO_WATER

        a = p.k_w * float(sim.model.table_host.adhesion[0]) / RHO_WATER
        if "adhesion_map" in sim.effects:
            a *= max(1.0, sim.kw_multiplier_max)
        return a


EFFECT = Adhesion()
