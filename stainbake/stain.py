"""The stain volume: what the rain left, as fields on a 3D grid in the simulation frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stainbake.grid import GridSpec

#: Channels a stain volume may carry, each (nx, ny, nz) float32 in [0, 1]:
#: ``dirt``: visible grime (all species combined); ``soluble``: soluble deposit (rust, minerals);
#: ``insoluble``: insoluble deposit (soot, dust); ``wetness``: how long water stayed;
#: ``flow``: how much water ran past (washed, streak direction).
CHANNELS = ("dirt", "soluble", "insoluble", "wetness", "flow")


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


def _scale_to_unit(values: np.ndarray, mask: np.ndarray, reference: float | None, percentile: float) -> np.ndarray:
    """Map a non-negative field to [0, 1]: divide by ``reference`` (or the ``percentile`` of its
    positive surface values), clip."""
    if reference is None:
        positive = values[mask & (values > 0)]
        reference = float(np.percentile(positive, percentile)) if positive.size else 0.0
    if reference <= 0:
        return np.zeros_like(values, dtype=np.float32)
    return np.clip(values / reference, 0.0, 1.0).astype(np.float32)


def _soluble_channel(deposit: np.ndarray, initial: np.ndarray | None, surface: np.ndarray) -> np.ndarray:
    """Soluble dirt in [0, 1]: what is left on the source regions (relative to their initial
    load) and what the water carried away and left elsewhere (the square root of it relative to
    its own 99th percentile: thin streaks stay visible beside the spots where drops dried),
    whichever is larger.  Scaling the two apart keeps a streak visible below a
    source that holds a hundred times more."""
    if initial is None or not (initial > 0).any():
        return _scale_to_unit(deposit, surface, None, 99)
    ref = float(np.percentile(initial[surface & (initial > 0)], 95))
    remaining = _scale_to_unit(np.minimum(deposit, initial), surface, ref, 95)
    carried = np.sqrt(_scale_to_unit(np.maximum(deposit - initial, 0.0), surface, None, 99))
    return np.maximum(remaining, carried)


def build_stain_volume(fields: dict[str, np.ndarray], spec: GridSpec, distance: np.ndarray,
                       blur_cells: float, extend_cells: int = 4) -> StainVolume:
    """Turn the simulator's surface fields (physical units) into a :class:`StainVolume`.

    fields: the simulator's per-cell arrays (``wetness``, ``flow``, and ``soluble``,
    ``insoluble``, ``insoluble_initial`` when those effects ran), (nx, ny, nz);
    distance: signed wall distance at the cell centres (m).  Surface cells are those within one
    cell diagonal of the wall; values are blurred over surface cells (``blur_cells``), mapped to
    [0, 1] (insoluble relative to its initial deposit, soluble as in :func:`_soluble_channel`,
    the rest relative to their 99th percentile) and copied to cells up to ``extend_cells`` away by nearest surface cell.
    Invariant: every channel is finite and within [0, 1].
    """
    from scipy.ndimage import distance_transform_edt

    surface = np.abs(distance) <= 0.5 * spec.voxel_size * np.sqrt(3.0)   # cells the surface passes through
    if not surface.any():
        raise ValueError("no stain grid cell lies on the surface")
    from scipy.ndimage import gaussian_filter

    weight = gaussian_filter(surface.astype(np.float32), blur_cells, mode="constant") if blur_cells > 0 else None
    smooth = {k: _masked_blur(np.nan_to_num(np.maximum(v, 0.0)).astype(np.float32), surface, blur_cells, weight)
              for k, v in fields.items()}
    channels: dict[str, np.ndarray] = {}
    zeros = np.zeros(spec.shape, dtype=np.float32)
    if "insoluble" in smooth:
        initial = smooth.get("insoluble_initial")
        ref = float(np.percentile(initial[surface & (initial > 0)], 95)) if initial is not None and (initial > 0).any() else None
        channels["insoluble"] = _scale_to_unit(smooth["insoluble"], surface, ref, 99)
    if "soluble" in smooth:
        channels["soluble"] = _soluble_channel(smooth["soluble"], smooth.get("soluble_initial"), surface)
    channels["wetness"] = _scale_to_unit(smooth.get("wetness", zeros), surface, None, 99)
    channels["flow"] = np.sqrt(_scale_to_unit(smooth.get("flow", zeros), surface, None, 99))
    channels["dirt"] = np.clip(channels.get("insoluble", zeros) + channels.get("soluble", zeros), 0, 1)
    # Extend surface values outward so trilinear reads near the surface see surface values.
    gap, nearest = distance_transform_edt(~surface, return_indices=True)
    near = gap <= extend_cells
    for name, values in channels.items():
        filled = values[tuple(nearest)]
        channels[name] = np.where(near, filled, 0.0).astype(np.float32)
    return StainVolume(spec=spec, channels=channels)
