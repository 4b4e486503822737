"""The stain volume: what the rain left, as fields on a 3D grid in the simulation frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stainbake.grid import GridSpec

#: Channels every stain volume carries, each (nx, ny, nz) float32 in [0, 1]: ``dirt``: visible
#: grime (the sum of the dirt effects' channels); ``wetness``: the fraction of the rain's time
#: the surface is wet; ``flow``: how much water runs past, 1 - exp(-q / q_ref); ``drip``: where
#: water drips from, 1 - exp(-drip flux / rain rate).  Effects add their own (``insoluble``,
#: ``soluble``, ``moss``, ...; :attr:`stainbake.effects.base.Effect.channel_names`).
CORE_CHANNELS = ("dirt", "wetness", "flow", "drip")

#: q_ref of the flow channel: the runoff of this length of surface under the rain (m): the
#: water of a 10 cm tall catchment running past reads 63 %.
RUNOFF_LENGTH = 0.1


@dataclass(frozen=True)
class WaterScale:
    """What makes the water channels absolute: the averaging window (s) and the simulated rain
    rate (kg/(m^2 s))."""

    window: float
    rain_rate: float


@dataclass
class StainVolume:
    """Normalised stain fields on ``spec``; values extended a few voxels off the surface so that
    texel points slightly off the sampled surface still read the surface value."""

    spec: GridSpec
    channels: dict[str, np.ndarray]


def surface_distance(wall, spec: GridSpec, device: str) -> np.ndarray:
    """Signed wall distance (m) at every cell centre of ``spec``, (nx, ny, nz) float32."""
    import warp as wp

    from stainbake.kernels.sample import sample_wall_points

    points = spec.centres().reshape(-1, 3).astype(np.float32)
    pts = wp.array(points, dtype=wp.vec3, device=device)
    out = wp.zeros(len(points), dtype=wp.vec4, device=device)
    wp.launch(sample_wall_points, dim=len(points), inputs=[wall.to_warp(device), pts, out], device=device)
    return out.numpy()[:, 0].reshape(spec.shape)


def _masked_blur(values: np.ndarray, mask: np.ndarray, sigma: float,
                 weight: np.ndarray | None = None) -> np.ndarray:
    """Gaussian blur (sigma in cells) of ``values`` over ``mask`` only (normalised convolution);
    ``weight``: the blurred mask, if already computed (it is the same for every field)."""
    from scipy.ndimage import gaussian_filter

    if sigma <= 0:
        return values
    m = mask.astype(np.float32)
    num = gaussian_filter(values * m, sigma, mode="constant")
    den = gaussian_filter(m, sigma, mode="constant") if weight is None else weight
    return np.where(mask, num / np.maximum(den, 1e-12), 0.0).astype(np.float32)


def scale_to_unit(values: np.ndarray, mask: np.ndarray, reference: float | None, percentile: float) -> np.ndarray:
    """Map a non-negative field to [0, 1]: divide by ``reference`` (or the ``percentile`` of its
    positive surface values), clip."""
    if reference is None:
        positive = values[mask & (values > 0)]
        reference = float(np.percentile(positive, percentile)) if positive.size else 0.0
    if reference <= 0:
        return np.zeros_like(values, dtype=np.float32)
    return np.clip(values / reference, 0.0, 1.0).astype(np.float32)


def water_channels(smooth: dict[str, np.ndarray], surface: np.ndarray, spec: GridSpec,
                   scale: WaterScale | None) -> dict[str, np.ndarray]:
    """``wetness``, ``flow`` and ``drip`` in [0, 1] from the blurred water statistics.

    With ``scale`` (and the statistics present): wetness = wet_time / window; flow = 1 -
    exp(-q / q_ref), q = |flow vector| / (window voxel^2) the runoff per width (kg/(m s)),
    q_ref = rain_rate RUNOFF_LENGTH; drip = 1 - exp(-d / rain_rate), d = drip / (window area)
    (kg/(m^2 s)).  Without: wetness and flow relative to their 99th percentile (older artifacts).
    """
    zeros = np.zeros(spec.shape, dtype=np.float32)
    if scale is None or "wet_time" not in smooth or scale.window <= 0:
        return {"wetness": scale_to_unit(smooth.get("wetness", zeros), surface, None, 99),
                "flow": np.sqrt(scale_to_unit(smooth.get("flow", zeros), surface, None, 99)),
                "drip": zeros}
    rate = max(scale.rain_rate, 1e-12)
    wet = np.clip(smooth["wet_time"] / scale.window, 0.0, 1.0)
    vec = np.sqrt(sum(smooth.get(f"flow_{a}", zeros).astype(np.float64) ** 2 for a in "xyz"))
    runoff = vec / (scale.window * spec.voxel_size ** 2)
    flow = 1.0 - np.exp(-runoff / (rate * RUNOFF_LENGTH))
    area = smooth.get("area")
    if area is not None:
        drip_flux = np.where(area > 0, smooth.get("drip", zeros) / (scale.window * np.maximum(area, 1e-30)), 0.0)
    else:
        drip_flux = smooth.get("drip", zeros) / (scale.window * spec.voxel_size ** 2)
    drip = 1.0 - np.exp(-drip_flux / rate)
    return {name: np.where(surface, v, 0.0).astype(np.float32)
            for name, v in (("wetness", wet), ("flow", flow), ("drip", drip))}


def build_stain_volume(fields: dict[str, np.ndarray], spec: GridSpec, distance: np.ndarray,
                       blur_cells: float, effects: list = (), water: WaterScale | None = None,
                       extend_cells: int = 4) -> StainVolume:
    """Turn the simulation's and exposure's surface fields (physical units) into a :class:`StainVolume`.

    fields: per-cell arrays (the water statistics, the exposure's ``area`` and deposits),
    (nx, ny, nz); distance: signed wall distance at the cell centres (m); effects: [(Effect,
    Params)] of the scene, whose :meth:`~stainbake.effects.base.Effect.channels` add their
    channels; water: what makes the water channels absolute (:func:`water_channels`).  Surface
    cells are those the surface passes through; every field is blurred over surface cells
    (``blur_cells``; ratios such as kg/m^2 are ratios of blurred fields), ``dirt`` is the sum of
    the dirt effects' channels, and every channel is copied to cells up to ``extend_cells`` away
    by nearest surface cell.  Invariant: every channel is finite and within [0, 1].
    """
    from scipy.ndimage import distance_transform_edt, gaussian_filter

    surface = np.abs(distance) <= 0.5 * spec.voxel_size * np.sqrt(3.0)   # cells the surface passes through
    if not surface.any():
        raise ValueError("no stain grid cell lies on the surface")
    weight = gaussian_filter(surface.astype(np.float32), blur_cells, mode="constant") if blur_cells > 0 else None
    smooth = {k: _masked_blur(np.nan_to_num(v if k.startswith("flow_") else np.maximum(v, 0.0)).astype(np.float32),
                              surface, blur_cells, weight)
              for k, v in fields.items()}
    zeros = np.zeros(spec.shape, dtype=np.float32)
    channels = water_channels(smooth, surface, spec, water)
    dirt = zeros
    for effect, params in effects:
        added = effect.channels(params, smooth, surface, channels)
        channels.update(added)
        if effect.dirt:
            for values in added.values():
                dirt = dirt + values
    channels["dirt"] = np.clip(dirt, 0, 1)
    # Extend surface values outward so trilinear reads near the surface see surface values.
    gap, nearest = distance_transform_edt(~surface, return_indices=True)
    near = gap <= extend_cells
    for name, values in channels.items():
        filled = values[tuple(nearest)]
        channels[name] = np.where(near, filled, 0.0).astype(np.float32)
    return StainVolume(spec=spec, channels=channels)
