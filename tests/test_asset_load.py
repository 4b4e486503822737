"""load_model: every format, parts/transforms/textures kept, the sim frame, and one-line
InputErrors (never anything else) for every class of bad file."""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from conftest import SAMPLES, asset
from stainbake.asset.color import linear_to_srgb, srgb_to_linear
from stainbake.asset.load import DEFAULT_BASE_COLOR, SUPPORTED, load_model
from stainbake.errors import InputError

SAMPLE_NAMES = ("building", "pillar", "box_on_plinth")


def sample(name: str) -> Path:
    return SAMPLES / f"{name}.obj"


def sim_bounds(model):
    points = np.concatenate([model.sim_vertices(p) for p in model.parts])
    return points.min(axis=0), points.max(axis=0)


def assert_one_line(exc: InputError, *words: str) -> None:
    message = str(exc)
    assert "\n" not in message and 10 < len(message) < 300, message
    assert ";" in message, f"message should name the problem and the fix: {message}"
    for word in words:
        assert word.lower() in message.lower(), (word, message)


# --- sample meshes ------------------------------------------------------------------------------

@pytest.mark.parametrize("name", SAMPLE_NAMES)
def test_sample_meshes_are_small_watertight_and_y_up(name):
    path = sample(name)
    assert path.stat().st_size < 200 * 1024
    assert "y-up" in path.read_text().splitlines()[1]
    mesh = trimesh.load(path, process=False, force="mesh")
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    # y-up: the model stands on y = 0 and is taller than it is deep along z
    assert mesh.bounds[0, 1] == pytest.approx(0.0, abs=1e-6)


def test_committed_samples_match_the_generator(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(tmp_path)
    for name in SAMPLE_NAMES:
        assert (tmp_path / f"{name}.obj").read_bytes() == sample(name).read_bytes(), \
            f"{name}.obj is stale: run python sample_meshes/make_samples.py"


def test_building_has_overhangs_on_its_front():
    """The roof slab and the balcony overhang the wall: faces pointing down, above open air."""
    mesh = trimesh.load(sample("building"), process=False, force="mesh")
    down = mesh.face_normals[:, 1] < -0.99                     # y-up file
    heights = mesh.triangles_center[down, 1]
    assert np.any(np.isclose(heights, 7.0)) and np.any(np.isclose(heights, 4.6))   # roof, balcony


# --- formats and the simulation frame -----------------------------------------------------------

@pytest.mark.parametrize("ext", [".obj", ".ply", ".stl", ".glb", ".gltf"])
def test_every_format_round_trips(tmp_path, ext):
    reference = trimesh.load(sample("box_on_plinth"), process=False, force="mesh")
    path = tmp_path / f"piece{ext}"
    reference.export(path)
    model = load_model(path)
    assert len(model.parts) == 1
    part = model.parts[0]
    world = part.world_vertices()
    assert np.allclose(np.sort(np.unique(np.round(world, 6), axis=0), axis=0),
                       np.sort(np.unique(np.round(reference.vertices, 6), axis=0), axis=0), atol=1e-5)
    assert len(part.faces) == len(reference.faces)
    # STL stores every triangle's corners: the loader welds them back
    assert len(part.vertices) == len(reference.vertices)
    lo, hi = sim_bounds(model)
    assert (hi - lo).max() == pytest.approx(1.0)
    assert np.allclose(0.5 * (lo + hi), 0.0, atol=1e-9)


def test_sim_frame_y_up_becomes_z_and_scales_to_object_size():
    model = load_model(sample("building"), object_size=2.5)
    lo, hi = sim_bounds(model)
    extent = hi - lo
    # building: 7.2 wide (x), 7.3 high (model y), 5.6 deep incl. the balcony (model z)
    assert extent.max() == pytest.approx(2.5)
    assert extent[2] / extent[0] == pytest.approx(7.3 / 7.2, rel=1e-6)
    assert model.scale == pytest.approx(2.5 / 7.3)
    assert np.allclose(0.5 * (lo + hi), 0.0)
    # a proper rotation taking model +y (up) to sim +z
    rotation = model.to_sim[:3, :3] / model.scale
    assert np.allclose(rotation @ [0, 1, 0], [0, 0, 1]) and np.isclose(np.linalg.det(rotation), 1.0)


def test_up_z_keeps_the_axes(tmp_path):
    mesh = trimesh.creation.box(extents=(1.0, 2.0, 4.0))
    mesh.export(tmp_path / "tall.ply")
    model = load_model(tmp_path / "tall.ply", up="z")
    lo, hi = sim_bounds(model)
    assert np.allclose(hi - lo, [0.25, 0.5, 1.0])


def test_absurd_scales_are_normalised_with_a_warning(tmp_path):
    for factor in (1e-8, 1e8):
        mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
        mesh.apply_scale(factor)
        mesh.export(tmp_path / "box.stl")
        model = load_model(tmp_path / "box.stl")
        lo, hi = sim_bounds(model)
        assert (hi - lo).max() == pytest.approx(1.0)
        assert any("extent" in w for w in model.warnings)
    assert not any("extent" in w for w in load_model(sample("pillar")).warnings)


def test_open_meshes_are_accepted_with_a_warning():
    model = load_model(asset("teapot/teapot.obj"))
    assert any("open" in w for w in model.warnings)
    assert not load_model(sample("pillar")).warnings


def test_messy_scan_ply_and_unindexed_gltf():
    scan = load_model(asset("bunny-scan-res2-messy/bun_zipper_res2.ply"))
    assert len(scan.parts[0].faces) == 16301
    building = load_model(asset("trimesh-3story-building-noindices/no_indices_3storybuilding.glb"))
    assert len(building.parts) == 3
    from stainbake.asset.unwrap import unwrap_model

    for part in building.parts:          # the file's own (unindexed) vertices, one per corner
        assert len(part.vertices) == 3 * len(part.faces)
        assert np.array_equal(part.source_index, np.arange(len(part.vertices)))
    for part in unwrap_model(building).parts:   # xatlas charts the welded surface: corners share UVs
        assert len(np.unique(np.round(part.uv, 6), axis=0)) < 0.6 * len(part.vertices)


def test_cesium_milk_truck_keeps_parts_names_and_transforms():
    path = asset("cesium-milk-truck/CesiumMilkTruck.glb")
    model = load_model(path)
    names = [p.name for p in model.parts]
    assert len(names) == 5 and len(set(names)) == 5
    assert sum(n.startswith("Wheels") for n in names) == 2
    wheels = [p for p in model.parts if p.name.startswith("Wheels")]
    assert not np.allclose(wheels[0].transform, wheels[1].transform)   # two instances, two places
    assert np.array_equal(wheels[0].vertices, wheels[1].vertices)
    scene = trimesh.load(path, force="scene")
    world = np.concatenate([p.world_vertices() for p in model.parts])
    assert np.allclose(world.min(axis=0), scene.bounds[0], atol=1e-5)
    assert np.allclose(world.max(axis=0), scene.bounds[1], atol=1e-5)
    body = next(p for p in model.parts if p.name == "Cesium_Milk_Truck")
    assert body.base_color.size == (2048, 2048) and body.uv is not None and body.normals is not None
    glass = next(p for p in model.parts if p.material_name == "glass")
    assert glass.base_color is None and glass.base_color_factor[1] == pytest.approx(0.0405063)   # the file's factor, exact


@pytest.mark.parametrize("relative, size", [("duck/Duck.glb", (512, 512)),
                                            ("box-textured/BoxTextured.glb", (256, 256)),
                                            ("kenney-building-small-c/building-small-c.glb", (512, 512))])
def test_textures_are_kept(relative, size):
    model = load_model(asset(relative))
    part = model.parts[0]
    assert part.base_color is not None and part.base_color.size == size and part.base_color.mode == "RGBA"
    assert part.uv is not None and part.uv.shape == (len(part.vertices), 2)
    reference = next(iter(trimesh.load(asset(relative), force="scene").geometry.values()))
    assert np.allclose(np.asarray(part.base_color.convert("RGB")),
                       np.asarray(reference.visual.material.baseColorTexture.convert("RGB")))


def test_obj_with_base_texture_argument():
    model = load_model(asset("spot/spot_triangulated.obj"), base_texture=asset("spot/spot_texture.png"))
    part = model.parts[0]
    assert part.base_color.size == Image.open(asset("spot/spot_texture.png")).size
    assert part.base_color_factor == (1.0, 1.0, 1.0, 1.0)
    plain = load_model(asset("spot/spot_triangulated.obj")).parts[0]
    assert plain.base_color is None and plain.base_color_factor == DEFAULT_BASE_COLOR


def test_obj_mtl_map_kd_is_read(tmp_path):
    texture = np.zeros((8, 8, 3), dtype=np.uint8)
    texture[:, 4:] = (200, 30, 10)
    Image.fromarray(texture).save(tmp_path / "paint.png")
    (tmp_path / "quad.mtl").write_text("newmtl paint\nKd 1 1 1\nmap_Kd paint.png\n")
    (tmp_path / "quad.obj").write_text(
        "mtllib quad.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "usemtl paint\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    part = load_model(tmp_path / "quad.obj").parts[0]
    assert part.base_color is not None and part.base_color.size == (8, 8)
    assert np.asarray(part.base_color)[0, 7, :3].tolist() == [200, 30, 10]
    assert part.uv is not None and part.uv.max() == pytest.approx(1.0)


def test_uv_mode_auto_moves_the_file_uvs_to_base_uv():
    part = load_model(asset("duck/Duck.glb"), uv_mode="auto").parts[0]
    assert part.uv is None and part.base_uv is not None and part.base_color is not None


def test_srgb_linear_conversions():
    x = np.linspace(0, 1, 101)
    assert np.allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-12)
    assert srgb_to_linear(0.5) == pytest.approx(0.21404, abs=1e-5)
    assert linear_to_srgb(0.5) == pytest.approx(0.73536, abs=1e-5)
    assert srgb_to_linear(0.04) == pytest.approx(0.04 / 12.92)


# --- bad input: always a one-line InputError ----------------------------------------------------

def _write(path: Path, data: bytes | str) -> Path:
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


def _binary_stl(triangles: np.ndarray) -> bytes:
    out = io.BytesIO()
    out.write(b"\0" * 80 + struct.pack("<I", len(triangles)))
    for tri in triangles:
        out.write(struct.pack("<12fH", 0, 0, 0, *tri.reshape(-1), 0))
    return out.getvalue()


BAD_FILES = {
    "garbage.obj": (b"\x00\xff\x13 not an obj \x89\x01" * 50, "no triangles"),
    "garbage.ply": (b"ply\nformat binary_little_endian 1.0\nelement vertex 9999999\n" + b"\x01" * 30, "cannot read"),
    "garbage.stl": (b"solid x\n facet nonsense\n" + b"\xfe" * 40, ""),
    "garbage.glb": (b"glTF\x02\x00\x00\x00" + b"\xff" * 64, "cannot read"),
    "garbage.gltf": (b"{ this is not json", "cannot read"),
    "verts_only.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no triangles"),
    "out_of_range.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n", "out of range"),
    "negative_out_of_range.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -9\n", "out of range"),
    "nan.obj": ("v 0 0 0\nv nan 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n", "nan"),
    "inf.ply": ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\ninf 0 0\n0 1 0\n3 0 1 2\n",
                "nan or infinite"),
    "bad_index.ply": ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                      "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n",
                      ""),
    "points.ply": ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                   "end_header\n0 0 0\n1 0 0\n0 1 0\n", "point"),
    "single_point.obj": ("v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n", "zero extent"),
    "empty.glb": (b"", "empty"),
    "empty.obj": (b"", "empty"),
    "zero_faces.stl": (b"\0" * 80 + struct.pack("<I", 0), ""),
    "missing_buffer.gltf": ('{"asset":{"version":"2.0"},"buffers":[{"uri":"nowhere.bin","byteLength":36}],'
                            '"bufferViews":[{"buffer":0,"byteLength":36}],"accessors":[{"bufferView":0,'
                            '"componentType":5126,"count":3,"type":"VEC3"}],"meshes":[{"primitives":'
                            '[{"attributes":{"POSITION":0}}]}],"nodes":[{"mesh":0}],"scenes":[{"nodes":[0]}]}', ""),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_files_raise_one_line_input_errors(tmp_path, name):
    data, word = BAD_FILES[name]
    path = _write(tmp_path / name, data)
    with pytest.raises(InputError) as info:
        load_model(path)
    assert_one_line(info.value, name, word)


def _gltf(positions: np.ndarray, indices: np.ndarray) -> str:
    """A minimal glTF (JSON, data-URI buffer) with one indexed triangle primitive."""
    import base64
    import json

    pos = np.asarray(positions, dtype=np.float32).tobytes()
    idx = np.asarray(indices, dtype=np.uint32).tobytes()
    blob = base64.b64encode(pos + idx).decode()
    with np.errstate(invalid="ignore"):
        lo = np.nan_to_num(np.nanmin(positions, axis=0)).tolist()
        hi = np.nan_to_num(np.nanmax(positions, axis=0)).tolist()
    return json.dumps({
        "asset": {"version": "2.0"},
        "buffers": [{"uri": "data:application/octet-stream;base64," + blob, "byteLength": len(pos) + len(idx)}],
        "bufferViews": [{"buffer": 0, "byteLength": len(pos)},
                        {"buffer": 0, "byteOffset": len(pos), "byteLength": len(idx)}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": len(positions), "type": "VEC3",
                       "min": lo, "max": hi},
                      {"bufferView": 1, "componentType": 5125, "count": len(indices), "type": "SCALAR"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}], "scene": 0})


def test_gltf_index_and_nan_problems(tmp_path):
    tetra = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    good = [0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3]
    assert len(load_model(_write(tmp_path / "good.gltf", _gltf(tetra, good))).parts[0].faces) == 4
    with pytest.raises(InputError) as info:
        load_model(_write(tmp_path / "index.gltf", _gltf(tetra, good[:-1] + [9])))
    assert_one_line(info.value, "index.gltf")
    bad = tetra.copy()
    bad[1, 0] = np.nan
    with pytest.raises(InputError) as info:
        load_model(_write(tmp_path / "nan.gltf", _gltf(bad, good)))
    assert_one_line(info.value, "nan.gltf", "NaN")


def test_truncated_files_of_every_binary_format(tmp_path):
    sources = {".glb": asset("duck/Duck.glb").read_bytes(),
               ".stl": _binary_stl(np.random.default_rng(0).random((50, 3, 3))),
               ".ply": asset("bunny-scan-res2-messy/bun_zipper_res2.ply").read_bytes()}
    for ext, data in sources.items():
        for fraction in (0.5, 0.9):
            path = _write(tmp_path / f"cut{ext}", data[: int(len(data) * fraction)])
            with pytest.raises(InputError) as info:
                load_model(path)
            assert_one_line(info.value, path.name)


def test_a_flat_plane_is_accepted(tmp_path):
    """Zero extent along one axis is fine (only all axes, a single point, is rejected)."""
    _write(tmp_path / "plane.obj", "v 0 0 0\nv 1 0 0\nv 1 0 1\nv 0 0 1\nf 1 2 3\nf 1 3 4\n")
    model = load_model(tmp_path / "plane.obj")
    lo, hi = sim_bounds(model)
    assert (hi - lo).max() == pytest.approx(1.0) and (hi - lo).min() == 0.0


def test_path_problems(tmp_path):
    with pytest.raises(InputError) as info:
        load_model(tmp_path / "nowhere.obj")
    assert_one_line(info.value, "not found")
    with pytest.raises(InputError) as info:
        load_model(_write(tmp_path / "model.fbx", "whatever"))
    assert_one_line(info.value, "unsupported", *SUPPORTED)
    with pytest.raises(InputError) as info:
        load_model(tmp_path)
    assert_one_line(info.value, "folder")
    with pytest.raises(InputError) as info:
        load_model(sample("pillar"), up="x")
    assert_one_line(info.value, "up")


def test_unreadable_and_missing_base_textures(tmp_path):
    obj = asset("spot/spot_triangulated.obj")
    with pytest.raises(InputError) as info:
        load_model(obj, base_texture=_write(tmp_path / "broken.png", b"\x89PNG\r\n\x1a\n" + b"\x00" * 40))
    assert_one_line(info.value, "broken.png")
    with pytest.raises(InputError) as info:
        load_model(obj, base_texture=tmp_path / "absent.jpg")
    assert_one_line(info.value, "not found")
    with pytest.raises(InputError) as info:   # no UVs to carry a texture
        load_model(sample("pillar"), base_texture=asset("spot/spot_texture.png"))
    assert_one_line(info.value, "no UVs")


def test_missing_or_broken_external_textures(tmp_path):
    import shutil

    shutil.copy(asset("kenney-building-small-c/building-small-c.glb"), tmp_path / "kenney.glb")
    with pytest.raises(InputError) as info:
        load_model(tmp_path / "kenney.glb")
    assert_one_line(info.value, "colormap.png", "missing")
    (tmp_path / "Textures").mkdir()
    _write(tmp_path / "Textures" / "colormap.png", b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(InputError) as info:
        load_model(tmp_path / "kenney.glb")
    assert_one_line(info.value, "colormap.png", "cannot be read")
    shutil.copy(asset("kenney-building-small-c/Textures/colormap.png"), tmp_path / "Textures" / "colormap.png")
    assert load_model(tmp_path / "kenney.glb").parts[0].base_color is not None

    obj = sample("box_on_plinth").read_text()
    _write(tmp_path / "lost.obj", "mtllib lost.mtl\n" + obj)
    assert any("lost.mtl" in w for w in load_model(tmp_path / "lost.obj").warnings)
    _write(tmp_path / "paint.mtl", "newmtl paint\nKd 1 1 1\nmap_Kd -bm 1 nothere.png\n")
    _write(tmp_path / "painted.obj", "mtllib paint.mtl\nusemtl paint\n" + obj)
    with pytest.raises(InputError) as info:
        load_model(tmp_path / "painted.obj")
    assert_one_line(info.value, "nothere.png")


def test_unreadable_embedded_texture(tmp_path):
    """A GLB whose embedded PNG is garbage (trimesh would drop it and bake grey): InputError."""
    data = bytearray(asset("box-textured/BoxTextured.glb").read_bytes())
    start = data.find(b"\x89PNG")
    data[start + 40:start + 400] = b"\x00" * 360
    with pytest.raises(InputError) as info:
        load_model(_write(tmp_path / "badtex.glb", bytes(data)))
    assert_one_line(info.value, "badtex.glb", "embedded texture 0")


def test_malformed_vertex_arrays(tmp_path):
    """Found by fuzzing: a damaged first line makes trimesh read (V, 1) vertices."""
    data = bytearray(asset("fandisk/fandisk.obj").read_bytes())
    data[4:684] = data[0:680]
    path = _write(tmp_path / "fandisk.obj", bytes(data))
    try:
        load_model(path)
    except InputError as exc:
        assert_one_line(exc, "fandisk.obj")


_FUZZ_SOURCES = {
    ".obj": lambda: sample("box_on_plinth").read_bytes(),
    ".stl": lambda: _binary_stl(np.random.default_rng(1).random((20, 3, 3))),
    ".ply": lambda: trimesh.creation.box().export(file_type="ply"),
    ".glb": lambda: trimesh.creation.box().export(file_type="glb"),
}


@pytest.mark.parametrize("ext", sorted(_FUZZ_SOURCES))
def test_corrupted_bytes_never_raise_anything_but_input_error(tmp_path_factory, ext):
    source = _FUZZ_SOURCES[ext]()
    folder = tmp_path_factory.mktemp("fuzz")

    @settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=6))
    def check(cut, flips):
        data = bytearray(source[: max(1, int(len(source) * cut))] if cut < 1.0 else source)
        for where, value in flips:
            data[min(int(where * len(data)), len(data) - 1)] = value
        path = folder / f"fuzz{ext}"
        path.write_bytes(bytes(data))
        try:
            load_model(path)
        except InputError as exc:
            assert "\n" not in str(exc)

    check()
