"""One bake against another: map errors per texture set (area-weighted) and the ledgers' masses."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stainbake.study import metrics
from stainbake.study.bakes import MAPS, Bake


@dataclass
class TextureSet:
    """One baked texture: its coverage at the compared size and how much surface it holds.

    coverage: (size, size) bool, texels inside a UV triangle; texels_per_metre: texel density at
    the compared size (texels per m of surface); area: m^2 of surface it covers."""

    coverage: np.ndarray
    texels_per_metre: float
    area: float


def texture_sets(model, maps, size: int) -> list[TextureSet]:
    """The texture sets of ``maps`` (:class:`stainbake.bake.BakedMaps`) baked on the unwrapped
    ``model`` (:class:`stainbake.mesh.Model`: the study's UV layout, the same at every level).
    Coverage is rasterised from the UV triangles at ``size``."""
    from PIL import Image, ImageDraw

    sets = []
    for k in range(len(maps.images)):
        image = Image.new("L", (size, size), 0)
        ink = ImageDraw.Draw(image)
        uv_area = surface_area = 0.0
        for part in (p for p, img in zip(model.parts, maps.part_image) if img == k):
            uv = np.asarray(part.uv, dtype=np.float64)
            tri = np.c_[uv[:, 0] * size, (1.0 - uv[:, 1]) * size][part.faces]
            for corners in tri:
                ink.polygon([tuple(c) for c in corners], fill=255)
            e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
            uv_area += 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
            v = model.sim_vertices(part)[part.faces]
            surface_area += 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum()
        density = math.sqrt(uv_area / surface_area) if surface_area > 0 else 0.0
        sets.append(TextureSet(np.asarray(image) > 0, density, surface_area))
    return sets


def map_errors(test: list[dict], reference: list[dict], sets: list[TextureSet], size: int,
               blur_m: float) -> dict[str, float]:
    """Errors of the ``test`` maps against the ``reference`` maps (per texture set: name -> (H, W)
    array, :meth:`Baker.maps`), compared at ``size`` texels blurred at ``blur_m`` metres:
    ``<map>_<metric>`` area-weighted over the texture sets, and ``error``, the mean relative L1."""
    if not len(test) == len(reference) == len(sets):
        raise ValueError(f"texture sets differ: {len(test)} test, {len(reference)} reference, {len(sets)} in the layout")
    weights = np.array([s.area for s in sets], dtype=np.float64)
    weights = weights / weights.sum()
    row: dict[str, float] = {}
    for name in MAPS:
        per_set = [metrics.compare_maps(a[name], b[name], s.coverage, size, blur_m * s.texels_per_metre).as_dict()
                   for s, a, b in zip(sets, test, reference)]
        for metric in per_set[0]:
            row[f"{name}_{metric}"] = float(sum(w * e[metric] for w, e in zip(weights, per_set)))
    row["error"] = float(np.mean([row[f"{name}_rel_l1"] for name in MAPS]))
    return row


def mass_differences(test: Bake, reference: Bake) -> dict[str, float]:
    """Relative differences of the soluble deposit left on the surface and of the insoluble grime
    the rain moved, from the simulation's ledgers."""
    return {"soluble_mass_rel": metrics.relative_difference(_soluble(test), _soluble(reference)),
            "washed_mass_rel": metrics.relative_difference(_washed(test), _washed(reference))}


def _soluble(bake: Bake) -> float:
    return float(bake.ledgers.get("soluble", {}).get("surface", 0.0))


def _washed(bake: Bake) -> float:
    ins = bake.ledgers.get("insoluble", {})
    return float(ins.get("initial", 0.0) - ins.get("surface", 0.0))
