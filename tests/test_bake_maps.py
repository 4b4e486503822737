"""bake_maps: texels land on the surface, volume sampling matches the host reference, seams are
invisible at every mip level, the base texture is carried over, colours are composited in linear
space, settings are declared and checked."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
import warp as wp
from PIL import Image

from conftest import SAMPLES, asset
from stainbake.asset.color import linear_to_srgb, srgb_to_linear
from stainbake.asset.images import read_data_map, to_16bit
from stainbake.asset.load import load_model
from stainbake.asset.unwrap import unwrap_model
from stainbake.bake import BakeSettings, LookSettings, bake_maps
from stainbake.bake import raster
from stainbake.bake.maps import TexelBuffers, composite, encode_maps, pad_charts, rasterize, to_8bit
from stainbake.errors import ConfigError
from stainbake.grid import GridSpec, trilinear
from stainbake.mesh import Model, Part
from stainbake.params import build
from stainbake.stain import StainVolume


def field_volume(model: Model, functions: dict, resolution: int = 40) -> StainVolume:
    """A StainVolume whose channels are the given functions of sim position (x, y, z) -> [0, 1]."""
    points = np.concatenate([model.sim_vertices(p) for p in model.parts])
    spec = GridSpec.around(points.min(axis=0), points.max(axis=0), resolution, pad=0.05)
    c = spec.centres()
    channels = {name: np.asarray(f(c[..., 0], c[..., 1], c[..., 2]), dtype=np.float32)
                for name, f in functions.items()}
    return StainVolume(spec, channels)


def linear_dirt(x, y, z):
    return 0.5 + 0.3 * x - 0.2 * z


@pytest.fixture(scope="module")
def pillar():
    return unwrap_model(load_model(SAMPLES / "pillar.obj"), texture_size=128, padding_px=3)


# --- sampling and rasterising ---------------------------------------------------------------------

def test_volume_sampling_matches_host_trilinear(rng, device):
    spec = GridSpec(origin=(-0.3, 0.1, -0.5), voxel_size=0.07, shape=(9, 7, 11))
    values = rng.random(spec.shape + (3,)).astype(np.float32)
    points = np.concatenate([rng.uniform(spec.lower - 0.1, spec.upper + 0.1, (500, 3)),
                             spec.centres()[1:-1, 1:-1, 1:-1].reshape(-1, 3)[::7],   # on voxel centres
                             [spec.upper - 1e-4, spec.lower + 1e-4]])
    out = wp.zeros((len(points), 3), dtype=wp.float32, device=device)
    wp.launch(raster.sample_volume_points, dim=len(points), device=device,
              inputs=[wp.array(values, dtype=wp.float32, device=device), wp.vec3(*spec.origin),
                      1.0 / spec.voxel_size, wp.array(points.astype(np.float32), dtype=wp.vec3, device=device), out])
    reference = trilinear(values, spec, points.astype(np.float32).astype(np.float64))
    assert np.abs(out.numpy() - reference).max() < 2e-5
    assert (reference == 0).all(axis=1).sum() > 20, "some points lie outside the grid"


def _distance_to_mesh(points, vertices, faces):
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    _, distance, _ = trimesh.proximity.closest_point(mesh, points)
    return distance


def test_texel_points_lie_on_the_surface_at_their_uv(pillar, device):
    part = pillar.parts[0]
    volume = field_volume(pillar, {"dirt": linear_dirt})
    buffers = rasterize(pillar, [0], volume, 128, 1, device)
    covered = buffers.covered
    assert 0.3 < covered.mean() < 0.95
    positions = buffers.position[covered]
    sim = pillar.sim_vertices(part)
    assert _distance_to_mesh(positions[::5], sim, part.faces).max() < 1e-5
    # brute force: the triangle containing each texel centre in UV space gives the same point
    ys, xs = np.nonzero(covered)
    pick = np.random.default_rng(0).choice(len(xs), 150, replace=False)
    uv_tri = part.uv.astype(np.float64)[part.faces]                    # (M, 3, 2)
    for y, x in zip(ys[pick], xs[pick]):
        p = np.array([(x + 0.5) / 128, 1 - (y + 0.5) / 128])
        a, b, c = uv_tri[:, 0], uv_tri[:, 1], uv_tri[:, 2]
        det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            l1 = ((p[0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[1] - a[:, 1])) / det
            l2 = ((b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (p[0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
        inside = (l1 >= -1e-6) & (l2 >= -1e-6) & (l1 + l2 <= 1 + 1e-6)
        face = np.flatnonzero(inside)[0]
        corners = sim[part.faces[face]]
        expected = (1 - l1[face] - l2[face]) * corners[0] + l1[face] * corners[1] + l2[face] * corners[2]
        assert np.allclose(buffers.position[y, x], expected, atol=1e-5)


@pytest.mark.parametrize("supersample", [1, 3])
def test_a_linear_field_bakes_exactly(pillar, supersample, device):
    """Trilinear interpolation reproduces a linear field, so each texel holds f(its mean point)."""
    volume = field_volume(pillar, {"dirt": linear_dirt, "wetness": lambda x, y, z: 0.5 + 0.4 * y})
    buffers = rasterize(pillar, [0], volume, 128, supersample, device)
    covered = buffers.covered
    p = buffers.position[covered]
    assert buffers.channels == ("dirt", "wetness")
    assert np.abs(buffers.stain[covered][:, 0] - linear_dirt(p[:, 0], p[:, 1], p[:, 2])).max() < 1e-5
    assert np.abs(buffers.stain[covered][:, 1] - (0.5 + 0.4 * p[:, 1])).max() < 1e-5
    if supersample > 1:   # sub-sample counts: edge texels are partly covered
        assert buffers.count.max() == supersample**2 and (buffers.count[covered] < supersample**2).any()


def _bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup with repeat wrapping (a glTF viewer's default sampler); uv (P, 2) OpenGL."""
    h, w = image.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = (1 - uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    img = image.reshape(h, w, -1)

    def tap(yy, xx):
        return img[yy % h, xx % w]

    return ((tap(y0, x0) * (1 - fx) + tap(y0, x0 + 1) * fx) * (1 - fy)
            + (tap(y0 + 1, x0) * (1 - fx) + tap(y0 + 1, x0 + 1) * fx) * fy)


def _mip(image: np.ndarray, level: int) -> np.ndarray:
    for _ in range(level):
        image = 0.25 * (image[0::2, 0::2] + image[1::2, 0::2] + image[0::2, 1::2] + image[1::2, 1::2])
    return image


def _seam_pairs(part: Part):
    """UV edges that meet the same 3D edge from two different charts: list of (uv a0 a1, uv b0 b1)."""
    position_id = np.unique(np.round(part.vertices, 6), axis=0, return_inverse=True)[1].reshape(-1)
    seen = {}
    pairs = []
    for face in part.faces:
        for i in range(3):
            a, b = face[i], face[(i + 1) % 3]
            key = (min(position_id[a], position_id[b]), max(position_id[a], position_id[b]))
            ends = (a, b) if position_id[a] < position_id[b] else (b, a)
            if key in seen:
                other = seen[key]
                if not (np.allclose(part.uv[other[0]], part.uv[ends[0]]) and np.allclose(part.uv[other[1]], part.uv[ends[1]])):
                    pairs.append((part.uv[list(other)], part.uv[list(ends)]))
            else:
                seen[key] = ends
    return pairs


def _seam_error(image: np.ndarray, pairs, level: int) -> float:
    """image: values in [0, 1]."""
    img = _mip(np.asarray(image, dtype=np.float64), level)
    t = np.linspace(0.15, 0.85, 5)[:, None]
    worst = 0.0
    for (a0, a1), (b0, b1) in pairs:
        side_a = _bilinear(img, a0 + t * (a1 - a0))
        side_b = _bilinear(img, b0 + t * (b1 - b0))
        worst = max(worst, float(np.abs(side_a - side_b).max()))
    return worst


@pytest.mark.parametrize("padding, clean_levels", [(4, 2), (8, 3)])
def test_seams_match_on_both_sides_up_to_the_padded_mip_level(padding, clean_levels, device):
    """Sample each seam edge in both charts: padded maps agree (bilinear, mip levels below
    log2(padding)); the unpadded map does not (so this test can fail)."""
    building = unwrap_model(load_model(SAMPLES / "building.obj"), texture_size=256, padding_px=padding)
    part = building.parts[0]
    pairs = _seam_pairs(part)
    assert len(pairs) > 50
    volume = field_volume(building, {"dirt": lambda x, y, z: 0.5 + 0.35 * np.sin(2.5 * x) * np.cos(2 * z),
                                     "wetness": lambda x, y, z: np.clip(0.5 - z, 0, 1)})
    buffers = rasterize(building, [0], volume, 256, 2, device)
    maps, covered = encode_maps(buffers, LookSettings(), device)
    dirt = read_data_map(maps["dirt"])
    albedo = np.asarray(maps["albedo"]) / 255.0
    # bounded by the field's change across ~1.5 texels of the level, plus the albedo's 8-bit rounding
    for level in range(clean_levels):
        tolerance = 0.015 * 2**level
        assert _seam_error(dirt, pairs, level) < tolerance, level
        assert _seam_error(albedo, pairs, level) < tolerance, level
    unpadded = np.where(covered, dirt, 0)
    assert _seam_error(unpadded, pairs, 0) > 0.2


def test_padding_fills_every_background_texel_from_its_nearest_chart():
    covered = np.zeros((6, 6), dtype=bool)
    covered[1, 1] = covered[4, 4] = True
    value = np.zeros((6, 6))
    value[1, 1], value[4, 4] = 1.0, 2.0
    (filled,) = pad_charts(covered, value)
    assert filled[0, 0] == 1.0 and filled[5, 5] == 2.0 and filled[1, 3] == 1.0 and filled[4, 2] == 2.0
    assert set(np.unique(filled)) == {1.0, 2.0}


# --- colour -------------------------------------------------------------------------------------

def _quad_model(texture: Image.Image | None, factor=(1.0, 1.0, 1.0, 1.0)) -> Model:
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float32)
    part = Part("quad", vertices, np.array([[0, 1, 2], [0, 2, 3]]), uv=uv, base_color=texture,
                base_color_factor=factor)
    return Model([part], to_sim=np.eye(4), scale=1.0)


def _empty_volume() -> StainVolume:
    return StainVolume(GridSpec((-1.0, -1.0, -1.0), 0.5, (5, 5, 5)), {})


def test_supersamples_average_in_linear_space(device):
    """A fine black/white checker bakes to linear 0.5 = sRGB 188, not the sRGB mean 128."""
    checker = (np.indices((256, 256)).sum(axis=0) % 2 * 255).astype(np.uint8)
    texture = Image.fromarray(np.dstack([checker] * 3), "RGB")
    maps = bake_maps(_quad_model(texture), _empty_volume(), BakeSettings(texture_size=64, supersample=4),
                     LookSettings(), device)
    albedo = np.asarray(maps.images[0]["albedo"]).astype(int)
    assert abs(np.median(albedo) - round(255 * float(linear_to_srgb(0.5)))) <= 2


def test_base_colour_round_trips_without_stains(device):
    grey = Image.new("RGB", (8, 8), (128, 64, 200))
    maps = bake_maps(_quad_model(grey), _empty_volume(), BakeSettings(texture_size=64, supersample=2),
                     LookSettings(), device)
    assert np.abs(np.asarray(maps.images[0]["albedo"]).astype(int) - [128, 64, 200]).max() <= 1
    factor = (float(srgb_to_linear(0.5)), 0.2, 1.0, 1.0)
    plain = bake_maps(_quad_model(None, factor), _empty_volume(), BakeSettings(texture_size=64), LookSettings(), device)
    expected = np.rint(255 * linear_to_srgb(np.array(factor[:3])))
    assert np.abs(np.asarray(plain.images[0]["albedo"]).astype(int) - expected).max() <= 1
    assert np.asarray(plain.images[0]["dirt"]).max() == 0


def test_composite_model():
    look = LookSettings()
    base = np.array([[0.6, 0.5, 0.4]])
    ones, zeros = np.ones(1), np.zeros(1)
    c, r = composite(base, {}, look)
    assert np.allclose(c, base) and np.allclose(r, look.roughness_clean)
    c, r = composite(base, {"dirt": ones}, look)
    assert np.allclose(c, srgb_to_linear(look.insoluble_color)) and np.allclose(r, look.roughness_dirty)
    c, _ = composite(base, {"soluble": ones, "insoluble": zeros, "dirt": ones}, look)
    assert np.allclose(c, srgb_to_linear(look.soluble_color))
    c, r = composite(base, {"wetness": ones}, look)
    assert np.allclose(c, base * (1 - look.wet_darkening)) and np.allclose(r, look.roughness_wet)
    c, _ = composite(base, {"flow": ones}, look)
    assert np.all(c > base) and np.allclose(c, base + look.wash_lightening * (1 - base))
    c, _ = composite(base, {"dirt": ones}, LookSettings(strength=0.0))
    assert np.allclose(c, base)
    half, _ = composite(base, {"dirt": 0.5 * ones}, look)
    assert np.all(half < base) and np.all(half > srgb_to_linear(look.insoluble_color))


@pytest.mark.parametrize("channels", [("dirt",), ("dirt", "soluble", "insoluble", "wetness", "flow"),
                                      ("soluble", "wetness"), ()])
def test_composite_kernel_matches_the_host_reference(rng, channels, device):
    size = (16, 24)
    base = rng.random(size + (4,)).astype(np.float32)
    stain = rng.uniform(-0.1, 1.1, size + (max(len(channels), 1),)).astype(np.float32)
    count = np.ones(size, dtype=np.int32)
    look = LookSettings(strength=1.7, wet_darkening=0.4, wash_lightening=0.3)
    maps, _ = encode_maps(TexelBuffers(base, stain, np.zeros(size + (3,)), count, channels), look, device)
    amounts = {name: stain[..., i] for i, name in enumerate(channels)}
    albedo, rough = composite(base[..., :3].astype(np.float64), amounts, look)
    assert np.abs(np.asarray(maps["albedo"]).astype(int) - to_8bit(linear_to_srgb(albedo))).max() <= 1
    assert np.abs(np.asarray(maps["roughness"]).astype(int) - to_16bit(rough)).max() <= 1
    assert np.abs(np.asarray(maps["metallic_roughness"])[..., 1].astype(int) - to_8bit(rough)).max() <= 1
    zero = np.zeros(size)
    dirt = amounts.get("dirt", np.clip(np.clip(amounts.get("soluble", zero), 0, 1)
                                       + np.clip(amounts.get("insoluble", zero), 0, 1), 0, 1))
    assert np.abs(np.asarray(maps["dirt"]).astype(int) - to_16bit(np.clip(dirt, 0, 1))).max() <= 1
    for name in ("wetness", "flow"):
        expected = to_16bit(np.clip(amounts.get(name, zero), 0, 1))
        assert np.abs(np.asarray(maps[name]).astype(int) - expected).max() <= 1
    assert ("dirt_soluble" in maps) == ("soluble" in channels)


def test_data_maps_keep_16_bit_precision_and_the_colour_maps_stay_8_bit(device):
    """A slow ramp over 1024 texels has ~1024 levels in every data map (8 bits: at most 256,
    and bands), each within half a 16-bit step of the value; the albedo and the glb's
    metallic_roughness are 8-bit, G the roughness map rounded."""
    size = (4, 1024)
    ramp = np.tile(np.linspace(0.1, 0.9, size[1], dtype=np.float32), (size[0], 1))
    channels = ("dirt", "wetness", "flow", "drip", "soluble")
    stain = np.stack([ramp, 1 - ramp, ramp ** 2, ramp, 0.5 * ramp], axis=-1)
    base = np.full(size + (4,), 0.5, np.float32)
    maps, _ = encode_maps(TexelBuffers(base, stain, np.zeros(size + (3,)), np.ones(size, np.int32), channels),
                          LookSettings(), device)
    for name, k in {"dirt": 0, "wetness": 1, "flow": 2, "drip": 3, "dirt_soluble": 4}.items():
        assert maps[name].mode == "I;16", name
        values = read_data_map(maps[name])
        assert len(np.unique(values)) > 512, name
        assert np.abs(values - stain[..., k]).max() <= 0.5 / 65535 + 1e-6, name
    rough = np.asarray(maps["roughness"])
    assert maps["roughness"].mode == "I;16" and len(np.unique(rough)) > 256
    assert maps["albedo"].mode == "RGB" and np.asarray(maps["albedo"]).dtype == np.uint8
    mr = np.asarray(maps["metallic_roughness"])
    assert maps["metallic_roughness"].mode == "RGB" and mr.dtype == np.uint8
    assert np.array_equal(mr[..., 1], to_8bit(rough / 65535))


def test_the_resample_cache_keeps_16_bit_maps(device, tmp_path):
    """The resample stage's cached arrays (an npz on disk) give back the same images, modes included."""
    from stainbake.bake import BakedMaps
    from stainbake.stages import resample

    size = (8, 300)
    ramp = np.tile(np.linspace(0, 1, size[1], dtype=np.float32), (size[0], 1))
    maps, covered = encode_maps(TexelBuffers(np.full(size + (4,), 0.3, np.float32), np.stack([ramp, ramp], -1),
                                             np.zeros(size + (3,)), np.ones(size, np.int32), ("dirt", "wetness")),
                                LookSettings(), device)
    arrays, info = resample._encode(BakedMaps(images=[maps], part_image=[0], coverage=[covered]))
    np.savez(tmp_path / "a.npz", **arrays)
    with np.load(tmp_path / "a.npz") as npz:
        back = resample._decode({k: npz[k] for k in npz.files}, info)
    assert set(back.images[0]) == set(maps)
    for name, image in maps.items():
        assert back.images[0][name].mode == image.mode, name
        assert np.array_equal(np.asarray(back.images[0][name]), np.asarray(image)), name
    assert len(np.unique(np.asarray(back.images[0]["dirt"]))) == size[1]


def test_base_texture_follows_a_re_unwrap(device):
    """BoxTextured's tiled UVs are replaced; the baked albedo still shows its texture."""
    model = load_model(asset("box-textured/BoxTextured.glb"))
    unwrapped = unwrap_model(model, texture_size=256)
    part = unwrapped.parts[0]
    maps = bake_maps(unwrapped, _empty_volume(), BakeSettings(texture_size=256, supersample=2), LookSettings(), device)
    albedo = np.asarray(maps.images[0]["albedo"]).astype(np.float64) / 255
    texture = np.asarray(part.base_color.convert("RGB")).astype(np.float64) / 255
    rng = np.random.default_rng(3)
    bary = rng.dirichlet([4, 4, 4], size=(len(part.faces), 20))         # interior points of each face
    new = np.einsum("fsk,fkd->fsd", bary, part.uv[part.faces]).reshape(-1, 2)
    old = np.einsum("fsk,fkd->fsd", bary, part.base_uv[part.faces]).reshape(-1, 2)
    difference = np.abs(_bilinear(albedo, new) - _bilinear(texture, old))
    assert np.median(difference) < 0.02 and np.quantile(difference, 0.95) < 0.15


# --- settings and multi-part -------------------------------------------------------------------

def test_settings_are_declared_and_checked():
    assert build(BakeSettings, None, "bake") == BakeSettings()
    assert build(BakeSettings, {"texture_size": 2048}, "bake").padding_texels == 16
    assert BakeSettings(texture_size=64).padding_texels == 2
    for table in ({"texture_size": 1000}, {"texture_size": 16384}, {"supersample": 5}, {"atlas": 1},
                  {"size": 512}):
        with pytest.raises(ConfigError):
            build(BakeSettings, table, "bake")
    with pytest.raises(ConfigError):
        build(LookSettings, {"soluble_color": [1.2, 0.0, 0.0]}, "look")
    with pytest.raises(ConfigError):
        build(LookSettings, {"insoluble_color": [0.1, 0.1]}, "look")
    assert build(LookSettings, {"insoluble_color": [0.1, 0.1, 0.1]}, "look").insoluble_color == (0.1, 0.1, 0.1)


def test_multi_part_per_part_and_atlas_maps(device):
    truck = load_model(asset("cesium-milk-truck/CesiumMilkTruck.glb"))
    volume = field_volume(truck, {"soluble": linear_dirt, "insoluble": lambda x, y, z: 0.3 + 0 * x,
                                  "flow": lambda x, y, z: 0.2 + 0 * x})
    per_part = bake_maps(unwrap_model(truck, texture_size=64), volume, BakeSettings(texture_size=64, supersample=1),
                         LookSettings(), device)
    assert per_part.part_image == [0, 1, 2, 3, 4] and len(per_part.images) == 5
    names = {"albedo", "roughness", "metallic_roughness", "dirt", "wetness", "flow", "dirt_soluble", "dirt_insoluble"}
    for images in per_part.images:
        assert set(images) == names
        assert images["albedo"].mode == "RGB" and images["dirt"].mode == "I;16" and images["albedo"].size == (64, 64)
        rough = np.asarray(images["roughness"])
        assert np.array_equal(np.asarray(images["metallic_roughness"])[..., 1], to_8bit(rough / 65535))
        assert not np.asarray(images["metallic_roughness"])[..., 2].any()
    atlas_settings = BakeSettings(texture_size=128, supersample=1, atlas=True)
    atlas_model = unwrap_model(truck, texture_size=128, padding_px=atlas_settings.padding_texels, atlas=True)
    atlas = bake_maps(atlas_model, volume, atlas_settings, LookSettings(), device)
    assert atlas.part_image == [0] * 5 and len(atlas.images) == 1 and atlas.coverage[0].mean() > 0.2


def test_cuda_bake_matches_cpu(cuda_device, pillar):
    volume = field_volume(pillar, {"dirt": linear_dirt})
    cpu = rasterize(pillar, [0], volume, 128, 2, "cpu")
    gpu = rasterize(pillar, [0], volume, 128, 2, cuda_device)
    assert np.array_equal(cpu.count, gpu.count)
    assert np.allclose(cpu.stain, gpu.stain, atol=1e-5) and np.allclose(cpu.position, gpu.position, atol=1e-5)


def test_docs_list_every_setting():
    import dataclasses

    from conftest import ROOT

    text = (ROOT / "docs" / "maps.md").read_text()
    for cls in (BakeSettings, LookSettings):
        for f in dataclasses.fields(cls):
            row = next((line for line in text.splitlines() if line.startswith(f"| `{f.name}` |")), None)
            assert row is not None, f"docs/maps.md lacks {f.name}"
            default = str(f.default).lower() if isinstance(f.default, bool) else str(f.default)
            assert f"| {default} |" in row, (f.name, row)
