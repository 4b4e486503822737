"""The study's bakes: each runs once, in a child process, on the engine's stage cache.

Everything of one code version lives in ``WORK/<digest>/``: ``src/`` (a frozen copy of
``stainbake/`` and ``pipelines/`` that every bake runs from, so that edits to the working tree
during a study cannot mix code versions), ``cache/`` (the :class:`stainbake.cache.Cache` every
bake of the study shares: a level reruns only the stages its settings change) and
``bakes/<id>/`` (one folder per bake: the worker's spec, log and report, and ``record.json``, what
the study measured).  A bake's id is its export stage key (which hashes every stage's settings and
inputs, :meth:`stainbake.pipeline.Pipeline.keys`) and the device, so a level whose resolved
settings equal the base's is the base, and a rerun reuses every finished bake.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stainbake.errors import BakeError, ConfigError
from stainbake.study.worker import COMPUTED, run_bake

ROOT = Path(__file__).resolve().parents[2]
#: The maps the study compares.
MAPS = ("dirt", "wetness", "flow")


@dataclass(frozen=True)
class Sources:
    """A frozen copy of ``stainbake/`` (Python files) and ``pipelines/`` (TOML files).

    root: the study's folder for this code version (``WORK/<digest>``); digest: hash of the files."""

    root: Path
    digest: str

    def env(self) -> dict:
        """Environment of a child bake: Python and the shipped scenes/presets from the copy."""
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(self.root / "src")] + [p for p in [env.get("PYTHONPATH")] if p])
        env["STAINBAKE_PIPELINES"] = str(self.root / "src" / "pipelines")
        return env

    def pipeline_file(self, kind: str, name: str) -> str:
        """A shipped scene/preset by name -> its copy's path; a path is left as it is."""
        return name if name.endswith(".toml") else str(self.root / "src" / "pipelines" / kind / f"{name}.toml")


def snapshot_sources(work: Path) -> Sources:
    """Copy ``stainbake/`` and ``pipelines/`` into ``work/<digest>/src`` (once per digest)."""
    files = sorted([*(ROOT / "stainbake").rglob("*.py"), *(ROOT / "pipelines").rglob("*.toml")])
    digest = hashlib.sha256()
    for path in files:
        digest.update(str(path.relative_to(ROOT)).encode() + b"\0" + path.read_bytes() + b"\0")
    sources = Sources(work / digest.hexdigest()[:12], digest.hexdigest()[:12])
    src = sources.root / "src"
    if not src.exists():
        staging = src.with_name("src.tmp")
        shutil.rmtree(staging, ignore_errors=True)
        for path in files:
            target = staging / path.relative_to(ROOT)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
        staging.rename(src)
    return sources


@dataclass
class Bake:
    """One bake of the study: its settings, where it went and what it measured."""

    label: str
    overrides: dict
    seed: int
    key: str = ""                                     # the bake's id (export key + device)
    folder: str = ""
    stages: list = field(default_factory=list)       # [{name, key, status, seconds}]
    ledgers: dict = field(default_factory=dict)
    simulation: dict = field(default_factory=dict)
    peak_rss_mib: float = math.nan              # the bake's own process
    background_peak_rss_mib: float = math.nan   # its background-stage worker process (unwrap)
    wall_seconds: float = math.nan
    cpu_seconds: dict = field(default_factory=dict)   # stage -> CPU s (computed stages only)
    warnings: list = field(default_factory=list)

    def stage_keys(self) -> dict[str, str]:
        return {s["name"]: s["key"] for s in self.stages}

    def hits(self) -> list[str]:
        return [s["name"] for s in self.stages if s["status"] in ("hit", "cached")]

    def study_seconds(self) -> float:
        """Wall seconds of this bake's stages as run in the study (cache hits included)."""
        return float(sum(s["seconds"] for s in self.stages))


class Baker:
    """Runs the study's bakes and keeps, per stage key, the seconds it took when first computed.

    model: the mesh; scene, preset: files in the frozen copy; clock: "cpu" or "wall", the seconds
    :meth:`cold_stage_seconds` reports."""

    def __init__(self, model: Path, scene: str, preset: str, device: str, sources: Sources, timeout: float,
                 clock: str = "cpu", log=print):
        from stainbake.cache import Cache

        self.model, self.scene, self.preset, self.device, self.clock = model, scene, preset, device, clock
        self.sources, self.timeout, self.log = sources, timeout, log
        self.cache = Cache(sources.root / "cache")
        self.bakes: dict[str, Bake] = {}
        self.failures: list[dict] = []
        self.cold: dict[str, dict] = {}     # "stage:key" -> {"wall": s, "cpu": s}
        self.warm = False
        for path in sorted((sources.root / "bakes").glob("*/record.json")):
            self._add_cold(Bake(**json.loads(path.read_text())))

    def _add_cold(self, bake: Bake) -> None:
        for s in bake.stages:
            if s["status"] in COMPUTED:
                self.cold.setdefault(f"{s['name']}:{s['key']}", {
                    "wall": s["seconds"], "cpu": bake.cpu_seconds.get(s["name"], math.nan)})

    def stage_keys(self, overrides: dict, seed: int) -> dict[str, str]:
        """Every stage's cache key for these settings, as the engine computes them."""
        from stainbake.bakery import make_job
        from stainbake.pipeline import Pipeline
        from stainbake.progress import Reporter
        from stainbake.stages import all_stages

        job = make_job(self.model, self.scene, self.preset, overrides, self.device, seed, "y", "keep", None)
        return Pipeline(all_stages(), self.cache, Reporter(quiet=True)).keys(job)

    def bake(self, label: str, overrides: dict, seed: int = 0) -> Bake:
        """The bake of ``overrides`` ({table: {key: value}} on the preset) with ``seed``: from its
        record when it ran before, else baked now in a child process."""
        keys = self.stage_keys(overrides, seed)
        key = f"{keys['export'][:16]}-{re.sub(r'[^A-Za-z0-9]', '', self.device)}"
        if key in self.bakes:
            return self.bakes[key]
        folder = self.sources.root / "bakes" / key
        record = folder / "record.json"
        if record.exists():
            bake = Bake(**json.loads(record.read_text()))
            self.log(f"  {label:<28} reused ({folder})")
        else:
            if not self.warm:
                self.warm_up()
            spec = {"model": str(self.model), "cache_dir": str(self.cache.root), "scene": self.scene,
                    "preset": self.preset, "overrides": overrides, "device": self.device, "seed": seed}
            child = run_bake(spec, folder, self.timeout, self.sources.env())
            report = child.report
            stages = [{k: s[k] for k in ("name", "key", "status", "seconds")} for s in report["stages"]]
            if {s["name"]: s["key"] for s in stages} != keys:
                raise BakeError(f"the bake in {folder} computed other stage keys than this process: "
                                "stainbake/ changed after the study started; rerun the study")
            bake = Bake(label=label, overrides=overrides, seed=seed, key=key, folder=str(folder), stages=stages,
                        ledgers=report.get("ledgers", {}), simulation=report.get("simulation", {}),
                        peak_rss_mib=round(child.peak_rss_mib, 1), wall_seconds=round(child.wall_seconds, 2),
                        background_peak_rss_mib=round(report["study"]["background_peak_rss_mib"], 1),
                        cpu_seconds=report["study"]["cpu_seconds"], warnings=list(report.get("warnings", [])))
            self._add_cold(bake)
            record.write_text(json.dumps(dataclasses.asdict(bake), indent=1) + "\n")
            self.log(f"  {label:<28} {bake.study_seconds():7.1f} s  cold {self.cold_seconds(bake):7.1f} s  "
                     f"{bake.peak_rss_mib:6.0f} MiB  hits: {','.join(bake.hits()) or '-'}")
        self.bakes[key] = bake
        return bake

    def warm_up(self) -> None:
        """Compile every Warp kernel of the study's scene once with a tiny bake (forced, on the
        study's cache) before the first bake, so that no level's time includes it."""
        import trimesh

        folder = self.sources.root / "warmup"
        folder.mkdir(parents=True, exist_ok=True)
        mesh = folder / "warmup.obj"
        trimesh.creation.box(extents=(0.6, 1.0, 0.6)).export(mesh)
        overrides = {"voxelize": {"resolution": 24}, "simulate": {"duration": 0.05, "particle_spacing": 0.05},
                     "accumulate": {"resolution": 20}, "bake": {"texture_size": 64, "supersample": 1}}
        run_bake({"model": str(mesh), "cache_dir": str(self.cache.root), "scene": self.scene, "preset": "draft",
                  "overrides": overrides, "device": self.device, "force": True}, folder, env=self.sources.env())
        self.warm = True

    def try_bake(self, label: str, overrides: dict, seed: int = 0) -> Bake | None:
        """:meth:`bake`, or None (the failure logged and kept in ``failures``) when the bake fails or
        its settings are refused (e.g. more memory than the machine has)."""
        try:
            return self.bake(label, overrides, seed)
        except (BakeError, ConfigError) as exc:
            self.failures.append({"label": label, "overrides": overrides, "seed": seed, "error": str(exc)})
            self.log(f"  {label:<28} FAILED: {exc}")
            return None

    def cold_stage_seconds(self, bake: Bake) -> dict[str, float]:
        """Seconds (``clock``: CPU or wall) of each stage of ``bake`` when it was first computed
        in the study (nan when never seen)."""
        return {s["name"]: self.cold.get(f"{s['name']}:{s['key']}", {}).get(self.clock, math.nan)
                for s in bake.stages}

    def cold_seconds(self, bake: Bake) -> float:
        return float(sum(self.cold_stage_seconds(bake).values()))

    def artifact(self, bake: Bake, stage: str):
        """The artifact of one stage of ``bake``, decoded from the study's cache."""
        from stainbake.stages import all_stages

        step = next(s for s in all_stages() if s.name == stage)
        key = bake.stage_keys()[stage]
        lookup = self.cache.load(stage, step.version, key)
        if not lookup.hit:
            raise BakeError(f"{stage} artifact {key[:12]} of bake {bake.label!r} is not in {self.cache.root} "
                            f"({lookup.reason}); delete {bake.folder} and rerun the study")
        return step.decode(lookup.arrays, lookup.info)

    def maps(self, bake: Bake, names: tuple = MAPS) -> list[dict[str, np.ndarray]]:
        """Maps ``names`` of ``bake`` (default the compared ones; a name it did not bake is left
        out), per texture set: name -> (H, W) float64 in [0, 1]."""
        from stainbake.asset.images import read_data_map

        baked = self.artifact(bake, "resample")
        return [{name: read_data_map(images[name]) for name in names if name in images}
                for images in baked.images]
