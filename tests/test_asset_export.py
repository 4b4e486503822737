"""build_glb: valid glTF (Khronos validator, 0 errors), parts/names/transforms kept, textures,
UVs and normals present, model coordinates (not the sim frame)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import trimesh

from conftest import SAMPLES, asset, gradient_volume
from gltf_validator import errors, validate
from stainbake.asset.export import build_glb
from stainbake.asset.load import load_model
from stainbake.asset.unwrap import unwrap_model
from stainbake.bake import BakeSettings, LookSettings, bake_maps


def bake(path, device, size=128, atlas=False, **load):
    settings = BakeSettings(texture_size=size, supersample=1, atlas=atlas)
    model = unwrap_model(load_model(path, **load), texture_size=size, padding_px=settings.padding_texels, atlas=atlas)
    maps = bake_maps(model, gradient_volume(model), settings, LookSettings(), device)
    return model, maps, build_glb(model, maps)


def gltf_json(data: bytes) -> dict:
    length = int.from_bytes(data[12:16], "little")
    return json.loads(data[20:20 + length])


@pytest.fixture(scope="module")
def building(device):
    return bake(SAMPLES / "building.obj", device)


@pytest.fixture(scope="module")
def truck(device):
    return bake(asset("cesium-milk-truck/CesiumMilkTruck.glb"), device)


def test_building_glb_passes_the_khronos_validator(building):
    report = validate(building[2])
    assert report["issues"]["numErrors"] == 0, errors(report)
    assert report["issues"]["numWarnings"] == 0, report["issues"]["messages"]


@pytest.mark.parametrize("atlas", [False, True])
def test_multi_part_glb_passes_the_validator(truck, atlas, device):
    data = truck[2] if not atlas else bake(asset("cesium-milk-truck/CesiumMilkTruck.glb"), device, size=256, atlas=True)[2]
    report = validate(data)
    assert report["issues"]["numErrors"] == 0, errors(report)
    doc = gltf_json(data)
    assert len(doc["materials"]) == (1 if atlas else 5)
    assert len(doc["nodes"]) >= 5 and len(doc["meshes"]) == 5


def test_glb_loads_back_with_texture_uvs_normals_in_model_coordinates(building):
    model, maps, data = building
    scene = trimesh.load(io.BytesIO(data), file_type="glb", force="scene", process=False)
    (mesh,) = scene.geometry.values()
    part = model.parts[0]
    assert np.allclose(mesh.vertices, part.vertices, atol=1e-6)           # model units, not sim metres
    assert np.array_equal(mesh.faces, part.faces)
    assert np.allclose(mesh.visual.uv, part.uv, atol=1e-6)
    assert np.allclose(mesh.vertex_normals, part.normals, atol=1e-3)
    material = mesh.visual.material
    albedo = maps.for_part(0)["albedo"]
    assert np.array_equal(np.asarray(material.baseColorTexture.convert("RGB")), np.asarray(albedo))
    mr = np.asarray(material.metallicRoughnessTexture.convert("RGB"))
    assert np.array_equal(mr[..., 1], np.asarray(maps.for_part(0)["roughness"]))
    doc = gltf_json(data)
    pbr = doc["materials"][0]["pbrMetallicRoughness"]
    assert pbr["metallicFactor"] == 0 and "metallicRoughnessTexture" in pbr and "baseColorTexture" in pbr
    attributes = doc["meshes"][0]["primitives"][0]["attributes"]
    assert {"POSITION", "NORMAL", "TEXCOORD_0"} <= set(attributes)
    assert all("bufferView" in image for image in doc["images"]), "textures are embedded"


def test_parts_names_and_node_transforms_are_kept(truck):
    model, _, data = truck
    scene = trimesh.load(io.BytesIO(data), file_type="glb", force="scene", process=False)
    exported = {}
    for node in scene.graph.nodes_geometry:
        transform, geometry = scene.graph[node]
        exported[node] = (transform, scene.geometry[geometry])
    assert set(exported) == {p.name for p in model.parts}
    for part in model.parts:
        transform, mesh = exported[part.name]
        assert np.allclose(transform, part.transform, atol=1e-6), part.name
        assert len(mesh.faces) == len(part.faces)
        assert mesh.visual.material.baseColorTexture is not None
    source = trimesh.load(asset("cesium-milk-truck/CesiumMilkTruck.glb"), force="scene")
    assert np.allclose(scene.bounds, source.bounds, atol=1e-5)


def test_textured_duck_round_trip_is_valid(device):
    model, maps, data = bake(asset("duck/Duck.glb"), device, size=128)
    report = validate(data)
    assert report["issues"]["numErrors"] == 0, errors(report)
    images = [r["image"] for r in report["info"]["resources"] if r["pointer"].startswith("/images/")]
    assert len(images) == 2 and all(i["width"] == 128 and i["format"] == "rgb" for i in images)


def test_the_validator_reports_a_broken_file(building):
    """The helper sees real errors: an accessor claiming more vertices than its buffer holds."""
    data = bytearray(building[2])
    doc = gltf_json(bytes(data))
    doc["accessors"][0]["count"] += 1000
    text = json.dumps(doc).encode()
    text += b" " * ((4 - len(text) % 4) % 4)
    old_length = int.from_bytes(data[12:16], "little")
    rest = data[20 + old_length:]
    out = bytearray(data[:12]) + len(text).to_bytes(4, "little") + data[16:20] + text + rest
    out[8:12] = len(out).to_bytes(4, "little")
    report = validate(bytes(out))
    assert report["issues"]["numErrors"] > 0


@pytest.mark.slow
def test_full_resolution_bunny_end_to_end(device):
    """69k faces with holes: split xatlas unwrap (~5 s on two cores), bake, valid glb."""
    model, maps, data = bake(asset("stanford-bunny/stanford-bunny.obj"), device, size=512)
    assert len(model.parts[0].faces) == 69451
    assert maps.coverage[0].mean() > 0.3
    report = validate(data)
    assert report["issues"]["numErrors"] == 0, errors(report)
