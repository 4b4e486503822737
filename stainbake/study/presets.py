"""Proposed presets: per factor the cheapest measured level within a tier's error tolerance."""

from __future__ import annotations

import math
from dataclasses import dataclass

from stainbake.study.factors import voxel_size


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

    rows: the factor levels' rows (no replicas); noise_high: mean + 2 SE of the noise floor;
    stage_seconds: (factor, value) -> {stage: cold s}; base_stage: {stage: cold s} of the base.
    One physical floor on top: the SDF voxel is no coarser than the chosen SPH support h (the wall
    field must resolve the range the particles feel the wall over), whatever the noise says.
    Expected time: for every stage, base seconds times the product over factors of (that stage's
    cold seconds at the chosen level / at the base).  Expected error: factor errors added in
    quadrature (independent errors; each measured with the other factors at the base)."""
    proposals = []
    for name, (noise_multiple, absolute) in TIERS.items():
        chosen = {}
        for factor in dict.fromkeys(r["factor"] for r in rows):
            levels = [r for r in rows if r["factor"] == factor]
            noisy = any(r["noisy"] for r in levels)
            tolerance = noise_multiple * noise_high if noisy and math.isfinite(noise_high) else absolute
            ok = [r for r in levels if r["error"] <= tolerance] or [levels[-1]]
            chosen[factor] = min(ok, key=lambda r: r["cold_s"])
        if "sdf" in chosen:
            spacing = chosen["spacing"]["value"] if "spacing" in chosen else base_preset.simulate.particle_spacing
            h = base_preset.simulate.smoothing_ratio * spacing
            pad = base_preset.voxelize.pad
            if voxel_size(chosen["sdf"]["value"], pad, object_size) > h:
                levels = [r for r in rows if r["factor"] == "sdf"]
                fine_enough = [r for r in levels if voxel_size(r["value"], pad, object_size) <= h] or [levels[-1]]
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
