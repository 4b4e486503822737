"""The pattern term of the study's error: the stain-pattern metrics of every bake, and how far a
level's are from its reference's.

A pattern that changes with a numerical setting is an error a user sees even when the maps'
L1 hardly moves (a sill's dark band that fades, streaks that turn into blotches).  The metrics
are those of ``stainbake bench patterns`` (:mod:`stainbake.patterns`, docs/patterns.md), read
the way ``benchmarks/bench_patterns.py`` reads them (its cases, regions, samples and grids:
:func:`bench_patterns.layout`, :func:`bench_patterns.measure_bake`), but from the study's cached
artifacts (unwrap, resample, expose) instead of a published bake:

========================= ===================================================== ==============
column ``pattern_<name>``  metric                                                applies to
========================= ===================================================== ==============
``ratio_dirt``             vertical / horizontal correlation length of the dirt  planar vertical
                           map on the vertical faces                             faces (facade)
``contrast_dirt``          dirt below a protrusion against beside it             the pattern
``contrast_dirt_soluble``  the same on the rust map                              cases' regions
``washed``                 share of the insoluble grime washed on up-facing      every model
                           faces open to the sky
``edge_share``             share of an underside's deposit near its drip edge    overhang
``r2_rain_off``            R² of the dirt map against the base bake with the     every model
                           rain off (one extra bake)
========================= ===================================================== ==============

A model that is one of bench_patterns' cases (same file) gets that case's metrics (the facade:
ratio, sill contrast, washed share); any other model gets the generic ones: washed share, R²,
and the ratio over every planar vertical face of at least 0.1 (model size)² if it has any (the
bunny, curved, has none).

**The error** (:func:`score`).  For each metric m that is finite at the level and at its
reference, the deviation d_m = |m - m_ref| / max(|m_ref|, 1): relative with a floor of 1.  The
shares, contrasts and R² live in [-1, 1], so theirs is the absolute difference, a fraction of the
metric's range as the maps' relative L1 is a fraction of the stain (a relative deviation would
blow up near 0: R² 0.04 against 0.09 is no visible change); the correlation-length ratio is
unbounded, and its deviation relative once it is above 1 (streaks).  The *pattern error* is the
RMS of the d_m; the level's error is sqrt(map error² + pattern error²), map error being the mean
relative L1 of the maps as before.  The noise floor is measured the same way (seed replicas
against the seed-0 base), so each metric's seed noise enters it; it is reported per metric.
"""

from __future__ import annotations

import importlib
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stainbake import patterns as pt

#: The pattern metrics the study knows (column order) and what each measures.
METRICS = {
    "ratio_dirt": "dirt correlation-length ratio (vertical / horizontal) on vertical planar faces",
    "contrast_dirt": "dirt contrast below a protrusion against beside it",
    "contrast_dirt_soluble": "rust-map contrast below a protrusion against beside it",
    "washed": "share of the insoluble grime washed on up-facing faces open to the sky",
    "edge_share": "share of an underside's deposit near its drip edge",
    "r2_rain_off": "R2 of the dirt map against the base bake with the rain off",
}
#: Smallest denominator of a relative deviation: 1, so that the metrics bounded by 1 (shares,
#: contrasts, R2) deviate by their absolute difference and the ratio relatively above 1.
FLOOR = 1.0


def deviation(value: float, reference: float, floor: float = FLOOR) -> float:
    """|value - reference| / max(|reference|, floor); nan when either is not finite."""
    if value is None or reference is None or not (math.isfinite(value) and math.isfinite(reference)):
        return math.nan
    return abs(value - reference) / max(abs(reference), floor)


def score(map_row: dict, test: dict[str, float], reference: dict[str, float]) -> dict:
    """The row ``map_row`` (map errors, ``error`` = their mean relative L1) with the pattern term:
    ``map_error`` (the maps' error), ``pattern_<m>`` (the test level's metric), ``pattern_<m>_dev``
    (:func:`deviation` from the reference's), ``pattern_error`` (RMS of the finite deviations;
    nan when none applies) and ``error`` = sqrt(map_error² + pattern_error²) (the map error alone
    when no pattern metric applies).  test, reference: metric name -> value (:data:`METRICS`)."""
    row = dict(map_row)
    map_error = float(map_row["error"])
    devs = []
    for name in METRICS:
        if name in test or name in reference:
            row[f"pattern_{name}"] = float(test.get(name, math.nan))
            row[f"pattern_{name}_dev"] = deviation(test.get(name, math.nan), reference.get(name, math.nan))
            if math.isfinite(row[f"pattern_{name}_dev"]):
                devs.append(row[f"pattern_{name}_dev"])
    pattern = math.sqrt(sum(d * d for d in devs) / len(devs)) if devs else math.nan
    row["map_error"], row["pattern_error"] = map_error, pattern
    row["error"] = math.hypot(map_error, pattern) if devs else map_error
    return row


def bench_patterns(root: Path):
    """benchmarks/bench_patterns.py of the checkout at ``root`` (None when it is not there)."""
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    try:
        return importlib.import_module("benchmarks.bench_patterns")
    except ModuleNotFoundError:
        return None


def case_for(bench, model: Path):
    """bench_patterns' case whose model is ``model`` (the same file, or the same bytes), else a
    generic case: no regions, ratio over every planar vertical face."""
    model = Path(model).resolve()
    data = None
    for case in bench.cases().values():
        path = case.model.resolve()
        if not path.exists():
            continue
        if path == model:
            return case
        if path.stat().st_size == model.stat().st_size:
            data = model.read_bytes() if data is None else data
            if path.read_bytes() == data:
                return case
    return bench.Case(model.stem, model, facing=None)


@dataclass
class Probe:
    """The pattern metrics of one model's bakes: bench_patterns' case and layout (samples, face
    grids, regions, exposed faces: the same for every bake, all levels sharing one UV layout) and
    the rain-off bake's dirt at the samples (for R²; None without a rain-off bake)."""

    bench: object
    case: object
    layout: object
    model: object                      # the unwrapped Model (its to_sim for the expose fields)
    rain_off_dirt: np.ndarray | None = None
    notes: list = field(default_factory=list)

    def applicable(self) -> list[str]:
        """The metrics this model has (:data:`METRICS` names), before any bake is measured."""
        out = ["ratio_dirt"] if self.layout.grids else []
        if self.layout.below is not None:
            out += [f"contrast_{k}" for k in self.case.contrast_maps]
        out += ["washed"] if self.layout.exposed.any() else []
        out += ["edge_share"] if self.layout.underside is not None else []
        out += ["r2_rain_off"] if self.rain_off_dirt is not None else []
        return out

    def map_names(self) -> tuple:
        """The maps :meth:`measure` reads."""
        return tuple(dict.fromkeys(("dirt",) + tuple(self.case.contrast_maps)))

    def dirt_at_samples(self, maps: dict) -> np.ndarray:
        s = self.layout.samples
        return pt.map_at(self.layout.surface, maps["dirt"], s.face, s.bary)

    def measure(self, maps: dict, exposure) -> dict[str, float]:
        """The metrics of one bake: maps, name -> (H, W) map in [0, 1] (its one texture set);
        exposure: its expose artifact."""
        row = self.bench.measure_bake(self.case, self.layout, maps, exposure, self.model, ratios=("dirt",))
        out = {k: float(row[k]) for k in METRICS if k in row}
        if self.rain_off_dirt is not None and "dirt" in maps:
            out["r2_rain_off"] = float(pt.r_squared(self.dirt_at_samples(maps), self.rain_off_dirt))
        return out


def probe(root: Path, model_path: Path, unwrapped, texture_sets: int, log=print) -> Probe | None:
    """A :class:`Probe` of ``model_path`` on the study's UV layout (``unwrapped``: the base's
    unwrap artifact), or None (logged) when the metrics cannot be read: no bench_patterns in the
    checkout, or more than one texture set (the metrics read one texture)."""
    bench = bench_patterns(root)
    if bench is None:
        log("  pattern metrics: benchmarks/bench_patterns.py not found; the error is the map error only")
        return None
    if texture_sets != 1:
        log(f"  pattern metrics: the model bakes {texture_sets} texture sets (the metrics read one; "
            "bake with --set bake.atlas=true); the error is the map error only")
        return None
    case = case_for(bench, model_path)
    surface = pt.surface_of_model(unwrapped)
    return Probe(bench, case, bench.layout(case, surface), unwrapped)
