"""``stainbake bench accuracy``: what accuracy costs in time, measured one factor at a time.

Each *factor* is one numerical setting of the bake:

============ ============================== ============================================
factor       setting                        refined by
============ ============================== ============================================
``sdf``      ``voxelize.resolution``        x2 per level (finer wall field)
``spacing``  ``simulate.particle_spacing``  /sqrt(2) per level (h = smoothing_ratio * l0)
``dt``       ``simulate.cfl``               /2 per level (smaller time steps)
``rain``     ``simulate.duration``          x2 per level (more rain particles fall)
``texture``  ``bake.texture_size``          x2 per level
``stain``    ``accumulate.resolution``      x2 per level (not studied unless asked for)
============ ============================== ============================================

Starting from a *base* (a preset plus ``--set`` overrides), every factor gets ``--levels`` values
ending one refinement above the base (two for ``dt``); the other settings stay at the base.  The
finest level of a factor is its *reference*; every level's baked maps (dirt, wetness, flow) are
compared with the reference's by :mod:`stainbake.study.metrics` (common size, blurred at the
particle scale, normalised to unit mass).  The *headline error* of a level is the mean relative
L1 of the three maps.  Settings tied to a factor follow it so that the bake stays valid: the SDF
band covers the SPH support (``band * voxel >= 1.25 h``) and the particle budget scales with
the number of particles (``l0^-3``, rain duration).

Monte Carlo noise: the base is baked again with ``--seeds`` - 1 other seeds; the errors of those
replicas against the seed-0 base estimate what a change of the random rain alone costs (mean and
standard error).  A level whose error is below mean + 2 SE is reported as within noise.

Every bake runs in a child process (:mod:`.worker`) on a cache private to the study, so its peak
memory is its own and the first bake of a level is cold for the stages its settings change; the
stages served from the cache are listed.  The *cold time* of a level adds, for every stage, the
seconds that stage took when it was first computed (what a bake of these settings costs from
scratch).  Outputs in ``--out``: ``accuracy.csv``, ``accuracy.md``, ``accuracy.png``,
``study.json``; bakes and cache in ``--work`` (default ``OUT/work``); a rerun reuses finished
bakes.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime as _dt
import hashlib
import json
import math
import os
import platform
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stainbake.errors import BakeError, ConfigError, InputError
from stainbake.study import metrics
from stainbake.study.plot import Chart, draw

ROOT = Path(__file__).resolve().parents[2]
BUNNY = Path(os.environ.get("STAINBAKE_ASSETS", ROOT.parent / "shared" / "assets")) / "stanford-bunny" / "stanford-bunny.obj"
SAMPLE = ROOT / "sample_meshes" / "box_on_plinth.obj"
#: The maps compared, and the stages of a bake in order.
MAPS = ("dirt", "wetness", "flow")
STAGES = ("load", "voxelize", "simulate", "accumulate", "unwrap", "resample", "export")
#: Stages whose work depends on the model only (once per model, whatever the settings).
MODEL_STAGES = ("load", "unwrap")


@dataclass(frozen=True)
class Factor:
    """One numerical setting varied by the study.

    ratio: refinement ratio between consecutive levels (> 1); refine: +1 when a finer level has a
    larger value, -1 when smaller; finer_steps: levels finer than the base."""

    name: str
    table: str
    key: str
    ratio: float
    refine: int
    finer_steps: int
    integer: bool
    label: str


FACTORS = {
    "sdf": Factor("sdf", "voxelize", "resolution", 2.0, +1, 1, True, "SDF resolution (voxels)"),
    "spacing": Factor("spacing", "simulate", "particle_spacing", math.sqrt(2.0), -1, 1, False,
                      "particle spacing l0 (m)"),
    "dt": Factor("dt", "simulate", "cfl", 2.0, -1, 2, False, "time-step factor (CFL)"),
    "rain": Factor("rain", "simulate", "duration", 2.0, +1, 1, False, "rain duration (s)"),
    "texture": Factor("texture", "bake", "texture_size", 2.0, +1, 1, True, "texture size (px)"),
    "stain": Factor("stain", "accumulate", "resolution", 2.0, +1, 1, True, "stain grid resolution (cells)"),
}
#: Factors studied unless --factors says otherwise.
DEFAULT_FACTORS = ("sdf", "spacing", "dt", "rain", "texture")


# --------------------------------------------------------------------------- levels and settings

def _field_range(table: str, key: str) -> tuple[float | None, float | None]:
    """Declared [lo, hi] of a preset setting."""
    from stainbake.bake import BakeSettings
    from stainbake.config import AccumulateSettings
    from stainbake.sdf import VoxelizeSettings
    from stainbake.sim.settings import SimSettings

    klass = {"voxelize": VoxelizeSettings, "simulate": SimSettings, "accumulate": AccumulateSettings,
             "bake": BakeSettings}[table]
    meta = {f.name: f.metadata for f in dataclasses.fields(klass)}[key]
    return meta.get("lo"), meta.get("hi")


def factor_levels(factor: Factor, base_value: float, count: int) -> list[float]:
    """``count`` values of ``factor`` from coarse to fine: the base refined ``finer_steps`` times is
    the finest; values outside the setting's valid range are left out."""
    if count < 2:
        raise ConfigError("--levels must be at least 2 (a level and its reference)")
    lo, hi = _field_range(factor.table, factor.key)
    values = []
    for step in range(-(count - 1 - factor.finer_steps), factor.finer_steps + 1):
        value = base_value * factor.ratio ** (factor.refine * step)
        value = int(round(value)) if factor.integer else float(f"{value:.6g}")
        if (lo is None or value >= lo) and (hi is None or value <= hi) and value not in values:
            values.append(value)
    if len(values) < 2:
        raise ConfigError(f"factor {factor.name}: fewer than 2 valid levels around {base_value}; "
                          "change the base preset or --levels")
    return values


def _merge(base: dict, extra: dict) -> dict:
    out = {t: dict(v) for t, v in base.items()}
    for table, values in extra.items():
        out.setdefault(table, {}).update(values)
    return out


def _voxel(resolution: int, pad: float, object_size: float = 1.0) -> float:
    """SDF voxel edge (m) at ``resolution`` voxels along the padded longest axis."""
    return (object_size + 2.0 * pad) / max(resolution - 1, 1)


def coupled_overrides(preset: str, overrides: dict, base_preset, object_size: float = 1.0) -> dict:
    """``overrides`` plus the settings tied to the varied ones: the SDF band covers the SPH support
    h, the particle budget follows the particle count.  ``base_preset``: the study's base Preset;
    ``object_size``: the scene's simulated model size (m)."""
    from stainbake.config import load_preset

    p = load_preset(preset, overrides)
    out = {t: dict(v) for t, v in overrides.items()}
    vox, sim, base_sim = p.voxelize, p.simulate, base_preset.simulate
    voxel = _voxel(vox.resolution, vox.pad, object_size)
    band = max(float(base_preset.voxelize.band), math.ceil(1.25 * sim.h / voxel))
    if band != vox.band:
        out.setdefault("voxelize", {})["band"] = min(band, 64.0)
    life = sim.max_lifetime
    scale = (base_sim.particle_spacing / sim.particle_spacing) ** 3
    scale *= max(1.0, min(sim.duration, life) / max(min(base_sim.duration, life), 1e-9))
    budget = int(math.ceil(base_sim.max_particles * scale))
    if budget != sim.max_particles:
        out.setdefault("simulate", {})["max_particles"] = budget
    return out


# --------------------------------------------------------------------------- bakes

@dataclass
class Bake:
    """One bake of the study: its settings, where it went and what it measured."""

    label: str
    overrides: dict
    seed: int
    key: str = ""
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


def bake_key(model: Path, scene: str, preset: str, overrides: dict, seed: int, device: str, code: str = "") -> str:
    """Short hash of everything that makes a bake: the resolved settings, not how they were
    written (a level equal to the base is the base)."""
    from stainbake.config import load_preset
    from stainbake.params import as_dict

    p = load_preset(preset, overrides)
    settings = {t: as_dict(getattr(p, t)) for t in ("voxelize", "simulate", "accumulate", "bake")}
    text = json.dumps({"model": str(model), "scene": scene, "settings": settings, "seed": seed, "device": device,
                       "code": code},
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


class Baker:
    """Runs the study's bakes (each once, in a child process) and keeps the cold stage times."""

    def __init__(self, model: Path, scene: str, preset: str, device: str, work: Path, timeout: float,
                 clock: str = "cpu", log=print, sources: "Sources | None" = None):
        self.model, self.scene, self.preset, self.device, self.clock = model, scene, preset, device, clock
        self.work, self.timeout, self.log, self.sources = work, timeout, log, sources
        digest = sources.digest if sources else "live"
        self.cache = work / f"cache-{digest}"
        self.ledger_path = work / "stage_times.json"
        self.cold: dict[str, float] = json.loads(self.ledger_path.read_text()) if self.ledger_path.exists() else {}
        self.bakes: dict[str, Bake] = {}
        self.failures: list[dict] = []

    def folder(self, key: str) -> Path:
        return self.work / "bakes" / key

    def bake(self, label: str, overrides: dict, seed: int = 0) -> Bake:
        from stainbake.study.worker import run_bake

        key = bake_key(self.model, self.scene, self.preset, overrides, seed, self.device,
                       self.sources.digest if self.sources else "live")
        if key in self.bakes:
            return self.bakes[key]
        folder = self.folder(key)
        record_path = folder / "record.json"
        if record_path.exists():
            bake = Bake(**json.loads(record_path.read_text()))
            self.log(f"  {label:<28} reused ({folder})")
        else:
            spec = {"model": str(self.model), "out_dir": str(folder / "out"), "scene": self.scene,
                    "preset": self.preset, "overrides": overrides, "device": self.device,
                    "cache_dir": str(self.cache), "seed": seed, "quiet": True}
            child = run_bake(spec, folder, self.timeout, self.sources.env() if self.sources else None)
            report = child.report
            bake = Bake(label=label, overrides=overrides, seed=seed, key=key, folder=str(folder),
                        stages=[{k: s[k] for k in ("name", "key", "status", "seconds")} for s in report["stages"]],
                        ledgers=report.get("ledgers", {}), simulation=report.get("simulation", {}),
                        peak_rss_mib=round(child.peak_rss_mib, 1), wall_seconds=round(child.wall_seconds, 2),
                        background_peak_rss_mib=round(report["study"]["background_peak_rss_mib"], 1),
                        cpu_seconds=report["study"]["cpu_seconds"], warnings=list(report.get("warnings", [])))
            for s in bake.stages:
                if s["status"] not in ("hit", "cached", "not needed"):
                    self.cold[f"{s['name']}:{s['key']}"] = {"wall": s["seconds"],
                                                            "cpu": bake.cpu_seconds.get(s["name"], math.nan)}
            self.ledger_path.write_text(json.dumps(self.cold, indent=1, sort_keys=True) + "\n")
            record_path.write_text(json.dumps(dataclasses.asdict(bake), indent=1) + "\n")
            self.log(f"  {label:<28} {bake.study_seconds():7.1f} s  cold {self.cold_seconds(bake):7.1f} s  "
                     f"{bake.peak_rss_mib:6.0f} MiB  hits: {','.join(bake.hits()) or '-'}")
        self.bakes[key] = bake
        return bake

    def try_bake(self, label: str, overrides: dict, seed: int = 0) -> Bake | None:
        """:meth:`bake`, or None (the failure logged and kept in ``failures``) when the bake fails."""
        try:
            return self.bake(label, overrides, seed)
        except BakeError as exc:
            self.failures.append({"label": label, "overrides": overrides, "seed": seed, "error": str(exc)})
            self.log(f"  {label:<28} FAILED: {exc}")
            return None

    def cold_stage_seconds(self, bake: Bake) -> dict[str, float]:
        """Seconds (``clock``: CPU or wall) of each stage of ``bake`` when it was first computed
        (nan when never seen)."""
        return {s["name"]: self.cold.get(f"{s['name']}:{s['key']}", {}).get(self.clock, math.nan)
                for s in bake.stages}

    def cold_seconds(self, bake: Bake) -> float:
        return float(sum(self.cold_stage_seconds(bake).values()))

    def maps(self, bake: Bake, stem: str, prefix: str) -> dict[str, np.ndarray]:
        """The compared maps of ``bake`` for one texture set: name -> (H, W) float in [0, 1]."""
        from PIL import Image

        out = {}
        for name in MAPS:
            path = Path(bake.folder) / "out" / f"{stem}{prefix}_{name}.png"
            with Image.open(path) as image:
                out[name] = np.asarray(image.convert("L"), dtype=np.float64) / 255.0
        return out


def warm_up(work: Path, device: str, sources: "Sources | None" = None) -> None:
    """Compile every Warp kernel once with a tiny bake, so that no level's time includes it."""
    import trimesh

    from stainbake.study.worker import run_bake

    folder = work / "warmup"
    folder.mkdir(parents=True, exist_ok=True)
    mesh = folder / "warmup.obj"
    box = trimesh.creation.box(extents=(0.6, 1.0, 0.6))
    box.export(mesh)
    overrides = {"voxelize": {"resolution": 24}, "simulate": {"duration": 0.05, "particle_spacing": 0.05},
                 "accumulate": {"resolution": 20}, "bake": {"texture_size": 64, "supersample": 1}}
    run_bake({"model": str(mesh), "out_dir": str(folder / "out"), "preset": "draft", "overrides": overrides,
              "device": device, "cache_dir": str(folder / "cache"), "force": True, "quiet": True}, folder,
             env=sources.env() if sources else None)


@dataclass(frozen=True)
class Sources:
    """A frozen copy of the stainbake package and the shipped scenes/presets that every bake of the
    study runs from, so that edits to the working tree during a study cannot mix code versions.

    digest: hash of the copied files; root: the copy (holds ``stainbake/`` and ``pipelines/``)."""

    root: Path
    digest: str

    def env(self) -> dict:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(self.root)] + [p for p in [env.get("PYTHONPATH")] if p])
        env["STAINBAKE_PIPELINES"] = str(self.root / "pipelines")
        return env

    def pipeline_file(self, kind: str, name: str) -> str:
        """A shipped scene/preset by name -> its copy's path; a path is left as it is."""
        return name if name.endswith(".toml") else str(self.root / "pipelines" / kind / f"{name}.toml")


def snapshot_sources(work: Path) -> Sources:
    """Copy ``stainbake/`` (Python files) and ``pipelines/`` (TOML files) into ``work/src/<digest>``."""
    import shutil

    files = sorted([p for p in (ROOT / "stainbake").rglob("*.py")] + [p for p in (ROOT / "pipelines").rglob("*.toml")])
    digest = hashlib.sha256()
    for path in files:
        digest.update(str(path.relative_to(ROOT)).encode() + b"\0" + path.read_bytes() + b"\0")
    sources = Sources(work / "src" / digest.hexdigest()[:12], digest.hexdigest()[:12])
    if not sources.root.exists():
        staging = sources.root.with_name(sources.root.name + ".tmp")
        shutil.rmtree(staging, ignore_errors=True)
        for path in files:
            target = staging / path.relative_to(ROOT)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
        staging.rename(sources.root)
    return sources


@dataclass
class LayoutPart:
    name: str
    uv: np.ndarray          # (N, 2)
    faces: np.ndarray       # (M, 3)
    vertices: np.ndarray    # (N, 3) simulation frame, m


@dataclass
class Layout:
    """The bake's UV layout as the worker saved it (``layout.npz``), shaped like a Model for
    :func:`texture_sets`."""

    parts: list

    def sim_vertices(self, part: LayoutPart) -> np.ndarray:
        return part.vertices

    @staticmethod
    def load(path: Path) -> "Layout":
        with np.load(path) as data:
            names = [str(n) for n in data["names"]]
            return Layout([LayoutPart(n, data[f"uv{i}"], data[f"faces{i}"], data[f"vertices{i}"])
                           for i, n in enumerate(names)])


# --------------------------------------------------------------------------- comparing

@dataclass
class TextureSet:
    """One baked texture: its file prefix, coverage mask (size x size) and texel density."""

    prefix: str
    coverage: np.ndarray
    texels_per_metre: float       # at the compared size
    area: float                   # m^2 of surface it covers


def _safe(name: str) -> str:
    # As the export stage names per-part textures.
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_") or "part"


def texture_sets(model, stem: str, out_dir: Path, size: int) -> list[TextureSet]:
    """The texture sets of a bake on the unwrapped ``model`` (the study's UV layout, the same at
    every level): coverage rasterised from the UV triangles at ``size``."""
    from PIL import Image, ImageDraw

    if (out_dir / f"{stem}_dirt.png").exists():
        groups = [("", list(range(len(model.parts))))]
    else:
        groups = [(f"_{_safe(p.name)}", [i]) for i, p in enumerate(model.parts)
                  if (out_dir / f"{stem}_{_safe(p.name)}_dirt.png").exists()]
    if not groups:
        raise InputError(f"no baked dirt map found in {out_dir}; the bake did not write its maps")
    sets = []
    for prefix, parts in groups:
        image = Image.new("L", (size, size), 0)
        ink = ImageDraw.Draw(image)
        uv_area = surface_area = 0.0
        for i in parts:
            part = model.parts[i]
            uv = np.asarray(part.uv, dtype=np.float64)
            px = np.c_[uv[:, 0] * size, (1.0 - uv[:, 1]) * size]
            tri = px[part.faces]
            for corners in tri:
                ink.polygon([tuple(c) for c in corners], fill=255)
            e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
            uv_area += 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
            v = model.sim_vertices(part)[part.faces]
            surface_area += 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum()
        density = math.sqrt(uv_area / surface_area) if surface_area > 0 else 0.0
        sets.append(TextureSet(prefix, np.asarray(image) > 0, density, surface_area))
    return sets


def unwrapped_model(model: Path, scene: str, preset: str, overrides: dict, device: str, cache: Path):
    """The study's unwrapped model, read back from the cache (the unwrap stage's artifact)."""
    from stainbake.bakery import make_job
    from stainbake.cache import Cache
    from stainbake.pipeline import Pipeline
    from stainbake.progress import Reporter
    from stainbake.stages import all_stages

    job = make_job(model, scene, preset, overrides, device, 0, "y", "keep", None)
    result = Pipeline(all_stages(), Cache(cache), Reporter(quiet=True)).run(job, "unwrap")
    return result.artifacts["unwrap"]


def compare(baker: Baker, test: Bake, reference: Bake, stem: str, sets: list[TextureSet], size: int,
            blur_m: float) -> dict:
    """Errors of ``test`` against ``reference``: per map (area-weighted over texture sets), the
    headline error and the relative differences of the deposited dirt masses."""
    row: dict[str, float] = {}
    weights = np.array([s.area for s in sets], dtype=np.float64)
    weights = weights / weights.sum()
    test_maps = [baker.maps(test, stem, s.prefix) for s in sets]
    reference_maps = [baker.maps(reference, stem, s.prefix) for s in sets]
    for name in MAPS:
        per_set = []
        for s, test_set, reference_set in zip(sets, test_maps, reference_maps):
            a, b = test_set[name], reference_set[name]
            per_set.append(metrics.compare_maps(a, b, s.coverage, size, blur_m * s.texels_per_metre).as_dict())
        for metric in per_set[0]:
            row[f"{name}_{metric}"] = float(sum(w * e[metric] for w, e in zip(weights, per_set)))
    row["error"] = float(np.mean([row[f"{name}_rel_l1"] for name in MAPS]))
    row["soluble_mass_rel"] = metrics.relative_difference(_soluble(test), _soluble(reference))
    row["washed_mass_rel"] = metrics.relative_difference(_washed(test), _washed(reference))
    return row


def _soluble(bake: Bake) -> float:
    return float(bake.ledgers.get("soluble", {}).get("surface", 0.0))


def _washed(bake: Bake) -> float:
    ins = bake.ledgers.get("insoluble", {})
    return float(ins.get("initial", 0.0) - ins.get("surface", 0.0))


# --------------------------------------------------------------------------- presets

@dataclass
class Proposal:
    """A proposed preset: one level per factor, with its expected time and error."""

    name: str
    values: dict                 # factor -> value
    factor_errors: dict          # factor -> headline error of that level
    estimated_error: float       # sqrt(sum of squared factor errors)
    estimated_seconds: float     # per-stage product model from the factor studies
    measured_seconds: float = math.nan
    peak_rss_mib: float = math.nan


#: Error tolerance of each proposed preset, in noise floors (factors with Monte Carlo noise) and
#: absolute headline error (factors without, e.g. texture size on a shared simulation).
TIERS = {"draft": (3.0, 0.15), "standard": (1.5, 0.05), "final": (1.0, 0.02)}


def propose(rows: list[dict], noise_high: float, stage_seconds: dict, base_stage: dict, base_preset,
            object_size: float = 1.0) -> list[Proposal]:
    """Per factor and tier, the cheapest measured level whose error is within the tier's tolerance.

    One physical floor on top: the SDF voxel is no coarser than the chosen SPH support h (the wall
    field must resolve the range the particles feel the wall over), whatever the bunny's noise says.
    Expected time: for every stage, base seconds times the product over factors of (that stage's
    cold seconds at the chosen level / at the base).  Expected error: factor errors added in
    quadrature (independent errors; each measured with the other factors at the base)."""
    proposals = []
    for name, (noise_multiple, absolute) in TIERS.items():
        chosen = {}
        for factor in dict.fromkeys(r["factor"] for r in rows):
            levels = [r for r in rows if r["factor"] == factor and not r.get("replica")]
            noisy = any(r["noisy"] for r in levels)
            tolerance = noise_multiple * noise_high if noisy and math.isfinite(noise_high) else absolute
            ok = [r for r in levels if r["error"] <= tolerance] or [levels[-1]]
            chosen[factor] = min(ok, key=lambda r: r["cold_s"])
        if "sdf" in chosen:
            spacing = chosen["spacing"]["value"] if "spacing" in chosen else base_preset.simulate.particle_spacing
            h = base_preset.simulate.smoothing_ratio * spacing
            pad = base_preset.voxelize.pad
            if _voxel(chosen["sdf"]["value"], pad, object_size) > h:
                levels = [r for r in rows if r["factor"] == "sdf" and not r.get("replica")]
                fine_enough = [r for r in levels if _voxel(r["value"], pad, object_size) <= h] or [levels[-1]]
                chosen["sdf"] = min(fine_enough, key=lambda r: r["cold_s"])
        ratios = {s: 1.0 for s in base_stage}
        for factor, row in chosen.items():
            for stage in ratios:
                here, base = stage_seconds[(factor, row["value"])].get(stage, math.nan), base_stage[stage]
                if math.isfinite(here) and base > 0:
                    ratios[stage] *= here / base
        seconds = sum(base_stage[s] * ratios[s] for s in base_stage if math.isfinite(base_stage[s]))
        errors = {f: r["error"] for f, r in chosen.items()}
        proposals.append(Proposal(name, {f: r["value"] for f, r in chosen.items()}, errors,
                                  math.sqrt(sum(e * e for e in errors.values())), seconds))
    return proposals


# --------------------------------------------------------------------------- writing

def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor() or "unknown"
    return {"nproc": os.cpu_count(), "cpu": cpu, "platform": platform.platform(),
            "python": platform.python_version(),
            "date_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}


CSV_COLUMNS = (["factor", "value", "level", "reference", "replica", "seed", "noisy", "within_noise",
                "cold_s", "bake_s", "study_s", "wall_s", "peak_rss_mib", "background_peak_rss_mib", "cache_hits"]
               + [f"cold_{s}_s" for s in STAGES]
               + ["error"] + [f"{m}_{k}" for m in MAPS for k in ("rel_l1", "rel_l2", "psnr_db", "ssim", "iou")]
               + ["soluble_mass_rel", "washed_mass_rel", "particles_emitted", "particles_not_emitted_budget",
                  "steps", "settings"])


def _fmt(v, digits: int = 3) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "n/a"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return f"{v:.{digits}g}"
    return str(v)


def write_csv(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (_fmt(row.get(k), 6) if isinstance(row.get(k), float) else row.get(k, ""))
                             for k in CSV_COLUMNS})


def _value_text(factor: str, value) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def markdown(study: dict) -> str:
    m, rows = study["machine"], study["rows"]
    noise = study["noise"]
    lines = [f"# Accuracy study: {Path(study['model']).name}", "",
             f"Machine: {m['nproc']} cores, {m['cpu']}, device `{study['device']}`; {m['date_utc']}.  "
             f"Base: preset `{study['preset']}` + {json.dumps(study['base_overrides'])}; scene "
             f"`{study['scene']}`.  Study wall time {study['study_seconds']:.0f} s.", "",
             "Error: mean relative L1 of the dirt, wetness and flow maps against the factor's finest level "
             f"(compared at {study['compare_size']} px, blurred at {study['blur_m']:g} m, normalised to unit mass).  "
             f"Cold s: {study['clock']} seconds of every stage computed from scratch (its first computation in "
             "this study; summed, so a background stage's overlap is not subtracted); hits: stages this bake "
             "read from the cache; bake s: cold s without load and unwrap (which depend on the model only); peak MiB: the bake process's max RSS (its background unwrap worker apart).", "",
             f"Monte Carlo noise (base level, {noise['samples']} other seeds vs seed 0): error "
             f"{_fmt(noise['mean'])} +- {_fmt(noise['se'])} (SE); within noise: error < {_fmt(noise['high'])}.", ""]
    lines += ["| factor | value | cold s | bake s | (vox / sim / resample) | hits | peak MiB | error | dirt L1 | wet L1 | "
              "flow L1 | dirt SSIM | dirt IoU | dirt PSNR dB | d soluble | d washed | vs noise |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("replica"):
            continue
        verdict = ("reference" if r["reference"] else
                   ("no MC noise" if not r["noisy"] else ("within noise" if r["within_noise"] else "above noise")))
        lines.append(
            f"| {r['factor']} | {_value_text(r['factor'], r['value'])} | {_fmt(r['cold_s'])} | {_fmt(r['bake_s'])} | "
            f"{_fmt(r['cold_voxelize_s'], 2)} / {_fmt(r['cold_simulate_s'], 2)} / {_fmt(r['cold_resample_s'], 2)} | "
            f"{r['cache_hits'] or '-'} | {r['peak_rss_mib']:.0f} | {_fmt(r['error'])} | {_fmt(r['dirt_rel_l1'])} | "
            f"{_fmt(r['wetness_rel_l1'])} | {_fmt(r['flow_rel_l1'])} | {_fmt(r['dirt_ssim'])} | {_fmt(r['dirt_iou'])} | "
            f"{_fmt(r['dirt_psnr_db'])} | {_fmt(r['soluble_mass_rel'], 2)} | {_fmt(r['washed_mass_rel'], 2)} | {verdict} |")
    lines += ["", "Observed order of convergence p = ln((e3 - e2)/(e2 - e1)) / ln r of the error, finest three levels "
              "(n/a: not monotone, i.e. noise or outside the asymptotic range):", ""]
    for factor, order in study["orders"].items():
        p, note = order["p"], order["note"]
        lines.append(f"- {factor}: p = {_fmt(p) if p is not None else 'n/a'} (r = {FACTORS[factor].ratio:.3g})"
                     + (f"; {note}" if note else ""))
    lines += ["", "## Proposed presets", "",
              "Per factor the cheapest measured level within the tier's tolerance "
              f"({', '.join(f'{n}: {a:g} x noise or {b:g}' for n, (a, b) in TIERS.items())}); time measured by "
              "baking the proposal cold on this machine where shown, else estimated; error estimated "
              "(factor errors in quadrature).", "",
              "| preset | " + " | ".join(FACTORS[f].label for f in study["factors"]) +
              " | est. error | est. s | measured s | peak MiB |",
              "|---|" + "---|" * (len(study["factors"]) + 4)]
    for p in study["proposals"]:
        lines.append(f"| {p['name']} | " + " | ".join(_value_text(f, p['values'][f]) for f in study["factors"]) +
                     f" | {_fmt(p['estimated_error'])} | {_fmt(p['estimated_seconds'])} | "
                     f"{_fmt(p['measured_seconds'])} | {_fmt(p['peak_rss_mib'])} |")
    for f in study.get("failures", []):
        lines.append(f"\nFailed bake {f['label']} ({json.dumps(f['overrides'], sort_keys=True)}): {f['error']}")
    lines += ["", f"Plot: `{study['plot']}`.", ""]
    return "\n".join(lines)


def chart(study: dict) -> Chart:
    c = Chart(title=f"accuracy vs cost: {Path(study['model']).name} ({study['device']}, {study['machine']['nproc']} cores)",
              x_label=f"cold {study['clock']} seconds of voxelize .. export (load + unwrap: "
                      f"{study['model_seconds']:.0f} s more, once per model)",
              y_label="error (mean rel. L1 of dirt, wetness, flow maps)")
    for factor in study["factors"]:
        levels = [r for r in study["rows"] if r["factor"] == factor and not r["reference"] and not r.get("replica")]
        c.series[FACTORS[factor].label] = [(r["bake_s"], r["error"]) for r in levels]
        c.point_labels[FACTORS[factor].label] = [_value_text(factor, r["value"]) for r in levels]
    noise = study["noise"]
    if noise["samples"] and math.isfinite(noise["mean"]):
        if math.isfinite(noise["se"]):
            c.band = (f"Monte Carlo noise (mean +- 2 SE, {noise['samples']} seeds)",
                      max(noise["mean"] - 2 * noise["se"], 0.0), noise["mean"] + 2 * noise["se"])
        else:
            c.band = ("Monte Carlo noise (one other seed)", noise["mean"], noise["mean"])
    points: dict[tuple[float, float], list[str]] = {}
    for p in study["proposals"]:
        seconds = p["measured_seconds"] if math.isfinite(p["measured_seconds"]) else p["estimated_seconds"]
        seconds -= study["model_seconds"]
        points.setdefault((seconds, p["estimated_error"]), []).append(p["name"])
    c.markers = [(", ".join(names), x, y) for (x, y), names in points.items()]
    return c


# --------------------------------------------------------------------------- the study

def _parse_sets(items: list[str]) -> dict:
    from stainbake.cli import _parse_value

    out: dict[str, dict] = {}
    for item in items:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"--set {item!r} must look like TABLE.KEY=VALUE, e.g. simulate.duration=2.0")
        name, value = item.split("=", 1)
        table, key = name.split(".", 1)
        out.setdefault(table, {})[key] = _parse_value(value)
    return out


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stainbake bench accuracy",
                                description="What accuracy costs in time: vary one numerical setting at a time "
                                            "against its finest level; time, peak memory and map errors per level.")
    p.add_argument("model", nargs="?", help="mesh to study (default: the Stanford bunny if present, else a sample mesh)")
    p.add_argument("--out", metavar="DIR", help="where the csv, md, png and json go (default accuracy-<model stem>)")
    p.add_argument("--work", metavar="DIR", help="bakes and their cache (default OUT/work); reused by a rerun")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)")
    p.add_argument("--factors", default=",".join(DEFAULT_FACTORS),
                   help=f"comma-separated subset of {','.join(FACTORS)} (default {','.join(DEFAULT_FACTORS)})")
    p.add_argument("--levels", type=int, help="levels per factor including the reference (default 4; 3 with --quick)")
    p.add_argument("--seeds", type=int, help="seeds of the base level for the noise estimate (default 3; 2 with --quick)")
    p.add_argument("--preset", help="base preset (default standard; draft with --quick)")
    p.add_argument("--scene", default="default", help="scene (default: default)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE", help="override a base setting")
    p.add_argument("--compare-size", type=int, help="texels per side the maps are compared at (default 512; 256 with --quick)")
    p.add_argument("--blur", type=float, metavar="M", help="comparison blur sigma in m (default: the base particle spacing)")
    p.add_argument("--no-presets", action="store_true", help="propose presets without baking them to time them")
    p.add_argument("--plot-backend", choices=("auto", "matplotlib", "pil"), default="auto")
    p.add_argument("--clock", choices=("cpu", "wall"),
                   help="stage times in CPU seconds (default on cpu: robust on a shared machine) or wall seconds "
                        "(default on cuda, where CPU time misses the GPU's work)")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds one bake may take (default 3600)")
    p.add_argument("--quick", action="store_true", help="draft base, 3 levels, 2 seeds: minutes on a CPU")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def default_model() -> Path:
    return BUNNY if BUNNY.exists() else SAMPLE


def run(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    from stainbake.bakery import check_model_path
    from stainbake.config import load_preset, load_scene
    from stainbake.device import quiet_warp, resolve_device

    log = (lambda *a, **k: None) if args.quiet else (lambda *a, **k: print(*a, **k, file=sys.stderr, flush=True))
    model = Path(args.model) if args.model else default_model()
    check_model_path(model)
    model = model.resolve()
    factors = [f.strip() for f in args.factors.split(",") if f.strip()]
    unknown = [f for f in factors if f not in FACTORS]
    if unknown or not factors:
        raise ConfigError(f"unknown factor {unknown[0] if unknown else '(none)'!r}; valid: {', '.join(FACTORS)}")
    levels = args.levels or (3 if args.quick else 4)
    seeds = args.seeds or (2 if args.quick else 3)
    if seeds < 1:
        raise ConfigError("--seeds must be at least 1")
    preset = args.preset or ("draft" if args.quick else "standard")
    size = args.compare_size or (256 if args.quick else 512)
    out = Path(args.out or f"accuracy-{model.stem}")
    work = (Path(args.work) if args.work else out / "work").resolve()
    out.mkdir(parents=True, exist_ok=True)
    work.mkdir(parents=True, exist_ok=True)
    base_overrides = _parse_sets(args.set)
    sources = snapshot_sources(work)
    preset_file, scene_file = sources.pipeline_file("presets", preset), sources.pipeline_file("scenes", args.scene)
    base = load_preset(preset_file, base_overrides)
    quiet_warp()
    device = resolve_device(args.device)
    blur_m = args.blur if args.blur is not None else base.simulate.particle_spacing
    clock = args.clock or ("cpu" if device == "cpu" else "wall")
    t_start = time.perf_counter()

    log(f"accuracy study of {model.name}: factors {','.join(factors)}, {levels} levels, {seeds} seeds, "
        f"base {preset}, device {device}")
    warm_up(work, device, sources)
    baker = Baker(model, scene_file, preset_file, device, work, args.timeout, clock, log, sources)
    object_size = load_scene(scene_file).world.object_size

    def couple(overrides: dict) -> dict:
        return coupled_overrides(preset_file, overrides, base, object_size)

    base_bake = baker.bake("base", couple(base_overrides))

    plan: dict[str, list] = {}
    ladder: dict[str, list] = {}
    for name in factors:
        factor = FACTORS[name]
        base_value = getattr(getattr(base, factor.table), factor.key)
        values = factor_levels(factor, base_value, levels)
        ladder[name] = values
        plan[name] = []
        for value in values:
            overrides = couple(_merge(base_overrides, {factor.table: {factor.key: value}}))
            bake = baker.try_bake(f"{name}={value:g}", overrides)
            if bake is not None:
                plan[name].append((value, bake))
        if len(plan[name]) < 2:
            log(f"  factor {name}: fewer than 2 levels baked; left out")
            del plan[name]
    replicas = [b for b in (baker.try_bake(f"base seed={s}", base_bake.overrides, seed=s) for s in range(1, seeds))
                if b is not None]
    factors = [f for f in factors if f in plan]
    if not factors:
        raise BakeError("no factor has two levels that baked; see the failures above")

    stem = model.stem
    layout_path = Path(base_bake.folder) / "layout.npz"
    layout = (Layout.load(layout_path) if layout_path.exists() else
              unwrapped_model(model, scene_file, preset_file, base_bake.overrides, device, baker.cache))
    sets = texture_sets(layout, stem, Path(base_bake.folder) / "out", size)

    noise_samples = [compare(baker, r, base_bake, stem, sets, size, blur_m)["error"] for r in replicas]
    noise_mean, noise_se = metrics.standard_error(noise_samples)
    noise_high = noise_mean + 2 * noise_se if math.isfinite(noise_se) else noise_mean

    rows, stage_seconds, orders = [], {}, {}
    for name, entries in plan.items():
        reference = entries[-1][1]
        ref_sim = reference.stage_keys().get("simulate")
        errors, noisy = [], False
        for index, (value, bake) in enumerate(entries):
            row = _row(baker, name, value, index, bake, bake is reference, ref_sim)
            row.update(compare(baker, bake, reference, stem, sets, size, blur_m))
            row["within_noise"] = bool(row["noisy"] and math.isfinite(noise_high) and row["error"] <= noise_high)
            rows.append(row)
            errors.append(row["error"])
            noisy = noisy or row["noisy"]
            stage_seconds[(name, value)] = baker.cold_stage_seconds(bake)
        orders[name] = _order(errors, [v for v, _ in entries], ladder[name], FACTORS[name].ratio, noisy, noise_high)
    for seed_bake in replicas:
        row = _row(baker, "noise", 0, 0, seed_bake, False, base_bake.stage_keys().get("simulate"))
        row.update(compare(baker, seed_bake, base_bake, stem, sets, size, blur_m))
        row["replica"] = True
        rows.append(row)

    base_stage = baker.cold_stage_seconds(base_bake)
    proposals = propose([r for r in rows if not r.get("replica")], noise_high, stage_seconds, base_stage, base,
                        object_size)
    if not args.no_presets:
        for p in proposals:
            overrides = dict(base_overrides)
            for factor, value in p.values.items():
                overrides = _merge(overrides, {FACTORS[factor].table: {FACTORS[factor].key: value}})
            bake = baker.try_bake(f"proposed {p.name}", couple(overrides))
            if bake is not None:
                p.measured_seconds, p.peak_rss_mib = baker.cold_seconds(bake), bake.peak_rss_mib

    study = {"model": str(model), "scene": args.scene, "preset": preset, "base_overrides": base_overrides,
             "device": device, "clock": clock, "code_digest": sources.digest, "factors": factors, "levels": levels, "seeds": seeds, "compare_size": size,
             "blur_m": blur_m, "machine": machine(), "rows": rows, "orders": orders,
             "noise": {"samples": len(noise_samples), "values": noise_samples, "mean": noise_mean, "se": noise_se,
                       "high": noise_high},
             "proposals": [dataclasses.asdict(p) for p in proposals], "failures": baker.failures,
             "plot": str(out / "accuracy.png"),
             "model_seconds": float(sum(v for k, v in base_stage.items() if k in MODEL_STAGES and math.isfinite(v))),
             "study_seconds": time.perf_counter() - t_start}
    backend = draw(chart(study), out / "accuracy.png", args.plot_backend)
    study["plot_backend"] = backend
    write_csv(rows, out / "accuracy.csv")
    (out / "accuracy.md").write_text(markdown(study))
    (out / "study.json").write_text(json.dumps(study, indent=1, default=str) + "\n")
    log(f"wrote {out / 'accuracy.csv'}, {out / 'accuracy.md'}, {out / 'accuracy.png'} ({backend}), study.json "
        f"in {study['study_seconds']:.0f} s")
    return 0


def _order(errors: list[float], values: list, ladder: list, ratio: float, noisy: bool, noise_high: float) -> dict:
    """Observed order of the finest three levels, or why there is none."""
    if len(errors) < 3 or values[-3:] != ladder[-3:]:
        return {"p": None, "note": "fewer than three consecutive levels"}
    if noisy and math.isfinite(noise_high) and errors[-2] <= noise_high:
        p = metrics.observed_order(errors[-1], errors[-2], errors[-3], ratio)
        return {"p": p, "note": "errors within Monte Carlo noise: not meaningful"}
    p = metrics.observed_order(errors[-1], errors[-2], errors[-3], ratio)
    return {"p": p, "note": "" if p is not None else "errors not monotone"}


def _row(baker: Baker, factor: str, value, index: int, bake: Bake, is_reference: bool, ref_sim: str | None) -> dict:
    cold = baker.cold_stage_seconds(bake)
    sim = bake.simulation
    row = {"factor": factor, "value": value, "level": index, "reference": is_reference, "replica": False,
           "seed": bake.seed, "noisy": bake.stage_keys().get("simulate") != ref_sim,
           "cold_s": float(sum(cold.values())),
           "bake_s": float(sum(v for k, v in cold.items() if k not in MODEL_STAGES)), "study_s": bake.study_seconds(), "wall_s": bake.wall_seconds,
           "peak_rss_mib": bake.peak_rss_mib, "background_peak_rss_mib": bake.background_peak_rss_mib,
           "cache_hits": "+".join(bake.hits()),
           "particles_emitted": sim.get("particles_emitted", ""),
           "particles_not_emitted_budget": sim.get("particles_not_emitted_budget", ""),
           "steps": sim.get("steps", ""), "settings": json.dumps(bake.overrides, sort_keys=True)}
    for stage in STAGES:
        row[f"cold_{stage}_s"] = cold.get(stage, math.nan)
    return row


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
