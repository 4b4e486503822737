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
