"""Declared parameters: unknown keys, types and ranges give one-line ConfigErrors."""

from dataclasses import dataclass

import pytest

from stainbake.errors import ConfigError
from stainbake.params import build, param


@dataclass(frozen=True)
class Demo:
    k_w: float = param(1.0, lo=0.0, hi=10.0, unit="N", doc="tension")
    steps: int = param(3, lo=1)
    mode: str = param("a", choices=("a", "b"))
    direction: tuple[float, float, float] = param((0.0, 0.0, -1.0))


def test_defaults_and_values():
    d = build(Demo, {"k_w": 2, "steps": 5, "direction": [1, 0, 0]}, "demo")
    assert d.k_w == 2.0 and isinstance(d.k_w, float) and d.steps == 5 and d.direction == (1.0, 0.0, 0.0)
    assert build(Demo, None, "demo") == Demo()


@pytest.mark.parametrize("table, words", [
    ({"kw": 1.0}, ["unknown key demo.kw", "valid keys: k_w, steps, mode, direction"]),
    ({"k_w": "x"}, ["demo.k_w must be a number"]),
    ({"k_w": 11.0}, ["demo.k_w = 11.0 is out of range [0.0, 10.0] N"]),
    ({"steps": 0}, ["demo.steps = 0 is out of range"]),
    ({"steps": 1.5}, ["demo.steps must be an integer"]),
    ({"mode": "c"}, ["demo.mode = 'c' is not one of a, b"]),
    ({"direction": [1, 0]}, ["demo.direction must have 3 entries"]),
    ({"k_w": float("nan")}, ["demo.k_w must be finite"]),
])
def test_errors_name_the_problem(table, words):
    with pytest.raises(ConfigError) as exc:
        build(Demo, table, "demo")
    message = str(exc.value)
    assert "\n" not in message
    for w in words:
        assert w in message
