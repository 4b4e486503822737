"""A background stage's seconds in the report (bake.json) are its own run, not the wait until a
later stage joined it (the unwrap's 120 s beside a 150 s bake on the H100 were mostly waiting)."""

import time

import numpy as np

from stainbake.cache import Cache
from stainbake.pipeline import Pipeline, Stage
from stainbake.progress import Reporter


def _params(job):
    return {}


def _encode(artifact):
    return {"value": np.asarray(artifact)}, {}


def _decode(arrays, info):
    return float(arrays["value"])


def _quick(job, inputs, progress):           # runs in the worker: 0.2 s
    time.sleep(0.2)
    return 1.0


def _slow(job, inputs, progress):            # the foreground meanwhile: 2 s
    time.sleep(2.0)
    return 2.0


def _last(job, inputs, progress):
    return inputs["quick"] + inputs["slow"]


class _Job:
    device = "cpu"


def test_a_background_stage_reports_the_seconds_it_ran_not_the_wait(tmp_path):
    """Expected: the background stage (0.2 s of work, joined after a 2 s foreground stage)
    reports < 1.5 s (the wait would be >= 2 s), the foreground >= 2 s, and the result is right."""
    stages = [Stage("quick", 1, (), _params, _quick, _encode, _decode, background=True),
              Stage("slow", 1, (), _params, _slow, _encode, _decode),
              Stage("last", 1, ("slow", "quick"), _params, _last, _encode, _decode)]
    result = Pipeline(stages, Cache(tmp_path / "cache"), Reporter(quiet=True)).run(_Job(), "last")
    assert result.artifacts["last"] == 3.0
    assert result.records["slow"].seconds >= 2.0
    assert 0.2 <= result.records["quick"].seconds < 1.5, result.records["quick"].seconds
