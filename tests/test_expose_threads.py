"""The expose stage runs the effects that may (``expose_in_thread``) in worker threads beside
the one that drives the device (rivulets), with the results in the scene's order."""

import threading
import time

import pytest

from stainbake.stages.expose import Context, expose_effects


class _Fake:
    def __init__(self, name, in_thread, seconds=0.0, fail=False):
        self.name, self.expose_in_thread, self.seconds, self.fail = name, in_thread, seconds, fail
        self.thread = None

    def expose(self, params, context):
        self.thread = threading.current_thread()
        time.sleep(self.seconds)
        if self.fail:
            raise RuntimeError(f"{self.name} failed")
        return {"fields": {}, "report": {"name": self.name, "param": params}}


def test_effects_expose_at_once_and_come_back_in_order():
    """Expected: two thread effects (0.4 s each, on 2+ cores) beside a main-thread one (0.4 s)
    take < 1.0 s together (one after the other: 1.2 s), the main-thread effect ran in this
    thread and the others did not, and the results come back in the scene's order."""
    effects = [(_Fake("a", True, 0.4), 1), (_Fake("main", False, 0.4), 2), (_Fake("b", True, 0.4), 3)]
    t0 = time.perf_counter()
    results = expose_effects(effects, Context(water=None, seconds=1.0, inputs={}))
    wall = time.perf_counter() - t0
    assert [r["report"]["name"] for r in results] == ["a", "main", "b"]
    assert [r["report"]["param"] for r in results] == [1, 2, 3]
    assert effects[1][0].thread is threading.current_thread()
    assert effects[0][0].thread is not threading.current_thread()
    assert wall < 1.0, wall


def test_a_failing_thread_effect_fails_the_stage():
    """Expected: the worker's exception reaches the caller, after the main-thread effect ran."""
    effects = [(_Fake("bad", True, fail=True), None), (_Fake("main", False), None)]
    with pytest.raises(RuntimeError, match="bad failed"):
        expose_effects(effects, Context(water=None, seconds=1.0, inputs={}))
    assert effects[1][0].thread is threading.current_thread()


def test_the_dirt_effects_may_run_beside_and_the_rivulets_may_not():
    from stainbake.effects import REGISTRY

    assert REGISTRY["insoluble_dirt"].expose_in_thread and REGISTRY["soluble_dirt"].expose_in_thread
    assert not REGISTRY["rivulets"].expose_in_thread


def test_without_beside_every_effect_runs_in_this_thread():
    effects = [(_Fake("a", True), None), (_Fake("main", False), None)]
    expose_effects(effects, Context(water=None, seconds=1.0, inputs={}), beside=False)
    assert all(e.thread is threading.current_thread() for e, _ in effects)
