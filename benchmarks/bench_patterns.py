"""Stain patterns, measured: bake the pattern cases with the rain on and off and score the maps.

    stainbake bench patterns [--preset standard|draft|FILE] [--set TABLE.KEY=VALUE ...]
                             [--cases facade bunny ...] [--cache-dir DIR] [--device cpu|cuda]
                             [--work-dir DIR] [--no-images]

A test of a pattern target can bake and score one case itself:
``measure(case, *bake_pair(case, tmp_path, Settings("draft", overrides, "cpu", cache)))``.

Cases: the sample meshes facade, overhang, plate and bracket (sample_meshes/make_samples.py,
whose CASE regions are used here) and the Stanford bunny from the shared assets (skipped when
absent).  Each is baked twice with its scene (the default scene; rust for the bracket): as it
is, and with ``[effects.rain] rate = 0`` (the control: whatever pattern survives it was not
made by the rain).  Metrics (stainbake/patterns.py, definitions in docs/patterns.md):

* ratio: vertical / horizontal correlation length of the dirt (and flow) map on the front faces;
* contrast: (below - beside) / (below + beside) of mean dirt below a protrusion vs beside it;
* washed: 1 - final / initial insoluble deposit (kg, expose stage) on up-facing faces open to the sky;
* edge: share of an overhang's underside deposit (kg) within 0.05 m of the drip edge;
* R2: dirt (rain on) regressed on dirt (rain off) over the whole surface.

Writes benchmarks/results/patterns.md and .json (one section per preset; a rerun replaces its
preset's cases) and before (rain off) / after (rain on) dirt-map images to
benchmarks/results/patterns/.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "sample_meshes"))

import make_samples as samples  # noqa: E402

from stainbake import patterns as pt  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
ASSETS = Path(os.environ.get("STAINBAKE_ASSETS", ROOT.parent / "shared" / "assets"))
UP = np.array([0.0, 1.0, 0.0])          # model frame of the samples and the bunny: y up
FRONT = np.array([0.0, 0.0, 1.0])       # the samples' front (design -y) in the model frame
SAMPLE_COUNT = 200_000
GRID_SPACING = 0.01                     # m, on the 1 m samples
EDGE_WITHIN = 0.05                      # m from the drip edge
CONTRAST_FLOOR = 2 / 255                # one 8-bit grey level on each side: fainter is invisible
TARGETS = "facade: dirt ratio > 2, contrast > 0.15 (rain off < 0.05); bunny: R2 < 0.3"


def design(points: np.ndarray) -> np.ndarray:
    """Model (y-up) points as the design frame of make_samples (z up, front at y = 0 facing -y)."""
    return np.c_[points[:, 0], -points[:, 2], points[:, 1]]


def box(p: np.ndarray, x, z) -> np.ndarray:
    """(N,) bool: design points with x in [x0, x1] and z in [z0, z1]."""
    return (p[:, 0] >= x[0]) & (p[:, 0] <= x[1]) & (p[:, 2] >= z[0]) & (p[:, 2] <= z[1])


def facade_regions(p: np.ndarray) -> dict:
    """Below each sill (0.01-0.12 m under it, 0.03 m in from its ends) and beside the sills
    (the gaps between and outside them, 0.03 m away from sill ends and wall edges), same heights."""
    below, beside = np.zeros(len(p), bool), np.zeros(len(p), bool)
    ends = sorted({x for x0, x1, _ in samples.FACADE_SILLS for x in (x0, x1)})
    gaps = [(0.0, ends[0])] + [(a, b) for a, b in zip(ends[1:-1:2], ends[2::2])] + [(ends[-1], 1.0)]
    for x0, x1, top in samples.FACADE_SILLS:
        band = (top - samples.SILL_THICKNESS - 0.12, top - samples.SILL_THICKNESS - 0.01)
        below |= box(p, (x0 + 0.03, x1 - 0.03), band)
        for g0, g1 in gaps:
            beside |= box(p, (g0 + 0.03, g1 - 0.03), band)
    return {"below": below, "beside": beside}


def plate_regions(p: np.ndarray) -> dict:
    """Below the block (0.01-0.2 m under it, 0.03 m in from its sides) and beside it (0.1-0.25 m
    to either side), same heights."""
    (x0, x1), _, (z0, _) = samples.PLATE_BLOCK
    band = (z0 - 0.2, z0 - 0.01)
    beside = box(p, (x0 - 0.25, x0 - 0.1), band) | box(p, (x1 + 0.1, x1 + 0.25), band)
    return {"below": box(p, (x0 + 0.03, x1 - 0.03), band), "beside": beside}


def bracket_regions(p: np.ndarray) -> dict:
    """Below the bracket's ledge on the stone (0.04-0.3 m under the ledge, 0.03 m in from its
    ends, 0.04 m clear of its plate: two draft stain cells, so that no metal cell is read) and
    beside it (0.1-0.25 m to either side), same heights."""
    (x0, x1), _, (z0, _) = samples.BRACKET_METAL[0]
    (px0, px1), _, (pz0, _) = samples.BRACKET_METAL[1]
    band = (z0 - 0.3, z0 - 0.04)
    below = box(p, (x0 + 0.03, x1 - 0.03), band) & ~box(p, (px0 - 0.04, px1 + 0.04), (pz0 - 0.04, z0))
    beside = box(p, (x0 - 0.25, x0 - 0.1), band) | box(p, (x1 + 0.1, x1 + 0.25), band)
    return {"below": below, "beside": beside}


def overhang_underside(p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The slab's underside (down-facing, design frame) and each point's distance (m) to the
    drip edge, its free front edge."""
    (x0, x1), (y0, y1), (z0, _) = samples.OVERHANG_SLAB
    where = (n[:, 2] < -0.99) & (np.abs(p[:, 2] - z0) < 1e-3) & (p[:, 1] < y1) & (p[:, 0] > x0) & (p[:, 0] < x1)
    return where, p[:, 1] - y0


@dataclass
class Case:
    """One pattern case: the model, its scene and the regions its metrics read."""

    name: str
    model: Path
    scene: str = "default"
    regions: Callable | None = None     # design points (N, 3) -> {"below", "beside"}: (N,) bool
    underside: Callable | None = None   # design points, normals -> (mask, distance to drip edge)
    faces: bool = True                  # has planar front faces for the correlation lengths
    facing: tuple | None = tuple(FRONT)  # the faces' normal (model frame); None: every vertical face
    contrast_maps: tuple = ("dirt",)    # maps whose below/beside contrast is measured


def cases() -> dict[str, Case]:
    s = ROOT / "sample_meshes"
    return {
        "facade": Case("facade", s / "facade.obj", regions=facade_regions),
        "overhang": Case("overhang", s / "overhang.obj", underside=overhang_underside),
        "plate": Case("plate", s / "plate.obj", regions=plate_regions),
        "bracket": Case("bracket", s / "bracket.obj", scene="rust", regions=bracket_regions,
                        contrast_maps=("dirt", "dirt_soluble")),
        "bunny": Case("bunny", ASSETS / "stanford-bunny" / "stanford-bunny.obj", faces=False),
    }


# ------------------------------------------------------------------------------ scenes, bakes

def toml_text(data: dict, prefix: str = "") -> str:
    """A small TOML writer for scene tables (scalars, strings, lists and nested tables)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        return "[" + ", ".join(value(x) for x in v) + "]"

    scalars = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    header = [f"[{prefix[:-1]}]"] if prefix else []
    # an empty table is written too: in a scene it switches an effect on with its defaults
    blocks = ["\n".join(header + scalars)] if scalars or (header and not data) else []
    blocks += [toml_text(v, f"{prefix}{k}.").strip() for k, v in data.items() if isinstance(v, dict)]
    return "\n\n".join(b for b in blocks if b) + "\n"


def rain_off_scene(scene: str, folder: Path) -> Path:
    """The scene as a TOML file in ``folder`` with ``[effects.rain] rate = 0``."""
    from stainbake.config import PIPELINES

    path = Path(scene) if scene.endswith(".toml") else PIPELINES / "scenes" / f"{scene}.toml"
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    data["name"] = f"{data.get('name', path.stem)}_rain_off"
    data["description"] = "the same scene with the rain off (control of bench patterns)"
    data.setdefault("effects", {}).setdefault("rain", {})["rate"] = 0.0
    out = folder / f"{path.stem}_rain_off.toml"
    out.write_text(toml_text(data), encoding="utf-8")
    return out


@dataclass
class Settings:
    """How the cases are baked: preset name or file, ``overrides`` {table: {key: value}} (as
    ``stainbake --set``), Warp device (None: cuda when present) and stage cache folder."""

    preset: str = "standard"
    overrides: dict | None = None
    device: str | None = None
    cache_dir: str | None = None

    def preset_overrides(self) -> dict:
        """The overrides plus ``bake.atlas = true``: one texture for every part (the bracket has two)."""
        out = {table: dict(values) for table, values in (self.overrides or {}).items()}
        out.setdefault("bake", {})["atlas"] = True
        return out


def bake(case: Case, scene: str, out: Path, settings: Settings) -> dict:
    """Bake ``case`` with ``scene`` into ``out``; returns the report, the bake's wall time (None
    when every stage came from the cache) and the expose and load artifacts (from the cache)."""
    from stainbake.bakery import bake as run_bake, make_job
    from stainbake.cache import Cache, default_cache_dir
    from stainbake.pipeline import Pipeline
    from stainbake.progress import Reporter
    from stainbake.stages import all_stages

    overrides = settings.preset_overrides()
    t0 = time.perf_counter()
    report = run_bake(case.model, out, scene=scene, preset=settings.preset, overrides=overrides,
                      device=settings.device, cache_dir=settings.cache_dir, quiet=True)
    seconds = time.perf_counter() - t0
    if all(st["hit"] for st in report["stages"]):
        seconds = None                           # read from the cache: no bake time to report
    job = make_job(case.model, scene, settings.preset, overrides, settings.device, 0, "y", "keep", None)
    pipe = Pipeline(all_stages(), Cache(settings.cache_dir or default_cache_dir()), Reporter(quiet=True))
    return {"report": report, "seconds": seconds, "sim": pipe.run(job, "expose").artifacts["expose"],
            "model": pipe.run(job, "load").artifacts["load"], "dir": out}


def bake_pair(case: Case, work: Path, settings: Settings) -> tuple[dict, dict]:
    """The case baked with its scene and with the rain off, in ``work/<case>/on`` and ``off``."""
    work.mkdir(parents=True, exist_ok=True)
    off_scene = rain_off_scene(case.scene, work)
    return (bake(case, case.scene, work / case.name / "on", settings),
            bake(case, str(off_scene), work / case.name / "off", settings))


def cell_values(field_: np.ndarray, spec, model, points: np.ndarray) -> np.ndarray:
    """An expose-stage field (2, nx, ny, nz) (or one-sided (nx, ny, nz)) at model points (N, 3):
    the value of the stain cell containing each point (the nearest cell centre), both sides."""
    field_ = np.asarray(field_)
    if field_.ndim == 4:
        field_ = field_.sum(axis=0)
    sim = np.c_[points, np.ones(len(points))] @ model.to_sim.T
    idx = np.rint((sim[:, :3] - spec.lower) / spec.voxel_size).astype(int)
    idx = np.clip(idx, 0, np.asarray(spec.shape) - 1)
    return field_[idx[:, 0], idx[:, 1], idx[:, 2]].astype(np.float64)


# ------------------------------------------------------------------------------------ metrics

@dataclass
class Layout:
    """What the metrics read of a baked surface that is the same for every bake of one model
    (geometry and UVs): the random samples, the front-face grids (empty when the case has none),
    the contrast regions, the up-facing samples open to the sky and the overhang's underside.
    Computing it once lets a study score many bakes of one model cheaply (the sky test casts a
    ray per up-facing sample)."""

    surface: pt.BakedSurface
    samples: pt.Samples
    scale: float
    grids: list
    below: np.ndarray | None
    beside: np.ndarray | None
    exposed: np.ndarray
    exposed_share: float
    underside: tuple | None          # (mask (N,), distance to the drip edge (N,)) or None


def layout(case: Case, surface: pt.BakedSurface) -> Layout:
    """The :class:`Layout` of ``case`` on ``surface`` (model coordinates, y up)."""
    s = pt.sample_surface(surface, SAMPLE_COUNT)
    scale = float(np.ptp(surface.vertices, axis=0).max())
    grids = (pt.vertical_face_grids(surface, UP, GRID_SPACING * scale, min_area=0.1 * scale**2,
                                    facing=case.facing) if case.faces else [])
    p, n = design(s.points), design(s.normals)
    below = beside = None
    if case.regions is not None:
        regions = case.regions(p)
        front = s.normals @ FRONT > 0.99
        below, beside = regions["below"] & front, regions["beside"] & front
    up_facing = s.normals @ UP > 0.9
    exposed = up_facing.copy()
    if up_facing.any():
        exposed[up_facing] = pt.open_to_sky(surface, s.points[up_facing], s.normals[up_facing], UP)
    return Layout(surface, s, scale, grids, below, beside, exposed,
                  float(exposed.sum() / max(up_facing.sum(), 1)),
                  case.underside(p, n) if case.underside is not None else None)


def measure_bake(case: Case, lay: Layout, maps: dict, exposure, model, ratios=("dirt", "flow")) -> dict:
    """The metrics of one bake: ``ratio_<map>`` and ``length_<map>`` for each of ``ratios`` (when
    the case has front faces), ``contrast_<map>`` and ``mean_<map>`` for the case's contrast maps
    (when it has regions), ``washed`` (insoluble deposit on exposed up-facing faces) and
    ``edge_share`` (overhangs).  maps: name -> (H, W) map in [0, 1] on ``lay.surface``'s UVs
    (a map not baked is skipped); exposure: the expose artifact (``fields``, ``spec``); model: the
    bake's model (its ``to_sim``)."""
    surface, s = lay.surface, lay.samples
    row: dict = {}
    for k in ratios:
        if lay.grids and k in maps:
            c = pt.correlation_lengths([(g.values(surface, maps[k]), g.mask) for g in lay.grids],
                                       GRID_SPACING * lay.scale)
            row[f"ratio_{k}"] = c.ratio
            row[f"length_{k}"] = [c.vertical, c.horizontal, c.vertical_reached, c.horizontal_reached]
    if lay.below is not None:
        for k in case.contrast_maps:
            if k in maps:
                at = pt.map_at(surface, maps[k], s.face, s.bary)
                row[f"contrast_{k}"] = pt.contrast(at, lay.below, lay.beside, CONTRAST_FLOOR)
                row[f"mean_{k}"] = [float(at[lay.below].mean()), float(at[lay.beside].mean())]
    f = exposure.fields
    if "insoluble" in f and "insoluble_initial" in f:
        final = cell_values(f["insoluble"], exposure.spec, model, s.points)
        initial = cell_values(f["insoluble_initial"], exposure.spec, model, s.points)
        row["washed"] = pt.washed_share(final, initial, lay.exposed)
    if lay.underside is not None:
        kinds = [k for k in f if f"{k}_initial" in f]        # every dirt kind's deposit, kg
        deposit = sum(cell_values(f[k], exposure.spec, model, s.points) for k in kinds)
        where, dist = lay.underside
        row["edge_share"], row["edge_area_share"] = pt.edge_share(deposit, dist, where, EDGE_WITHIN)
    return row


def measure(case: Case, on: dict, off: dict) -> dict:
    """Every metric of one case from its two bakes (see the module docstring)."""
    stem = case.model.stem
    lay = layout(case, pt.read_baked(on["dir"] / f"{stem}.glb"))
    maps = {tag: {k: pt.read_map(b["dir"] / f"{stem}_{k}.png") for k in ("dirt", "flow") + case.contrast_maps
                  if (b["dir"] / f"{stem}_{k}.png").exists()}
            for tag, b in (("on", on), ("off", off))}
    dirt = {tag: pt.map_at(lay.surface, maps[tag]["dirt"], lay.samples.face, lay.samples.bary) for tag in maps}
    row: dict = {"r2_rain_off": pt.r_squared(dirt["on"], dirt["off"])}
    per = {"on": measure_bake(case, lay, maps["on"], on["sim"], on["model"], ("dirt", "flow")),
           "off": measure_bake(case, lay, maps["off"], off["sim"], off["model"], ("dirt",))}
    for k, tag in (("dirt", "on"), ("flow", "on"), ("dirt", "off")):
        for m in ("ratio", "length"):
            if f"{m}_{k}" in per[tag]:
                row[f"{m}_{k}_{tag}"] = per[tag][f"{m}_{k}"]
    if lay.below is not None:
        row["region_points"] = [int(lay.below.sum()), int(lay.beside.sum())]
        for k in case.contrast_maps:
            for tag in ("on", "off"):
                row[f"contrast_{k}_{tag}"], row[f"mean_{k}_{tag}"] = per[tag][f"contrast_{k}"], per[tag][f"mean_{k}"]
    row["exposed_share"] = lay.exposed_share
    for tag in ("on", "off"):
        if "washed" in per[tag]:
            row[f"washed_{tag}"] = per[tag]["washed"]
        if "edge_share" in per[tag]:
            row[f"edge_share_{tag}"], row["edge_area_share"] = per[tag]["edge_share"], per[tag]["edge_area_share"]
    return row


# ------------------------------------------------------------------------------------- images

def images(case: Case, on: dict, off: dict, folder: Path, preset: str) -> list[str]:
    """Before (rain off) | after (rain on) renders of the case's last contrast map (dirt; the
    rust map of the bracket, whose scene has no other dirt), each made by ``stainbake preview
    --map``; returns the files written."""
    from PIL import Image

    from stainbake.preview import render_preview

    stem, written = case.model.stem, []
    view = "iso" if case.name == "bunny" else "front"
    for k in case.contrast_maps[-1:]:
        tiles = []
        with tempfile.TemporaryDirectory() as tmp:
            for tag, b in (("before: rain off", off), ("after: rain on", on)):
                png = Path(tmp) / f"{len(tiles)}.png"
                render_preview(b["dir"] / f"{stem}.glb", png, size=(480, 480), view=view,
                               title=f"{case.name} {k}, {tag}", show_map=k)
                tiles.append(Image.open(png).convert("RGB"))
            sheet = Image.new("RGB", (sum(t.width for t in tiles), tiles[0].height), "white")
            for i, t in enumerate(tiles):
                sheet.paste(t, (i * t.width, 0))
        out = folder / f"{case.name}_{k}_{preset}.png"
        sheet.save(out, optimize=True)
        written.append(str(out.relative_to(folder.parent)))
    return written


# -------------------------------------------------------------------------------------- report

def fmt(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}f}"


def table(rows: dict) -> list[str]:
    head = ("| case | dirt ratio | flow ratio | dirt ratio, rain off | contrast | contrast, rain off "
            "| washed | washed, rain off | edge share (area share) | R2 vs rain off | bake s (on + off) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, r in rows.items():
        key = "dirt_soluble" if "contrast_dirt_soluble_on" in r else "dirt"
        label = " (rust map)" if key != "dirt" else ""
        edge = (f"{fmt(r['edge_share_on'])} ({fmt(r['edge_area_share'])})" if "edge_share_on" in r else "n/a")
        lines.append(f"| {name} | {fmt(r.get('ratio_dirt_on'))} | {fmt(r.get('ratio_flow_on'))} "
                     f"| {fmt(r.get('ratio_dirt_off'))} | {fmt(r.get(f'contrast_{key}_on'), 3)}{label} "
                     f"| {fmt(r.get(f'contrast_{key}_off'), 3)} | {fmt(r.get('washed_on'), 3)} "
                     f"| {fmt(r.get('washed_off'), 3)} | {edge} | {fmt(r.get('r2_rain_off'))} "
                     f"| {' + '.join('cached' if t is None else f'{t:.0f}' for t in r['seconds'])} |")
    return lines


def rust_lines(rows: dict) -> list[str]:
    """The rust check: mean rust map value below the metal part and beside it, rain on and off."""
    out = []
    for name, r in rows.items():
        if "mean_dirt_soluble_on" in r:
            (b_on, s_on), (b_off, s_off) = r["mean_dirt_soluble_on"], r["mean_dirt_soluble_off"]
            out.append(f"Rust ({name}, `dirt_soluble` map, mean over {r['region_points'][0]} / "
                       f"{r['region_points'][1]} samples): below the metal part {b_on:.3f} with the "
                       f"rain on, {b_off:.3f} with it off; beside it {s_on:.3f} and {s_off:.3f}.")
    return out


def write_results(results: dict, out: Path) -> None:
    lines = ["# Stain patterns, measured (`stainbake bench patterns`)", "",
             "Definitions: docs/patterns.md.  Targets of issue 17: " + TARGETS + ".  Every metric is",
             "also given for the same bake with the rain off: what survives it was not made by the rain.",
             "Bake s: wall time of each bake (rain on + rain off); one read from the cache keeps the",
             "time of the run that baked it.", ""]
    for preset, run in results.items():
        lines += [f"## preset {preset}", "", f"{run['machine']}; {run['date']}.", ""]
        lines += table(run["cases"])
        lines += [""] + rust_lines(run["cases"])
        lines += [""] + [f"- {name}: {', '.join(r['images'])}" for name, r in run["cases"].items() if r.get("images")]
        lines += [""]
    (out / "patterns.md").write_text("\n".join(lines))
    (out / "patterns.json").write_text(json.dumps(results, indent=1, default=float) + "\n")


def parse_set(items: list[str]) -> dict:
    """``--set TABLE.KEY=VALUE`` items as {table: {key: value}} (values parsed as TOML, else text)."""
    out: dict[str, dict] = {}
    for item in items:
        name, _, text = item.partition("=")
        table, _, key = name.partition(".")
        if not (table and key and _):
            raise SystemExit(f"--set {item!r} must look like TABLE.KEY=VALUE")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        out.setdefault(table, {})[key] = value
    return out


def run(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="stainbake bench patterns", description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="standard", help="quality preset (default standard)")
    parser.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                        help="override one preset setting, as for stainbake (repeatable)")
    parser.add_argument("--cases", nargs="+", default=list(cases()), choices=list(cases()))
    parser.add_argument("--cache-dir", default=None, help="stage cache (default: ~/.cache/stainbake)")
    parser.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda when present)")
    parser.add_argument("--work-dir", default=None, help="where the bakes go (default: a temporary folder)")
    parser.add_argument("--out", default=str(RESULTS), help="results folder (default benchmarks/results)")
    parser.add_argument("--no-images", action="store_true", help="skip the before/after renders")
    args = parser.parse_args(argv)
    from stainbake.device import quiet_warp, resolve_device

    quiet_warp()
    settings = Settings(args.preset, parse_set(args.set), args.device, args.cache_dir)
    out = Path(args.out)
    (out / "patterns").mkdir(parents=True, exist_ok=True)
    path = out / "patterns.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    preset = " ".join([Path(args.preset).stem] + args.set)
    entry = results.setdefault(preset, {"cases": {}})
    entry["machine"] = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                        f"device {resolve_device(args.device)}, load average {os.getloadavg()[0]:.1f} at the start")
    entry["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.work_dir) if args.work_dir else Path(tmp)
        for name in args.cases:
            case = cases()[name]
            if not case.model.exists():
                print(f"{name}: {case.model} not found, skipped", flush=True)
                continue
            on, off = bake_pair(case, work, settings)
            row = measure(case, on, off)
            before = entry["cases"].get(name, {}).get("seconds", [None, None])
            row["scene"] = case.scene
            # a bake read from the cache keeps the time of the run that baked it, if known
            row["seconds"] = [t if t is not None else b for t, b in zip((on["seconds"], off["seconds"]), before)]
            row["ledgers_on"] = on["report"].get("ledgers", {})
            if not args.no_images:
                row["images"] = images(case, on, off, out / "patterns", Path(args.preset).stem)
            entry["cases"][name] = row
            print(f"{name}: " + ", ".join(f"{k}={fmt(v, 3)}" for k, v in row.items()
                                          if isinstance(v, float)), flush=True)
    write_results(results, out)
    print("\n".join(table(entry["cases"])))
    print(f"\nwrote {out / 'patterns.md'} and {out / 'patterns.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(run())
