"""Declared parameters: frozen dataclasses whose fields carry their unit, range and meaning.

Every setting a user can write (scene effects, preset stages) is a field made with :func:`param`.
:func:`build` turns a TOML table into such a dataclass, rejecting unknown keys (listing the valid
ones), wrong types and out-of-range values with a one-line :class:`~stainbake.errors.ConfigError`.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any

from stainbake.errors import ConfigError


def param(default: Any, *, lo: float | None = None, hi: float | None = None, unit: str = "",
          doc: str = "", choices: tuple | None = None) -> Any:
    """A dataclass field with its valid range ``[lo, hi]`` (inclusive), unit and one-line meaning."""
    meta = {"lo": lo, "hi": hi, "unit": unit, "doc": doc, "choices": choices}
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for sequence defaults: parameter sets must be hashable")
    return dataclasses.field(default=default, metadata=meta)


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Check ``value`` against the field's annotation; ints are accepted for floats."""
    origin = typing.get_origin(annotation)
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where} must be finite, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(annotation)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} entries, got {len(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    return value


def check(obj: Any, where: str) -> None:
    """Check every field of a param dataclass against its declared range and choices."""

    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        lo, hi, choices = f.metadata.get("lo"), f.metadata.get("hi"), f.metadata.get("choices")
        unit = f" {f.metadata['unit']}" if f.metadata.get("unit") else ""
        name = f"{where}.{f.name}"
        if choices is not None and value not in choices:
            raise ConfigError(f"{name} = {value!r} is not one of {', '.join(map(str, choices))}")
        items = value if isinstance(value, tuple) else (value,)
        for v in items:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                rng = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]{unit}"
                raise ConfigError(f"{name} = {v!r} is out of range {rng}; set it within that range")
    extra = getattr(obj, "validate", None)
    if extra is not None:
        extra(where)



def build(cls: type, table: dict | None, where: str) -> Any:
    """Make a ``cls`` from a TOML table, with defaults for missing keys.

    Raises ConfigError for unknown keys (listing the valid ones), wrong types and values out of
    their declared range.
    """
    table = dict(table or {})
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise ConfigError(f"unknown key {where}.{unknown[0]}; valid keys: {', '.join(names)}")
    values = {k: _coerce(v, hints[k], f"{where}.{k}") for k, v in table.items()}
    obj = cls(**values)
    check(obj, where)
    return obj


def as_dict(obj: Any) -> dict:
    """Plain-data view of a param dataclass (for cache keys and bake.json)."""
    return dataclasses.asdict(obj)


def describe(cls: type) -> list[tuple[str, Any, str, str, str]]:
    """(name, default, unit, range, doc) rows for docs and ``--help`` listings."""
    rows = []
    for f in dataclasses.fields(cls):
        m = f.metadata
        rng = ""
        if m.get("choices"):
            rng = " | ".join(map(str, m["choices"]))
        elif m.get("lo") is not None or m.get("hi") is not None:
            rng = f"[{m.get('lo', '')}, {m.get('hi', '')}]"
        rows.append((f.name, f.default, m.get("unit", ""), rng, m.get("doc", "")))
    return rows
