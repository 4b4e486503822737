"""What the two dirt effects share: a deposit on the surface that the rain's water picks up,
carries along its paths and leaves where it slows or is lost, over the scene's exposure.

The transport itself is :func:`stainbake.exposure.expose`; this module turns an effect's
parameters into its rates, initial deposit, ledger, fields and stain channel.  Amounts are kg
per stain cell; the look reads them as kg/m^2 through the cells' surface area (the ``area``
field), so a uniform deposit reads back uniform on any mesh.
"""

from __future__ import annotations

import numpy as np

from stainbake.exposure import DirtRates, expose


def run(kind: str, initial: np.ndarray, rates: DirtRates, context, dry: np.ndarray | None = None) -> dict:
    """Expose dirt ``kind`` with ``initial`` kg per surface cell (K,) at ``rates``, with ``dry``
    (K,) kg landing from the air over the exposure (effect ``dust``; None: none).  Returns
    {"fields": {kind, kind_initial, kind_survived, kind_settled: grid-shaped kg per cell},
    "ledger": terms, "report": ...}: ``kind_initial`` is what a cell would hold with no rain
    (initial + dry), ``kind_survived`` the part of it the water never picked up,
    ``kind_settled`` the rest of the deposit (what the water brought and left); the last two
    only where there is such a deposit."""
    water = context.water
    result = expose(water, initial, rates, context.seconds, dry=dry)
    ledger = {"initial": float(np.sum(initial)), "rain_borne": result["rain_borne"],
              "dry_deposited": result["dry_deposited"],
              "surface": float(result["deposit"].sum()), "particles": 0.0, "lost": result["lost"]}
    report = {"picked_up_kg": result["picked_up"], "settled_kg": result["settled"],
              "epochs": result["epochs"]}
    if dry is not None:
        report["dry_deposited_kg"] = result["dry_deposited"]
    reference = result["reference"]
    fields = {kind: water.to_grid(result["deposit"]), f"{kind}_initial": water.to_grid(reference)}
    if np.any(reference > 0):
        fields[f"{kind}_survived"] = water.to_grid(result["survived"])
        fields[f"{kind}_settled"] = water.to_grid(np.maximum(result["deposit"] - result["survived"], 0.0))
    return {"fields": fields,
            "ledger": ledger, "report": report}


def density_channel(smooth: dict[str, np.ndarray], kind: str, surface: np.ndarray,
                    look_density: float) -> np.ndarray:
    """The visible amount of dirt ``kind`` in [0, 1]: 1 - exp(-rho / look_density) with rho the
    deposit per area (kg/m^2, the blurred deposit over the blurred surface area)."""
    area = smooth.get("area")
    deposit = smooth.get(kind)
    if area is None or deposit is None:
        return np.zeros(surface.shape, np.float32)
    slots = np.flatnonzero(surface & (area > 0))        # 0 elsewhere: work on these only
    rho = deposit.reshape(-1)[slots] / np.maximum(area.reshape(-1)[slots], 1e-30)
    out = np.zeros(surface.size, np.float32)
    out[slots] = 1.0 - np.exp(-rho / look_density)
    return out.reshape(surface.shape)
