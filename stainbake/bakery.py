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

from stainbake import interrupt
from stainbake.budget import estimate_memory
from stainbake.cache import Cache, NoCache, default_cache_dir
from stainbake.errors import BakeError, ConfigError, InputError
from stainbake.interrupt import signals_blocked
from stainbake.job import Job
from stainbake.params import as_dict
from stainbake.pipeline import Pipeline, RunResult
from stainbake.progress import Reporter
from stainbake.request import Options, build_job, check_model_path  # noqa: F401 (check_model_path: API)
from stainbake.stages import all_stages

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


def make_job(model: Path, scene: str, preset: str, overrides: dict | None, device: str | None,
             seed: int, up: str, uv_mode: str, base_texture: Path | None,
             allow_outside_refs: bool = False) -> Job:
    """:func:`stainbake.request.build_job` with the options spelled out (``overrides`` may name
    preset and scene tables alike)."""
    return build_job(Path(model), Options(scene=scene, preset=preset, overrides=dict(overrides or {}),
                                          device=device, seed=seed, up=up, uv_mode=uv_mode,
                                          base_texture=str(base_texture) if base_texture else None,
                                          allow_outside_refs=allow_outside_refs))


def bake(model: Path, out_dir: Path | None = None, options: Options | None = None, **fields) -> dict:
    """Bake ``model`` into ``out_dir`` with ``options`` (or the :class:`Options` fields as
    keywords); returns the bake report (also written as ``bake.json``)."""
    if options is None:
        options = Options(**fields)
    elif fields:
        raise TypeError("give options or their fields, not both")
    model = Path(model)
    job = build_job(model, options)
    out_dir = Path(out_dir) if out_dir else default_out_dir(model)
    inputs = input_files(job)
    check_out_dir(out_dir, model, inputs, job.preset)
    cache, cache_warning = open_cache(options.cache_dir, job.preset)
    reporter = Reporter(quiet=options.quiet)
    pipeline = Pipeline(all_stages(), cache, reporter, force=options.force)
    t0 = time.perf_counter()
    result = pipeline.run(job, "export")
    if cache_warning:
        result.warnings.insert(0, cache_warning)
    report = bake_report(job, result, cache, time.perf_counter() - t0)
    files = dict(result.artifacts["export"])
    files["bake.json"] = (json.dumps(report, indent=2) + "\n").encode()
    interrupt.check()
    try:
        publish(out_dir, model.stem, files, protect=inputs)
    except OSError as exc:
        raise BakeError(f"cannot write the outputs into {out_dir} ({exc.strerror or type(exc).__name__}); "
                        f"free space or choose another -o (finished stages stay cached)") from None
    report["outputs"] = str(out_dir)
    if not options.quiet:
        print_table(report, out_dir, model.stem)
    return report


# ------------------------------------------------------------------------------- preflight


def input_files(job: Job) -> list[Path]:
    """The files a bake reads: the model, what it references (inside the rules), the base texture."""
    from stainbake.asset.refs import find_refs

    files = [job.model] + [r.path for r in find_refs(job.model, job.allow_outside_refs)
                           if r.path is not None and not r.problem]
    return files + ([job.base_texture] if job.base_texture else [])


def output_names(stem: str, name: str) -> bool:
    """Whether a bake of ``stem`` may write a file called ``name``."""
    return name in (f"{stem}.glb", "bake.json") or (name.startswith(f"{stem}_") and name.endswith(".png"))


def _existing_ancestor(path: Path) -> Path:
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def output_bytes(preset) -> float:
    """Upper bound of a bake's published files (bytes): every map as raw RGBA, plus the glb."""
    texels = preset.bake.texture_size ** 2
    return 12 * 4 * texels + 64e6


def cache_bytes(preset) -> float:
    """Upper bound of the artifacts one bake adds to the cache: its host working set."""
    return sum(part.host_bytes for part in estimate_memory(preset))


def check_out_dir(out_dir: Path, model: Path, inputs: list[Path], preset) -> None:
    """-o must be (or be creatable as) a writable folder with room for the outputs, and never
    the place of an input file; ConfigError (exit 2) before any stage runs."""
    if out_dir.is_symlink() and not out_dir.exists():
        raise ConfigError(f"-o {out_dir} is a broken symbolic link; remove it or choose another folder")
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"-o {out_dir} is a file, not a folder; choose a folder for the outputs")
    base = _existing_ancestor(out_dir)
    if not base.is_dir():
        raise ConfigError(f"-o {out_dir}: {base} is a file, not a folder; choose another output folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"-o {out_dir}: {base} is not writable; choose a folder you can write to")
    real_out = Path(os.path.realpath(out_dir))
    for path in inputs:
        real = Path(os.path.realpath(path))
        if real.parent == real_out and output_names(model.stem, real.name):
            raise ConfigError(f"-o {out_dir} would overwrite the input file {path.name}; choose another "
                              f"output folder (the default is {default_out_dir(model).name} beside the model)")
    free = _free_bytes(base)
    if free < output_bytes(preset):
        raise ConfigError(f"-o {out_dir}: only {free / 1e6:.0f} MB free on that disk, the outputs may need "
                          f"{output_bytes(preset) / 1e6:.0f} MB; free space or choose another folder")


def _free_bytes(path: Path) -> float:
    try:
        return float(shutil.disk_usage(path).free)
    except OSError:
        return float("inf")


def open_cache(cache_dir: str | None, preset) -> tuple[Cache, str]:
    """The stage cache, created and tagged; when it cannot be used (not a folder, not writable,
    too full for the estimate), a :class:`NoCache` and the warning for bake.json."""
    cache = Cache(cache_dir or default_cache_dir())
    try:
        if cache.root.exists() and not cache.root.is_dir():
            raise NotADirectoryError(20, "not a folder", str(cache.root))
        cache.prepare()
        if not os.access(cache.root, os.W_OK | os.X_OK):
            raise PermissionError(13, "not writable", str(cache.root))
        free, need = _free_bytes(cache.root), cache_bytes(preset)
        if free < need:
            raise OSError(28, f"{free / 1e6:.0f} MB free, this bake may need {need / 1e6:.0f} MB", str(cache.root))
    except OSError as exc:
        return NoCache(cache.root), (f"cache {cache.root} cannot be used ({exc.strerror or type(exc).__name__}); "
                                     f"baked without caching (give --cache-dir a writable folder)")
    return cache, ""


# --------------------------------------------------------------------------------- publish


def publish(out_dir: Path, stem: str, files: dict[str, bytes], protect: list[Path] = ()) -> None:
    """Write ``files`` ({suffix: bytes}, named ``<stem><suffix>`` except bake.json) into
    ``out_dir`` as one set, never over a file in ``protect`` (the bake's inputs).

    Every file is written and fsynced in a hidden staging folder first, which is then renamed
    ``.stainbake-ready-*``: from that moment the set is whole, and a later publish into the same
    folder finishes moving a ready set that a kill interrupted.  Publishes into one folder take
    turns (a lock file), and the moves run with SIGINT/SIGTERM held back, bake.json last.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [suffix if suffix == "bake.json" else f"{stem}{suffix}" for suffix in files]
    guarded = {Path(os.path.realpath(p)) for p in protect}
    for name in names:
        if Path(os.path.realpath(out_dir / name)) in guarded:
            raise InputError(f"the output {name} would overwrite an input file in {out_dir}; "
                             "choose another output folder")
    staging = Path(tempfile.mkdtemp(prefix=".stainbake-", dir=out_dir))
    try:
        for name, data in zip(names, files.values()):
            with open(staging / name, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        with _folder_lock(out_dir):
            _recover(out_dir)
            ready = staging.with_name(".stainbake-ready-" + staging.name.removeprefix(".stainbake-"))
            with signals_blocked():
                os.rename(staging, ready)
                staging = ready
                _move_set(ready, out_dir)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


class _folder_lock:
    """An exclusive lock on the folder ``out_dir`` itself (flock on its descriptor: no file is
    left behind; a no-op where flock is missing)."""

    def __init__(self, out_dir: Path):
        self.path = out_dir

    def __enter__(self):
        self.fd = None
        try:
            import fcntl
        except ImportError:
            return self
        self.fd = os.open(self.path, os.O_RDONLY)
        fcntl.flock(self.fd, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            os.close(self.fd)     # releases the lock
        return False


def _move_set(ready: Path, out_dir: Path) -> None:
    for path in sorted(ready.iterdir(), key=lambda p: p.name == "bake.json"):   # bake.json last
        os.replace(path, out_dir / path.name)
    ready.rmdir()


def _recover(out_dir: Path) -> None:
    """Finish a whole set an earlier publish was killed while moving; drop half-written ones
    (called with the folder's lock held, so no live publish is moving a set meanwhile)."""
    for folder in sorted(out_dir.glob(".stainbake-*")):
        try:
            if not folder.is_dir():
                continue
            if folder.name.startswith(".stainbake-ready-"):
                with signals_blocked():
                    _move_set(folder, out_dir)
            elif time.time() - folder.stat().st_mtime > STALE_STAGING_S:   # not a bake in progress
                shutil.rmtree(folder, ignore_errors=True)
        except FileNotFoundError:       # a staging folder its bake just removed
            pass


def _stage_info(result: RunResult, cache: Cache, name: str) -> dict:
    """The JSON info of a stage's artifact, from the cache (cheap: its __meta__ entry only)."""
    try:
        return cache.read_meta(cache.path(name, result.records[name].key)).get("info", {})
    except Exception:
        return {}


def _stage_summary(result: RunResult, cache: Cache, name: str, keys: tuple[str, ...]) -> dict:
    """``keys`` of stage ``name``'s artifact (attributes of it in memory, else its cached meta)."""
    artifact = result.artifacts.get(name)
    if artifact is not None:
        return {k: getattr(artifact, k) for k in keys}
    info = _stage_info(result, cache, name)
    return {k: info.get(k, {}) for k in keys}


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
    summary = _stage_summary(result, cache, "simulate", ("ledgers", "diagnostics"))
    exposure = _stage_summary(result, cache, "expose", ("ledgers", "report"))
    warnings = (list(result.warnings) + _model_warnings(result, cache)
                + list(summary.get("diagnostics", {}).get("warnings", [])))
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
