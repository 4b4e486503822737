"""Export (issue 21): the asset comes back as it went in, plus its stains.

A glTF keeps its node tree, names, transforms, instancing, animations, cameras and material
names and every map it had; the albedo keeps the base texture's texel density; clean texels
keep the file's roughness; UDIM layouts bake per tile; every output passes the Khronos
glTF-Validator with no errors.
"""

from __future__ import annotations

import copy
import io
import json
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from conftest import SAMPLES, asset, gradient_volume
from gltf_validator import errors, validate
from stainbake.asset.export import build_glb
from stainbake.asset.gltf import GltfSource, accessor, read_source, triangles
from stainbake.asset.images import read_data_map
from stainbake.asset.load import load_model
from stainbake.asset.materials import output_sets
from stainbake.asset.unwrap import unwrap_model
from stainbake.bake import BakeSettings, LookSettings, bake_maps
from stainbake.grid import GridSpec
from stainbake.stain import StainVolume


def bake(path, device, size=128, atlas=False, volume=None, look=None, **load):
    """(unwrapped model, output sets, part -> set, GLB bytes) of ``path`` baked at ``size``."""
    settings = BakeSettings(texture_size=size, supersample=1, atlas=atlas)
    look = look or LookSettings()
    model = unwrap_model(load_model(path, **load), texture_size=size, padding_px=settings.padding_texels, atlas=atlas)
    maps = bake_maps(model, volume(model) if volume else gradient_volume(model), settings, look, device)
    sets, part_set = output_sets(model, maps, look, settings, device)
    return model, sets, part_set, build_glb(model, sets, part_set)


def clean_volume(model):
    """A stain volume with nothing in it (every texel clean and dry)."""
    points = np.concatenate([model.sim_vertices(p) for p in model.parts])
    spec = GridSpec.around(points.min(axis=0), points.max(axis=0), 8, pad=0.05)
    zero = np.zeros(tuple(spec.shape), dtype=np.float32)
    return StainVolume(spec, {"dirt": zero, "wetness": zero, "flow": zero})


def parse(data: bytes) -> GltfSource:
    """The GLB as a GltfSource (JSON + its BIN chunk)."""
    length = int.from_bytes(data[12:16], "little")
    doc = json.loads(data[20:20 + length])
    binary = data[28 + length:]
    return GltfSource(doc=doc, buffers=[binary])


def write_glb(path, src: GltfSource) -> None:
    """``src`` (one buffer) as a GLB file."""
    binary = src.buffers[0] + bytes(-len(src.buffers[0]) % 4)
    src.doc["buffers"] = [{"byteLength": len(binary)}]
    text = json.dumps(src.doc).encode()
    text += b" " * (-len(text) % 4)
    body = len(text).to_bytes(4, "little") + b"JSON" + text + len(binary).to_bytes(4, "little") + b"BIN\0" + binary
    path.write_bytes(b"glTF" + (2).to_bytes(4, "little") + (12 + len(body)).to_bytes(4, "little") + body)


def texture_image(src: GltfSource, info: dict) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(src.image_bytes(src.doc["textures"][info["index"]]["source"]))))


def assert_valid(data: bytes) -> dict:
    report = validate(data)
    assert report["issues"]["numErrors"] == 0, errors(report)
    return report


@pytest.fixture(scope="module")
def truck(device):
    return bake(asset("cesium-milk-truck/CesiumMilkTruck.glb"), device)


# --- the scene --------------------------------------------------------------------------------

def test_truck_round_trips_its_hierarchy_animation_instancing_and_material_names(truck):
    model, _, _, data = truck
    assert_valid(data)
    source, out = read_source(asset("cesium-milk-truck/CesiumMilkTruck.glb")).doc, parse(data).doc
    for key in ("nodes", "scenes", "scene", "asset"):
        assert out[key] == source[key], key              # node tree, names, transforms, instancing
    assert [m["name"] for m in out["meshes"]] == [m["name"] for m in source["meshes"]]
    assert [m["name"] for m in out["materials"]] == ["truck", "glass", "window_trim", "wheels"]
    assert len(out["animations"]) == 1
    assert out["animations"][0]["channels"] == source["animations"][0]["channels"]
    src, dst = read_source(asset("cesium-milk-truck/CesiumMilkTruck.glb")), parse(data)
    for a, b in zip(source["animations"][0]["samplers"], out["animations"][0]["samplers"]):
        assert a["interpolation"] == b["interpolation"]
        assert np.array_equal(accessor(src, a["input"]), accessor(dst, b["input"]))
        assert np.array_equal(accessor(src, a["output"]), accessor(dst, b["output"]))
    assert [n for n, node in enumerate(out["nodes"]) if node.get("mesh") == 1] == [2, 4], "wheels instanced"


def test_truck_geometry_is_the_files_own(truck):
    """Kept primitives are the file's accessors byte for byte; a re-laid-out one (the wheels)
    has the file's positions, normals and TEXCOORD_0 at every vertex plus the bake's TEXCOORD_1."""
    src, dst = read_source(asset("cesium-milk-truck/CesiumMilkTruck.glb")), parse(truck[3])
    body_src, body_dst = src.doc["meshes"][0]["primitives"][0], dst.doc["meshes"][0]["primitives"][0]
    for name in ("POSITION", "NORMAL", "TEXCOORD_0"):
        assert np.array_equal(accessor(src, body_src["attributes"][name]), accessor(dst, body_dst["attributes"][name]))
    assert np.array_equal(triangles(src, body_src, 1856), triangles(dst, body_dst, 1856))
    wheel = dst.doc["meshes"][1]["primitives"][0]
    assert dst.doc["materials"][wheel["material"]]["pbrMetallicRoughness"]["baseColorTexture"]["texCoord"] == 1
    old = src.doc["meshes"][1]["primitives"][0]
    old_corners = {name: accessor(src, old["attributes"][name])[triangles(src, old, 586)].reshape(-1, 2 if name == "TEXCOORD_0" else 3)
                   for name in ("POSITION", "NORMAL", "TEXCOORD_0")}
    count = dst.doc["accessors"][wheel["attributes"]["POSITION"]]["count"]
    faces = triangles(dst, wheel, count)
    assert len(faces) == len(triangles(src, old, 586)), "every triangle kept, in order"
    for name, corners in old_corners.items():
        assert np.allclose(accessor(dst, wheel["attributes"][name])[faces].reshape(corners.shape), corners, atol=1e-6), name
    uv1 = accessor(dst, wheel["attributes"]["TEXCOORD_1"])
    assert uv1.min() >= 0 and uv1.max() <= 1


def test_instances_share_one_texture_set(truck):
    model, sets, part_set, _ = truck
    wheels = [i for i, p in enumerate(model.parts) if p.name.startswith("Wheels")]
    assert len(wheels) == 2 and part_set[wheels[0]] == part_set[wheels[1]]
    assert len(sets) == 4


def test_instances_average_into_16_bit_maps(truck):
    """The wheels' merged set (amounts averaged on the host) keeps 16-bit data maps, and its
    glb metallic_roughness is its roughness map rounded to 8 bits."""
    model, sets, part_set, _ = truck
    wheels = sets[part_set[next(i for i, p in enumerate(model.parts) if p.name.startswith("Wheels"))]]
    for name in ("dirt", "wetness", "flow", "roughness"):
        assert wheels.images[name].mode == "I;16", name
    rough = np.asarray(wheels.images["roughness"])
    assert np.array_equal(np.asarray(wheels.images["metallic_roughness"])[..., 1],
                          np.rint(rough / 65535 * 255).astype(np.uint8))


def png_depth(data: bytes) -> tuple[int, int]:
    """(bit depth, colour type) from a PNG's IHDR."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return data[24], data[25]


def ramp_volume(model):
    """dirt, wetness and flow as slow linear ramps over the model (trilinear reads them exactly)."""
    points = np.concatenate([model.sim_vertices(p) for p in model.parts])
    lo, hi = points.min(axis=0), points.max(axis=0)
    spec = GridSpec.around(lo, hi, 16, pad=0.05)
    t = (spec.centres() - lo) / (hi - lo)
    ramp = lambda a, b, c: np.clip(0.1 + 0.8 * (a * t[..., 0] + b * t[..., 1] + c * t[..., 2]), 0, 1).astype(np.float32)
    return StainVolume(spec, {"dirt": ramp(0.5, 0.3, 0.2), "wetness": ramp(0.2, 0.5, 0.3), "flow": ramp(0.3, 0.2, 0.5)})


def test_exported_data_maps_are_16_bit_and_the_glb_and_albedo_stay_8_bit(device):
    """Baked and exported as the export stage does: a smooth ramp's data maps have far more than
    256 levels in 16-bit PNGs, each within half a 16-bit step of the sampled field; the albedo
    PNG and every image in the glb are 8-bit."""
    from stainbake.asset.export import GLB_MAPS, encode_pngs
    from stainbake.bake.maps import rasterize
    from stainbake.stages.export import PNG_MAPS

    size = 256
    settings = BakeSettings(texture_size=size, supersample=1)
    model = unwrap_model(load_model(SAMPLES / "plate.obj"), texture_size=size, padding_px=settings.padding_texels)
    volume = ramp_volume(model)
    sets, part_set = output_sets(model, bake_maps(model, volume, settings, LookSettings(), device),
                                 LookSettings(), settings, device)
    pngs = encode_pngs(sets, PNG_MAPS + GLB_MAPS)
    truth = rasterize(model, [0], volume, size, 1, device)
    for k, name in enumerate(("dirt", "wetness", "flow")):
        data = pngs[(0, name)]
        assert png_depth(data) == (16, 0), name                       # 16-bit greyscale
        values = read_data_map(io.BytesIO(data))
        assert len(np.unique(values[truth.covered])) > 1000, name
        expected = np.clip(truth.stain[..., truth.channels.index(name)], 0, 1)
        assert np.abs(values - expected)[truth.covered].max() <= 0.5 / 65535 + 1e-6, name
    assert png_depth(pngs[(0, "roughness")]) == (16, 0)
    assert png_depth(pngs[(0, "albedo")]) == (8, 2)                   # 8-bit sRGB RGB
    assert png_depth(pngs[(0, "metallic_roughness")]) == (8, 2)
    data = build_glb(model, sets, part_set, pngs)
    assert_valid(data)
    glb = parse(data)
    assert len(glb.doc["images"]) == 2
    for index in range(len(glb.doc["images"])):
        assert png_depth(glb.image_bytes(index))[0] == 8, index


def test_duck_keeps_its_camera(device):
    data = bake(asset("duck/Duck.glb"), device, size=64)[3]
    assert_valid(data)
    doc = parse(data).doc
    source = read_source(asset("duck/Duck.glb")).doc
    assert doc["cameras"] == source["cameras"] and doc["nodes"] == source["nodes"]
    assert doc["materials"][0]["name"] == "blinn3-fx"


def test_obj_keeps_object_and_material_names(tmp_path, device):
    (tmp_path / "two.mtl").write_text("newmtl brick\nKd 0.6 0.3 0.2\nnewmtl slate\nKd 0.2 0.2 0.25\n")
    lines = ["mtllib two.mtl"]
    for k, (name, material) in enumerate((("wall", "brick"), ("roof", "slate"))):
        base = 8 * k
        lines += [f"o {name}", f"usemtl {material}"]
        lines += [f"v {x} {y + 2 * k} {z}" for x in (0, 1) for y in (0, 1) for z in (0, 1)]
        lines += [f"f {base + a} {base + b} {base + c}" for a, b, c in
                  ((1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6), (1, 5, 6), (1, 6, 2),
                   (3, 4, 8), (3, 8, 7), (1, 3, 7), (1, 7, 5), (2, 6, 8), (2, 8, 4))]
    (tmp_path / "two.obj").write_text("\n".join(lines) + "\n")
    data = bake(tmp_path / "two.obj", device, size=64)[3]
    assert_valid(data)
    doc = parse(data).doc
    assert sorted(n["name"] for n in doc["nodes"]) == ["roof", "wall"]
    assert sorted(m["name"] for m in doc["materials"]) == ["brick", "slate"]


# --- texel density ----------------------------------------------------------------------------

def texel_density(src: GltfSource, prim: dict, uv_name: str, size: tuple[int, int]) -> float:
    """Texels of a (W, H) texture per unit of surface area, over the whole primitive."""
    count = src.doc["accessors"][prim["attributes"]["POSITION"]]["count"]
    faces = triangles(src, prim, count)
    p = accessor(src, prim["attributes"]["POSITION"])[faces]
    uv = accessor(src, prim["attributes"][uv_name])[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    d = uv[:, 1:] - uv[:, :1]
    uv_area = 0.5 * np.abs(d[:, 0, 0] * d[:, 1, 1] - d[:, 0, 1] * d[:, 1, 0]).sum()
    return uv_area * size[0] * size[1] / area


@pytest.mark.parametrize("relative", ["box-textured/BoxTextured.glb", "cesium-milk-truck/CesiumMilkTruck.glb"])
def test_the_albedo_keeps_the_source_texel_density(relative, device):
    """BoxTextured tiles its texture (re-unwrapped, new layout); the truck's 2048 px atlas is kept
    at 2048 although the stain maps are 128 px."""
    src = read_source(asset(relative))
    data = bake(asset(relative), device, size=128)[3]
    assert_valid(data)
    dst = parse(data)
    checked = 0
    for m, (mesh_src, mesh_dst) in enumerate(zip(src.doc["meshes"], dst.doc["meshes"])):
        for prim_src, prim_dst in zip(mesh_src["primitives"], mesh_dst["primitives"]):
            info_src = src.doc["materials"][prim_src["material"]]["pbrMetallicRoughness"].get("baseColorTexture")
            if info_src is None:
                continue
            info_dst = dst.doc["materials"][prim_dst["material"]]["pbrMetallicRoughness"]["baseColorTexture"]
            before = texel_density(src, prim_src, "TEXCOORD_0", texture_image(src, info_src).shape[1::-1])
            after = texel_density(dst, prim_dst, f"TEXCOORD_{info_dst.get('texCoord', 0)}",
                                  texture_image(dst, info_dst).shape[1::-1])
            assert after >= 0.95 * before, (m, after / before)
            checked += 1
    assert checked


def test_a_clean_albedo_on_the_files_uvs_is_the_source_texture_texel_for_texel(device):
    """Not blurrier: the truck body keeps its UVs; with no stains its 2048 px albedo equals the
    source texture on every texel the body covers (padding aside)."""
    from stainbake.asset.materials import _sample

    model, sets, _, _ = bake(asset("cesium-milk-truck/CesiumMilkTruck.glb"), device, size=64, volume=clean_volume)
    albedo = np.asarray(sets[0].images["albedo"], dtype=int)
    source = np.asarray(model.parts[0].base_color.convert("RGB"), dtype=int)
    assert albedo.shape == source.shape == (2048, 2048, 3)
    _, covered = _sample(model, [0], 2048, 1, device, "base")
    assert covered.mean() > 0.3
    assert np.abs(albedo - source).max(axis=2)[covered].max() <= 1


def test_a_capped_albedo_is_reported(device):
    model = unwrap_model(load_model(asset("cesium-milk-truck/CesiumMilkTruck.glb")), albedo_max_px=1024)
    assert any("capped at 1024 px" in w and "Cesium_Milk_Truck" in w for w in model.warnings)
    settings = BakeSettings(texture_size=64, supersample=1, albedo_max_size=1024)
    maps = bake_maps(model, gradient_volume(model), settings, LookSettings(), device)
    sets, _ = output_sets(model, maps, LookSettings(), settings, device)
    assert max(s.images["albedo"].size[0] for s in sets) == 1024


# --- materials --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def duck_with_maps(tmp_path_factory):
    """The Duck with a normal, occlusion and emissive map, roughness 0.4 and metallic 0.25."""
    src = read_source(asset("duck/Duck.glb"))
    doc = copy.deepcopy(src.doc)
    normal = np.zeros((32, 32, 3), np.uint8) + np.array([128, 128, 255], np.uint8)
    normal[::4] = (160, 128, 230)
    buf = io.BytesIO()
    Image.fromarray(normal, "RGB").save(buf, format="PNG")
    png = buf.getvalue()
    binary = src.buffers[0] + bytes(-len(src.buffers[0]) % 4)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(png)})
    binary += png
    doc["images"].append({"bufferView": len(doc["bufferViews"]) - 1, "mimeType": "image/png", "name": "duck_normal"})
    doc["textures"].append({"sampler": 0, "source": 1})
    material = doc["materials"][0]
    material["normalTexture"] = {"index": 1, "scale": 0.8}
    material["occlusionTexture"] = {"index": 0, "strength": 0.5}
    material["emissiveTexture"] = {"index": 0}
    material["emissiveFactor"] = [0.1, 0.1, 0.1]
    material["extras"] = {"artist": "kept"}
    material["pbrMetallicRoughness"].update(roughnessFactor=0.4, metallicFactor=0.25)
    path = tmp_path_factory.mktemp("duck") / "duck_maps.glb"
    write_glb(path, GltfSource(doc=doc, buffers=[binary]))
    return path, png, np.asarray(Image.open(io.BytesIO(src.image_bytes(0))))


def test_source_normal_occlusion_and_emissive_maps_survive(duck_with_maps, device):
    path, normal_png, base = duck_with_maps
    data = bake(path, device, size=64)[3]
    assert_valid(data)
    dst = parse(data)
    material = dst.doc["materials"][0]
    assert material["name"] == "blinn3-fx" and material["extras"] == {"artist": "kept"}
    assert material["normalTexture"]["scale"] == 0.8 and material["occlusionTexture"]["strength"] == 0.5
    assert material["emissiveFactor"] == [0.1, 0.1, 0.1]
    assert dst.image_bytes(dst.doc["textures"][material["normalTexture"]["index"]]["source"]) == normal_png
    for slot in ("occlusionTexture", "emissiveTexture"):
        assert np.array_equal(texture_image(dst, material[slot]), base), slot
    # those maps read TEXCOORD_0, which is still the file's UVs at every corner
    prim_dst = dst.doc["meshes"][0]["primitives"][0]
    src = read_source(path)
    prim_src = src.doc["meshes"][0]["primitives"][0]
    for slot in ("normalTexture", "occlusionTexture", "emissiveTexture"):
        assert material[slot].get("texCoord", 0) == 0
    uv_src = accessor(src, prim_src["attributes"]["TEXCOORD_0"])[triangles(src, prim_src, 2399)]
    count = dst.doc["accessors"][prim_dst["attributes"]["POSITION"]]["count"]
    uv_dst = accessor(dst, prim_dst["attributes"]["TEXCOORD_0"])[triangles(dst, prim_dst, count)]
    assert np.allclose(uv_src, uv_dst, atol=1e-6)
    assert "TANGENT" not in prim_dst["attributes"] or "TANGENT" in prim_src["attributes"]


def test_clean_areas_keep_the_source_roughness_and_metallic(duck_with_maps, device):
    path = duck_with_maps[0]
    look = LookSettings(roughness_clean=0.7)
    model, sets, _, data = bake(path, device, size=64, volume=clean_volume, look=look)
    mr = np.asarray(sets[0].images["metallic_roughness"])
    assert np.all(mr[..., 1] == round(0.4 * 255)), np.unique(mr[..., 1])
    assert np.all(mr[..., 2] == round(0.25 * 255)), np.unique(mr[..., 2])
    pbr = parse(data).doc["materials"][0]["pbrMetallicRoughness"]
    assert pbr["roughnessFactor"] == 1.0 and pbr["metallicFactor"] == 1.0     # the map carries it


def test_truck_clean_roughness_is_the_gltf_default_one(device):
    """The truck says nothing about roughness: glTF's default is 1.0, not roughness_clean."""
    _, sets, _, _ = bake(asset("cesium-milk-truck/CesiumMilkTruck.glb"), device, size=64, volume=clean_volume)
    for s in sets:
        assert np.all(read_data_map(s.images["roughness"]) == 1.0), s.name
        assert np.all(np.asarray(s.images["metallic_roughness"])[..., 1] == 255), s.name


def test_dirt_moves_roughness_relative_to_the_source(duck_with_maps, device):
    look = LookSettings(roughness_clean=0.7, roughness_dirty=0.9, roughness_wet=0.35)
    _, sets, _, _ = bake(duck_with_maps[0], device, size=64, look=look)
    rough, dirt, wet = (read_data_map(sets[0].images[name]) for name in ("roughness", "dirt", "wetness"))
    expected = np.clip(0.4 + 0.2 * dirt, 0, 1)
    expected = expected + (0.35 - expected) * wet
    assert np.abs(rough - expected).max() < 3 / 255


# --- UDIM -------------------------------------------------------------------------------------

def udim_obj(path, textured=False):
    """Two boxes, one mesh, UVs on tiles 1001 and 1002 (each box's six faces in its own tile);
    ``textured``: map_Kd ``tiles.1001.png`` with a red tile 1001 and a blue tile 1002."""
    lines, uv_index = [], 0
    if textured:
        Image.new("RGB", (32, 32), (200, 30, 30)).save(path.with_name("tiles.1001.png"))
        Image.new("RGB", (32, 32), (30, 30, 200)).save(path.with_name("tiles.1002.png"))
        path.with_name("tiles.mtl").write_text("newmtl tiles\nKd 1 1 1\nmap_Kd tiles.1001.png\n")
        lines += ["mtllib tiles.mtl", "usemtl tiles"]
    for k in range(2):
        base = 8 * k
        lines += [f"v {x + 2 * k} {y} {z}" for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    faces = ((1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6), (1, 5, 6), (1, 6, 2),
             (3, 4, 8), (3, 8, 7), (1, 3, 7), (1, 7, 5), (2, 6, 8), (2, 8, 4))
    for k in range(2):
        for f, (a, b, c) in enumerate(faces):
            cell = f // 2
            u0, v0 = k + 0.05 + 0.3 * (cell % 3), 0.1 + 0.45 * (cell // 3)
            tri = ((u0, v0), (u0 + 0.25, v0), (u0 + 0.25, v0 + 0.35)) if f % 2 == 0 else \
                ((u0, v0), (u0 + 0.25, v0 + 0.35), (u0, v0 + 0.35))
            for u, v in tri:
                lines.append(f"vt {u:.4f} {v:.4f}")
            lines.append(f"f {8 * k + a}/{uv_index + 1} {8 * k + b}/{uv_index + 2} {8 * k + c}/{uv_index + 3}")
            uv_index += 3
    path.write_text("o boxes\n" + "\n".join(lines) + "\n")
    return path


def test_udim_layouts_bake_one_texture_per_tile(tmp_path, device):
    from stainbake.effects import default_effects
    from stainbake.stages import export

    path = udim_obj(tmp_path / "tiles.obj")
    model, sets, part_set, data = bake(path, device, size=64)
    assert sorted(p.udim for p in model.parts) == [1001, 1002]
    assert sorted(s.tile for s in sets) == [1001, 1002]
    assert_valid(data)
    doc = parse(data).doc
    assert len(doc["nodes"]) == 1 and doc["nodes"][0]["name"] == "boxes"
    prims = doc["meshes"][0]["primitives"]
    assert len(prims) == 2
    offsets = sorted(tuple(doc["materials"][p["material"]]["pbrMetallicRoughness"]["baseColorTexture"]
                           ["extensions"]["KHR_texture_transform"]["offset"]) for p in prims)
    assert offsets == [(-1.0, 0.0), (-0.0, 0.0)] or offsets == [(-1.0, 0.0), (0.0, 0.0)]
    assert sorted(doc["materials"][p["material"]]["name"] for p in prims) == ["stainbake.1001", "stainbake.1002"]
    assert "KHR_texture_transform" in doc["extensionsUsed"]
    assert "KHR_texture_transform" not in doc.get("extensionsRequired", [])
    scene = SimpleNamespace(look=LookSettings(), effects=default_effects("insoluble_dirt", "soluble_dirt"))
    job = SimpleNamespace(scene=scene, preset=SimpleNamespace(bake=BakeSettings(texture_size=64, supersample=1)),
                          device=device)
    maps = bake_maps(model, gradient_volume(model), job.preset.bake, LookSettings(), device)
    files = export.STAGE.run(job, {"unwrap": model, "resample": maps}, lambda *a: None)
    assert {"_albedo.1001.png", "_albedo.1002.png", "_dirt.1001.png", "_dirt.1002.png"} <= set(files)


def test_udim_tile_textures_each_colour_their_tile(tmp_path, device):
    """map_Kd tiles.1001.png with tiles.1002.png beside it: each tile is baked from its own
    texture (a single repeated texture would make both tiles red)."""
    path = udim_obj(tmp_path / "tiles.obj", textured=True)
    model, sets, _, data = bake(path, device, size=64, volume=clean_volume)
    assert_valid(data)
    colours = {}
    for s in sets:
        rgb = np.asarray(s.images["albedo"], dtype=float).reshape(-1, 3)
        colours[s.tile] = np.median(rgb, axis=0)
    assert colours[1001][0] > 150 > colours[1001][2] and colours[1002][2] > 150 > colours[1002][0], colours
    assert all(p.base_color.size == (32, 32) for p in model.parts)


def test_a_glb_written_by_us_bakes_again(truck, tmp_path, device):
    """The output is a valid input: baking it again keeps its scene."""
    path = tmp_path / "again.glb"
    path.write_bytes(truck[3])
    data = bake(path, device, size=64)[3]
    assert_valid(data)
    assert parse(data).doc["nodes"] == parse(truck[3]).doc["nodes"]


@pytest.mark.parametrize("relative", ["kenney-building-small-c/building-small-c.glb",
                                      "trimesh-3story-building-noindices/no_indices_3storybuilding.glb",
                                      "kenney-pavement-fountain/pavement-fountain.glb"])
def test_shared_gltf_assets_stay_valid(relative, device):
    data = bake(asset(relative), device, size=64)[3]
    assert_valid(data)
    src, doc = read_source(asset(relative)).doc, parse(data).doc
    assert doc["nodes"] == src["nodes"]
    assert [m.get("name") for m in doc["materials"]] == [m.get("name") for m in src.get("materials", [])] or not src.get("materials")


def test_building_sample_is_valid_with_no_warnings(device):
    report = assert_valid(bake(SAMPLES / "building.obj", device)[3])
    assert report["issues"]["numWarnings"] == 0, report["issues"]["messages"]


def test_atlas_layout_is_valid(device):
    model, sets, part_set, data = bake(asset("cesium-milk-truck/CesiumMilkTruck.glb"), device, size=128, atlas=True)
    assert_valid(data)
    assert len(sets) == 1 and set(part_set) == {0}
    doc = parse(data).doc
    assert [m["name"] for m in doc["materials"]] == ["truck", "glass", "window_trim", "wheels"]


def test_the_validator_reports_a_broken_file(truck):
    """The helper sees real errors: an accessor claiming more elements than its buffer holds."""
    data = bytearray(truck[3])
    length = int.from_bytes(data[12:16], "little")
    doc = json.loads(data[20:20 + length])
    doc["accessors"][0]["count"] = 10 ** 7
    text = json.dumps(doc).encode()
    text += b" " * ((4 - len(text) % 4) % 4)
    rest = data[20 + length:]
    out = bytearray(data[:12]) + len(text).to_bytes(4, "little") + data[16:20] + text + rest
    out[8:12] = len(out).to_bytes(4, "little")
    report = validate(bytes(out))
    assert report["issues"]["numErrors"] > 0


@pytest.mark.slow
def test_full_resolution_bunny_end_to_end(device):
    """69k faces with holes: split xatlas unwrap (~5 s on two cores), bake, valid glb."""
    model, sets, _, data = bake(asset("stanford-bunny/stanford-bunny.obj"), device, size=512)
    assert len(model.parts[0].faces) == 69451
    assert_valid(data)


def test_obj_normal_and_emissive_maps_survive(tmp_path, device):
    """An OBJ material's map_Bump (a normal map, as Blender reads it) and map_Ke come back as
    the glTF material's normalTexture and emissiveTexture, on the file's UVs (TEXCOORD_0)."""
    rng = np.random.default_rng(3)
    normal = (rng.integers(100, 156, (16, 16, 3)) | np.array([0, 0, 255])).astype(np.uint8)
    glow = rng.integers(0, 255, (8, 8, 3)).astype(np.uint8)
    Image.fromarray(normal, "RGB").save(tmp_path / "n.png")
    Image.fromarray(glow, "RGB").save(tmp_path / "glow.png")
    Image.new("RGB", (16, 16), (180, 90, 60)).save(tmp_path / "d.png")
    (tmp_path / "m.mtl").write_text("newmtl plate\nKd 1 1 1\nmap_Kd d.png\nmap_Bump -bm 1.0 n.png\nmap_Ke glow.png\n")
    lines = ["mtllib m.mtl", "o plate", "usemtl plate"]
    lines += [f"v {x} {y} {z}" for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    lines += [f"vt {u} {v}" for u in (0.1, 0.9) for v in (0.1, 0.9)]
    faces = ((1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6), (1, 5, 6), (1, 6, 2),
             (3, 4, 8), (3, 8, 7), (1, 3, 7), (1, 7, 5), (2, 6, 8), (2, 8, 4))
    lines += [f"f {a}/1 {b}/2 {c}/4" for a, b, c in faces]          # mirrored UVs: re-unwrapped
    (tmp_path / "plate.obj").write_text("\n".join(lines) + "\n")
    data = bake(tmp_path / "plate.obj", device, size=64)[3]
    assert_valid(data)
    dst = parse(data)
    material = dst.doc["materials"][0]
    assert material["name"] == "plate"
    assert np.array_equal(texture_image(dst, material["normalTexture"]), normal)
    assert np.array_equal(texture_image(dst, material["emissiveTexture"]), glow)
    assert material["pbrMetallicRoughness"]["baseColorTexture"]["texCoord"] == 1
    prim = dst.doc["meshes"][0]["primitives"][0]
    uv0 = accessor(dst, prim["attributes"]["TEXCOORD_0"])
    assert set(np.round(uv0.reshape(-1), 4)) <= {0.1, 0.9}, "TEXCOORD_0 is the file's UVs"


def test_a_gltf_primitive_on_a_udim_tile_keeps_its_tile(tmp_path, device):
    """Blender writes UDIM as one primitive per tile whose texture has a KHR_texture_transform
    offset: the truck body moved to tile 1002 (u + 1, offset -1) bakes on its own UVs as tile
    1002, at the source's size, and its baked maps carry the same offset."""
    src = read_source(asset("cesium-milk-truck/CesiumMilkTruck.glb"))
    doc = copy.deepcopy(src.doc)
    body = doc["meshes"][0]["primitives"][0]
    uv = accessor(src, body["attributes"]["TEXCOORD_0"]).astype(np.float32)
    uv[:, 0] += 1.0
    binary = src.buffers[0] + bytes(-len(src.buffers[0]) % 4)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": uv.nbytes})
    binary += uv.tobytes()
    doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5126,
                             "count": len(uv), "type": "VEC2"})
    body["attributes"]["TEXCOORD_0"] = len(doc["accessors"]) - 1
    doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["extensions"] = {
        "KHR_texture_transform": {"offset": [-1.0, 0.0]}}
    doc["extensionsUsed"] = ["KHR_texture_transform"]
    path = tmp_path / "truck_udim.glb"
    write_glb(path, GltfSource(doc=doc, buffers=[binary]))
    model, sets, part_set, data = bake(path, device, size=64, volume=clean_volume)
    assert_valid(data)
    body_part = next(i for i, p in enumerate(model.parts) if p.source[1:] == (0, 0))
    assert model.parts[body_part].udim == 1002
    assert sets[part_set[body_part]].images["albedo"].size == (2048, 2048)
    out = parse(data).doc
    info = out["materials"][out["meshes"][0]["primitives"][0]["material"]]["pbrMetallicRoughness"]["baseColorTexture"]
    assert info["extensions"]["KHR_texture_transform"]["offset"] == [-1.0, 0.0] and info.get("texCoord", 0) == 0
    assert out["materials"][0]["name"] == "truck", "a primitive on one tile keeps its material's name"


def test_a_cut_out_material_keeps_its_alpha(tmp_path, device):
    """The truck body as an alphaMode MASK material with holes in its texture's alpha: the
    baked albedo carries the same alpha, texel for texel on its own UVs; mode and cutoff kept."""
    from stainbake.asset.materials import _sample

    src = read_source(asset("cesium-milk-truck/CesiumMilkTruck.glb"))
    doc = copy.deepcopy(src.doc)
    rgba = np.asarray(Image.open(io.BytesIO(src.image_bytes(0))).convert("RGBA")).copy()
    rgba[::16, :, 3] = 0                                            # transparent stripes
    buf = io.BytesIO()
    Image.fromarray(rgba, "RGBA").save(buf, format="PNG")
    binary = src.buffers[0] + bytes(-len(src.buffers[0]) % 4)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(buf.getvalue())})
    binary += buf.getvalue()
    doc["images"][0]["bufferView"] = len(doc["bufferViews"]) - 1
    doc["materials"][0].update(alphaMode="MASK", alphaCutoff=0.3)
    path = tmp_path / "truck_mask.glb"
    write_glb(path, GltfSource(doc=doc, buffers=[binary]))
    model, sets, _, data = bake(path, device, size=64, volume=clean_volume)
    assert_valid(data)
    albedo = sets[0].images["albedo"]
    assert albedo.mode == "RGBA" and sets[3].images["albedo"].mode == "RGB"     # the wheels stay opaque
    _, covered = _sample(model, [0], 2048, 1, device, "base")
    assert np.array_equal(np.asarray(albedo)[..., 3][covered], rgba[..., 3][covered])
    material = parse(data).doc["materials"][0]
    assert material["alphaMode"] == "MASK" and material["alphaCutoff"] == 0.3
    assert material["pbrMetallicRoughness"]["baseColorFactor"][3] == 1.0


def _leaf_card(folder, mtl: str, rgba_kd: bool = False):
    """An OBJ card (one quad, UVs over the whole image) with a 64 px orange texture whose
    alpha is a disc of radius 24 px, the material's statements ``mtl`` (map_Kd leaf.png, and
    map_d leaf_alpha.png, a greyscale disc, where ``mtl`` names it); ``rgba_kd``: the disc is
    also the map_Kd's own alpha."""
    yy, xx = np.mgrid[:64, :64]
    disc = np.where((xx - 31.5) ** 2 + (yy - 31.5) ** 2 < 24 ** 2, 255, 0).astype(np.uint8)
    rgba = np.dstack([np.full_like(disc, 200), np.full_like(disc, 120), np.full_like(disc, 40),
                      disc if rgba_kd else np.full_like(disc, 255)])
    Image.fromarray(rgba, "RGBA").save(folder / "leaf.png")
    Image.fromarray(disc, "L").save(folder / "leaf_alpha.png")
    (folder / "leaf.mtl").write_text("newmtl leaf\nKd 1 1 1\nmap_Kd leaf.png\n" + mtl)
    (folder / "leaf.obj").write_text(
        "mtllib leaf.mtl\no card\nv -0.5 0 0\nv 0.5 0 0\nv 0.5 1 0\nv -0.5 1 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\nusemtl leaf\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n")
    return folder / "leaf.obj", disc


def _albedo_alpha_at(model, sets, device, size):
    """The baked albedo's alpha on the card's covered texels, and the texels' UVs' image rows
    and columns in the 64 px source (the card's UVs map the whole image)."""
    from stainbake.asset.materials import _sample

    albedo = sets[0].images["albedo"]
    _, covered = _sample(model, [0], albedo.size[0], 1, device, "base")
    rows, cols = np.nonzero(covered)
    return albedo, np.asarray(albedo)[..., 3][covered] if albedo.mode == "RGBA" else None, \
        (rows * 64) // albedo.size[1], (cols * 64) // albedo.size[0]


def test_an_obj_cut_out_comes_back_with_its_alpha(tmp_path, device):
    """A leaf card's MTL names a cut-out alpha (map_d, a disc): the GLB's material is alphaMode
    MASK and the baked albedo carries the disc (inside opaque, outside transparent; expected
    exactly 255 and 0 away from its edge).  Control: the same card without map_d comes back
    opaque (RGB albedo, no alphaMode), as before this was read."""
    path, disc = _leaf_card(tmp_path, "map_d leaf_alpha.png\n")
    model, sets, _, data = bake(path, device, size=64, volume=clean_volume)
    assert_valid(data)
    assert model.parts[0].alpha_mode == "MASK"
    albedo, alpha, r, c = _albedo_alpha_at(model, sets, device, 64)
    assert albedo.mode == "RGBA"
    radius = np.hypot(c - 31.5, 63 - r - 31.5)          # image rows count down, v up
    assert np.all(alpha[radius < 21] == 255) and np.all(alpha[radius > 27] == 0)
    assert (radius < 21).sum() > 500 and (radius > 27).sum() > 500
    material = parse(data).doc["materials"][0]
    assert material["alphaMode"] == "MASK" and material["name"] == "leaf"
    assert material["doubleSided"] is True             # the card shows from behind, as in Blender

    (tmp_path / "opaque").mkdir()
    control, _ = _leaf_card(tmp_path / "opaque", "")
    model, sets, _, data = bake(control, device, size=64, volume=clean_volume)
    assert model.parts[0].alpha_mode == "OPAQUE" and sets[0].images["albedo"].mode == "RGB"
    assert "alphaMode" not in parse(data).doc["materials"][0]


@pytest.mark.parametrize("mtl, expected", [("d 0.5\n", 0.5), ("Tr 0.25\n", 0.75)])
def test_an_obj_dissolve_is_blended(tmp_path, device, mtl, expected):
    """``d`` (or ``Tr`` = 1 - d) below 1: the material is alphaMode BLEND and every covered
    texel's alpha is d (to the 8-bit step)."""
    path, _ = _leaf_card(tmp_path, mtl)
    model, sets, _, data = bake(path, device, size=64, volume=clean_volume)
    assert_valid(data)
    assert model.parts[0].alpha_mode == "BLEND"
    _, alpha, _, _ = _albedo_alpha_at(model, sets, device, 64)
    assert np.abs(alpha / 255.0 - expected).max() <= 1 / 255 + 1e-6
    assert parse(data).doc["materials"][0]["alphaMode"] == "BLEND"


def test_an_obj_map_kd_alpha_is_unused_without_map_d(tmp_path, device):
    """A map_Kd with its own alpha but an MTL that states no transparency stays opaque (the MTL's
    meaning, and Blender's reading); with map_d naming the same RGBA file, the image's own alpha
    is the cut-out (exporters write it so)."""
    path, _ = _leaf_card(tmp_path, "", rgba_kd=True)
    model = load_model(path)
    assert model.parts[0].alpha_mode == "OPAQUE"
    (tmp_path / "leaf.mtl").write_text("newmtl leaf\nKd 1 1 1\nmap_Kd leaf.png\nmap_d leaf.png\n")
    model = load_model(path)
    assert model.parts[0].alpha_mode == "MASK"
    alpha = np.asarray(model.parts[0].base_color)[..., 3]
    assert alpha[32, 32] == 255 and alpha[0, 0] == 0


def test_an_obj_map_d_that_cannot_be_read_is_a_note(tmp_path):
    """A map_d naming a missing file: a note naming it, and the card is baked opaque."""
    path, _ = _leaf_card(tmp_path, "map_d missing_alpha.png\n")
    model = load_model(path)
    assert model.parts[0].alpha_mode == "OPAQUE"
    assert any("missing_alpha.png" in w for w in model.warnings), model.warnings


def _box_with_second_uv_set(path, tex_coord: int | None):
    """BoxTextured with its UVs moved to TEXCOORD_1 and TEXCOORD_0 replaced by half of them (a
    different layout), the base colour reading set ``tex_coord`` (None: no texCoord, i.e. 0)."""
    src = read_source(asset("box-textured/BoxTextured.glb"))
    doc = copy.deepcopy(src.doc)
    prim = doc["meshes"][0]["primitives"][0]
    uv = accessor(src, prim["attributes"]["TEXCOORD_0"]).astype(np.float32)
    binary = src.buffers[0] + bytes(-len(src.buffers[0]) % 4)
    half = (0.5 * uv).astype(np.float32)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": half.nbytes})
    binary += half.tobytes()
    doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5126,
                             "count": len(half), "type": "VEC2"})
    prim["attributes"]["TEXCOORD_1"] = prim["attributes"]["TEXCOORD_0"]
    prim["attributes"]["TEXCOORD_0"] = len(doc["accessors"]) - 1
    info = doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]
    if tex_coord is not None:
        info["texCoord"] = tex_coord
    write_glb(path, GltfSource(doc=doc, buffers=[binary]))
    return uv


def test_a_gltf_base_colour_on_a_second_uv_set_is_looked_up_through_it(tmp_path, device):
    """A base colour texture with ``texCoord: 1`` is read through TEXCOORD_1 (expected: the
    lookup UVs are that set exactly, v flipped to our convention), and the GLB stays valid.
    Control: without texCoord the same file's base colour is read through TEXCOORD_0, the
    other layout.  A texCoord naming a set the primitive lacks is a note, and TEXCOORD_0 is used."""
    uv = _box_with_second_uv_set(tmp_path / "box1.glb", 1)
    part = load_model(tmp_path / "box1.glb").parts[0]
    expected = np.c_[uv[:, 0], 1.0 - uv[:, 1]]
    assert part.base_uv is not None and np.allclose(part.base_uv, expected)
    assert not np.allclose(part.uv, expected)                  # the bake layout is TEXCOORD_0's
    _, _, _, data = bake(tmp_path / "box1.glb", device, size=64, volume=clean_volume)
    assert_valid(data)

    _box_with_second_uv_set(tmp_path / "box0.glb", None)
    assert load_model(tmp_path / "box0.glb").parts[0].base_uv is None
    _box_with_second_uv_set(tmp_path / "box2.glb", 2)
    model = load_model(tmp_path / "box2.glb")
    assert model.parts[0].base_uv is None
    assert any("TEXCOORD_2" in w and "missing" in w for w in model.warnings), model.warnings


def _metallic_roughness_at(model, sets, device):
    """The baked metallic-roughness map's roughness (G) and metallic (B) on the card's covered
    texels, in [0, 1]."""
    from stainbake.asset.materials import _sample

    image = sets[0].images["metallic_roughness"]
    _, covered = _sample(model, [0], image.size[0], 1, device, "base")
    rgb = np.asarray(image.convert("RGB"))[covered] / 255.0
    return rgb[:, 1], rgb[:, 2]


def test_an_obj_pbr_roughness_and_metallic_come_back(tmp_path, device):
    """An MTL's ``Pr 0.3`` and ``Pm 1`` (Blender's PBR statements) are the baked metallic-roughness
    map's values on a clean bake (expected 0.3 and 1 to the 8-bit step); ``map_Pr`` (a left-to-right
    ramp 0 -> 1) replaces Pr: the roughness follows the ramp.  Control: without them the roughness
    is the look's roughness_clean and the metal 0, as before."""
    look = LookSettings()
    path, _ = _leaf_card(tmp_path, "Pr 0.3\nPm 1.0\n")
    model, sets, _, data = bake(path, device, size=64, volume=clean_volume)
    assert_valid(data)
    rough, metal = _metallic_roughness_at(model, sets, device)
    assert np.abs(rough - 0.3).max() <= 1 / 255 + 1e-6 and np.all(metal == 1.0)

    ramp = np.tile(np.linspace(0, 255, 64).astype(np.uint8), (64, 1))
    Image.fromarray(ramp, "L").save(tmp_path / "rough.png")
    (tmp_path / "leaf.mtl").write_text("newmtl leaf\nKd 1 1 1\nmap_Kd leaf.png\nPr 0.3\nmap_Pr rough.png\n")
    model, sets, _, _ = bake(path, device, size=64, volume=clean_volume)
    from stainbake.asset.materials import _sample
    image = sets[0].images["metallic_roughness"]
    _, covered = _sample(model, [0], image.size[0], 1, device, "base")
    rows, cols = np.nonzero(covered)
    g = np.asarray(image.convert("RGB"))[..., 1][covered] / 255.0
    expected = (cols + 0.5) / image.size[0]                       # the card's u runs over the ramp
    assert np.abs(g - expected).max() < 0.04, np.abs(g - expected).max()
    assert np.all(np.asarray(image.convert("RGB"))[..., 2][covered] == 0)     # no Pm: not metal

    (tmp_path / "leaf.mtl").write_text("newmtl leaf\nKd 1 1 1\nmap_Kd leaf.png\n")
    model, sets, _, _ = bake(path, device, size=64, volume=clean_volume)
    assert model.parts[0].roughness_factor is None
    rough, metal = _metallic_roughness_at(model, sets, device)
    assert np.abs(rough - look.roughness_clean).max() <= 1 / 255 + 1e-6 and np.all(metal == 0.0)
