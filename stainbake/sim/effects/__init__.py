"""Registry of simulation effects by name.

Adding an effect = one module here (``NAME``, a frozen ``Params`` dataclass made of ``param()``
fields, optional ``REQUIRES`` and ``SURFACE_INPUTS``) + one entry in :data:`EFFECT_MODULES`; the
kernels in :mod:`stainbake.kernels.sph` branch on the name with ``wp.static``.
"""

from __future__ import annotations

from types import ModuleType

from stainbake.errors import ConfigError
from stainbake.params import build
from stainbake.sim.effects import (adhesion, adhesion_map, evaporation, insoluble_dirt, rain,
                                   soluble_dirt, wind)

EFFECT_MODULES: dict[str, ModuleType] = {m.NAME: m for m in (
    rain, adhesion, adhesion_map, insoluble_dirt, soluble_dirt, evaporation, wind)}

#: effect name -> its Params class
EFFECTS: dict[str, type] = {name: m.Params for name, m in EFFECT_MODULES.items()}


def parse_effects(table: dict | None, where: str) -> dict[str, object]:
    """Scene TOML ``{'rain': {...}, 'adhesion': {...}}`` -> ``{name: Params}``; 'rain' always present.

    ``enabled = false`` in an effect's table switches it off (its parameters are still checked,
    but it is not returned: no code, arrays, launches or cache-key entries).  Raises ConfigError
    for an unknown effect (listing the valid names), an unknown parameter (listing the valid
    ones), a bad value, or a missing required effect.
    """
    table = dict(table or {})
    unknown = sorted(set(table) - set(EFFECTS))
    if unknown:
        raise ConfigError(f"unknown effect {where}.{unknown[0]}; valid effects: {', '.join(EFFECTS)}")
    table.setdefault("rain", {})
    out = {}
    for name in EFFECTS:            # registry order: stable and readable
        if name not in table:
            continue
        value = table[name]
        if value is True:
            value = {}
        if not isinstance(value, dict):
            raise ConfigError(f"{where}.{name} must be a table of parameters (or true), got {value!r}")
        value = dict(value)
        enabled = value.pop("enabled", True)
        if not isinstance(enabled, bool):
            raise ConfigError(f"{where}.{name}.enabled must be true or false, got {enabled!r}")
        if name == "rain" and not enabled:
            raise ConfigError(f"{where}.rain cannot be disabled: every scene has rain")
        params = build(EFFECTS[name], value, f"{where}.{name}")   # checked even when disabled
        if enabled:
            out[name] = params
    for name in out:
        for needed in getattr(EFFECT_MODULES[name], "REQUIRES", ()):
            if needed not in out:
                raise ConfigError(f"effect {where}.{name} needs effect {needed}; add [{where}.{needed}]")
    return out


def default_effects(*names: str) -> dict[str, object]:
    """Effects with default parameters, e.g. ``default_effects('adhesion')`` (rain is implied)."""
    return parse_effects({n: {} for n in names}, "effects")
