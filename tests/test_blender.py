"""Optional: the baked glb imported into real Blender has Base Color linked to the baked image.

Runs only where the `bpy` module is installed (``.venv/bin/pip install bpy==5.0.1``, ~0.8 GB,
Python 3.11); see the README, "Tests".
"""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import TINY, ledge_tower
from stainbake.cli import main

bpy = pytest.importorskip("bpy", reason="Blender's bpy module is not installed")


def test_blender_links_base_color_to_the_baked_texture(tmp_path):
    model = ledge_tower(tmp_path / "tower.obj")
    assert main([str(model), "-o", str(tmp_path / "out"), "--cache-dir", str(tmp_path / "cache"), *TINY]) == 0
    glb = tmp_path / "out" / "tower.glb"
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(glb))
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    assert meshes, "no mesh imported"
    material = meshes[0].active_material
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    links = bsdf.inputs["Base Color"].links
    assert links and links[0].from_node.type == "TEX_IMAGE"
    image = links[0].from_node.image
    assert tuple(image.size) == (128, 128)
    assert image.packed_file is not None or Path(image.filepath_raw).name, "image has no data"
    roughness = bsdf.inputs["Roughness"].links
    assert roughness, "roughness is driven by the metallic-roughness texture"
    assert len(meshes[0].data.uv_layers) >= 1


def _imported(path: Path) -> dict:
    """What Blender makes of a glTF: its objects (name, parent, type, mesh data), materials,
    actions, and per mesh object the images its materials' Base Color reads."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(path))
    objects = sorted((o.name, o.parent.name if o.parent else "", o.type,
                      o.data.name if o.type == "MESH" else "") for o in bpy.context.scene.objects)
    textured = {}
    for o in bpy.context.scene.objects:
        if o.type != "MESH":
            continue
        for slot in o.material_slots:
            bsdf = next((n for n in slot.material.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
            links = bsdf.inputs["Base Color"].links if bsdf else []
            textured[(o.name, slot.material.name)] = bool(links)
    return {"objects": objects, "materials": sorted(m.name for m in bpy.data.materials),
            "actions": len(bpy.data.actions), "textured": textured}


def test_blender_imports_the_same_node_tree_as_the_source(tmp_path):
    """The baked CesiumMilkTruck in Blender: the source's objects, parents, shared wheel mesh,
    material names and wheel animation; every material's Base Color now reads a texture."""
    from conftest import asset

    source = asset("cesium-milk-truck/CesiumMilkTruck.glb")
    assert main([str(source), "-o", str(tmp_path / "out"), "--cache-dir", str(tmp_path / "cache"), *TINY]) == 0
    before = _imported(source)
    after = _imported(tmp_path / "out" / "CesiumMilkTruck.glb")
    assert after["objects"] == before["objects"]
    assert after["materials"] == before["materials"]
    assert after["actions"] == before["actions"] >= 1
    assert set(after["textured"]) == set(before["textured"]) and all(after["textured"].values())
