"""The stage graph: keys, cache look-ups, running only what is missing, and the run report.

A stage's key is ``hash(name, VERSION, cache format, its own params, its inputs' keys)``
(:func:`stainbake.cache.stage_key`), so changing a bake-only setting reruns only the stages that
read it and their dependants.  Stages run lazily from the requested target backwards: on a fully
cached rerun only the last stage's artifact is read.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

from stainbake.cache import Cache, stage_key
from stainbake.errors import BakeError, StainbakeError
from stainbake.progress import Reporter


@dataclass(frozen=True)
class Stage:
    """One pipeline step.

    params(job) -> dict: only the settings this stage reads (they alone enter its key).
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
    label: str = ""


@dataclass
class StageRecord:
    """What happened to one stage in a run (one row of the report and of bake.json)."""

    name: str
    key: str
    status: str = "pending"      # hit | miss | recomputed | forced | cached (hit, not loaded)
    seconds: float = 0.0
    reason: str = ""

    @property
    def hit(self) -> bool:
        return self.status in ("hit", "cached")


@dataclass
class RunResult:
    artifacts: dict[str, Any] = field(default_factory=dict)
    records: dict[str, StageRecord] = field(default_factory=dict)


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
            keys[name] = stage_key(name, stage.version, stage.params(job),
                                   [keys[i] for i in stage.inputs])
        return keys

    def run(self, job, target: str) -> RunResult:
        keys = self.keys(job)
        result = RunResult(records={n: StageRecord(n, keys[n]) for n in self.order})
        self._resolve(job, target, keys, result)
        for name in self.order:   # stages not needed this time: say whether they are cached
            rec = result.records[name]
            if rec.status == "pending":
                exists = self.cache.path(name, keys[name]).exists()
                rec.status = "cached" if exists else "not needed"
        return result

    def _resolve(self, job, name: str, keys: dict, result: RunResult) -> Any:
        if name in result.artifacts:
            return result.artifacts[name]
        stage, rec = self.stages[name], result.records[name]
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
        inputs = {i: self._resolve(job, i, keys, result) for i in stage.inputs}
        t0 = time.perf_counter()
        with self.reporter.stage(stage.label or name) as progress:
            try:
                artifact = stage.run(job, inputs, progress)
            except (StainbakeError, KeyboardInterrupt):
                raise
            except MemoryError as exc:
                raise BakeError(f"stage {name} ran out of memory; lower the preset's resolution "
                                f"or particle count (--preset draft)") from exc
        arrays, info = stage.encode(artifact)
        self.cache.save(name, stage.version, keys[name], arrays, info)
        rec.seconds = time.perf_counter() - t0
        if self.force:
            rec.status = "forced"
        elif rec.reason and rec.reason != "not cached":
            rec.status = "recomputed"
        else:
            rec.status = "miss"
        result.artifacts[name] = artifact
        return artifact
