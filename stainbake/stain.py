"""The stain volume: what the rain left, as fields on a 3D grid in the simulation frame."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stainbake.grid import SIDES, GridSpec, as_sided, sided_shape

#: Channels every stain volume carries, each (nx, ny, nz) float32 in [0, 1]: ``dirt``: visible
#: grime (the sum of the dirt effects' channels); ``wetness``: the mean fraction of the surface
#: under water; ``flow``: how much water runs past, 1 - exp(-q / q_ref); ``drip``: where
#: water drips from, 1 - exp(-drip flux / rain rate).  Effects add their own (``insoluble``,
#: ``soluble``, ``moss``, ...; :attr:`stainbake.effects.base.Effect.channel_names`).
CORE_CHANNELS = ("dirt", "wetness", "flow", "drip")

#: q_ref of the flow channel: the runoff of this length of surface under the rain (m): the
#: water of a 10 cm tall catchment running past reads 63 %.
RUNOFF_LENGTH = 0.1


@dataclass(frozen=True)
class WaterScale:
    """What makes the water channels absolute: the averaging window (s), the simulated rain
    rate (kg/(m^2 s)) and the water per area of one particle layer, rho_water l0 (kg/m^2;
    :func:`stainbake.exposure.particle_film`; 0: unknown, wetness from the wet time)."""

    window: float
    rain_rate: float
    film: float = 0.0


@dataclass
class StainVolume:
    """Normalised stain fields on ``spec``.

    channels: {name: (2, nx, ny, nz) float32 in [0, 1]}, two-sided (:data:`stainbake.grid.SIDES`;
    a (nx, ny, nz) channel is one-sided), values extended a few voxels off the surface so that
    points slightly off the sampled surface still read the surface value.  area: (2, nx, ny, nz)
    surface area per slot (m^2, blurred like the channels), the weights of an area-true read
    (None: plain trilinear); reference: (nx, ny, nz, 3) the normal that tells each cell's sides
    apart (None: one side).  A surface point with normal n reads, at each of its 8 trilinear
    corners, the side n is on, weighted by trilinear weight x area (:mod:`stainbake.bake.raster`).
    """

    spec: GridSpec
    channels: dict[str, np.ndarray]
    area: np.ndarray | None = None
    reference: np.ndarray | None = None
    #: texel-scale stains (:class:`stainbake.fine.FineStore`, channel ``streak_flow``: the
    #: surface drops' runoff; ``streak_ratio``: its concentration) and how the look reads them:
    #: {"reference": q_ref kg/(m s)}
    fine: object = None
    fine_look: dict = field(default_factory=dict)
    #: pre-deposits the texels evaluate at their own normal
    #: (:class:`stainbake.effects.base.TexelDeposit`)
    texel_deposits: list = field(default_factory=list)


def surface_geometry(wall, spec: GridSpec, device: str) -> tuple[np.ndarray, np.ndarray]:
    """Signed wall distance (m), (nx, ny, nz) float32, and the wall normal, (nx, ny, nz, 3)
    float32 (zero where the field has none), at every cell centre of ``spec``."""
    import warp as wp

    from stainbake.kernels.sample import sample_wall_points

    points = spec.centres().reshape(-1, 3).astype(np.float32)
    pts = wp.array(points, dtype=wp.vec3, device=device)
    out = wp.zeros(len(points), dtype=wp.vec4, device=device)
    wp.launch(sample_wall_points, dim=len(points), inputs=[wall.to_warp(device), pts, out], device=device)
    values = out.numpy()
    return (values[:, 0].reshape(spec.shape),
            np.ascontiguousarray(values[:, 1:4].reshape(tuple(spec.shape) + (3,)), dtype=np.float32))


def surface_distance(wall, spec: GridSpec, device: str) -> np.ndarray:
    """Signed wall distance (m) at every cell centre of ``spec``, (nx, ny, nz) float32."""
    return surface_geometry(wall, spec, device)[0]


def _masked_blur(values: np.ndarray, mask: np.ndarray, sigma: float,
                 weight: np.ndarray | None = None) -> np.ndarray:
    """Gaussian blur (sigma in cells) of ``values`` over ``mask`` only (normalised convolution);
    ``weight``: the blurred mask, if already computed (it is the same for every field).
    Two-sided fields (2, nx, ny, nz) are blurred within each side."""
    from stainbake.sim.threads import gaussian_blur

    if sigma <= 0:
        return values
    m = mask.astype(np.float32)
    num = gaussian_blur(values * m, sigma)
    den = gaussian_blur(m, sigma) if weight is None else weight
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

    With ``scale`` (and the statistics present): wetness = the mean fraction of the surface
    under water (:func:`stainbake.exposure.coverage`: water per area over one particle layer;
    wet_time / window without ``scale.film``); flow = 1 -
    exp(-q / q_ref), q = |flow vector| / (window area) the runoff per width (kg/(m s): water per
    area times its speed), q_ref = rain_rate RUNOFF_LENGTH; drip = 1 - exp(-d / rain_rate), d =
    drip / (window area) (kg/(m^2 s)); area: the slot's surface area (voxel^2 without it).
    Without ``scale``: wetness and flow relative to their 99th percentile (older artifacts).
    """
    zeros = np.zeros(surface.shape, dtype=np.float32)
    if scale is None or "wet_time" not in smooth or scale.window <= 0:
        return {"wetness": scale_to_unit(smooth.get("wetness", zeros), surface, None, 99),
                "flow": np.sqrt(scale_to_unit(smooth.get("flow", zeros), surface, None, 99)),
                "drip": zeros}
    slots = np.flatnonzero(surface)            # the channels are 0 off the surface: work on its slots

    def at(name):
        return smooth[name].reshape(-1)[slots].astype(np.float64) if name in smooth else np.zeros(len(slots))

    rate = max(scale.rain_rate, 1e-12)
    area = at("area") if "area" in smooth else None
    if scale.film > 0 and area is not None and "wetness" in smooth:
        from stainbake.exposure import coverage

        wet = coverage(at("wetness"), area, scale.window, scale.film)
    else:
        wet = np.clip(at("wet_time") / scale.window, 0.0, 1.0)
    vec = np.sqrt(sum(at(f"flow_{a}") ** 2 for a in "xyz"))
    per_area = (np.where(area > 0, 1.0 / (scale.window * np.maximum(area, 1e-30)), 0.0) if area is not None
                else np.full(len(slots), 1.0 / (scale.window * spec.voxel_size ** 2)))
    flow = 1.0 - np.exp(-vec * per_area / (rate * RUNOFF_LENGTH))
    drip = 1.0 - np.exp(-(at("drip") * per_area) / rate)

    def dense(values):
        out = np.zeros(surface.size, dtype=np.float32)
        out[slots] = values
        return out.reshape(surface.shape)

    return {"wetness": dense(wet), "flow": dense(flow), "drip": dense(drip)}


#: Fields blurred at once on a GPU (each holds two float32 copies of a two-sided field there).
BLUR_BATCH = 4

#: A field whose name starts so is signed (the flow vector's components): blurred as it is;
#: every other field is clamped at 0 first.
SIGNED_PREFIX = "flow_"


def blur_fields(fields: dict[str, np.ndarray], surface: np.ndarray, blur_cells: float,
                device: str = "cpu") -> dict[str, np.ndarray]:
    """Each (sides, nx, ny, nz) field cleaned (NaN -> 0, negatives -> 0 unless its name starts
    with :data:`SIGNED_PREFIX`) and blurred over ``surface`` (normalised convolution within each
    side, sigma ``blur_cells`` cells), float32.  On a CUDA device the blur runs there in batches of
    :data:`BLUR_BATCH` fields (:mod:`stainbake.kernels.blur`: scipy's filter, float64 sums);
    on the CPU in scipy, several fields at once (scipy frees the GIL)."""
    from stainbake.sim.threads import gaussian_blur, map_in_threads

    if blur_cells > 0 and str(device).startswith("cuda"):
        return _blur_on_device(fields, surface, blur_cells, device)
    weight = gaussian_blur(surface.astype(np.float32), blur_cells) if blur_cells > 0 else None

    def blurred(item):
        k, v = item
        return _masked_blur(np.nan_to_num(v if k.startswith(SIGNED_PREFIX) else np.maximum(v, 0.0)).astype(np.float32),
                            surface, blur_cells, weight)

    return dict(zip(fields, map_in_threads(blurred, list(fields.items()))))


def _blur_on_device(fields: dict[str, np.ndarray], surface: np.ndarray, sigma: float, device: str) -> dict:
    import warp as wp

    from stainbake.kernels import blur as kernels

    sides, shape = surface.shape[0], tuple(surface.shape[1:])
    taps = kernels.gaussian_weights(sigma)
    radius = (len(taps) - 1) // 2
    weights = wp.array(taps, dtype=wp.float64, device=device)
    mask = wp.array(surface.astype(np.float32), dtype=float, device=device)

    def blur(stack):                      # three 1D passes, ping-pong; returns the blurred array
        src, dst = stack, wp.empty_like(stack)
        for axis in range(3):
            step = [int(a == axis) for a in range(3)]
            wp.launch(kernels.gaussian_pass, dim=src.shape, device=device,
                      inputs=[src, dst, weights, radius, *step, shape[axis]])
            src, dst = dst, src
        return src

    weight = blur(wp.clone(mask))
    out, names = {}, list(fields)
    for start in range(0, len(names), BLUR_BATCH):
        part = names[start:start + BLUR_BATCH]
        values = wp.array(np.stack([np.asarray(fields[n], np.float32) for n in part]).reshape((-1,) + shape),
                          dtype=float, device=device)
        keeps_sign = wp.array([int(n.startswith(SIGNED_PREFIX)) for n in part], dtype=wp.int32, device=device)
        wp.launch(kernels.masked_fields, dim=values.shape, inputs=[values, keeps_sign, mask, sides], device=device)
        values = blur(values)
        wp.launch(kernels.normalise, dim=values.shape, inputs=[values, weight, mask, sides], device=device)
        out.update(zip(part, values.numpy().reshape((len(part), sides) + shape)))
    return out


def build_stain_volume(fields: dict[str, np.ndarray], spec: GridSpec, distance: np.ndarray,
                       blur_cells: float, effects: list = (), water: WaterScale | None = None,
                       extend_cells: int = 4, reference: np.ndarray | None = None,
                       device: str = "cpu") -> StainVolume:
    """Turn the simulation's and exposure's surface fields (physical units) into a :class:`StainVolume`.

    fields: per-slot arrays (the water statistics, the exposure's ``area`` and deposits),
    two-sided (2, nx, ny, nz) or one-sided (nx, ny, nz) (side 0); distance: signed wall distance
    at the cell centres (m); reference: (nx, ny, nz, 3) the cells' reference normals (kept for
    the read); effects: [(Effect, Params)] of the scene, whose
    :meth:`~stainbake.effects.base.Effect.channels` add their channels; water: what makes the
    water channels absolute (:func:`water_channels`).  Surface slots: on side 0 the cells the
    surface passes through, on either side the slots holding surface area or water; every field
    is blurred over surface slots within its side (``blur_cells``; ratios such as kg/m^2 are
    ratios of blurred fields), ``dirt`` is the sum of the dirt effects' channels, and every
    channel is copied to cells up to ``extend_cells`` away by nearest surface slot of its side.
    Invariant: every channel is finite and within [0, 1].
    """
    from scipy.ndimage import distance_transform_edt

    from stainbake.sim.threads import map_in_threads

    fields = {k: as_sided(v, spec) for k, v in fields.items()}
    zeros = np.zeros(sided_shape(spec), dtype=np.float32)
    surface = zeros > 0
    surface[0] = np.abs(distance) <= 0.5 * spec.voxel_size * np.sqrt(3.0)   # cells the surface passes through
    for name in ("area", "wetness"):
        if name in fields:
            surface |= np.asarray(fields[name]) > 0
    if not surface.any():
        raise ValueError("no stain grid cell lies on the surface")
    smooth = blur_fields(fields, surface, blur_cells, device)
    channels = water_channels(smooth, surface, spec, water)
    dirt = zeros
    for effect, params in effects:
        added = effect.channels(params, smooth, surface, channels)
        channels.update(added)
        if effect.dirt:                   # its own channels (not the helpers it adds for the read)
            for name in effect.channel_names:
                if name in added:
                    dirt = dirt + added[name]
    channels["dirt"] = np.clip(dirt, 0, 1)
    # Extend surface values outward (within each side) so reads near the surface see surface values.
    def nearest_surface(side):      # the cells within reach (flat) and their nearest surface slots
        if not surface[side].any():
            return None
        gap, nearest = distance_transform_edt(~surface[side], return_indices=True)
        near = np.flatnonzero(gap <= extend_cells)
        return near, np.ravel_multi_index(tuple(n.reshape(-1)[near] for n in nearest), gap.shape)

    for side, found in enumerate(map_in_threads(nearest_surface, list(range(SIDES)))):   # frees the GIL too
        if found is not None:
            near, nearest = found
            for name, values in channels.items():
                extended = np.zeros(values[side].size, dtype=values.dtype)
                extended[near] = values[side].reshape(-1).take(nearest)
                values[side] = extended.reshape(values[side].shape)
    channels = {name: values.astype(np.float32, copy=False) for name, values in channels.items()}
    area = smooth.get("area")
    return StainVolume(spec=spec, channels=channels,
                       area=None if area is None else np.where(surface, area, 0.0).astype(np.float32),
                       reference=reference)
