"""The stage graph: keys, cache look-ups, running only what is missing, and the run report.

A stage's key is ``hash(name, VERSION, cache format, its own params, its inputs' keys)``
(:func:`stainbake.cache.stage_key`), so changing a bake-only setting reruns only the stages that
read it and their dependants.  Stages run lazily from the requested target backwards: on a fully
cached rerun only the last stage's artifact is read.  A finished stage's artifact is written to
the cache by one writer thread while the next stages run (hashing, zip and fsync free the GIL);
the run waits for every write before it returns, and the arrays handed to the writer are made
read-only, so a later stage that wrote into its input would fail instead of corrupting the cache.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from stainbake import interrupt
from stainbake.cache import Cache, stage_key
from stainbake.errors import BakeError, StainbakeError
from stainbake.progress import Reporter


@dataclass(frozen=True)
class Stage:
    """One pipeline step.

    reads: the job fields it reads, as dotted paths ("preset.simulate", "scene.world.object_size");
    ``params`` and ``run`` get a :class:`~stainbake.request.JobView` that raises on any other
    (``device`` is always readable and never keyed).
    params(job) -> dict: the stage's key material, made from (all of) its declared reads.
    run(job, inputs, progress) -> artifact, with ``inputs`` the artifacts of ``inputs`` by name.
    encode(artifact) -> (arrays, info) and decode(arrays, info) -> artifact for the cache.
    """

    name: str
    version: int
    inputs: tuple[str, ...]
    params: Callable[[Any], dict]
    run: Callable[[Any, dict, Callable[[float], None]], Any]
    encode: Callable[[Any], tuple[dict, dict]]
    decode: Callable[[dict, dict], Any]
    reads: tuple[str, ...] = ()
    #: run in a worker process, overlapping the stages that do not depend on it (for long
    #: single-threaded library work that holds the GIL, such as xatlas)
    background: bool = False


@dataclass
class StageRecord:
    """What happened to one stage in a run (one row of the report and of bake.json)."""

    name: str
    key: str
    # hit | miss | recomputed (a damaged artifact was replaced) | forced | cached (valid, not
    # needed this run) | damaged (not needed, but its artifact is broken) | not needed
    status: str = "pending"
    seconds: float = 0.0
    reason: str = ""

    @property
    def hit(self) -> bool:
        return self.status in ("hit", "cached")


@dataclass
class RunResult:
    artifacts: dict[str, Any] = field(default_factory=dict)
    records: dict[str, StageRecord] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)     # e.g. an artifact that could not be cached


class Pipeline:
    """Runs stages against a :class:`Cache`; ``force`` recomputes every stage it needs."""

    def __init__(self, stages: list[Stage], cache: Cache, reporter: Reporter, force: bool = False):
        self.stages = {s.name: s for s in stages}
        self.order = [s.name for s in stages]
        self.cache = cache
        self.reporter = reporter
        self.force = force

    def keys(self, job) -> dict[str, str]:
        """Every stage's key, in order (keys need parameters only, never artifacts)."""
        keys: dict[str, str] = {}
        for name in self.order:
            stage = self.stages[name]
            keys[name] = stage_key(name, stage.version, stage.params(view(job, stage)),
                                   [keys[i] for i in stage.inputs])
        return keys

    def run(self, job, target: str) -> RunResult:
        keys = self.keys(job)
        result = RunResult(records={n: StageRecord(n, keys[n]) for n in self.order})
        self._pending: dict[str, Future] = {}
        self._writes: list[tuple[str, Future]] = []
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="stainbake-cache")
        pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"),
                                   initializer=interrupt.ignore_in_worker)
        try:
            self._start_background(job, target, keys, result, pool)
            self._resolve(job, target, keys, result)
        except BaseException:
            _stop_workers(pool)    # do not wait for a background stage nobody will read
            self._finish_writes(result, cancel=True)   # the one being written lands whole
            raise
        pool.shutdown(wait=True)
        self._finish_writes(result)
        for name in self.order:   # stages not needed this time: say whether they are cached
            rec = result.records[name]
            if rec.status == "pending":
                problem = self.cache.peek(name, self.stages[name].version, keys[name])
                if not problem:
                    rec.status = "cached"
                elif problem == "not cached":
                    rec.status = "not needed"
                else:
                    rec.status, rec.reason = "damaged", problem
        return result

    def _needed(self, target: str, keys: dict) -> list[str]:
        """Stages the run will compute: not on disk, and reached from ``target`` through
        stages that are not on disk either."""
        out, todo = [], [target]
        while todo:
            name = todo.pop()
            if name in out or (not self.force and self.cache.has(name, keys[name])):
                continue
            out.append(name)
            todo.extend(self.stages[name].inputs)
        return out

    def _start_background(self, job, target, keys, result, pool) -> None:
        for name in self._needed(target, keys):
            stage = self.stages[name]
            if stage.background:
                inputs = {i: self._resolve(job, i, keys, result) for i in stage.inputs}
                self.reporter.message(f"{name:<11} started in the background")
                self._pending[name] = pool.submit(run_stage_in_worker, stage, view(job, stage), inputs)

    def _resolve(self, job, name: str, keys: dict, result: RunResult) -> Any:
        if name in result.artifacts:
            return result.artifacts[name]
        stage, rec = self.stages[name], result.records[name]
        if name in self._pending:
            future = self._pending.pop(name)
            with self.reporter.stage(f"{name} (bg)"):
                try:
                    artifact, worked = future.result()
                except BrokenProcessPool as exc:
                    raise BakeError(f"stage {name} crashed in its worker process; rerun with --debug") from exc
            # its seconds are the worker's run (+ the cache write), not the wait until it was needed
            return self._publish(name, stage, rec, keys, result, artifact, time.perf_counter() - worked)
        if not self.force:
            t0 = time.perf_counter()
            lookup = self.cache.load(name, stage.version, keys[name])
            if lookup.hit:
                try:
                    artifact = stage.decode(lookup.arrays, lookup.info)
                except Exception as exc:  # an artifact we cannot decode is a miss, not a failure
                    lookup.hit, lookup.reason = False, f"undecodable artifact ({type(exc).__name__})"
                else:
                    rec.status, rec.seconds = "hit", time.perf_counter() - t0
                    result.artifacts[name] = artifact
                    return artifact
            rec.reason = lookup.reason
        # Inputs still running in the background are joined last, so the others run meanwhile.
        order = sorted(stage.inputs, key=lambda i: i in self._pending)
        inputs = {i: self._resolve(job, i, keys, result) for i in order}
        interrupt.check()
        t0 = time.perf_counter()
        with self.reporter.stage(name) as progress:
            try:
                artifact = stage.run(view(job, stage), inputs, progress)
            except (StainbakeError, KeyboardInterrupt):
                raise
            except MemoryError as exc:
                raise BakeError(f"stage {name} ran out of memory; lower the preset's resolution "
                                f"or particle count (--preset draft)") from exc
        return self._publish(name, stage, rec, keys, result, artifact, t0)

    def _publish(self, name, stage, rec, keys, result, artifact, t0) -> Any:
        interrupt.check()          # an interrupt swallowed inside the stage stops here
        arrays, info = stage.encode(artifact)
        for value in arrays.values():
            _freeze(value)
        self._writes.append((name, self._writer.submit(self.cache.save, name, stage.version, keys[name],
                                                       arrays, info)))
        rec.seconds = time.perf_counter() - t0
        if self.force:
            rec.status = "forced"
        elif rec.reason and rec.reason != "not cached":
            rec.status = "recomputed"
        else:
            rec.status = "miss"
        result.artifacts[name] = artifact
        return artifact

    def _finish_writes(self, result: RunResult, cancel: bool = False) -> None:
        """Wait for the cache writes (``cancel``: drop those not yet begun); a write that failed
        with OSError (full or read-only disk, a folder in the way) is a warning: the bake went on."""
        self._writer.shutdown(wait=True, cancel_futures=cancel)
        for name, future in self._writes:
            if future.cancelled():
                continue
            exc = future.exception()
            if isinstance(exc, OSError):
                result.warnings.append(f"stage {name} was not cached ({exc.strerror or type(exc).__name__}: "
                                       f"{exc.filename or self.cache.root}); the bake went on without it")
            elif exc is not None and not cancel:
                raise exc
        self._writes = []


def _freeze(value) -> None:
    """Make an array, and the arrays it views, read-only (it is being written to the cache)."""
    while isinstance(value, np.ndarray):
        value.flags.writeable = False
        value = value.base


def view(job, stage: Stage):
    """The job as ``stage`` may read it: its declared fields only."""
    from stainbake.request import JobView

    return JobView(job, stage.reads)


def run_stage_in_worker(stage: Stage, job, inputs: dict):
    """Entry point of a background stage's worker process (``job``: the stage's view; the stage
    travels by pickle, its functions by their module-level names): (artifact, seconds it ran)."""
    t0 = time.perf_counter()
    artifact = stage.run(job, inputs, lambda fraction, note=None: None)
    return artifact, time.perf_counter() - t0


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """End a pool's worker processes now (a cancelled bake must not wait for them), then let the
    pool's manager thread see them gone and exit, so nothing is left for interpreter exit."""
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()
    pool.shutdown(wait=True, cancel_futures=True)
