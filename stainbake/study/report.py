"""What the study writes: ``accuracy.csv``, ``accuracy.md`` and the chart behind ``accuracy.png``."""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import platform
from pathlib import Path

from stainbake.stages import all_stages
from stainbake.study.bakes import MAPS
from stainbake.study.factors import FACTORS
from stainbake.study.pattern_error import METRICS as PATTERNS
from stainbake.study.plot import Chart
from stainbake.study.presets import TIERS

#: The stages of a bake in order; those that depend on the model only (once per model).
STAGES = tuple(s.name for s in all_stages())
MODEL_STAGES = ("load", "unwrap")


def machine() -> dict:
    """Cores, CPU model, platform, Python and the date (UTC) of the machine the study ran on."""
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
               + ["error", "map_error", "pattern_error"]
               + [f"pattern_{m}{d}" for m in PATTERNS for d in ("", "_dev")]
               + [f"{m}_{k}" for m in MAPS for k in ("rel_l1", "rel_l2", "psnr_db", "ssim", "iou")]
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
    """``accuracy.csv``: one row per bake and factor level, columns :data:`CSV_COLUMNS`."""
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (_fmt(row.get(k), 6) if isinstance(row.get(k), float) else row.get(k, ""))
                             for k in CSV_COLUMNS})


def _value_text(value) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def markdown(study: dict) -> str:
    """``accuracy.md``: the levels table, the pattern metrics, the observed orders and the
    proposed presets."""
    m, rows = study["machine"], study["rows"]
    noise = study["noise"]
    pat = study.get("patterns", {})
    used = pat.get("metrics", [])
    lines = [f"# Accuracy study: {Path(study['model']).name}", "",
             f"Machine: {m['nproc']} cores, {m['cpu']}, device `{study['device']}`; {m['date_utc']}.  "
             f"Base: preset `{study['preset']}` + {json.dumps(study['base_overrides'])}; scene "
             f"`{study['scene']}`.  Study wall time {study['study_seconds']:.0f} s.", "",
             "Error: sqrt(maps^2 + patterns^2) against the factor's finest level.  Maps: mean relative L1 of "
             f"the dirt, wetness and flow maps (compared at {study['compare_size']} px, blurred at "
             f"{study['blur_m']:g} m, normalised to unit mass).  Patterns: RMS over the stain-pattern metrics "
             f"({', '.join(used) or 'none for this model'}) of |m - m_ref| / max(|m_ref|, {pat.get('floor', 1.0):g}).  "
             f"Cold s: {study['clock']} seconds of every stage computed from scratch (its first computation in "
             "this study; summed, so a background stage's overlap is not subtracted); hits: stages this bake "
             "read from the cache; bake s: cold s without load and unwrap (which depend on the model only); "
             "peak MiB: the bake process's max RSS (its background unwrap worker apart).", "",
             f"Monte Carlo noise (base level, {noise['samples']} other seeds vs seed 0): error "
             f"{_fmt(noise['mean'])} +- {_fmt(noise['se'])} (SE; maps {_fmt(noise.get('map_mean', math.nan))}, "
             f"patterns {_fmt(noise.get('pattern_mean', math.nan))}); within noise: error < {_fmt(noise['high'])}.", ""]
    lines += ["| factor | value | cold s | bake s | (vox / sim / resample) | hits | peak MiB | error | maps | patterns "
              "| dirt L1 | wet L1 | flow L1 | dirt SSIM | dirt IoU | dirt PSNR dB | d soluble | d washed | vs noise |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("replica"):
            continue
        verdict = ("reference" if r["reference"] else
                   ("no MC noise" if not r["noisy"] else ("within noise" if r["within_noise"] else "above noise")))
        lines.append(
            f"| {r['factor']} | {_value_text(r['value'])} | {_fmt(r['cold_s'])} | {_fmt(r['bake_s'])} | "
            f"{_fmt(r['cold_voxelize_s'], 2)} / {_fmt(r['cold_simulate_s'], 2)} / {_fmt(r['cold_resample_s'], 2)} | "
            f"{r['cache_hits'] or '-'} | {r['peak_rss_mib']:.0f} | {_fmt(r['error'])} | "
            f"{_fmt(r.get('map_error', r['error']))} | {_fmt(r.get('pattern_error', math.nan))} | {_fmt(r['dirt_rel_l1'])} | "
            f"{_fmt(r['wetness_rel_l1'])} | {_fmt(r['flow_rel_l1'])} | {_fmt(r['dirt_ssim'])} | {_fmt(r['dirt_iou'])} | "
            f"{_fmt(r['dirt_psnr_db'])} | {_fmt(r['soluble_mass_rel'], 2)} | {_fmt(r['washed_mass_rel'], 2)} | {verdict} |")
    lines += pattern_lines(study)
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
        lines.append(f"| {p['name']} | " + " | ".join(_value_text(p['values'][f]) for f in study["factors"]) +
                     f" | {_fmt(p['estimated_error'])} | {_fmt(p['estimated_seconds'])} | "
                     f"{_fmt(p['measured_seconds'])} | {_fmt(p['peak_rss_mib'])} |")
    for f in study.get("failures", []):
        lines.append(f"\nFailed bake {f['label']} ({json.dumps(f['overrides'], sort_keys=True)}): {f['error']}")
    lines += ["", f"Plot: `{study['plot']}`.", ""]
    return "\n".join(lines)


def pattern_lines(study: dict) -> list[str]:
    """The pattern-metrics table of ``accuracy.md``: every level's metric value and its deviation
    from the reference's, the seed replicas' deviations and the per-metric noise."""
    pat = study.get("patterns", {})
    used = pat.get("metrics", [])
    lines = ["", "## Pattern metrics", ""]
    if not used:
        return lines + [f"None for this model ({pat.get('rain_off', 'not measured')}): the error is the map error.", ""]
    noise = pat.get("noise", {})
    lines += [f"Case `{pat.get('case')}` (docs/patterns.md).  Each cell: the level's value (its deviation "
              f"|m - m_ref| / max(|m_ref|, {pat['floor']:g}) from the factor's reference); noise rows: a seed "
              "replica against the seed-0 base.  Seed noise of each deviation (mean +- SE): "
              + ", ".join(f"{m} {_fmt(noise.get(m, {}).get('mean', math.nan))} +- "
                          f"{_fmt(noise.get(m, {}).get('se', math.nan))}" for m in used) + ".", "",
              "| factor | value | " + " | ".join(used) + " | patterns | maps |",
              "|---|---|" + "---|" * (len(used) + 2)]
    for r in study["rows"]:
        cells = [f"{_fmt(r.get(f'pattern_{m}', math.nan))} ({_fmt(r.get(f'pattern_{m}_dev', math.nan), 2)})"
                 for m in used]
        label = f"seed {r['seed']}" if r.get("replica") else _value_text(r["value"])
        lines.append(f"| {r['factor']} | {label} | " + " | ".join(cells) +
                     f" | {_fmt(r.get('pattern_error', math.nan))} | {_fmt(r.get('map_error', r['error']))} |")
    return lines + [""]


def chart(study: dict) -> Chart:
    """Error against cold seconds, one series per factor, the noise band and the proposals."""
    c = Chart(title=f"accuracy vs cost: {Path(study['model']).name} ({study['device']}, {study['machine']['nproc']} cores)",
              x_label=f"cold {study['clock']} seconds of voxelize .. export (load + unwrap: "
                      f"{study['model_seconds']:.0f} s more, once per model)",
              y_label="error (maps' mean rel. L1 and patterns' RMS deviation, in quadrature)")
    for factor in study["factors"]:
        levels = [r for r in study["rows"] if r["factor"] == factor and not r["reference"] and not r.get("replica")]
        c.series[FACTORS[factor].label] = [(r["bake_s"], r["error"]) for r in levels]
        c.point_labels[FACTORS[factor].label] = [_value_text(r["value"]) for r in levels]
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
