"""Normals (issue 21): a few bad normals in a file are repaired, the rest kept, so a smooth scan
stays smooth through unwrap and export; the preview shades with the file's normals."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import asset
from stainbake.asset.export import build_glb
from stainbake.asset.gltf import GltfSource, accessor, triangles
from stainbake.asset.load import load_model, repair_normals
from stainbake.asset.materials import output_sets
from stainbake.asset.unwrap import unwrap_model
from stainbake.bake import BakeSettings, LookSettings, bake_maps


@pytest.fixture
def broken_suzanne(tmp_path):
    """suzanne.obj (smooth, one normal per vertex) with its first normal zeroed."""
    text = asset("suzanne/suzanne.obj").read_text()
    start = text.index("\nvn ") + 1
    end = text.index("\n", start)
    path = tmp_path / "suzanne_bad_normal.obj"
    path.write_text(text[:start] + "vn 0 0 0" + text[end:])
    return path


def test_repair_replaces_only_the_bad_normals():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=float)
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    normals = np.array([[0, 0, 2.0], [0, 0, 0], [np.nan, 0, 1], [0, 0.6, 0.8]])
    notes = []
    fixed = repair_normals(normals, vertices, faces, "quad", Path("q.obj"), notes)
    assert np.allclose(fixed, [[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0.6, 0.8]])
    assert len(notes) == 1 and "repaired 2" in notes[0]
    assert repair_normals(np.zeros((4, 3)), vertices, faces, "quad", Path("q.obj"), []) is None


def test_a_scan_with_one_degenerate_normal_keeps_smooth_shading(broken_suzanne, device):
    source = load_model(asset("suzanne/suzanne.obj"))
    model = load_model(broken_suzanne)
    part, good = model.parts[0], source.parts[0]
    assert part.normals is not None and len(part.vertices) == len(good.vertices)
    differs = ~np.all(np.isclose(part.normals, good.normals, atol=1e-6), axis=1)
    assert differs.sum() <= 1, "only the zeroed normal changed"
    assert any("repaired 1" in w for w in model.warnings)

    unwrapped = unwrap_model(model, texture_size=128)
    out = unwrapped.parts[0]
    # xatlas seams add vertices; crease normals (what a dropped set of normals gets) would add
    # far more, because the whole surface is then split at every 40-degree edge
    assert len(out.vertices) < 2.0 * len(part.vertices)
    dropped = dataclasses.replace(model, parts=[dataclasses.replace(part, normals=None)])
    assert len(out.vertices) < 0.8 * len(unwrap_model(dropped, texture_size=128).parts[0].vertices)

    settings = BakeSettings(texture_size=64, supersample=1)
    from conftest import gradient_volume

    maps = bake_maps(unwrapped, gradient_volume(unwrapped), settings, LookSettings(), device)
    sets, part_set = output_sets(unwrapped, maps, LookSettings(), settings, device)
    data = build_glb(unwrapped, sets, part_set)
    length = int.from_bytes(data[12:16], "little")
    src = GltfSource(doc=json.loads(data[20:20 + length]), buffers=[data[28 + length:]])
    prim = src.doc["meshes"][0]["primitives"][0]
    exported = accessor(src, prim["attributes"]["NORMAL"])
    positions = accessor(src, prim["attributes"]["POSITION"])
    # every exported vertex carries the file's normal of the vertex at its position
    from scipy.spatial import cKDTree

    distance, nearest = cKDTree(good.vertices).query(positions)
    assert distance.max() < 1e-5
    # suzanne has 2 positions with two vertices each: either of their normals is the file's
    agree = np.einsum("ij,ij->i", exported, good.normals[nearest]) > 0.999
    assert agree.mean() > 0.99, agree.mean()
    assert len(triangles(src, prim, len(positions))) == len(part.faces)


def test_preview_uses_the_files_normals(tmp_path):
    pytest.importorskip("pyvista")
    from stainbake.preview import _meshes

    path = asset("cesium-milk-truck/CesiumMilkTruck.glb")
    meshes = _meshes(path, "y")
    body = max(meshes, key=lambda m: m[0].n_points)[0]
    assert body.n_points == 1856, "no vertices split at UV seams"
    from stainbake.asset.gltf import read_source

    src = read_source(path)
    normals = accessor(src, src.doc["meshes"][0]["primitives"][0]["attributes"]["NORMAL"])
    assert np.allclose(np.asarray(body.point_data["Normals"]), normals, atol=1e-5)

    obj = load_model(asset("suzanne/suzanne.obj")).parts[0]
    (poly, _, _), = _meshes(asset("suzanne/suzanne.obj"), "y")
    assert np.allclose(np.linalg.norm(np.asarray(poly.point_data["Normals"]), axis=1), 1.0, atol=1e-5)
    assert poly.n_points == len(obj.vertices)
