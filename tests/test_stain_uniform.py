"""Area-true stains: a uniform deposit (kg/m^2) reads back uniform at the surface, through the
stain volume and the texels' area-weighted read (the resample kernel's), on any mesh (no rings
where the surface cuts the lattice).  With the rain off the exposure leaves exactly such a
deposit on each normal.  Two-sided: the top and the underside of a slab thinner than a cell
keep their own stains."""

import numpy as np
import pytest
import trimesh

from conftest import asset
from stainbake.effects import parse_effects, enabled
from stainbake.exposure import surface_area
from stainbake.bake.maps import read_surface
from stainbake.grid import GridSpec
from stainbake.stain import build_stain_volume


def _meshes():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    plane = trimesh.creation.box(extents=(0.8, 0.8, 0.02))
    plane.apply_transform(trimesh.transformations.rotation_matrix(0.5, (1.0, 0.4, 0.0)))
    return {"sphere": sphere, "tilted_plane": plane}


def _bunny():
    mesh = trimesh.load(asset("stanford-bunny/stanford-bunny.obj"), force="mesh")
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.apply_scale(0.9 / mesh.extents.max())
    return mesh


@pytest.mark.parametrize("name", ["sphere", "tilted_plane", "bunny"])
def test_uniform_deposit_reads_back_uniform(name):
    mesh = _bunny() if name == "bunny" else _meshes()[name]
    spec = GridSpec.around(np.full(3, -0.5), np.full(3, 0.5), 64, pad=0.0)
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    area, _ = surface_area(vertices, faces, spec)
    fields = {"insoluble": (0.004 * area).astype(np.float32), "area": area.astype(np.float32)}
    # the surface mask: cells that hold surface (distance 0), others far
    distance = np.where(area.sum(axis=0) > 0, 0.0, 1.0)
    effects = enabled(parse_effects({"insoluble_dirt": {}}, "effects"))
    volume = build_stain_volume(fields, spec, distance, blur_cells=0.8, effects=effects)
    points, face = trimesh.sample.sample_surface(mesh, 20000, seed=3)
    values = read_surface(volume, points, mesh.face_normals[face])["insoluble"]
    cv = values.std() / values.mean()
    assert values.mean() == pytest.approx(1 - np.exp(-0.004 / 0.01), rel=0.01)
    assert cv < 0.01, cv


def test_thin_slab_keeps_its_two_faces_apart():
    """A deposit on the top of a slab 0.4 cells thick reads back on the top and not on the
    underside (expected: underside < 2 % of the top), although both faces lie in the same cells;
    without the sides (one-sided volume) the underside reads ~ half the top's."""
    slab = trimesh.creation.box(extents=(0.6, 0.6, 0.006))
    spec = GridSpec.around(np.full(3, -0.5), np.full(3, 0.5), 64, pad=0.0)       # 15.9 mm cells
    reference = np.zeros(tuple(spec.shape) + (3,), np.float32)
    reference[..., 2] = 1.0                                                    # the wall normal: up
    vertices, faces = np.asarray(slab.vertices), np.asarray(slab.faces)
    area, _ = surface_area(vertices, faces, spec, reference)
    assert area[1].sum() > 0.3 and area[0].sum() > 0.3                       # both faces, both sides
    top = (0.004 * area * (np.arange(2) == 0)[:, None, None, None]).astype(np.float32)   # deposit: side 0
    fields = {"insoluble": top, "area": area.astype(np.float32)}
    distance = np.where(area.sum(axis=0) > 0, 0.0, 1.0)
    effects = enabled(parse_effects({"insoluble_dirt": {}}, "effects"))
    points = np.c_[np.random.default_rng(1).uniform(-0.25, 0.25, (2000, 2)), np.zeros(2000)]
    up, down = np.tile([0.0, 0.0, 1.0], (2000, 1)), np.tile([0.0, 0.0, -1.0], (2000, 1))
    volume = build_stain_volume(fields, spec, distance, 0.8, effects, reference=reference)
    on_top = read_surface(volume, points + [0, 0, 0.003], up)["insoluble"]
    below = read_surface(volume, points - [0, 0, 0.003], down)["insoluble"]
    assert on_top.mean() == pytest.approx(1 - np.exp(-0.4), rel=0.02)
    assert below.mean() < 0.02 * on_top.mean(), (below.mean(), on_top.mean())
    one_sided = build_stain_volume({k: v.sum(axis=0) for k, v in fields.items()}, spec, distance, 0.8, effects)
    mixed = read_surface(one_sided, points - [0, 0, 0.003], down)["insoluble"]
    assert mixed.mean() > 0.3 * on_top.mean()


def test_a_cell_the_surface_barely_touches_does_not_pull_the_read():
    """Two layers of cells around a surface: the one holding its surface (area 1e-4 m^2 a cell,
    value 0.8) and one it only grazes (1e-8 m^2, value 0).  A point 30 % of the way toward the
    grazed layer reads 0.8 within 0.1 % (area-weighted); the plain trilinear read (no areas) gives
    0.56 there: the rings of a read that ignores how much surface a cell holds."""
    from stainbake.stain import StainVolume

    spec = GridSpec((0.0, 0.0, 0.0), 0.01, (4, 4, 4))
    dirt = np.zeros((2, 4, 4, 4), np.float32)
    area = np.zeros((2, 4, 4, 4), np.float32)
    dirt[0, :, :, 1], area[0, :, :, 1] = 0.8, 1e-4
    dirt[0, :, :, 2], area[0, :, :, 2] = 0.0, 1e-8
    point = np.array([[0.015, 0.015, 0.013]])
    up = np.array([[0.0, 0.0, 1.0]])
    weighted = read_surface(StainVolume(spec, {"dirt": dirt}, area=area), point, up)["dirt"]
    plain = read_surface(StainVolume(spec, {"dirt": dirt}), point, up)["dirt"]
    assert weighted[0] == pytest.approx(0.8, rel=1e-3)
    assert plain[0] == pytest.approx(0.56, rel=1e-3)
