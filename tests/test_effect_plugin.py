"""A new simulation effect is one class and one registry line: a test-only effect that uses the
contact, exchange and settle hooks (which no shipped effect needs today) counts contacts."""

from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import warp as wp

from stainbake import effects as registry
from stainbake.effects.base import Effect
from stainbake.sim import SimSettings
from stainbake.sim.analytic import ledge_scene
from stainbake.sim.solver import Solver


@wp.struct
class TouchState:
    per_cell: wp.array(dtype=int)       # contacts counted in the contact hook
    per_particle: wp.array(dtype=int)   # contacts counted in the exchange pass
    settled: wp.array(dtype=int)        # settle calls with a contact cell


@wp.func
def touch_contact(i: int, c: int, speed: float, dt: float, fx: Any):
    wp.atomic_add(fx.touch_count.per_cell, c, 1)


@wp.func
def touch_exchange(i: int, c: int, fx: Any):
    fx.touch_count.per_particle[i] = fx.touch_count.per_particle[i] + 1


@wp.func
def touch_settle(i: int, c: int, fx: Any):
    if c >= 0:
        wp.atomic_add(fx.touch_count.settled, 0, 1)


@dataclass(frozen=True)
class TouchParams:
    pass


class TouchCount(Effect):
    name = "touch_count"
    Params = TouchParams
    State = TouchState

    def kernel_pieces(self, enabled):
        return {"contact": touch_contact, "exchange": touch_exchange, "settle": touch_settle}

    def allocate(self, params, sim):
        s = TouchState()
        s.per_cell = sim.zeros("touch_per_cell", sim.model.ncell, int)
        s.per_particle = sim.zeros("touch_per_particle", sim.n, int)
        s.settled = sim.zeros("touch_settled", 1, int)
        return s

    def particle_arrays(self, state):
        return [state.per_particle]


@pytest.fixture
def with_touch(monkeypatch):
    effect = TouchCount()
    monkeypatch.setitem(registry.REGISTRY, effect.name, effect)          # the one registry line
    monkeypatch.setitem(registry.EFFECTS, effect.name, effect.Params)
    return effect


def test_contact_exchange_and_settle_hooks_run_where_water_touches(with_touch):
    wall, spec = ledge_scene(0.05)
    settings = SimSettings(particle_spacing=0.03, max_particles=2500, duration=0.3)
    effects = registry.parse_effects({"rain": {"rate": 60.0}, "touch_count": {}}, "effects")
    solver = Solver(wall, spec, settings, effects, 0, "cpu")
    assert "touch_contact" in solver.kernel_source() and solver.kernels["exchange"] is not None
    solver.run(settings.duration)
    state = solver.states["touch_count"]
    per_cell = state.per_cell.numpy()
    wet = solver.model.surf.wet_time.numpy().reshape(2, -1).sum(axis=0) > 0     # the hooks see cells, not sides
    assert per_cell.sum() > 0 and np.array_equal(per_cell > 0, wet)
    assert state.per_particle.numpy().sum() == per_cell.sum() == state.settled.numpy()[0]
    assert solver.launches["exchange"] > 0
    plain = Solver(wall, spec, settings, registry.parse_effects({"rain": {"rate": 60.0}}, "effects"), 0, "cpu")
    assert "touch_contact" not in plain.kernel_source() and plain.kernels["exchange"] is None
