"""The maps export writes, per output texture set, made from the resample stage's maps so the
asset keeps what it had:

* instances of one glTF primitive share one mesh in the file, so their texture sets become one
  (stain amounts averaged);
* the albedo is baked at no less than the base texture's texel density (``Part.albedo_px``,
  rounded up to a power of 2, at least ``texture_size``, capped at ``bake.albedo_max_size``;
  ``bake.albedo_size`` forces a size): the base texture is sampled through the file's UVs at
  that size and the stains, smooth fields baked at ``texture_size``, are upsampled onto it;
* roughness is relative to the file's (its factor times its metallic-roughness texture): clean
  texels keep it (:func:`stainbake.bake.maps.composite`), and the file's metallic comes along.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from PIL import Image

from stainbake.asset.color import linear_to_srgb
from stainbake.asset.images import data_image, metallic_roughness, read_data_map, to_16bit
from stainbake.bake import BakedMaps, BakeSettings, LookSettings
from stainbake.mesh import Model

#: The core stain channels and the maps the resample stage writes them to (the effects' own
#: channels come with the scene's layers: ``insoluble`` -> ``dirt_insoluble``, ``moss``, ...).
CORE_MAPS = {"dirt": "dirt", "wetness": "wetness", "flow": "flow"}


@dataclass
class OutputSet:
    """One texture set of the output: ``images`` map name -> PIL image (albedo RGB 8-bit sRGB,
    the grey data maps 16-bit linear, metallic_roughness RGB 8-bit); ``parts`` the model parts
    using it; ``name`` for its files (``<stem>_<name>_<map>[.<tile>].png``); ``tile`` its UDIM
    tile (0: none)."""

    images: dict[str, Image.Image]
    parts: list[int]
    name: str
    tile: int = 0


def output_sets(model: Model, maps: BakedMaps, look: LookSettings, bake: BakeSettings,
                device: str = "cpu", layers: tuple | None = None) -> tuple[list[OutputSet], list[int]]:
    """The output texture sets and, per part, the index of its set.

    layers: the look's (tints, {channel: map name}) as the resample stage used them
    (:func:`stainbake.effects.look_layers`; default :func:`stainbake.bake.maps.default_layers`).
    """
    from stainbake.bake.maps import default_layers

    layers = layers if layers is not None else default_layers(look)
    groups: dict[tuple, list[int]] = {}
    for k in range(len(maps.images)):
        owners = [i for i, img in enumerate(maps.part_image) if img == k]
        keys = {(model.parts[i].source[1:], model.parts[i].udim) if model.parts[i].source is not None
                else ("set", k) for i in owners} or {("set", k)}
        groups.setdefault(tuple(sorted(keys, key=repr)), []).append(k)
    out, part_set = [], [0] * len(model.parts)
    for n, ks in enumerate(groups.values()):
        parts = [i for i, img in enumerate(maps.part_image) if img in ks]
        for i in parts:
            part_set[i] = n
        first = model.parts[parts[0]] if parts else None
        name = _file_name(first) if first is not None else str(n)
        tiles = {model.parts[i].udim for i in parts}
        tile = tiles.pop() if len(tiles) == 1 else 0          # an atlas of several tiles has none
        out.append(OutputSet(_images(model, maps, ks, parts, look, layers, bake, device), parts, name, tile))
    return out, part_set


def _file_name(part) -> str:
    """The part's name without its UDIM tile suffix."""
    suffix = f".{part.udim}"
    return part.name[:-len(suffix)] if part.udim and part.name.endswith(suffix) else part.name


def albedo_size(need: int, texture_size: int, bake: BakeSettings) -> int:
    """Texels per side of an albedo whose parts need ``need`` (``Part.albedo_px``)."""
    if bake.albedo_size:
        return int(bake.albedo_size)
    size = texture_size
    while size < need and size < bake.albedo_max_size:
        size *= 2
    return max(texture_size, min(size, max(bake.albedo_max_size, texture_size)))


def _images(model: Model, maps: BakedMaps, ks: list[int], parts: list[int], look: LookSettings,
            layers: tuple, bake: BakeSettings, device: str) -> dict[str, Image.Image]:
    """The maps of one output set from the resample sets ``ks`` (one, or the instances of one
    primitive) of ``parts``: amounts averaged, albedo at its size, roughness on the source's."""
    from stainbake.bake.maps import composite, pad_charts, to_8bit

    tints, map_names = layers
    sources = [maps.images[k] for k in ks]
    size = sources[0]["roughness"].size[0]
    layout = _layout_parts(model, parts)
    grey = [name for name in sources[0] if name not in ("albedo", "metallic_roughness", "roughness")]
    amounts = {name: np.mean([read_data_map(s[name]) for s in sources], axis=0).astype(np.float32)
               for name in grey}          # the 16-bit values (an 8-bit map reads as well)
    images = dict(sources[0]) if len(ks) == 1 else {name: data_image(values) for name, values in amounts.items()}
    channels = {channel: amounts[name] for channel, name in {**CORE_MAPS, **map_names}.items() if name in amounts}

    need = max(model.parts[i].albedo_px for i in parts) if parts else 0
    side = albedo_size(need, size, bake)
    alpha = any(_alpha_mode(model, i) != "OPAQUE" for i in parts)
    if side != size or len(ks) > 1 or alpha:
        # at or above the source's density one centred sample per texel is sharpest (on the
        # file's own UVs at its own size it copies the texels exactly); below it, supersample
        samples = 1 if side >= need else bake.supersample
        base, covered = _sample(model, layout, side, samples, device, "base")
        up = {name: _resize(values, side) for name, values in channels.items()}
        albedo = np.empty((side, side, 4 if alpha else 3), np.uint8)
        for rows in np.array_split(np.arange(side), max(1, side // 512)):   # bands: bounded temporaries
            band = slice(rows[0], rows[-1] + 1)
            linear, _ = composite(base[band, :, :3], {k: v[band] for k, v in up.items()}, look, tints)
            albedo[band, :, :3] = to_8bit(linear_to_srgb(linear))
            if alpha:                           # a cut-out or blended material keeps its alpha
                albedo[band, :, 3] = to_8bit(base[band, :, 3])
        del base, up
        (albedo,) = pad_charts(covered, albedo)
        images["albedo"] = Image.fromarray(albedo, "RGBA" if alpha else "RGB")
    if any(model.parts[i].roughness_factor is not None or model.parts[i].metallic_factor is not None
           for i in parts):
        constant = {(model.parts[i].roughness_factor, model.parts[i].metallic_factor) for i in parts}
        if len(constant) == 1 and all(model.parts[i].roughness_texture is None for i in parts) and \
                len(maps.coverage) > ks[0]:
            r0, m0 = constant.pop()                # one factor pair, no texture: no lookup needed
            covered = np.asarray(maps.coverage[ks[0]], dtype=bool)
            rough0 = np.full(covered.shape, look.roughness_clean if r0 is None else r0, np.float32)
            metal = np.full(covered.shape, 0.0 if m0 is None else m0, np.float32)
        else:
            rough0, covered = _sample(model, layout, size, bake.supersample, device, "roughness", look)
            metal, _ = _sample(model, layout, size, bake.supersample, device, "metallic", look)
            rough0, metal = rough0[..., 3], metal[..., 3]
        _, rough = composite(np.zeros(rough0.shape + (3,), np.float32), channels, look, tints,
                             source_roughness=rough0)
        rough, metal = pad_charts(covered, to_16bit(rough), to_8bit(metal))
        images["roughness"] = data_image(rough)
        images["metallic_roughness"] = metallic_roughness(rough, metal)
    elif len(ks) > 1:
        rough = to_16bit(np.mean([read_data_map(s["roughness"]) for s in sources], axis=0))
        images["roughness"] = data_image(rough)
        images["metallic_roughness"] = metallic_roughness(rough)
    return images


def _alpha_mode(model: Model, i: int) -> str:
    """The glTF alphaMode of part ``i``'s material (an OBJ's from its MTL, ``Part.alpha_mode``)."""
    part = model.parts[i]
    if model.gltf is None or part.source is None:
        return part.alpha_mode
    prim = model.gltf.doc["meshes"][part.source[1]]["primitives"][part.source[2]]
    if "material" not in prim:
        return "OPAQUE"
    return str(model.gltf.doc["materials"][prim["material"]].get("alphaMode", "OPAQUE"))


def _layout_parts(model: Model, parts: list[int]) -> list[int]:
    """The parts whose UV triangles make the set's layout: instances of one primitive share
    theirs, so only the first of them is drawn."""
    seen, out = set(), []
    for i in parts:
        p = model.parts[i]
        key = (p.source[1:], p.udim) if p.source is not None else ("part", i)
        if key not in seen:
            seen.add(key)
            out.append(i)
    return out


def _resize(values: np.ndarray, side: int) -> np.ndarray:
    """(H, W) float map resampled bilinearly to (side, side) (texel centres aligned)."""
    if values.shape == (side, side):
        return values
    return np.asarray(Image.fromarray(values.astype(np.float32), "F").resize((side, side), Image.BILINEAR))


def _sample(model: Model, parts: list[int], size: int, supersample: int, device: str, what: str,
            look: LookSettings | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Texels of the layout of ``parts`` at ``size``: (H, W, 4) linear RGBA of the base colour
    ("base"), or alpha = the file's roughness / metallic ("roughness", "metallic", linear), and
    the (H, W) coverage mask.  Sampled through the file's UVs by the resample kernel."""
    from stainbake.bake.maps import rasterize_on_device
    from stainbake.grid import GridSpec
    from stainbake.stain import StainVolume

    carriers = {}
    for i in parts:
        p = model.parts[i]
        if what == "base":
            carriers[i] = p
            continue
        channel = 1 if what == "roughness" else 2             # glTF: G roughness, B metallic
        factor = p.roughness_factor if what == "roughness" else p.metallic_factor
        if factor is None:
            factor = look.roughness_clean if what == "roughness" else 0.0
        image = None
        if p.roughness_texture is not None:
            key = (id(p.roughness_texture), channel)
            if key not in carriers:
                grey = np.asarray(p.roughness_texture.convert("RGB"))[..., channel]
                carriers[key] = Image.fromarray(np.dstack([grey, grey, grey, grey]), "RGBA")
            image = carriers[key]
        carriers[i] = dataclasses.replace(p, base_color=image, base_color_factor=(1.0, 1.0, 1.0, float(factor)))
    stand_in = dataclasses.replace(model, parts=[carriers.get(i, p) for i, p in enumerate(model.parts)])
    empty = StainVolume(GridSpec.around(-np.ones(3), np.ones(3), 2, pad=0.0), {})
    arrays, _ = rasterize_on_device(stand_in, parts, empty, size, supersample, device)
    base, covered = arrays["base"].numpy(), arrays["count"].numpy() > 0
    del arrays                                  # positions and stains are not needed here
    return base, covered
