"""The fast paths of unwrap and export (issue #11): large parts are charted in pieces, maps are
PNG-encoded once and the GLB embeds those same bytes."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from conftest import SAMPLES, asset, gradient_volume
from stainbake.asset import export as export_module
from stainbake.asset import unwrap as unwrap_module
from stainbake.asset.export import build_glb, encode_pngs
from stainbake.asset.load import load_model
from stainbake.asset.unwrap import cut_pieces, unwrap_model, uv_layout_problem
from stainbake.bake import BakeSettings, LookSettings, bake_maps


def glb_images(data: bytes) -> tuple[dict, list[bytes]]:
    """(JSON document, the bytes of each embedded image) of a GLB."""
    length = int.from_bytes(data[12:16], "little")
    doc = json.loads(data[20:20 + length])
    binary = data[28 + length:]
    images = []
    for image in doc["images"]:
        view = doc["bufferViews"][image["bufferView"]]
        start = view.get("byteOffset", 0)
        images.append(binary[start:start + view["byteLength"]])
    return doc, images


def test_cut_pieces_cover_every_face_once_and_keep_the_balls_whole():
    """Two balls and a thin rod between them: the cut keeps each ball whole."""
    left = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    right = left.copy()
    left.apply_translation((-2.0, 0, 0))
    right.apply_translation((2.0, 0, 0))
    rod = trimesh.creation.cylinder(radius=0.05, height=2.0, sections=8)
    rod.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    rod = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(rod.vertices, rod.faces, max_edge=0.2))
    mesh = trimesh.util.concatenate([left, rod, right])
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    pieces = cut_pieces(vertices, faces, max_faces=int(0.75 * len(faces)))   # one cut
    assert len(pieces) == 2
    assert np.array_equal(np.sort(np.concatenate(pieces)), np.arange(len(faces)))
    piece_of = np.empty(len(faces), dtype=int)
    for k, piece in enumerate(pieces):
        piece_of[piece] = k
    balls = len(left.faces)
    for ball in (piece_of[:balls], piece_of[-balls:]):
        assert (ball == ball[0]).all(), "a ball was cut in two"
    assert piece_of[0] != piece_of[-1]
    small = cut_pieces(vertices, faces, max_faces=500)
    assert max(len(p) for p in small) <= 500
    assert all(np.array_equal(a, b) for a, b in zip(small, cut_pieces(vertices, faces, max_faces=500)))


def test_a_large_part_unwraps_in_pieces_into_one_valid_layout(monkeypatch):
    model = load_model(SAMPLES / "building.obj")
    faces = len(model.parts[0].faces)
    monkeypatch.setattr(unwrap_module, "SPLIT_FACES", faces // 4)
    monkeypatch.setattr(unwrap_module, "FACES_PER_PIECE", faces // 3)
    pieces = cut_pieces(model.sim_vertices(model.parts[0]), model.parts[0].faces, faces // 3)
    assert len(pieces) >= 3
    first, second = (unwrap_model(model, texture_size=512, padding_px=4).parts[0] for _ in range(2))
    assert np.array_equal(first.uv, second.uv) and np.array_equal(first.faces, second.faces), "deterministic"
    before = np.round(model.parts[0].world_vertices()[model.parts[0].faces], 6)
    after = np.round(first.world_vertices()[first.faces], 6)
    assert np.array_equal(before, after), "every face kept, in order"
    assert first.uv.min() >= 0.0 and first.uv.max() <= 1.0
    assert uv_layout_problem(first.uv, first.faces) is None, "the pieces' charts do not overlap"


@pytest.fixture(scope="module")
def truck_maps(device):
    """The truck baked per part: five texture sets, four output sets (the wheels are instances)."""
    from stainbake.asset.materials import output_sets

    model = unwrap_model(load_model(asset("cesium-milk-truck/CesiumMilkTruck.glb")), texture_size=128)
    settings = BakeSettings(texture_size=128, supersample=1)
    maps = bake_maps(model, gradient_volume(model, 16), settings, LookSettings(), device)
    sets, part_set = output_sets(model, maps, LookSettings(), settings, device)
    return model, maps, sets, part_set


def test_the_glb_embeds_each_texture_sets_own_png_bytes(truck_maps):
    model, _, sets, part_set = truck_maps
    pngs = encode_pngs(sets)
    doc, images = glb_images(build_glb(model, sets, part_set, pngs))
    assert len(doc["materials"]) == len(sets) == 4
    for k, material in enumerate(doc["materials"]):
        pbr = material["pbrMetallicRoughness"]
        for key, name in (("baseColorTexture", "albedo"), ("metallicRoughnessTexture", "metallic_roughness")):
            data = images[doc["textures"][pbr[key]["index"]]["source"]]
            assert data == pngs[(k, name)], (k, name)
            assert np.array_equal(np.asarray(Image.open(io.BytesIO(data))), np.asarray(sets[k].images[name]))


def test_export_encodes_each_map_once_and_losslessly(truck_maps, monkeypatch, device):
    from types import SimpleNamespace

    from stainbake.effects import default_effects
    from stainbake.stages import export

    model, maps, sets, _ = truck_maps
    calls = []
    encode = export_module.encode_png
    monkeypatch.setattr(export_module, "encode_png", lambda image, name: calls.append(name) or encode(image, name))
    scene = SimpleNamespace(look=LookSettings(), effects=default_effects("insoluble_dirt", "soluble_dirt"))
    job = SimpleNamespace(scene=scene, device=device,
                          preset=SimpleNamespace(bake=BakeSettings(texture_size=128, supersample=1)))
    files = export.STAGE.run(job, {"unwrap": model, "resample": maps}, lambda *args: None)
    expected = sum(len(set(export.PNG_MAPS + export_module.GLB_MAPS) & set(s.images)) for s in sets)
    assert len(calls) == expected
    for s in sets:
        for name in export.PNG_MAPS:
            if name in s.images:
                png = Image.open(io.BytesIO(files[f"_{export._safe(s.name)}_{name}.png"]))
                assert np.array_equal(np.asarray(png), np.asarray(s.images[name])), (s.name, name)
