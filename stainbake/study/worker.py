"""One bake in a child process, so that its peak memory can be measured on its own.

``python -m stainbake.study.worker SPEC.json REPORT.json`` reads the keyword arguments of
:func:`timed_bake` from SPEC.json, runs the bake's stages on the study's stage cache and writes the
bake report, with every stage's CPU seconds, to REPORT.json.
:func:`run_bake` starts that child and reads its resource usage with ``os.wait4`` (the child's own
``ru_maxrss``, not the maximum over every child this process ever had).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from stainbake.errors import BakeError

#: Statuses of a stage that was computed in this bake (not read from the cache).
COMPUTED = ("miss", "recomputed", "forced")


@dataclass
class ChildBake:
    """What one child bake returned: its report, peak resident memory (MiB) and wall time (s,
    including interpreter start-up and imports)."""

    report: dict
    peak_rss_mib: float
    wall_seconds: float


def _rss_mib(ru_maxrss: int) -> float:
    # Linux reports kilobytes, macOS bytes.
    return ru_maxrss / (1024.0 * 1024.0) if sys.platform == "darwin" else ru_maxrss / 1024.0


def run_bake(spec: dict, work_dir: Path, timeout: float | None = None, env: dict | None = None) -> ChildBake:
    """Bake ``spec`` (keyword arguments of ``bake``; paths as strings) in a child process with
    environment ``env`` (default: this one's).

    The child's stdout/stderr go to ``work_dir/worker.log``; raises BakeError (with the log's
    tail) when the child fails or runs past ``timeout`` seconds."""
    work_dir = Path(work_dir).resolve()   # the child runs there: `-m` puts its cwd first on sys.path
    work_dir.mkdir(parents=True, exist_ok=True)
    spec_path, report_path, log_path = work_dir / "spec.json", work_dir / "report.json", work_dir / "worker.log"
    spec_path.write_text(json.dumps(spec, indent=2) + "\n")
    report_path.unlink(missing_ok=True)
    t0 = time.perf_counter()
    with open(log_path, "wb") as log:
        child = subprocess.Popen([sys.executable, "-m", "stainbake.study.worker", str(spec_path), str(report_path)],
                                 stdout=log, stderr=subprocess.STDOUT, env=env, cwd=work_dir)
        deadline = None if timeout is None else t0 + timeout
        while True:
            pid, status, usage = os.wait4(child.pid, os.WNOHANG)
            if pid:
                break
            if deadline is not None and time.perf_counter() > deadline:
                child.kill()
                os.wait4(child.pid, 0)
                raise BakeError(f"study bake in {work_dir} ran past {timeout:.0f} s; lower the level or raise --timeout")
            time.sleep(0.05)
    child.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    if child.returncode != 0 or not report_path.exists():
        tail = log_path.read_text(errors="replace").strip().splitlines()[-5:]
        raise BakeError(f"study bake in {work_dir} failed (exit {child.returncode}): {' | '.join(tail)}")
    return ChildBake(json.loads(report_path.read_text()), _rss_mib(usage.ru_maxrss), wall)


def _timed(stage, cpu: dict[str, float]):
    """``stage`` with its run and encode timed in CPU seconds of this process (into ``cpu``)."""

    def run(job, inputs, progress):
        t0 = time.process_time()
        try:
            return stage.run(job, inputs, progress)
        finally:
            cpu[stage.name] = cpu.get(stage.name, 0.0) + time.process_time() - t0

    def encode(artifact):
        t0 = time.process_time()
        try:
            return stage.encode(artifact)
        finally:
            cpu[stage.name] = cpu.get(stage.name, 0.0) + time.process_time() - t0

    return dataclasses.replace(stage, run=run, encode=encode)


def timed_bake(model: str, cache_dir: str, scene: str = "default", preset: str = "standard",
               overrides: dict | None = None, device: str | None = None, force: bool = False,
               seed: int = 0, quiet: bool = True) -> dict:
    """Run every stage of one bake (as :func:`stainbake.bakery.bake` does, on the stage cache at
    ``cache_dir``, publishing nothing: the study reads the artifacts from that cache) with each
    stage's CPU seconds measured.  Returns the bake report plus ``study``: {cpu_seconds: {stage: s},
    background_cpu_seconds, peak_rss_mib, background_peak_rss_mib}.

    Stages run in this process are timed by ``time.process_time`` (their run and encode, not the
    cache write); background stages (run in a pool process) by that process's total CPU time."""
    import resource

    from stainbake.bakery import bake_report, make_job
    from stainbake.cache import Cache
    from stainbake.pipeline import Pipeline
    from stainbake.progress import Reporter
    from stainbake.stages import all_stages

    job = make_job(Path(model), scene, preset, overrides, device, seed, "y", "keep", None)
    cpu: dict[str, float] = {}
    stages = [s if s.background else _timed(s, cpu) for s in all_stages()]
    cache = Cache(cache_dir)
    t0 = time.perf_counter()
    result = Pipeline(stages, cache, Reporter(quiet=quiet), force=force).run(job, "export")
    report = bake_report(job, result, cache, time.perf_counter() - t0)
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    background = [s.name for s in stages if s.background and result.records[s.name].status in COMPUTED]
    child_cpu = children.ru_utime + children.ru_stime
    for name in background:       # one background stage computed per bake at most, in practice
        cpu[name] = child_cpu / len(background)
    import stainbake

    report["study"] = {"code": str(Path(stainbake.__file__).parent), "cpu_seconds": cpu,
                       "background_cpu_seconds": child_cpu, "peak_rss_mib": _rss_mib(own.ru_maxrss),
                       "background_peak_rss_mib": _rss_mib(children.ru_maxrss)}
    return report


#: Imported before the bake, so that no stage's time includes importing them (whichever stage
#: needs one first would otherwise pay for it, e.g. scipy in the first stage a cached bake computes).
PRELOAD = ("numpy", "scipy.ndimage", "scipy.spatial", "PIL.Image", "trimesh", "xatlas", "warp",
           "stainbake.sim", "stainbake.sdf", "stainbake.bake.maps", "stainbake.asset.load",
           "stainbake.asset.unwrap", "stainbake.asset.export", "stainbake.stain")


def preload() -> None:
    import importlib

    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except ImportError:
            pass


def main(argv: list[str]) -> int:
    from stainbake.device import quiet_warp

    spec = json.loads(Path(argv[0]).read_text())
    quiet_warp()
    preload()
    report = timed_bake(**spec)
    Path(argv[1]).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
