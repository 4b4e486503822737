"""What a rain run leaves: surface fields, conservation ledgers and diagnostics."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from stainbake.grid import GridSpec

#: Surface fields, each (nx, ny, nz) float32 on ``SimResult.spec``:
FIELD_UNITS = {
    "wetness": "kg s (water mass in contact x time)",
    "flow": "kg m (water mass in contact x distance it moved)",
    "flow_x": "kg m (water mass in contact x displacement, x component; likewise flow_y, flow_z)",
    "wet_time": "s (time some water touched the cell)",
    "arrival": "kg (water arriving from the air: rain, splashes)",
    "drip": "kg (water that left contact here and fell: landed > 2 cells away or off the object)",
    "water_loss": "kg (water lost in contact here: evaporation, drying where a particle ends)",
    "insoluble": "kg per cell (insoluble deposit at the end)",
    "insoluble_initial": "kg per cell (insoluble pre-deposit)",
    "soluble": "kg per cell (soluble deposit at the end)",
    "soluble_initial": "kg per cell (soluble deposit of the source regions at the start)",
}


@dataclass
class SimResult:
    """Fields on ``spec`` (see :data:`FIELD_UNITS`); ledgers per conserved quantity ('water',
    'insoluble', 'soluble'): initial, rain_borne, surface, particles, lost (kg, float64) and
    relative_error; diagnostics: a JSON-able dict of run statistics."""

    spec: GridSpec
    fields: dict[str, np.ndarray]
    ledgers: dict[str, dict[str, float]]
    diagnostics: dict = field(default_factory=dict)
    #: drip events merged by cell pair: "from", "to" (E,) flat cell indices, "mass" (E,) kg
    drips: dict[str, np.ndarray] = field(default_factory=dict)

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, meta): a dict of numpy arrays and a JSON-able dict, for the cache."""
        arrays = {f"field_{k}": np.asarray(v, dtype=np.float32) for k, v in self.fields.items()}
        arrays.update({f"drip_{k}": np.asarray(v) for k, v in self.drips.items()})
        meta = {"spec": self.spec.to_dict(), "ledgers": self.ledgers,
                "diagnostics": json.loads(json.dumps(self.diagnostics, default=float))}
        return arrays, meta

    @staticmethod
    def from_arrays(arrays: dict[str, np.ndarray], meta: dict) -> "SimResult":
        fields = {k[len("field_"):]: np.asarray(v, dtype=np.float32)
                  for k, v in arrays.items() if k.startswith("field_")}
        return SimResult(spec=GridSpec.from_dict(meta["spec"]), fields=fields,
                         ledgers={k: {kk: float(vv) for kk, vv in v.items()}
                                  for k, v in meta["ledgers"].items()},
                         diagnostics=dict(meta.get("diagnostics", {})),
                         drips={k[len("drip_"):]: np.asarray(v) for k, v in arrays.items()
                                if k.startswith("drip_")})

    def check_ledgers(self, tolerance: float = 1e-9) -> None:
        """Raise AssertionError naming the quantity whose ledger does not close."""
        for name, ledger in self.ledgers.items():
            if not ledger["relative_error"] <= tolerance:
                raise AssertionError(f"{name} ledger does not close: {ledger}")
