"""Orchestration of the resample stage: rasterise parts, sample the stain volume, composite the
look, encode the maps (8-bit sRGB albedo, 16-bit linear data maps), pad the charts.  The
per-texel work runs in Warp kernels (:mod:`.raster`) on the bake's device; :func:`composite` is
the look's host reference.

Colour model (all in linear RGB, amounts clamped to [0, 1]; see docs/maps.md).  The look is a
list of tint layers (:class:`~stainbake.effects.base.Tint`), one or more per effect, in registry
order (``insoluble`` then ``soluble`` for the dirt effects; the combined ``dirt`` channel stands
for the first dirt layer when the volume has none of the layers' channels):

* ``a_k`` = strength * amount of dirt layer k (1 * amount for a layer that is not dirt),
  ``D = min(sum over dirt layers of a_k, 1)``, ``w`` = wetness, ``f`` = flow.
* washed streaks lighten what is not dirty: ``c += wash_lightening * f * (1 - D) * (1 - c)``
* each layer tints toward its colour, in order: ``c = lerp(c, color_k, a_k)``
* damp areas darken: ``c *= 1 - wet_darkening * w``
* roughness: ``r = lerp(roughness_clean, roughness_dirty, D)``, then ``lerp(r, roughness_wet, w)``
The albedo is encoded sRGB, 8 bit; the data maps (roughness, dirt, wetness, flow, drip and the
effects' own) store round(65535 * value), 16-bit linear (:mod:`stainbake.asset.images`), and the
glb's 8-bit metallic_roughness is the roughness rounded to 8 bits.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import warp as wp

from stainbake.asset.color import srgb_to_linear
from stainbake.asset.images import data_image, metallic_roughness
from stainbake.bake import BakedMaps, BakeSettings, LookSettings
from stainbake.bake import raster
from stainbake.errors import BakeError
from stainbake.mesh import Model, corner_normals
from stainbake.effects.base import Tint
from stainbake.grid import SIDES, as_sided, sided_shape
from stainbake.stain import CORE_CHANNELS, StainVolume


@dataclass
class TexelBuffers:
    """Per-texel averages of one texture (host arrays), before padding.

    base: (H, W, 4) linear RGBA; stain: (H, W, C) in ``channels`` order; position: (H, W, 3) sim m;
    count: (H, W) covered sub-samples (0 = background).
    """

    base: np.ndarray
    stain: np.ndarray
    position: np.ndarray
    count: np.ndarray
    channels: tuple[str, ...]

    @property
    def covered(self) -> np.ndarray:
        return self.count > 0


def volume_array(volume: StainVolume) -> tuple[np.ndarray, tuple[str, ...]]:
    """Stack the volume's channels (the core ones first, then the effects') into two-sided
    (2 nx, ny, nz, C) float32: side 0 in i < nx, side 1 in i >= nx (a one-sided channel fills
    side 0)."""
    names = tuple(c for c in CORE_CHANNELS if c in volume.channels)
    names += tuple(c for c in volume.channels if c not in names)
    shape = tuple(volume.spec.shape)
    sided = sided_shape(volume.spec)
    for name in names:
        if volume.channels[name].shape not in (shape, sided):
            raise BakeError(f"stain channel {name!r} has shape {volume.channels[name].shape}, grid is {shape}; "
                            "clear the cache and rerun the accumulate stage")
    flat = (SIDES * shape[0],) + shape[1:]
    if not names:
        return np.zeros(flat + (1,), dtype=np.float32), ()
    stacked = np.stack([as_sided(volume.channels[n], volume.spec) for n in names], axis=-1)
    return np.ascontiguousarray(stacked.reshape(flat + (len(names),)), dtype=np.float32), names


def volume_weights(volume: StainVolume) -> tuple[np.ndarray, np.ndarray]:
    """The read's weights: slot areas (2 nx, ny, nz) float32 (ones when the volume has none:
    a plain trilinear read) and reference normals (nx, ny, nz, 3) float32 (zeros: one side)."""
    shape = tuple(volume.spec.shape)
    flat = (SIDES * shape[0],) + shape[1:]
    if volume.area is None:
        area = np.ones(flat, np.float32)
    else:
        area = as_sided(volume.area, volume.spec).reshape(flat)
    reference = np.zeros(shape + (3,), np.float32) if volume.reference is None else volume.reference
    return np.ascontiguousarray(area, dtype=np.float32), np.ascontiguousarray(reference, dtype=np.float32)


def read_surface(volume: StainVolume, points: np.ndarray, normals: np.ndarray,
                 device: str = "cpu") -> dict[str, np.ndarray]:
    """The stain channels a texel at each surface point reads from the cells (the resample
    stage's area-true two-sided read, before the texel's own pre-deposit and streaks): points
    (P, 3) m and outward normals (P, 3) in the sim frame -> {channel: (P,) float32}."""
    values, names = volume_array(volume)
    area, reference = volume_weights(volume)
    with wp.ScopedDevice(device):
        out = wp.zeros((len(points), 1, values.shape[3]), dtype=wp.float32)
        wp.launch(raster.sample_surface_points, dim=len(points), inputs=[
            wp.array(values, dtype=wp.float32), wp.array(area, dtype=wp.float32),
            wp.array(reference, dtype=wp.vec3), wp.vec3(*[float(v) for v in volume.spec.origin]),
            float(1.0 / volume.spec.voxel_size), wp.array(np.asarray(points, np.float32), dtype=wp.vec3),
            wp.array(np.asarray(normals, np.float32), dtype=wp.vec3), out])
        result = out.numpy()[:, 0, :]
    return {name: result[:, k] for k, name in enumerate(names)}


#: uint8 code -> value: sRGB-decoded for colour channels, /255 for alpha.
_DECODE = np.stack([srgb_to_linear(np.arange(256) / 255.0), np.arange(256) / 255.0]).astype(np.float32)


def linear_texture(image) -> np.ndarray:
    """PIL image (sRGB colour, linear alpha) -> (H, W, 4) float32 linear RGBA."""
    rgba = np.asarray(image.convert("RGBA"))
    out = np.empty(rgba.shape, dtype=np.float32)
    out[..., :3] = _DECODE[0][rgba[..., :3]]
    out[..., 3] = _DECODE[1][rgba[..., 3]]
    return out


def rasterize(model: Model, parts: list[int], volume: StainVolume, size: int, supersample: int,
              device: str, texture_cache: dict | None = None) -> TexelBuffers:
    """Resample ``model.parts[parts]`` (non-overlapping UVs, one shared texture) into host texel
    buffers (see :func:`rasterize_on_device`)."""
    arrays, names = rasterize_on_device(model, parts, volume, size, supersample, device, texture_cache)
    return TexelBuffers(base=arrays["base"].numpy(), stain=arrays["stain"].numpy(),
                        position=arrays["position"].numpy(), count=arrays["count"].numpy(), channels=names)


def rasterize_on_device(model: Model, parts: list[int], volume: StainVolume, size: int, supersample: int,
                        device: str, texture_cache: dict | None = None) -> tuple[dict, tuple[str, ...]]:
    """Run :func:`raster.resample_texels` for each part into one texture's buffers on ``device``.

    Returns ({"base", "stain", "position", "count"}: warp arrays shaped as in
    :class:`TexelBuffers`, channel names).  texture_cache: optional dict reused across calls so a
    base texture shared by several parts is decoded and uploaded once.
    """
    cache = {} if texture_cache is None else texture_cache
    values, names = volume_array(volume)
    area, reference = volume_weights(volume)
    fine = volume.fine if volume.fine is not None and "streak_flow" in volume.fine.channels else None
    if fine is not None:           # the streak channel: read from the fine store in the kernel
        values = np.concatenate([values, np.zeros(values.shape[:3] + (1,), np.float32)], axis=3)
        names += ("streak",)
    spec = volume.spec
    with wp.ScopedDevice(device):
        volume_wp = wp.array(values, dtype=wp.float32)
        area_wp = wp.array(area, dtype=wp.float32)
        reference_wp = wp.array(reference, dtype=wp.vec3)
        fine_args = streak_inputs(fine, volume.fine_look, names, device)
        deposit = deposit_look(volume.texel_deposits, names)
        out = {"base": wp.zeros((size, size), dtype=wp.vec4),
               "stain": wp.zeros((size, size, values.shape[3]), dtype=wp.float32),
               "position": wp.zeros((size, size), dtype=wp.vec3),
               "count": wp.zeros((size, size), dtype=wp.int32)}
        for index in parts:
            part = model.parts[index]
            if part.uv is None:
                raise BakeError(f"part {part.name!r} has no UVs; run the unwrap stage before baking")
            if len(part.faces) == 0:
                continue
            uv = np.asarray(part.uv, dtype=np.float64)
            texel_points = np.c_[uv[:, 0] * size, (1.0 - uv[:, 1]) * size, np.zeros(len(uv))]
            points_wp = wp.array(texel_points.astype(np.float32), dtype=wp.vec3)
            faces32 = np.ascontiguousarray(part.faces, dtype=np.int32)
            mesh = wp.Mesh(points=points_wp, indices=wp.array(faces32.reshape(-1), dtype=wp.int32))
            base_uv = part.base_uv if part.base_uv is not None else part.uv
            key = (id(part.base_color), str(device))
            if key not in cache:
                image = (linear_texture(part.base_color) if part.base_color is not None
                         else np.ones((1, 1, 4), dtype=np.float32))
                cache[key] = (part.base_color, wp.array(image, dtype=wp.vec4))   # keeps the PIL alive: id stays unique
            sim_points = model.sim_vertices(part)
            launch_rows(raster.resample_texels, size, size, device, [
                mesh.id, wp.array(faces32, dtype=wp.int32),
                wp.array(sim_points.astype(np.float32), dtype=wp.vec3),
                wp.array(texel_normals(sim_points, part.faces, deposit), dtype=wp.vec3),
                wp.array(np.asarray(base_uv, dtype=np.float32), dtype=wp.vec2),
                cache[key][1],
                wp.vec4(*[float(v) for v in part.base_color_factor]),
                volume_wp, area_wp, reference_wp, wp.vec3(*[float(v) for v in spec.origin]),
                float(1.0 / spec.voxel_size),
                int(supersample), *fine_args, deposit, out["base"], out["stain"], out["position"], out["count"]])
    return out, names


def streak_inputs(fine, look: dict, names: tuple[str, ...], device: str) -> list:
    """The resample kernel's streak inputs: the fine store's grid, the drops' runoff and
    concentration, and a :class:`raster.StreakLook` (channel indices, 1 / q_ref); an empty store
    and streak channel -1 when the volume has no fine store."""
    from stainbake.fine import empty_grid

    index = {n: i for i, n in enumerate(names)}
    s = raster.StreakLook()
    s.inv_reference = 1.0 / max(float(look.get("reference", 0.0)), 1e-30)
    s.streak = index.get("streak", -1) if fine is not None else -1
    s.flow, s.insoluble, s.dirt = (index.get(n, -1) for n in ("flow", "insoluble", "dirt"))
    if fine is None:
        empty = wp.zeros(1, dtype=float, device=device)
        return [empty_grid(device), empty, empty, empty, s]
    arrays = [wp.array(fine.channels.get(name, fine.area).astype(np.float32), dtype=float, device=device)
              for name in ("streak_flow", "streak_num", "streak_den")]          # r = 1 without num/den
    return [fine.to_warp(device), *arrays, s]


def deposit_look(deposits: list, names: tuple[str, ...]) -> raster.DepositLook:
    """The resample kernel's :class:`raster.DepositLook` for the volume's texel deposit (one: the
    first whose channels the volume has); channel -1 when there is none."""
    index = {n: i for i, n in enumerate(names)}
    s = raster.DepositLook()
    s.channel, s.survived, s.settled, s.dirt, s.density, s.gain = -1, -1, -1, index.get("dirt", -1), 0.0, 0.0
    for d in deposits:
        wanted = (d.channel, f"{d.channel}_survived", f"{d.channel}_settled")
        if all(n in index for n in wanted):
            s.channel, s.survived, s.settled = (index[n] for n in wanted)
            s.density, s.gain = float(d.density), float(d.gain)
            break
    return s


def texel_normals(vertices: np.ndarray, faces: np.ndarray, deposit: raster.DepositLook) -> np.ndarray:
    """(3 M,) float32 smooth normals at the face corners of a part (vertices (N, 3) in the sim
    frame, faces (M, 3); :func:`stainbake.mesh.corner_normals`); one zero normal when no texel
    deposit needs them."""
    if deposit.channel < 0:
        return np.zeros((1, 3), np.float32)
    normals = corner_normals(vertices, faces)
    return np.ascontiguousarray(normals.reshape(-1, 3), dtype=np.float32)


def launch_rows(kernel, rows: int, cols: int, device: str, inputs: list) -> None:
    """Launch a (rows, cols) texel kernel whose last input is its first row.

    Warp runs a CPU launch on one core but releases the GIL, so on the CPU the rows go in bands
    to a thread pool (every texel is computed the same way: the result does not change).
    """
    if not wp.get_device(device).is_cpu:
        wp.launch(kernel, dim=(rows, cols), inputs=inputs + [0], device=device)
        return
    threads = min(os.cpu_count() or 1, rows)
    edges = np.linspace(0, rows, 4 * threads + 1).astype(int)     # 4 bands a thread: balance
    bands = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(lambda band: wp.launch(kernel, dim=(band[1] - band[0], cols),
                                             inputs=inputs + [band[0]], device=device), bands))


def pad_charts(covered: np.ndarray, *maps: np.ndarray) -> list[np.ndarray]:
    """Fill every background texel with its nearest covered texel's value (Euclidean).

    Filling the whole background (not a few texels) keeps bilinear taps at chart borders and
    every mip level's averages inside the chart's own colours.  maps: (H, W, ...) arrays.
    """
    from scipy import ndimage

    if covered.all() or not covered.any():
        return [m.copy() for m in maps]
    iy, ix = ndimage.distance_transform_edt(~covered, return_distances=False, return_indices=True)
    nearest = (iy * covered.shape[1] + ix).reshape(-1)      # flat index: np.take is 2x faster
    return [np.take(m.reshape(nearest.size, -1), nearest, axis=0).reshape(m.shape) for m in maps]


def default_layers(look: LookSettings) -> tuple[list[Tint], dict[str, str]]:
    """The tint layers and extra map names of the two dirt effects (for volumes baked without a
    scene, e.g. in tests): insoluble then soluble, coloured by ``look``."""
    from stainbake.effects import REGISTRY, look_layers

    return look_layers([(REGISTRY["insoluble_dirt"], None), (REGISTRY["soluble_dirt"], None)], look)


def _layer_channels(tints: list[Tint], present) -> list[str | None]:
    """The channel each layer reads: its own, or ``dirt`` for the first dirt layer when none of
    the layers' channels is present; None when absent."""
    chosen = [t.channel if t.channel in present else None for t in tints]
    if not any(chosen) and "dirt" in present:
        first = next((k for k, t in enumerate(tints) if t.dirt), None)
        if first is not None:
            chosen[first] = "dirt"
    return chosen


def composite(base: np.ndarray, amounts: dict[str, np.ndarray], look: LookSettings,
              tints: list[Tint] | None = None,
              source_roughness: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Apply the stain look (module docstring) to linear base colours.

    base: (..., 3) linear RGB; amounts: channel name -> (...) in [0, 1]; tints: the layers
    (default: :func:`default_layers`); source_roughness: (...) the file's own roughness in
    [0, 1], or None (then ``look.roughness_clean``): clean texels keep it and dirt adds
    ``roughness_dirty - roughness_clean`` to it (clamped to [0, 1]).  Returns the albedo
    (..., 3) linear RGB and the roughness (...) in [0, 1].
    """
    if tints is None:
        tints = default_layers(look)[0]
    dtype = np.float32 if np.asarray(base).dtype == np.float32 else np.float64
    zero = np.zeros(base.shape[:-1], dtype=dtype)

    def amount(values, scale=1.0):
        return np.clip(scale * np.asarray(values, dtype=dtype), 0, 1)[..., None]

    layers = []
    for tint, channel in zip(tints, _layer_channels(tints, amounts)):
        values = amounts[channel] if channel else zero
        layers.append((tint, amount(np.clip(values, 0, 1), look.strength if tint.dirt else 1.0)))
    dirty = zero[..., None]
    for tint, a in layers:
        if tint.dirt:
            dirty = dirty + a
    dirty = np.minimum(dirty, 1.0)
    wet = amount(amounts.get("wetness", zero))
    flow = amount(amounts.get("flow", zero))
    c = np.clip(np.asarray(base, dtype=dtype), 0.0, 1.0)
    c += dtype(look.wash_lightening) * flow * (1.0 - dirty) * (1.0 - c)
    for tint, a in layers:
        c += (srgb_to_linear(np.asarray(tint.color, dtype=dtype)) - c) * a
    c *= 1.0 - dtype(look.wet_darkening) * wet
    clean = (look.roughness_clean if source_roughness is None
             else np.clip(np.asarray(source_roughness, dtype=dtype), 0.0, 1.0)[..., None])
    rough = np.clip(clean + (look.roughness_dirty - look.roughness_clean) * dirty, 0.0, 1.0)
    rough = rough + (look.roughness_wet - rough) * wet
    return c, rough[..., 0]


def to_8bit(values: np.ndarray) -> np.ndarray:
    """[0, 1] floats -> uint8, rounded to nearest."""
    return np.clip(np.rint(np.asarray(values) * 255.0), 0, 255).astype(np.uint8)


def encode_maps(buffers: TexelBuffers, look: LookSettings, device: str = "cpu",
                layers: tuple | None = None) -> tuple[dict[str, object], np.ndarray]:
    """Composite, encode and pad one texture's maps; returns (name -> PIL image, coverage mask)."""
    with wp.ScopedDevice(device):
        arrays = {"base": wp.array(buffers.base, dtype=wp.vec4), "stain": wp.array(buffers.stain, dtype=wp.float32)}
    return encode_on_device(arrays, buffers.count > 0, buffers.channels, look, device, layers)


def device_look(look: LookSettings) -> raster.Look:
    """LookSettings as the kernel's struct."""
    s = raster.Look()
    for name in ("strength", "wet_darkening", "wash_lightening", "roughness_clean", "roughness_dirty", "roughness_wet"):
        setattr(s, name, float(getattr(look, name)))
    return s


def encode_on_device(arrays: dict, covered: np.ndarray, channels: tuple[str, ...], look: LookSettings,
                     device: str, layers: tuple | None = None) -> tuple[dict[str, object], np.ndarray]:
    """Composite the look per texel (:func:`raster.composite_texels`, reference: :func:`composite`),
    pad the maps on the host (:func:`pad_charts`) and wrap them as PIL images: the albedo RGB
    8-bit sRGB, metallic_roughness RGB 8-bit (the glb embeds both), the data maps ``I;16``.

    layers: (tints, {channel: extra map name}) of the scene's effects (default: :func:`default_layers`).
    """
    from PIL import Image

    tints, map_names = layers if layers is not None else default_layers(look)
    size = covered.shape
    index = {name: i for i, name in enumerate(channels)}
    layer_index = [index[c] if c else -1 for c in _layer_channels(tints, index)]
    with wp.ScopedDevice(device):
        lookup = wp.array(np.array([index.get(n, -1) for n in ("dirt", "wetness", "flow")], dtype=np.int32),
                          dtype=wp.int32)
        tint_channel = wp.array(np.array(layer_index, dtype=np.int32).reshape(-1), dtype=wp.int32)
        tint_color = wp.array(np.array([srgb_to_linear(np.asarray(t.color, float)) for t in tints],
                                       dtype=np.float32).reshape(-1, 3), dtype=wp.vec3)
        tint_dirt = wp.array(np.array([int(t.dirt) for t in tints], dtype=np.int32).reshape(-1), dtype=wp.int32)
        albedo = wp.zeros(size + (3,), dtype=wp.uint8)
        rough = wp.zeros(size, dtype=wp.uint16)
        dirt = wp.zeros(size, dtype=wp.uint16)
        amounts = wp.zeros(size + (arrays["stain"].shape[2],), dtype=wp.uint16)
        launch_rows(raster.composite_texels, size[0], size[1], device, [
            arrays["base"], arrays["stain"], lookup, tint_channel, tint_color, tint_dirt,
            device_look(look), albedo, rough, dirt, amounts])
        albedo, rough, dirt, amounts = pad_charts(covered, albedo.numpy(), rough.numpy(), dirt.numpy(), amounts.numpy())
    zero = np.zeros(size, dtype=np.uint16)
    maps = {
        "albedo": Image.fromarray(albedo, "RGB"),
        "roughness": data_image(rough),
        "metallic_roughness": metallic_roughness(rough),
        "dirt": data_image(dirt),
        "wetness": data_image(amounts[..., index["wetness"]] if "wetness" in index else zero),
        "flow": data_image(amounts[..., index["flow"]] if "flow" in index else zero),
    }
    if "drip" in index:
        maps["drip"] = data_image(amounts[..., index["drip"]])
    for channel, name in map_names.items():
        if channel in index:
            maps[name] = data_image(amounts[..., index[channel]])
    return maps, covered


def bake_maps(model: Model, volume: StainVolume, bake: BakeSettings, look: LookSettings, device: str,
              progress=None, layers: tuple | None = None) -> BakedMaps:
    """Bake every part (or one shared atlas when ``bake.atlas``) into maps (:func:`encode_on_device`).

    The parts' UVs must be bake-ready (:func:`stainbake.asset.unwrap.unwrap_model`): inside
    [0, 1], not overlapping within one texture.  progress: ``progress(fraction, message)``;
    layers: the look's (tints, extra map names) (:func:`stainbake.effects.look_layers`).
    """
    report = progress or (lambda fraction, message: None)
    groups = [list(range(len(model.parts)))] if bake.atlas else [[i] for i in range(len(model.parts))]
    images, coverage, part_image = [], [], [0] * len(model.parts)
    textures: dict = {}
    for k, group in enumerate(groups):
        names = ", ".join(model.parts[i].name for i in group[:3]) + (" ..." if len(group) > 3 else "")
        report(k / len(groups), f"baking {names} at {bake.texture_size} px")
        arrays, channels = rasterize_on_device(model, group, volume, bake.texture_size, bake.supersample,
                                               device, textures)
        covered = arrays["count"].numpy() > 0
        maps, covered = encode_on_device(arrays, covered, channels, look, device, layers)
        images.append(maps)
        coverage.append(covered)
        for i in group:
            part_image[i] = k
    report(1.0, f"baked {len(images)} texture set(s)")
    return BakedMaps(images=images, part_image=part_image, coverage=coverage)


__all__ = ["TexelBuffers", "bake_maps", "composite", "encode_maps", "encode_on_device", "pad_charts", "rasterize",
           "rasterize_on_device", "read_surface", "volume_array", "volume_weights"]
