"""unwrap_model: xatlas layouts keep the geometry, UVs are bake-ready, good file UVs are kept,
normals are sharp at creases and smooth across seams."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from conftest import SAMPLES, asset
from stainbake.asset.load import load_model
from stainbake.asset.unwrap import corner_normals, split_by_normals, unwrap_model, uv_layout_problem


def triangles_world(part) -> list:
    """The part's world triangles as a sorted list of sorted corner tuples (layout-independent)."""
    tris = np.round(part.world_vertices()[part.faces], 6)
    return sorted(tuple(sorted(map(tuple, tri))) for tri in tris)


@pytest.fixture(scope="module")
def building():
    return load_model(SAMPLES / "building.obj")


@pytest.fixture(scope="module")
def building_unwrapped(building):
    calls = []
    model = unwrap_model(building, progress=lambda f, m: calls.append((f, m)), texture_size=512, padding_px=4)
    return model, calls


def test_unwrap_keeps_the_surface_and_makes_bake_ready_uvs(building, building_unwrapped):
    model, calls = building_unwrapped
    before, after = building.parts[0], model.parts[0]
    assert building.parts[0].uv is None, "the input model is not modified"
    assert len(after.faces) == len(before.faces)
    assert triangles_world(after) == triangles_world(before)
    assert after.uv.shape == (len(after.vertices), 2) and after.uv.dtype == np.float32
    assert after.uv.min() >= 0.0 and after.uv.max() <= 1.0
    assert uv_layout_problem(after.uv, after.faces) is None
    assert len(after.vertices) > len(before.vertices)          # split along seams
    assert calls[0][0] == 0.0 and calls[-1][0] == 1.0
    assert all(a[0] <= b[0] for a, b in zip(calls, calls[1:]))


def test_chart_padding_keeps_charts_apart(building_unwrapped):
    """Rasterised at the packing resolution, charts dilated by 1 texel do not touch others."""
    from PIL import Image, ImageDraw
    from scipy import ndimage

    part = building_unwrapped[0].parts[0]
    size = 512
    adjacency = trimesh.graph.face_adjacency(part.faces)       # edges shared in the split mesh = chart interior
    labels = trimesh.graph.connected_component_labels(adjacency, node_count=len(part.faces))
    image = Image.new("I", (size, size), 0)
    draw = ImageDraw.Draw(image)
    for face, label in zip(part.faces, labels):
        corners = [(float(u * size), float((1 - v) * size)) for u, v in part.uv[face]]
        draw.polygon(corners, fill=int(label) + 1)
    chart = np.asarray(image)
    assert chart.max() > 10, "the building unwraps into many charts"
    highest = ndimage.maximum_filter(chart, size=3)
    lowest = ndimage.minimum_filter(np.where(chart > 0, chart, np.iinfo(np.int32).max), size=3)
    touching = (chart > 0) & ((highest != chart) | (lowest != chart))
    assert not touching.any(), "two charts closer than one texel"


def test_crease_normals_are_sharp_on_the_box_and_smooth_on_the_pillar():
    box = unwrap_model(load_model(SAMPLES / "box_on_plinth.obj"), texture_size=256).parts[0]
    face_n = trimesh.Trimesh(box.vertices, box.faces, process=False).face_normals
    corner_dots = np.einsum("fij,fj->fi", box.normals[box.faces], face_n)
    assert np.allclose(corner_dots, 1.0, atol=1e-9)          # every corner takes its own face's normal

    pillar = unwrap_model(load_model(SAMPLES / "pillar.obj"), texture_size=256).parts[0]
    points = pillar.vertices
    shaft = (points[:, 1] > 0.5) & (points[:, 1] < 2.1)        # y-up; the shaft is a cylinder r = 0.3
    radial = points[shaft] * [1, 0, 1]
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    dots = np.einsum("ij,ij->i", pillar.normals[shaft], radial)
    assert dots.min() > 0.99, "seams on a smooth surface must not show in the normals"


def test_corner_normals_reference_on_a_tetrahedron():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    face_n = trimesh.Trimesh(vertices, faces, process=False).face_normals
    # every edge is a crease of 90 or 125 degrees: each corner takes its face's normal
    sharp = corner_normals(vertices, faces)
    assert np.allclose(sharp, face_n[:, None, :])
    keep, new_faces, normals = split_by_normals(faces, sharp)
    assert len(keep) == 12 and np.allclose(normals[new_faces], face_n[:, None, :])
    # no crease: the area-weighted mean of the faces around each vertex
    smooth = corner_normals(vertices, faces, crease_deg=180.0)
    weighted = np.zeros((4, 3))
    tri = vertices[faces]
    np.add.at(weighted, faces.reshape(-1), np.repeat(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), 3, axis=0))
    weighted /= np.linalg.norm(weighted, axis=1, keepdims=True)
    assert np.allclose(smooth, weighted[faces])
    keep, new_faces, normals = split_by_normals(faces, smooth)
    assert len(keep) == 4


def test_usable_file_uvs_are_kept(tmp_path, building_unwrapped):
    part = building_unwrapped[0].parts[0]
    mesh = trimesh.Trimesh(part.vertices, part.faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=part.uv))
    mesh.export(tmp_path / "with_uv.obj")
    loaded = load_model(tmp_path / "with_uv.obj")
    assert loaded.parts[0].uv is not None
    kept = unwrap_model(loaded).parts[0]
    assert np.array_equal(kept.uv, loaded.parts[0].uv) and np.array_equal(kept.faces, loaded.parts[0].faces)
    redone = unwrap_model(loaded, mode="auto").parts[0]
    assert redone.base_uv is not None and len(redone.base_uv) == len(redone.vertices)


@pytest.mark.parametrize("relative, problem", [("duck/Duck.glb", "overlap"),
                                               ("box-textured/BoxTextured.glb", "outside"),
                                               ("kenney-building-small-c/building-small-c.glb", "collapsed")])
def test_unusable_file_uvs_are_replaced_and_the_texture_follows(relative, problem):
    model = load_model(asset(relative))
    part = model.parts[0]
    assert problem in uv_layout_problem(part.uv, part.faces)
    unwrapped = unwrap_model(model, texture_size=512)
    new = unwrapped.parts[0]
    assert uv_layout_problem(new.uv, new.faces) is None
    assert any(problem in w for w in unwrapped.warnings)
    # the base texture is still looked up through the file's UVs, carried by xatlas' vmapping:
    # every new corner's base_uv is the old UV of the vertex at the same position
    old = {tuple(np.round(p, 5)): set() for p in part.vertices}
    for p, uv in zip(part.vertices, part.uv):
        old[tuple(np.round(p, 5))].add(tuple(np.round(uv, 5)))
    for p, uv in zip(new.vertices[::7], new.base_uv[::7]):
        assert tuple(np.round(uv, 5)) in old[tuple(np.round(p, 5))]


def test_multi_part_and_atlas_layouts():
    truck = load_model(asset("cesium-milk-truck/CesiumMilkTruck.glb"))
    per_part = unwrap_model(truck, texture_size=512)
    for before, after in zip(truck.parts, per_part.parts):
        assert after.name == before.name and np.array_equal(after.transform, before.transform)
        assert uv_layout_problem(after.uv, after.faces) is None
    body = 0
    assert np.array_equal(per_part.parts[body].uv, truck.parts[body].uv), "the body's own UVs are usable"

    atlas = unwrap_model(truck, texture_size=1024, atlas=True)
    uv = np.concatenate([p.uv for p in atlas.parts])
    faces = np.concatenate([p.faces + sum(len(q.vertices) for q in atlas.parts[:i])
                            for i, p in enumerate(atlas.parts)])
    assert uv_layout_problem(uv, faces) is None, "parts share one atlas without overlapping"
    for before, after in zip(truck.parts, atlas.parts):
        assert (after.base_uv is not None) == (before.uv is not None)


def test_uv_layout_problem_accepts_a_clean_layout():
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert uv_layout_problem(uv, np.array([[0, 1, 2], [0, 2, 3]])) is None
    assert "overlap" in uv_layout_problem(uv, np.array([[0, 1, 2], [0, 2, 3], [0, 1, 2]]))


def test_kept_uvs_without_normals_get_crease_normals(tmp_path):
    """A box with usable UVs but no normals in the file: corners keep their UVs, creases stay sharp."""
    box = unwrap_model(load_model(SAMPLES / "box_on_plinth.obj"), texture_size=256).parts[0]
    mesh = trimesh.Trimesh(box.vertices, box.faces, process=False, visual=trimesh.visual.TextureVisuals(uv=box.uv))
    (tmp_path / "box.obj").write_text(trimesh.exchange.obj.export_obj(mesh, include_normals=False))
    loaded = load_model(tmp_path / "box.obj")
    assert loaded.parts[0].normals is None and loaded.parts[0].uv is not None
    part = unwrap_model(loaded).parts[0]
    assert not any("re-unwrapped" in w for w in unwrap_model(loaded).warnings)
    def corners(p):
        return sorted(map(tuple, np.round(p.uv[p.faces], 5).reshape(-1, 6)))

    assert corners(part) == corners(loaded.parts[0])
    face_n = trimesh.Trimesh(part.vertices, part.faces, process=False).face_normals
    assert np.allclose(np.einsum("fij,fj->fi", part.normals[part.faces], face_n), 1.0, atol=1e-9)
