"""``stainbake batch DIR``: bake every model under a folder, resumably, with one shared cache.

Plan: find the models (recursively; our own ``*_stained`` folders and OUT are skipped), give each
an output folder under OUT that mirrors its path under DIR, and skip those whose ``bake.json``
records the export-stage key the bake would have now (same input files, same settings) and whose
outputs exist.  Bake the rest on an executor (local processes or Ray), one task per asset; a
failure is recorded with its one-line message and the batch carries on.  The report
(``batch.json``, ``batch.md``) is rewritten atomically after every asset, and a contact sheet of
before/after previews is drawn at the end.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import functools
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from stainbake.cache import atomic_write_bytes
from stainbake.errors import ConfigError
from stainbake.request import Options

SUPPORTED = (".obj", ".ply", ".stl", ".gltf", ".glb")
PREVIEW_SIZE = (320, 240)      # px per view of a contact-sheet tile (before | after)
LABEL_HEIGHT = 22              # px under each tile for the asset name
SHEET_COLUMNS = 3
GUTTER = 6                     # px of grey between tiles


@dataclass(frozen=True)
class AssetTask:
    """One asset to bake, with everything a worker (local or on another node) needs.

    Paths are absolute strings so the task pickles and means the same on every node of a shared
    filesystem.  ``reason`` says why it is baked (not baked before, inputs changed, --force).
    """

    name: str                 # path relative to DIR, posix style: the asset's name in reports
    model: str
    out_dir: str
    options: Options          # device: the worker's, cache_dir: absolute
    export_key: str = ""
    reason: str = ""

    @property
    def device(self) -> str:
        return self.options.device

    def on_device(self, device: str) -> "AssetTask":
        """The same task baked on ``device`` (a Ray task's assigned GPU)."""
        return dataclasses.replace(self, options=dataclasses.replace(self.options, device=device))


# ------------------------------------------------------------------------------ discovery


def find_models(root: Path, out: Path | None = None, pattern: str | list[str] = "*") -> list[Path]:
    """Model files under ``root`` (recursively, sorted), skipping ``*_stained`` folders, hidden
    folders and ``out``; ``pattern`` is a glob (or a list of globs, any may match) matched against
    the path relative to ``root`` or against the file name."""
    patterns = [pattern] if isinstance(pattern, str) else list(pattern)
    root = Path(root).resolve()
    out = Path(out).resolve() if out is not None else None
    found = []
    for folder, subdirs, files in os.walk(root):
        here = Path(folder)
        subdirs[:] = sorted(d for d in subdirs if not d.endswith("_stained") and not d.startswith(".")
                            and (out is None or (here / d).resolve() != out))
        for name in sorted(files):
            path = here / name
            if path.suffix.lower() not in SUPPORTED or name.startswith("."):
                continue
            rel = path.relative_to(root).as_posix()
            if any(fnmatch.fnmatch(rel, p) or fnmatch.fnmatch(name, p) for p in patterns):
                found.append(path)
    return sorted(found, key=lambda p: p.relative_to(root).as_posix())


def output_dirs(root: Path, out: Path, models: list[Path]) -> dict[Path, Path]:
    """Each model's output folder: ``out/<folder under root>/<stem>``; models of one folder that
    share a stem (chair.obj, chair.ply) get ``<stem>_<ext>`` instead, and a folder that would
    still be another's, ignoring case (x.obj and x.OBJ; A/x.obj and a/x.obj), gets ``_2``,
    ``_3``...: output folders are unique per input on every filesystem."""
    root = Path(root).resolve()
    stems: dict[tuple[str, str], int] = {}
    for m in models:
        key = (str(m.parent).casefold(), m.stem.casefold())
        stems[key] = stems.get(key, 0) + 1
    dirs, taken = {}, set()
    for m in models:
        rel = m.relative_to(root)
        shared = stems[(str(m.parent).casefold(), m.stem.casefold())] > 1
        leaf = f"{m.stem}_{m.suffix[1:].lower()}" if shared else m.stem
        folder, n = Path(out) / rel.parent / leaf, 2
        while str(folder).casefold() in taken:
            folder, n = Path(out) / rel.parent / f"{leaf}_{n}", n + 1
        taken.add(str(folder).casefold())
        dirs[m] = folder
    return dirs


def file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes (to point out duplicate inputs in the report)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------- up to date?


def read_bake_report(out_dir: Path) -> dict | None:
    """The ``bake.json`` in ``out_dir``, or None when missing or unreadable."""
    try:
        return json.loads((Path(out_dir) / "bake.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def recorded_key(report: dict, stage: str = "export") -> str | None:
    for row in report.get("stages", []) if isinstance(report, dict) else []:
        if isinstance(row, dict) and row.get("name") == stage:
            return row.get("key")
    return None


def staleness(out_dir: Path, stem: str, export_key: str) -> str:
    """Why ``out_dir`` does not hold an up-to-date bake for ``export_key`` ('' when it does)."""
    report = read_bake_report(out_dir)
    if report is None:
        return "not baked yet" if not (Path(out_dir) / "bake.json").exists() else "bake.json unreadable"
    if recorded_key(report) != export_key:
        return "inputs or settings changed"
    if not (Path(out_dir) / f"{stem}.glb").is_file():
        return "outputs missing"
    return ""


def output_files(out_dir: Path) -> list[str]:
    """The files a bake published in ``out_dir`` (names, sorted; temporary files left out)."""
    try:
        return sorted(p.name for p in Path(out_dir).iterdir() if p.is_file() and not p.name.startswith("."))
    except OSError:
        return []


# --------------------------------------------------------------------------------- worker


def one_line(text: str, limit: int = 300) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def bake_task(task: AssetTask) -> dict:
    """Bake one asset (in a worker process or Ray task); never raises for a failed bake.

    Returns {"status": "ok"|"failed", "seconds", "cache_hits", "stages": {name: status},
    "export_key", "error"}.
    """
    from stainbake.bakery import bake
    from stainbake.device import quiet_warp
    from stainbake.errors import StainbakeError

    quiet_warp(errors_only=True)          # a worker process's own set-up
    t0 = time.perf_counter()
    try:
        report = bake(Path(task.model), Path(task.out_dir), dataclasses.replace(task.options, quiet=True))
    except StainbakeError as exc:
        return {"status": "failed", "seconds": time.perf_counter() - t0, "error": one_line(exc)}
    except Exception as exc:   # a bug: keep the batch going, say how to get the traceback
        return {"status": "failed", "seconds": time.perf_counter() - t0,
                "error": one_line(f"{type(exc).__name__}: {exc} (a bug; bake it alone with --debug "
                                  f"for the traceback)")}
    stages = {row["name"]: row["status"] for row in report["stages"]}
    return {"status": "ok", "seconds": time.perf_counter() - t0,
            "cache_hits": sum(1 for row in report["stages"] if row["hit"]),
            "stages": stages, "export_key": recorded_key(report) or "", "error": "",
            "warnings": list(report.get("warnings", []))}


# ------------------------------------------------------------------------------ the batch


class Batch:
    """A planned batch: its tasks, the report rows, and how to write the report."""

    def __init__(self, root: Path, out: Path, settings: dict, quiet: bool):
        self.root, self.out, self.settings, self.quiet = root, out, settings, quiet
        self.rows: dict[str, dict] = {}
        self.started = time.time()
        self.done = 0
        self.bar = None      # the overall tqdm bar, on a terminal only (logs get one line per asset)

    def add(self, name: str, model: Path, out_dir: Path, **fields) -> dict:
        row = {"asset": name, "model": str(model), "out_dir": str(out_dir), "status": "pending",
               "seconds": None, "cache_hits": None, "stages": {}, "outputs": [], "export_key": "",
               "reason": "", "error": "", "warnings": [], "duplicate_of": None}
        row.update(fields)
        self.rows[name] = row
        return row

    def finish(self, name: str, **fields) -> None:
        row = self.rows[name]
        row.update(fields)
        if row["status"] in ("ok", "skipped"):
            row["outputs"] = [str(Path(row["out_dir"]).relative_to(self.out) / f)
                              for f in output_files(Path(row["out_dir"]))]
        self.say(row)
        if self.bar is not None:
            self.bar.update(1)
        self.write_report()

    def say(self, row: dict) -> None:
        if self.quiet:
            return
        self.done += 1
        head = f"[{self.done}/{len(self.rows)}] {row['status']:<8}"
        if row["status"] == "ok":
            line = f"{head} {row['seconds']:6.1f} s, {row['cache_hits']}/{len(row['stages'])} cached  {row['asset']}"
        elif row["status"] == "skipped":
            line = f"{head} {'up to date':<19}  {row['asset']}"
        else:
            line = f"{head} {row['asset']}: {row['error']}"
        if self.bar is not None:
            self.bar.write(line, file=sys.stderr)
        else:
            print(line, file=sys.stderr, flush=True)

    def counts(self) -> dict[str, int]:
        out = {"ok": 0, "failed": 0, "skipped": 0, "pending": 0}
        for row in self.rows.values():
            out[row["status"]] = out.get(row["status"], 0) + 1
        return out

    def report(self, contact_sheet: str | None = None, note: str = "") -> dict:
        return {"root": str(self.root), "out": str(self.out), "settings": self.settings,
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.started)),
                "seconds": round(time.time() - self.started, 3), "counts": self.counts(),
                "assets": [dict(r, seconds=None if r["seconds"] is None else round(r["seconds"], 3))
                           for r in self.rows.values()],
                "contact_sheet": contact_sheet, "contact_sheet_note": note}

    def write_report(self, contact_sheet: str | None = None, note: str = "") -> dict:
        report = self.report(contact_sheet, note)
        atomic_write_bytes(self.out / "batch.json", (json.dumps(report, indent=2) + "\n").encode())
        atomic_write_bytes(self.out / "batch.md", markdown_report(report).encode())
        return report


def markdown_report(report: dict) -> str:
    """batch.md: counts and one table row per asset."""
    c = report["counts"]
    lines = [f"# stainbake batch: {report['root']}", "",
             f"{c['ok']} baked, {c['skipped']} up to date, {c['failed']} failed"
             + (f", {c['pending']} not finished" if c.get("pending") else "")
             + f"; {report['seconds']:.1f} s; scene {report['settings']['scene']}, "
               f"preset {report['settings']['preset']}, device {report['settings']['device']}.", ""]
    if report.get("contact_sheet"):
        lines += [f"![contact sheet]({Path(report['contact_sheet']).name})", ""]
    elif report.get("contact_sheet_note"):
        lines += [f"Contact sheet: {report['contact_sheet_note']}", ""]
    lines += ["| asset | status | time (s) | cache hits | outputs | message |",
              "|---|---|---:|---:|---|---|"]
    for r in report["assets"]:
        seconds = "" if r["seconds"] is None else f"{r['seconds']:.1f}"
        hits = "" if r["cache_hits"] is None else f"{r['cache_hits']}/{len(r['stages'])}"
        outputs = ""
        if r["outputs"]:
            glb = [o for o in r["outputs"] if o.endswith(".glb")]
            outputs = f"{glb[0] if glb else r['outputs'][0]} (+{len(r['outputs']) - 1} files)"
        message = r["error"] or r["reason"]
        if r.get("warnings"):
            message += "; warnings: " + "; ".join(r["warnings"])
        if r.get("duplicate_of"):
            message = (message + "; " if message else "") + f"same file as {r['duplicate_of']}"
        cells = [r["asset"], r["status"], seconds, hits, outputs, message]
        lines.append("| " + " | ".join(str(x).replace("|", "\\|") for x in cells) + " |")
    return "\n".join(lines) + "\n"


def default_jobs(device: str) -> int:
    """Parallel bakes: one per CPU core on cpu (Warp's CPU kernels are serial), one per GPU on
    cuda, one on a named GPU (cuda:N)."""
    if device.startswith("cuda:"):
        return 1
    if device.startswith("cuda"):
        import warp as wp

        return max(1, wp.get_cuda_device_count())
    try:
        return max(1, len(os.sched_getaffinity(0)))     # the cores this process may use
    except AttributeError:                              # not on Linux
        return max(1, os.cpu_count() or 1)


def worker_gpus(device: str) -> list[str]:
    """The GPUs local workers use, as CUDA_VISIBLE_DEVICES entries: all this process may use for
    'cuda', only the N-th of them for 'cuda:N'."""
    import warp as wp

    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    ids = [v.strip() for v in visible.split(",") if v.strip()] if visible else \
        [str(i) for i in range(max(1, wp.get_cuda_device_count()))]
    if device.startswith("cuda:"):
        n = int(device.split(":", 1)[1])
        if n >= len(ids):
            raise ConfigError(f"--device {device}: this machine has {len(ids)} GPU(s), cuda:0 to "
                              f"cuda:{len(ids) - 1}")
        return [ids[n]]
    return ids


def _gpu_env(gpus: list[str], slot: int) -> dict[str, str]:
    """CUDA_VISIBLE_DEVICES of local worker ``slot``: one GPU each, round robin; the worker then
    bakes on its cuda:0."""
    return {"CUDA_VISIBLE_DEVICES": gpus[slot % len(gpus)]}


def _cpu_env(jobs: int):
    """Worker environment for CPU bakes: each of ``jobs`` parallel bakes gets its share of the
    cores for its neighbour passes (``STAINBAKE_CPU_THREADS``), so together they use each core once."""
    from stainbake.sim.threads import THREADS_ENV, cpu_threads

    share = str(max(1, cpu_threads() // max(1, jobs)))
    return lambda slot: {THREADS_ENV: share}


def run_batch(root, out=None, options: Options | None = None, jobs: int | None = None,
              executor: str = "local", address: str | None = None, pattern: str | list[str] = "*",
              contact_sheet: bool = True, **fields) -> dict:
    """Bake every model under ``root`` into ``out`` (default ``<root>_stained`` beside it) with
    ``options`` (or the :class:`Options` fields as keywords).

    Returns the batch report (also ``out/batch.json``); raises InputError/ConfigError (exit 2)
    for bad arguments only; per-asset failures are in the report.
    """
    from stainbake.cache import default_cache_dir
    from stainbake.config import load_preset, load_scene
    from stainbake.device import resolve_device
    from stainbake.errors import InputError, StainbakeError
    from stainbake.pipeline import Pipeline
    from stainbake.progress import Reporter
    from stainbake.request import build_job, check_rules, split_overrides
    from stainbake.stages import all_stages

    if options is None:
        options = Options(**fields)
    elif fields:
        raise TypeError("give options or their fields, not both")
    quiet, device, force = options.quiet, options.device, options.force
    root = Path(root).resolve()
    if not root.is_dir():
        raise InputError(f"{root} is not a folder; give a folder of models (or bake one file with `stainbake MODEL`)")
    out = Path(out).resolve() if out else root.parent / f"{root.name}_stained"
    if root == out or root.is_relative_to(out):
        raise ConfigError(f"-o {out} contains the input folder {root}; its outputs would be read as inputs: "
                          f"choose another output folder")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"-o {out} is a file, not a folder; choose a folder for the outputs")
    base = next(p for p in (out, *out.parents) if p.exists())
    if not base.is_dir() or not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"-o {out}: {base} is not a writable folder; choose a folder you can write to")
    if executor not in ("local", "ray"):
        raise ConfigError(f"--executor {executor!r}: use local or ray")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs {jobs}: give at least 1")
    scene_over, preset_over = split_overrides(options.overrides)   # bad settings: one error, before any work
    check_rules(load_scene(options.scene, scene_over), load_preset(options.preset, preset_over))
    if executor == "ray" and device and device.startswith("cuda"):
        plan_device = "cpu"        # the bakes run on the cluster's GPUs: this machine needs none
    else:
        device = plan_device = resolve_device(device)
    gpus = worker_gpus(device) if device.startswith("cuda") and executor == "local" else []
    cache_dir = str(Path(options.cache_dir).resolve() if options.cache_dir else default_cache_dir())
    models = find_models(root, out, pattern)
    if not models:
        raise InputError(f"no models ({', '.join(SUPPORTED)}) matching {pattern!r} under {root}; "
                         f"check DIR and --pattern")

    settings = {"scene": options.scene, "preset": options.preset, "overrides": options.overrides,
                "device": device, "cache_dir": cache_dir, "executor": executor, "address": address,
                "pattern": pattern, "force": force, "seed": options.seed, "up": options.up,
                "uv_mode": options.uv_mode, "allow_outside_refs": options.allow_outside_refs}
    batch = Batch(root, out, settings, quiet)
    pipeline = Pipeline(all_stages(), None, Reporter(quiet=True))
    worker_device = "cuda:0" if device.startswith("cuda") and executor == "local" else device
    task_options = dataclasses.replace(options, device=worker_device, cache_dir=cache_dir, quiet=True)
    tasks: list[AssetTask] = []
    seen: dict[str, str] = {}
    planned = []
    for model, out_dir in output_dirs(root, out, models).items():
        name = model.relative_to(root).as_posix()
        first = seen.setdefault(file_digest(model), name)
        row = batch.add(name, model, out_dir, duplicate_of=first if first != name else None)
        try:
            job = build_job(model, options, device=plan_device)
            export_key = pipeline.keys(job)["export"]
        except StainbakeError as exc:
            planned.append((name, {"status": "failed", "error": one_line(exc), "seconds": 0.0}))
            continue
        row["export_key"] = export_key
        reason = "forced (--force)" if force else staleness(out_dir, model.stem, export_key)
        if not reason:
            planned.append((name, {"status": "skipped", "reason": "up to date", "seconds": 0.0}))
            continue
        row["reason"] = reason
        tasks.append(AssetTask(name=name, model=str(model), out_dir=str(out_dir), options=task_options,
                               export_key=export_key, reason=reason))

    out.mkdir(parents=True, exist_ok=True)
    jobs = jobs or default_jobs(device)
    if not quiet:
        from tqdm import tqdm

        print(f"stainbake batch: {len(models)} models under {root} -> {out}; {len(tasks)} to bake "
              f"({executor}, {device}, {min(jobs, max(1, len(tasks))) if executor == 'local' else 'ray'} at a time)",
              file=sys.stderr)
        if sys.stderr.isatty():
            batch.bar = tqdm(total=len(models), desc="batch", unit="asset", file=sys.stderr, leave=True,
                             dynamic_ncols=True)
    for name, fields in planned:
        batch.finish(name, **fields)
    batch.write_report()

    def on_done(task: AssetTask, result: dict) -> None:
        fields = {k: v for k, v in result.items()
                  if k in ("status", "seconds", "cache_hits", "stages", "error", "warnings")}
        if result.get("export_key"):
            fields["export_key"] = result["export_key"]
        batch.finish(task.name, **fields)

    try:
        if executor == "local":
            from stainbake.executors import run_local

            run_local(tasks, jobs, on_done, bake_task,
                      worker_env=functools.partial(_gpu_env, gpus) if gpus else _cpu_env(jobs))
        else:
            from stainbake.executors import run_ray

            run_ray(tasks, address, on_done, bake_task,
                    gpus_per_task=1.0 if device.startswith("cuda") else 0.0)
    finally:
        if batch.bar is not None:
            batch.bar.close()
        batch.write_report()

    sheet, note = None, ""
    if contact_sheet:
        sheet, note = write_contact_sheet(batch, options.up)
    return batch.write_report(str(sheet) if sheet else None, note)


# -------------------------------------------------------------------------- contact sheet


def _preview_tile(row: dict, up: str, previews: Path) -> "Image.Image":
    """The before/after preview of one baked asset, rendered once per export key."""
    from PIL import Image

    from stainbake.preview import render_preview

    out_dir = Path(row["out_dir"])
    glb = out_dir / f"{Path(row['model']).stem}.glb"
    png = previews / f"{row['export_key'] or 'nokey'}.png"
    if not png.exists() or png.stat().st_mtime < glb.stat().st_mtime:
        render_preview(glb, png, compare=Path(row["model"]), size=PREVIEW_SIZE, up=up)
    with Image.open(png) as im:
        return im.convert("RGB")


def write_contact_sheet(batch: Batch, up: str) -> tuple[Path | None, str]:
    """Tile the before/after previews of every baked (ok or up-to-date) asset, each labelled
    with its name, into ``OUT/contact_sheet.png``; returns (path or None, note)."""
    from PIL import Image, ImageDraw, ImageFont

    rows = [r for r in batch.rows.values() if r["status"] in ("ok", "skipped")]
    if not rows:
        return None, "no baked assets"
    previews = batch.out / ".previews"
    previews.mkdir(exist_ok=True)
    tile_w, tile_h = 2 * PREVIEW_SIZE[0], PREVIEW_SIZE[1]
    cell_w, cell_h = tile_w + GUTTER, tile_h + LABEL_HEIGHT + GUTTER
    columns = min(SHEET_COLUMNS, len(rows))
    sheet = Image.new("RGB", (columns * cell_w - GUTTER, math.ceil(len(rows) / columns) * cell_h - GUTTER),
                      (200, 200, 200))
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=14)
    failures = []
    for i, row in enumerate(rows):
        x, y = (i % columns) * cell_w, (i // columns) * cell_h
        draw.rectangle((x, y, x + tile_w - 1, y + tile_h + LABEL_HEIGHT - 1), fill="white")
        try:
            tile = _preview_tile(row, up, previews)
            sheet.paste(tile.resize((tile_w, tile_h)), (x, y))
        except Exception as exc:   # no OpenGL, unreadable glb: the sheet says so, the batch goes on
            failures.append(f"{row['asset']}: {one_line(exc, 120)}")
            draw.text((x + 10, y + tile_h // 2), "preview failed", fill="red", font=font)
        draw.text((x + 6, y + tile_h + 3), row["asset"], fill="black", font=font)
    path = batch.out / "contact_sheet.png"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.png")
    sheet.save(tmp)
    os.replace(tmp, path)
    note = f"{len(failures)} preview(s) failed: " + "; ".join(failures) if failures else ""
    return path, note


# ------------------------------------------------------------------------------------ CLI


def _parser():
    from stainbake.command import Parser, add_bake_options

    p = Parser(prog="stainbake batch",
               description="Bake every model (.obj .ply .stl .gltf .glb) under DIR, recursively. "
                           "Outputs mirror DIR under OUT; assets whose outputs match their inputs "
                           "and settings are skipped, so an interrupted batch resumes where it "
                           "stopped.  Writes OUT/batch.json, OUT/batch.md and OUT/contact_sheet.png.",
               epilog="Exit codes: 0 all baked or up to date, 1 some asset failed, 2 bad arguments, "
                      "130 interrupted, 143 terminated.")
    p.add_argument("dir", metavar="DIR", help="folder of models")
    p.add_argument("-o", "--out", metavar="OUT", help="output folder (default: DIR_stained beside DIR)")
    p.add_argument("--jobs", "-j", type=int, metavar="N",
                   help="bakes at a time (local executor; default: CPU cores on cpu, GPUs on cuda)")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local worker processes (default) or tasks on a Ray cluster")
    p.add_argument("--address", metavar="ADDR", help="Ray cluster address, e.g. HEAD:6379 (default: a local Ray instance)")
    p.add_argument("--pattern", action="append", metavar="GLOB",
                   help="only models whose relative path or name matches, e.g. '*.glb' or 'props/*' "
                        "(repeatable: any may match; default: all)")
    p.add_argument("--no-contact-sheet", action="store_true", help="skip the preview contact sheet")
    add_bake_options(p, batch=True)
    return p


def main(argv: list[str]) -> int:
    """``stainbake batch ...``: 0 when every asset is baked or up to date, 1 when any failed.
    Bad arguments raise ConfigError/InputError (the CLI prints them and exits 2)."""
    from stainbake.command import options_from_args

    args = _parser().parse_args(argv)
    report = run_batch(args.dir, args.out, options_from_args(args), jobs=args.jobs,
                       executor=args.executor, address=args.address, pattern=args.pattern or "*",
                       contact_sheet=not args.no_contact_sheet)
    c = report["counts"]
    if not args.quiet:
        print(f"{c['ok']} baked, {c['skipped']} up to date, {c['failed']} failed; "
              f"report {Path(report['out']) / 'batch.md'}", file=sys.stderr)
    return 1 if c["failed"] else 0


__all__ = ["AssetTask", "bake_task", "find_models", "main", "output_dirs", "run_batch", "staleness"]
