"""Area-true stains: a uniform deposit (kg/m^2) reads back uniform at the surface, through the
stain volume and its trilinear read-back, on any mesh (no rings where the surface cuts the
lattice).  With the rain off the exposure leaves exactly such a deposit on each normal."""

import numpy as np
import pytest
import trimesh

from conftest import asset
from stainbake.effects import parse_effects, enabled
from stainbake.exposure import surface_area
from stainbake.grid import GridSpec, trilinear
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
    distance = np.where(area > 0, 0.0, 1.0)
    effects = enabled(parse_effects({"insoluble_dirt": {}}, "effects"))
    volume = build_stain_volume(fields, spec, distance, blur_cells=0.8, effects=effects)
    points, _ = trimesh.sample.sample_surface(mesh, 20000, seed=3)
    values = trilinear(volume.channels["insoluble"], spec, points)
    cv = values.std() / values.mean()
    assert values.mean() == pytest.approx(1 - np.exp(-0.004 / 0.01), rel=0.01)
    assert cv < 0.01, cv
