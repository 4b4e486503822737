"""``stainbake bench accuracy``: what accuracy costs in time, measured one factor at a time.

Starting from a *base* (a preset plus ``--set`` overrides), every factor (:mod:`.factors`) gets
``--levels`` values ending one refinement above the base (two for ``dt``); the other settings stay
at the base, and the settings tied to a factor follow it (:func:`.factors.coupled_overrides`).  The
finest level of a factor is its *reference*; every level's dirt, wetness and flow maps are compared
with the reference's (:mod:`.compare`, :mod:`.metrics`), and so are its stain-pattern metrics
(:mod:`.pattern_error`: the washed share on exposed faces, the dirt correlation-length ratio on
vertical faces, a sill's contrast, R² against a rain-off bake of the base, as the model has them).
The *headline error* of a level is sqrt(map error² + pattern error²): the mean relative L1 of the
three maps, and the RMS of the pattern metrics' relative deviations from the reference's.

Monte Carlo noise: the base is baked again with ``--seeds`` - 1 other seeds; the errors of those
replicas against the seed-0 base estimate what a change of the random rain alone costs (mean and
standard error).  A level whose error is below mean + 2 SE is reported as within noise.

Every bake runs in a child process on the study's stage cache (:mod:`.bakes`); the *cold time* of
a level adds, for every stage, the seconds that stage took when it was first computed.  Outputs in
``--out``: ``accuracy.csv``, ``accuracy.md``, ``accuracy.png``, ``study.json`` (:mod:`.report`);
bakes and cache in ``--work`` (default ``OUT/work``); a rerun reuses finished bakes.  With the
pattern metrics the study bakes the base once more with the rain off (for R²).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

from stainbake.errors import BakeError, ConfigError
from stainbake.study import metrics, pattern_error, report
from stainbake.study.bakes import ROOT, Bake, Baker, snapshot_sources
from stainbake.study.compare import map_errors, mass_differences, texture_sets
from stainbake.study.factors import DEFAULT_FACTORS, FACTORS, coupled_overrides, factor_levels, merge
from stainbake.study.plot import draw, require_matplotlib
from stainbake.study.presets import propose

BUNNY = Path(os.environ.get("STAINBAKE_ASSETS", ROOT.parent / "shared" / "assets")) / "stanford-bunny" / "stanford-bunny.obj"
SAMPLE = ROOT / "sample_meshes" / "box_on_plinth.obj"


def _parse_sets(items: list[str]) -> dict:
    """``--set TABLE.KEY=VALUE`` items -> {table: {key: value}} (values read as TOML)."""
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
    p.add_argument("--no-patterns", action="store_true",
                   help="error from the maps only: no stain-pattern metrics and no rain-off bake")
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

    require_matplotlib()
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
    baker = Baker(model, scene_file, preset_file, device, sources, args.timeout, clock, log)
    scene = load_scene(scene_file)
    object_size = scene.world.object_size

    def couple(overrides: dict) -> dict:
        return coupled_overrides(preset_file, overrides, base, object_size)

    def level(factor: str, value, overrides: dict = base_overrides) -> dict:
        return merge(overrides, {FACTORS[factor].table: {FACTORS[factor].key: value}})

    # 1. bake the base, every factor's levels, the base with the other seeds and with the rain off
    base_bake = baker.bake("base", couple(base_overrides))
    unwrapped = baker.artifact(base_bake, "unwrap")
    sets = texture_sets(unwrapped, baker.artifact(base_bake, "resample"), size)
    probe = None if args.no_patterns else pattern_error.probe(ROOT, model, unwrapped, len(sets), log)
    plan: dict[str, list[tuple[float, Bake]]] = {}
    ladder: dict[str, list] = {}
    for name in factors:
        factor = FACTORS[name]
        ladder[name] = factor_levels(factor, getattr(getattr(base, factor.table), factor.key), levels)
        baked = [(v, baker.try_bake(f"{name}={v:g}", couple(level(name, v)))) for v in ladder[name]]
        plan[name] = [(v, b) for v, b in baked if b is not None]
        if len(plan[name]) < 2:
            log(f"  factor {name}: fewer than 2 levels baked; left out")
            del plan[name]
    replicas = [b for b in (baker.try_bake(f"base seed={s}", base_bake.overrides, seed=s) for s in range(1, seeds))
                if b is not None]
    rain_off = "no pattern metrics" if probe is None else "the scene has no rain"
    if probe is not None and scene.effects["rain"].rate > 0:
        # the scene with the rain off, next to the scene (its texture paths stay valid)
        off_scene = probe.bench.rain_off_scene(scene_file, Path(scene_file).parent)
        off_baker = Baker(model, str(off_scene), preset_file, device, sources, args.timeout, clock, log)
        off_baker.warm = baker.warm
        off_bake = off_baker.try_bake("base rain off", base_bake.overrides)
        rain_off = "the rain-off bake failed" if off_bake is None else off_bake.folder
        if off_bake is not None:
            probe.rain_off_dirt = probe.dirt_at_samples(off_baker.maps(off_bake, ("dirt",))[0])
    factors = [f for f in factors if f in plan]
    if not factors:
        raise BakeError("no factor has two levels that baked; see the failures above")

    # 2. compare: the replicas with the base (the noise floor), each level with its factor's finest
    base_maps = baker.maps(base_bake)
    patterns: dict[str, dict] = {}

    def patterns_of(bake: Bake) -> dict:
        """The pattern metrics of ``bake`` ({} without a probe), measured once per bake."""
        if probe is None:
            return {}
        if bake.key not in patterns:
            patterns[bake.key] = probe.measure(baker.maps(bake, probe.map_names())[0], baker.artifact(bake, "expose"))
        return patterns[bake.key]

    def compare(test: Bake, test_maps: list, reference: Bake, reference_maps: list) -> dict:
        row = {**map_errors(test_maps, reference_maps, sets, size, blur_m), **mass_differences(test, reference)}
        return pattern_error.score(row, patterns_of(test), patterns_of(reference))

    noise_rows = []
    for replica in replicas:
        row = _row(baker, "noise", 0, 0, replica, False, base_bake.stage_keys().get("simulate"))
        row.update(compare(replica, baker.maps(replica), base_bake, base_maps))
        row["replica"] = True
        noise_rows.append(row)
    noise_samples = [r["error"] for r in noise_rows]
    noise_mean, noise_se = metrics.standard_error(noise_samples)
    applicable = probe.applicable() if probe is not None else []
    pattern_noise = {m: dict(zip(("mean", "se"), metrics.standard_error(
        [r[f"pattern_{m}_dev"] for r in noise_rows if math.isfinite(r.get(f"pattern_{m}_dev", math.nan))])))
        for m in applicable}
    noise_high = noise_mean + 2 * noise_se if math.isfinite(noise_se) else noise_mean

    rows, stage_seconds, orders = [], {}, {}
    for name, entries in plan.items():
        reference = entries[-1][1]
        reference_maps = baker.maps(reference)
        ref_sim = reference.stage_keys().get("simulate")
        errors, noisy = [], False
        for index, (value, bake) in enumerate(entries):
            row = _row(baker, name, value, index, bake, bake is reference, ref_sim)
            row.update(compare(bake, baker.maps(bake), reference, reference_maps))
            row["within_noise"] = bool(row["noisy"] and math.isfinite(noise_high) and row["error"] <= noise_high)
            rows.append(row)
            errors.append(row["error"])
            noisy = noisy or row["noisy"]
            stage_seconds[(name, value)] = baker.cold_stage_seconds(bake)
        orders[name] = _order(errors, [v for v, _ in entries], ladder[name], FACTORS[name].ratio, noisy, noise_high)

    # 3. propose presets and time them
    base_stage = baker.cold_stage_seconds(base_bake)
    proposals = propose(rows, noise_high, stage_seconds, base_stage, base, object_size)
    if not args.no_presets:
        for p in proposals:
            overrides = base_overrides
            for factor, value in p.values.items():
                overrides = level(factor, value, overrides)
            bake = baker.try_bake(f"proposed {p.name}", couple(overrides))
            if bake is not None:
                p.measured_seconds, p.peak_rss_mib = baker.cold_seconds(bake), bake.peak_rss_mib

    # 4. write
    study = {"model": str(model), "scene": args.scene, "preset": preset, "base_overrides": base_overrides,
             "device": device, "clock": clock, "code_digest": sources.digest, "factors": factors, "levels": levels,
             "seeds": seeds, "compare_size": size, "blur_m": blur_m, "machine": report.machine(),
             "rows": rows + noise_rows, "orders": orders,
             "noise": {"samples": len(noise_samples), "values": noise_samples, "mean": noise_mean, "se": noise_se,
                       "high": noise_high,
                       "map_mean": metrics.standard_error([r["map_error"] for r in noise_rows])[0],
                       "pattern_mean": metrics.standard_error([r["pattern_error"] for r in noise_rows
                                                               if math.isfinite(r["pattern_error"])])[0]},
             "patterns": {"case": probe.case.name if probe is not None else None, "metrics": applicable,
                          "floor": pattern_error.FLOOR, "rain_off": rain_off, "noise": pattern_noise,
                          "base": patterns_of(base_bake)},
             "proposals": [dataclasses.asdict(p) for p in proposals], "failures": baker.failures,
             "plot": str(out / "accuracy.png"),
             "model_seconds": float(sum(v for k, v in base_stage.items()
                                        if k in report.MODEL_STAGES and math.isfinite(v))),
             "study_seconds": time.perf_counter() - t_start}
    draw(report.chart(study), out / "accuracy.png")
    report.write_csv(study["rows"], out / "accuracy.csv")
    (out / "accuracy.md").write_text(report.markdown(study))
    (out / "study.json").write_text(json.dumps(study, indent=1, default=str) + "\n")
    log(f"wrote {out / 'accuracy.csv'}, {out / 'accuracy.md'}, {out / 'accuracy.png'}, study.json "
        f"in {study['study_seconds']:.0f} s")
    return 0


def _order(errors: list[float], values: list, ladder: list, ratio: float, noisy: bool, noise_high: float) -> dict:
    """Observed order of the finest three levels, or why there is none."""
    if len(errors) < 3 or values[-3:] != ladder[-3:]:
        return {"p": None, "note": "fewer than three consecutive levels"}
    p = metrics.observed_order(errors[-1], errors[-2], errors[-3], ratio)
    if noisy and math.isfinite(noise_high) and errors[-2] <= noise_high:
        return {"p": p, "note": "errors within Monte Carlo noise: not meaningful"}
    return {"p": p, "note": "" if p is not None else "errors not monotone"}


def _row(baker: Baker, factor: str, value, index: int, bake: Bake, is_reference: bool, ref_sim: str | None) -> dict:
    """The timing and simulation columns of one bake's row (the errors are added by the caller)."""
    cold = baker.cold_stage_seconds(bake)
    sim = bake.simulation
    row = {"factor": factor, "value": value, "level": index, "reference": is_reference, "replica": False,
           "seed": bake.seed, "noisy": bake.stage_keys().get("simulate") != ref_sim,
           "cold_s": float(sum(cold.values())),
           "bake_s": float(sum(v for k, v in cold.items() if k not in report.MODEL_STAGES)),
           "study_s": bake.study_seconds(), "wall_s": bake.wall_seconds,
           "peak_rss_mib": bake.peak_rss_mib, "background_peak_rss_mib": bake.background_peak_rss_mib,
           "cache_hits": "+".join(bake.hits()),
           "particles_emitted": sim.get("particles_emitted", ""),
           "particles_not_emitted_budget": sim.get("particles_not_emitted_budget", ""),
           "steps": sim.get("steps", ""), "settings": json.dumps(bake.overrides, sort_keys=True)}
    for stage in report.STAGES:
        row[f"cold_{stage}_s"] = cold.get(stage, math.nan)
    return row


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
