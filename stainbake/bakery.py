"""One bake from start to finish: resolve settings, run the pipeline, publish the outputs.

Outputs are assembled in a temporary folder beside the destination and moved into place only
when every stage has finished, so a failed or interrupted bake leaves earlier outputs intact.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

from stainbake.budget import check_memory
from stainbake import interrupt
from stainbake.cache import Cache, default_cache_dir
from stainbake.config import load_preset, load_scene
from stainbake.errors import InputError
from stainbake.interrupt import signals_blocked
from stainbake.job import Job
from stainbake.params import as_dict
from stainbake.pipeline import Pipeline, RunResult
from stainbake.progress import Reporter
from stainbake.stages import all_stages

SUPPORTED = (".obj", ".ply", ".stl", ".gltf", ".glb")
STALE_STAGING_S = 3600   # s: a staging folder this old belongs to no running bake
LIBRARIES = ("warp-lang", "trimesh", "xatlas", "numpy", "pillow", "pyvista", "scipy")


def default_out_dir(model: Path) -> Path:
    return model.parent / f"{model.stem}_stained"


def library_versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "stainbake": _version("stainbake")}
    out.update({name: _version(name) for name in LIBRARIES})
    return out


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def check_model_path(model: Path) -> None:
    if not model.exists():
        raise InputError(f"model file {model} does not exist; check the path")
    if model.is_dir():
        raise InputError(f"{model} is a folder; give a model file, or use `stainbake batch {model}`")
    if model.suffix.lower() not in SUPPORTED:
        raise InputError(f"{model.name}: unsupported format {model.suffix or '(none)'}; "
                         f"use one of {', '.join(SUPPORTED)}")


def make_job(model: Path, scene: str, preset: str, overrides: dict | None, device: str | None,
             seed: int, up: str, uv_mode: str, base_texture: Path | None) -> Job:
    from stainbake.device import resolve_device

    check_model_path(model)
    if base_texture is not None and not base_texture.is_file():
        raise InputError(f"--base-texture {base_texture} does not exist; check the path")
    job = Job(model=model, scene=load_scene(scene), preset=load_preset(preset, overrides),
              device=resolve_device(device), seed=seed, up=up, uv_mode=uv_mode,
              base_texture=base_texture)
    check_memory(job)
    return job


def bake(model: Path, out_dir: Path | None = None, scene: str = "default", preset: str = "standard",
         overrides: dict | None = None, device: str | None = None, cache_dir: str | None = None,
         force: bool = False, seed: int = 0, up: str = "y", uv_mode: str = "keep",
         base_texture: Path | None = None, quiet: bool = False) -> dict:
    """Bake ``model``; returns the bake report (also written as ``bake.json``)."""
    from stainbake.device import quiet_warp

    quiet_warp()
    model = Path(model)
    job = make_job(model, scene, preset, overrides, device, seed, up, uv_mode, base_texture)
    out_dir = Path(out_dir) if out_dir else default_out_dir(model)
    reporter = Reporter(quiet=quiet)
    cache = Cache(cache_dir or default_cache_dir())
    pipeline = Pipeline(all_stages(), cache, reporter, force=force)
    t0 = time.perf_counter()
    result = pipeline.run(job, "export")
    report = bake_report(job, result, cache, time.perf_counter() - t0)
    files = dict(result.artifacts["export"])
    files["bake.json"] = (json.dumps(report, indent=2) + "\n").encode()
    interrupt.check()
    publish(out_dir, model.stem, files)
    report["outputs"] = str(out_dir)
    if not quiet:
        print_table(report, out_dir, model.stem)
    return report


def publish(out_dir: Path, stem: str, files: dict[str, bytes]) -> None:
    """Write ``files`` ({suffix: bytes}, named ``<stem><suffix>`` except bake.json) into
    ``out_dir`` as one set.

    Every file is written and fsynced in a hidden staging folder first, which is then renamed
    ``.stainbake-ready-*``: from that moment the set is whole, and a later publish into the same
    folder finishes moving a ready set that a kill interrupted.  The moves themselves run with
    SIGINT/SIGTERM held back, and bake.json moves last.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    _recover(out_dir)
    staging = Path(tempfile.mkdtemp(prefix=".stainbake-", dir=out_dir))
    try:
        for suffix, data in files.items():
            name = suffix if suffix == "bake.json" else f"{stem}{suffix}"
            with open(staging / name, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        ready = staging.with_name(".stainbake-ready-" + staging.name.removeprefix(".stainbake-"))
        with signals_blocked():
            os.rename(staging, ready)
            staging = ready
            _move_set(ready, out_dir)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _move_set(ready: Path, out_dir: Path) -> None:
    for path in sorted(ready.iterdir(), key=lambda p: p.name == "bake.json"):   # bake.json last
        os.replace(path, out_dir / path.name)
    ready.rmdir()


def _recover(out_dir: Path) -> None:
    """Finish a whole set an earlier publish was killed while moving; drop half-written ones."""
    for folder in sorted(out_dir.glob(".stainbake-*")):
        if not folder.is_dir():
            continue
        if folder.name.startswith(".stainbake-ready-"):
            with signals_blocked():
                try:
                    _move_set(folder, out_dir)
                except FileNotFoundError:       # another bake is finishing the same set
                    pass
        elif time.time() - folder.stat().st_mtime > STALE_STAGING_S:   # not a bake in progress
            shutil.rmtree(folder, ignore_errors=True)


def _stage_info(result: RunResult, cache: Cache, name: str) -> dict:
    """The JSON info of a stage's artifact, from the cache (cheap: its __meta__ entry only)."""
    try:
        return cache.read_meta(cache.path(name, result.records[name].key)).get("info", {})
    except Exception:
        return {}


def _sim_summary(result: RunResult, cache: Cache) -> dict:
    """Ledgers and diagnostics of the simulate stage, from memory or the cached artifact's meta."""
    sim = result.artifacts.get("simulate")
    if sim is not None:
        return {"ledgers": sim.ledgers, "diagnostics": sim.diagnostics}
    info = _stage_info(result, cache, "simulate")
    return {"ledgers": info.get("ledgers", {}), "diagnostics": info.get("diagnostics", {})}


def _exposure_summary(result: RunResult, cache: Cache) -> dict:
    """Ledgers and report of the expose stage, from memory or the cached artifact's meta."""
    exposure = result.artifacts.get("expose")
    if exposure is not None:
        return {"ledgers": exposure.ledgers, "report": exposure.report}
    info = _stage_info(result, cache, "expose")
    return {"ledgers": info.get("ledgers", {}), "report": info.get("report", {})}


def _model_warnings(result: RunResult, cache: Cache) -> list[str]:
    """Warnings of the loaded and unwrapped model (the unwrap stage adds its own to the load's)."""
    for name in ("unwrap", "load"):
        model = result.artifacts.get(name)
        if model is not None:
            return list(getattr(model, "warnings", []) or [])
        info = _stage_info(result, cache, name)
        if "warnings" in info:
            return list(info["warnings"])
    return []


def bake_report(job: Job, result: RunResult, cache: Cache, seconds: float) -> dict:
    summary = _sim_summary(result, cache)
    exposure = _exposure_summary(result, cache)
    warnings = _model_warnings(result, cache) + list(summary.get("diagnostics", {}).get("warnings", []))
    return {
        "model": str(job.model),
        "scene": {"name": job.scene.name, "source": job.scene.source,
                  "world": as_dict(job.scene.world),
                  "effects": {k: as_dict(v) for k, v in sorted(job.scene.effects.items())},
                  "look": as_dict(job.scene.look)},
        "preset": {"name": job.preset.name, "source": job.preset.source,
                   **{t: as_dict(getattr(job.preset, t)) for t in ("voxelize", "simulate", "accumulate", "bake")}},
        "device": job.device,
        "seed": job.seed, "up": job.up, "uv_mode": job.uv_mode,
        "versions": library_versions(),
        "platform": platform.platform(),
        "cache_dir": str(cache.root),
        "stages": [{"name": r.name, "key": r.key, "status": r.status, "hit": r.hit,
                    "seconds": round(r.seconds, 4), "reason": r.reason} for r in result.records.values()],
        "total_seconds": round(seconds, 3),
        "ledgers": {**summary.get("ledgers", {}), **exposure.get("ledgers", {})},
        "simulation": summary.get("diagnostics", {}),
        "exposure": exposure.get("report", {}),
        "warnings": warnings,
    }


def print_table(report: dict, out_dir: Path, stem: str) -> None:
    print(f"\n{'stage':<11} {'cache':<11} {'seconds':>8}", file=sys.stderr)
    for row in report["stages"]:
        print(f"{row['name']:<11} {row['status']:<11} {row['seconds']:>8.2f}", file=sys.stderr)
    print(f"{'total':<11} {'':<11} {report['total_seconds']:>8.2f}", file=sys.stderr)
    for w in report["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    print(f"\nwrote {out_dir / (stem + '.glb')} (+ maps and bake.json)", file=sys.stderr)
