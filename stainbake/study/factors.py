"""The numerical settings the study varies (*factors*), their levels, and the settings tied to them.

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
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass

import numpy as np

from stainbake.errors import ConfigError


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


def _declared_range(table: str, key: str) -> tuple[float | None, float | None]:
    """[lo, hi] a preset setting declares with ``param()`` (None: unbounded)."""
    from stainbake.config import Preset

    settings_class = typing.get_type_hints(Preset)[table]
    meta = {f.name: f.metadata for f in dataclasses.fields(settings_class)}[key]
    return meta.get("lo"), meta.get("hi")


def factor_levels(factor: Factor, base_value: float, count: int) -> list[float]:
    """``count`` values of ``factor`` from coarse to fine: the base refined ``finer_steps`` times is
    the finest; values outside the setting's declared range are left out."""
    if count < 2:
        raise ConfigError("--levels must be at least 2 (a level and its reference)")
    lo, hi = _declared_range(factor.table, factor.key)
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


def merge(base: dict, extra: dict) -> dict:
    """{table: {key: value}} overrides ``base`` updated by ``extra`` (neither is changed)."""
    out = {t: dict(v) for t, v in base.items()}
    for table, values in extra.items():
        out.setdefault(table, {}).update(values)
    return out


def voxel_size(resolution: int, pad: float, object_size: float = 1.0) -> float:
    """SDF voxel edge (m) of a model whose longest extent is ``object_size`` (m), as the voxelize
    stage lays out its grid (:meth:`stainbake.grid.GridSpec.around`)."""
    from stainbake.grid import GridSpec

    return GridSpec.around(np.zeros(3), np.array([object_size, 0.0, 0.0]), resolution, pad).voxel_size


#: The SDF band must cover this many SPH supports h (band * voxel >= BAND_COVERS_H * h).
BAND_COVERS_H = 1.25


def band_covering_h(resolution: int, pad: float, h: float, object_size: float = 1.0) -> float:
    """Smallest whole band (voxels) with ``band * voxel >= 1.25 h``: the wall field must be exact
    over the range particles feel the wall (h in m)."""
    return float(math.ceil(BAND_COVERS_H * h / voxel_size(resolution, pad, object_size)))


def coupled_overrides(preset: str, overrides: dict, base_preset, object_size: float = 1.0) -> dict:
    """``overrides`` plus the settings tied to the varied ones, so that every level is a valid bake:
    the SDF band covers the SPH support (:func:`band_covering_h`, never below the base's band) and
    the particle budget follows the particle count (l0^-3, rain duration up to max_lifetime).

    preset: the base preset's name or file; base_preset: that Preset with the base overrides;
    object_size: the scene's simulated model size (m)."""
    from stainbake.config import load_preset

    p = load_preset(preset, overrides)
    out = {t: dict(v) for t, v in overrides.items()}
    vox, sim, base_sim = p.voxelize, p.simulate, base_preset.simulate
    band = max(float(base_preset.voxelize.band), band_covering_h(vox.resolution, vox.pad, sim.h, object_size))
    if band != vox.band:
        out.setdefault("voxelize", {})["band"] = min(band, _declared_range("voxelize", "band")[1])
    life = sim.max_lifetime
    scale = (base_sim.particle_spacing / sim.particle_spacing) ** 3
    scale *= max(1.0, min(sim.duration, life) / max(min(base_sim.duration, life), 1e-9))
    budget = int(math.ceil(base_sim.max_particles * scale))
    if budget != sim.max_particles:
        out.setdefault("simulate", {})["max_particles"] = budget
    return out
