"""Surface inputs painted from the model: per-material values, textures, facing up."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from stainbake.grid import GridSpec
from stainbake.mesh import Model, Part
from stainbake.sim.analytic import box, sdf_grid, union
from stainbake.stain import surface_distance
from stainbake.surface_maps import MapSource, paint, part_values


def two_boxes():
    """Two unit-ish boxes side by side (sim frame, z up): 'stone' at x < 0, 'metal_bar' at x > 0."""
    import trimesh

    parts = []
    for name, cx in (("stone", -0.3), ("metal_bar", 0.3)):
        m = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
        m.apply_translation((cx, 0, 0))
        uv = np.c_[(m.vertices[:, 0] + 0.5), (m.vertices[:, 2] + 0.5)].astype(np.float32)
        parts.append(Part(name=name, vertices=np.asarray(m.vertices), faces=np.asarray(m.faces),
                          uv=uv, material_name=name + "_mat"))
    model = Model(parts=parts, to_sim=np.eye(4), scale=1.0, up="z")
    shape = union(box((-0.5, -0.2, -0.2), (-0.1, 0.2, 0.2)), box((0.1, -0.2, -0.2), (0.5, 0.2, 0.2)))
    spec = GridSpec.around(np.array([-0.6, -0.3, -0.3]), np.array([0.6, 0.3, 0.3]), 49, 0.0)
    return model, spec, sdf_grid(shape, spec, far=0.1)


def test_part_values_first_match_wins():
    model, _, _ = two_boxes()
    src = MapSource(default=1.0, materials=(("*METAL*", 3.0), ("*", 0.5)))
    np.testing.assert_allclose(part_values(model, src), [0.5, 3.0])


def test_paint_materials_and_facing_up():
    model, spec, wall = two_boxes()
    d = surface_distance(wall, spec, "cpu")
    centres = spec.centres()
    near = np.abs(d) <= spec.voxel_size * np.sqrt(3)
    values = paint(model, MapSource(default=0.0, materials=(("metal*", 1.0),)), spec, d, "cpu")
    metal_side = near & (centres[..., 0] > 0.15)
    stone_side = near & (centres[..., 0] < -0.15)
    assert np.all(values[metal_side] == 1.0) and np.all(values[stone_side] == 0.0)
    assert np.all(values[~near] == 0.0)
    up = paint(model, MapSource(default=0.0, facing_up=1.0), spec, d, "cpu")
    top = near & (centres[..., 2] > 0.21) & (np.abs(centres[..., 0]) > 0.15) & (np.abs(centres[..., 0]) < 0.45) \
        & (np.abs(centres[..., 1]) < 0.15)
    bottom = near & (centres[..., 2] < -0.21) & (np.abs(centres[..., 1]) < 0.15) & (np.abs(centres[..., 0]) > 0.15) \
        & (np.abs(centres[..., 0]) < 0.45)
    assert top.any() and bottom.any()
    assert up[top].min() > 0.99 and up[bottom].max() < 1e-6


def test_paint_texture(tmp_path):
    model, spec, wall = two_boxes()
    img = np.zeros((64, 64), np.uint8)
    img[:, 32:] = 255                      # right half of the UV square (u > 0.5): white
    Image.fromarray(img).save(tmp_path / "mask.png")
    d = surface_distance(wall, spec, "cpu")
    values = paint(model, MapSource(default=0.0, texture="mask.png", texture_scale=2.0), spec, d, "cpu",
                   base_dir=tmp_path)
    centres = spec.centres()
    near = np.abs(d) <= spec.voxel_size * np.sqrt(3)
    # u = x + 0.5: white where x > 0 (the metal box), black where x < 0
    assert np.median(values[near & (centres[..., 0] > 0.2)]) == pytest.approx(2.0)
    assert np.median(values[near & (centres[..., 0] < -0.2)]) == pytest.approx(0.0)


def test_unreadable_texture_is_an_input_error(tmp_path):
    from stainbake.errors import InputError

    (tmp_path / "bad.png").write_bytes(b"not an image")
    model, spec, wall = two_boxes()
    d = surface_distance(wall, spec, "cpu")
    with pytest.raises(InputError, match="cannot be read"):
        paint(model, MapSource(texture="bad.png"), spec, d, "cpu", base_dir=tmp_path)


def test_vertex_colours_reach_the_k_w_map(tmp_path):
    """A PLY with vertex colours (black bottom half, white top half) paints kw_multiplier through
    the loader, the unwrap and the simulate stage's painter."""
    import trimesh

    from stainbake.asset.load import load_model
    from stainbake.asset.unwrap import unwrap_model

    mesh = trimesh.creation.icosphere(subdivisions=3)
    colors = np.where(mesh.vertices[:, 2:3] > 0, 255, 0).repeat(3, axis=1)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.c_[colors, np.full(len(colors), 255)])
    path = tmp_path / "ball.ply"
    mesh.export(path)
    model = unwrap_model(load_model(path, up="z"), mode="keep")
    assert model.parts[0].colors is not None
    spec = GridSpec.around(np.array([-0.6] * 3), np.array([0.6] * 3), 41, 0.0)
    wall = sdf_grid(lambda x: (np.linalg.norm(x, axis=1) - 0.5, x / np.linalg.norm(x, axis=1)[:, None]),
                    spec, far=0.1)
    d = surface_distance(wall, spec, "cpu")
    values = paint(model, MapSource(default=1.0, vertex_colors=True, texture_scale=3.0), spec, d, "cpu")
    near = np.abs(d) <= spec.voxel_size * np.sqrt(3)
    z = spec.centres()[..., 2]
    assert np.median(values[near & (z > 0.2)]) == pytest.approx(3.0, abs=0.05)
    assert np.median(values[near & (z < -0.2)]) == pytest.approx(0.0, abs=0.05)
