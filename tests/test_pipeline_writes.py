"""The cache writer: a finished stage's artifact is written while the next stages run, every
write has landed when the run returns, and a stage that writes into its input fails loudly
(the artifact being written is read-only) instead of corrupting the cache."""

import threading
import time

import numpy as np
import pytest

from stainbake.cache import Cache
from stainbake.pipeline import Pipeline, Stage
from stainbake.progress import Reporter


class _Job:
    device = "cpu"


def _params(job):
    return {}


def _encode(artifact):
    return {"values": artifact}, {}


def _decode(arrays, info):
    return arrays["values"]


def _first(job, inputs, progress):
    return np.arange(1000, dtype=np.float64)


def _second(job, inputs, progress):
    time.sleep(0.5)                        # the first stage's write runs meanwhile
    return inputs["first"] * 2.0


def _scribbler(job, inputs, progress):
    inputs["first"][0] = -1.0              # a stage must not write into its input
    return inputs["first"]


class _SlowCache(Cache):
    """A cache whose writes take 0.4 s each and record the thread that ran them."""

    def __init__(self, root):
        super().__init__(root)
        self.threads, self.done = [], []

    def save(self, stage, version, key, arrays, info):
        self.threads.append(threading.current_thread().name)
        time.sleep(0.4)
        path = super().save(stage, version, key, arrays, info)
        self.done.append(stage)
        return path


def test_writes_overlap_the_next_stage_and_all_land_before_the_run_returns(tmp_path):
    """Expected: the two stages' writes (0.4 s each) run on the writer thread, not the caller's;
    the first stage's seconds exclude its write (< 0.3 s); when run() returns both artifacts are
    on disk and a second run hits both."""
    stages = [Stage("first", 1, (), _params, _first, _encode, _decode),
              Stage("second", 1, ("first",), _params, _second, _encode, _decode)]
    cache = _SlowCache(tmp_path / "cache")
    t0 = time.perf_counter()
    result = Pipeline(stages, cache, Reporter(quiet=True)).run(_Job(), "second")
    wall = time.perf_counter() - t0
    assert cache.done == ["first", "second"]
    assert all(name.startswith("stainbake-cache") for name in cache.threads), cache.threads
    assert result.records["first"].seconds < 0.3, result.records["first"].seconds
    assert wall < 0.5 + 0.4 + 0.4 + 0.3, wall       # the first write hid behind the second stage
    again = Pipeline(stages, Cache(tmp_path / "cache"), Reporter(quiet=True)).run(_Job(), "second")
    assert [again.records[n].status for n in ("first", "second")] == ["cached", "hit"]
    np.testing.assert_array_equal(again.artifacts["second"], np.arange(1000) * 2.0)


def test_a_stage_that_writes_into_its_input_fails_instead_of_corrupting_the_cache(tmp_path):
    """Expected: the scribbling stage raises (the input is read-only while it is written), and
    the cached artifact of ``first`` still reads 0 at index 0."""
    stages = [Stage("first", 1, (), _params, _first, _encode, _decode),
              Stage("scribble", 1, ("first",), _params, _scribbler, _encode, _decode)]
    with pytest.raises(ValueError, match="read-only"):
        Pipeline(stages, Cache(tmp_path / "cache"), Reporter(quiet=True)).run(_Job(), "scribble")
    again = Pipeline(stages[:1], Cache(tmp_path / "cache"), Reporter(quiet=True)).run(_Job(), "first")
    assert again.records["first"].status == "hit"
    assert again.artifacts["first"][0] == 0.0


def test_a_write_that_fails_for_the_disk_is_a_warning_and_the_bake_goes_on(tmp_path):
    """Expected: a save raising OSError (disk full) leaves the artifacts in the result and one
    warning naming the stage."""

    class FullDisk(Cache):
        def save(self, stage, version, key, arrays, info):
            raise OSError(28, "No space left on device")

    stages = [Stage("first", 1, (), _params, _first, _encode, _decode),
              Stage("second", 1, ("first",), _params, _second, _encode, _decode)]
    result = Pipeline(stages, FullDisk(tmp_path / "cache"), Reporter(quiet=True)).run(_Job(), "second")
    np.testing.assert_array_equal(result.artifacts["second"], np.arange(1000) * 2.0)
    assert len(result.warnings) == 2 and "stage first was not cached (No space left" in result.warnings[0]
