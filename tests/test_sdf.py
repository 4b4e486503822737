"""The SDF/normal field: analytic shapes, signs on open meshes, band vs far field, sparse storage,
sampling convention, cache key."""

from __future__ import annotations

import dataclasses
import numpy as np
import pytest
import trimesh
import warp as wp
from conftest import asset

from stainbake.errors import ConfigError, InputError
from stainbake.grid import GridSpec, trilinear
from stainbake.kernels.sample import sample_wall_points
from stainbake.params import build
from stainbake.sdf import (SdfGrid, VoxelizeSettings, brute_force_sdf, compute_sdf, sdf_cache_params)

def sample(grid: SdfGrid, points: np.ndarray, device: str = "cpu") -> np.ndarray:
    """sample_wall at points (P, 3) -> (P, 4) (d, n)."""
    pts = wp.array(np.asarray(points, np.float32), dtype=wp.vec3, device=device)
    out = wp.zeros(len(points), dtype=wp.vec4, device=device)
    wp.launch(sample_wall_points, dim=len(points), inputs=[grid.to_warp(device), pts, out], device=device)
    return out.numpy()


def box_sdf(points: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact signed distance to an axis-aligned box centred at 0 with half extents ``half``."""
    q = np.abs(points) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def sphere(radius: float = 0.4, subdivisions: int = 4) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)


@pytest.fixture(scope="module")
def sphere_grid():
    m = sphere()
    settings = VoxelizeSettings(resolution=48, band=3.0, pad=0.1)
    return m, settings, compute_sdf(m.vertices, m.faces, settings, "cpu")


def test_sphere_distance_and_normal_within_a_fraction_of_a_voxel(sphere_grid):
    m, settings, grid = sphere_grid
    c = grid.spec.centres()
    r = np.linalg.norm(c, axis=-1)
    exact = r - 0.4
    band = np.abs(exact) < grid.far - 0.02 * grid.spec.voxel_size
    h = grid.spec.voxel_size
    # facets of the icosphere sit up to ~3e-4 m inside the sphere: 0.05 voxel here
    assert np.abs(grid.sdf[band] - exact[band]).max() < 0.05 * h
    radial = c[band] / r[band, None]
    assert np.abs(grid.normal[band] - radial).max() < 0.05
    beyond = np.abs(exact) > grid.far + 0.05 * h
    assert np.all(grid.sdf[beyond] == np.float32(np.where(exact[beyond] > 0, grid.far, -grid.far)))
    assert not grid.normal[beyond].any()


def test_box_matches_the_analytic_distance():
    half = np.array([0.3, 0.2, 0.15])
    m = trimesh.creation.box(extents=2 * half)
    settings = VoxelizeSettings(resolution=40, band=4.0, pad=0.1)
    grid = compute_sdf(m.vertices, m.faces, settings, "cpu")
    exact = box_sdf(grid.spec.centres(), half)
    band = np.abs(exact) < grid.far - 1e-6
    assert band.sum() > 1000
    assert np.abs(grid.sdf[band] - exact[band]).max() < 1e-3 * grid.spec.voxel_size
    beyond = ~band & (np.abs(exact) > grid.far + 1e-6)
    assert np.all(np.sign(grid.sdf[beyond]) == np.sign(exact[beyond]))
    assert np.all(np.abs(grid.sdf[beyond]) == np.float32(grid.far))
    # outside, over a face (one coordinate beyond the box): the normal is that face's axis, exactly
    c = grid.spec.centres()
    over = np.abs(c) - half > 0.05 * grid.spec.voxel_size
    facing = band & (over.sum(axis=-1) == 1) & np.all((np.abs(c) - half < -1e-3) | over, axis=-1)
    axis = np.where(over, np.sign(c), 0.0)
    assert facing.sum() > 500 and np.abs(grid.normal[facing] - axis[facing]).max() < 1e-6


def test_plane_reads_the_voxel_centre_convention():
    """A box face is a plane z = top: sampled d must be z - top at any point (trilinear is exact
    for a linear field), which fails if voxel centres were off by half a voxel."""
    half = np.array([0.4, 0.4, 0.2])
    m = trimesh.creation.box(extents=2 * half)
    grid = compute_sdf(m.vertices, m.faces, VoxelizeSettings(resolution=33, band=4.0, pad=0.1), "cpu")
    h = grid.spec.voxel_size
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(-0.2, 0.2, (500, 2)), 0.2 + rng.uniform(-1.5 * h, 2.5 * h, 500)]
    out = sample(grid, pts)
    assert np.abs(out[:, 0] - (pts[:, 2] - 0.2)).max() < 1e-5
    assert np.allclose(out[:, 1:], [0.0, 0.0, 1.0], atol=1e-5)
    # outside the grid: far and no normal
    outside = sample(grid, np.array([[0.0, 0.0, 5.0]]))
    assert outside[0, 0] == pytest.approx(grid.far) and not outside[0, 1:].any()


def test_band_and_far_field_agree_with_brute_force(sphere_grid):
    m, settings, grid = sphere_grid
    spec, ref, ref_normal = brute_force_sdf(m.vertices, m.faces, settings, "cpu")
    assert spec == grid.spec
    clamped = np.clip(ref, -grid.far, grid.far)
    assert np.abs(grid.sdf - clamped).max() < 1e-6
    band = np.abs(ref) < grid.far
    assert np.abs(grid.normal[band] - ref_normal[band]).max() < 1e-6
    lengths = np.linalg.norm(grid.normal, axis=-1)
    assert np.allclose(lengths[band], 1.0, atol=1e-5) and np.all(lengths[~band] == 0.0)


def test_open_mesh_gets_the_right_sign_from_the_winding_number():
    m = sphere(0.4, 4)
    keep = m.triangles_center[:, 2] < 0.3           # cut a cap off: a hole of radius ~0.26 m
    open_mesh = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
    assert not open_mesh.is_watertight
    grid = compute_sdf(open_mesh.vertices, open_mesh.faces,
                       VoxelizeSettings(resolution=40, band=3.0, pad=0.1), "cpu")
    c = grid.spec.centres()
    r = np.linalg.norm(c, axis=-1)
    assert np.all(grid.sdf[(r < 0.33) & (c[..., 2] < 0.15)] < 0)   # inside, away from the hole
    assert np.all(grid.sdf[r > 0.47] > 0)
    # away from the hole, the band matches the closed sphere's distance
    lower = (np.abs(r - 0.4) < 0.5 * grid.far) & (c[..., 2] < 0.1)
    assert np.abs(grid.sdf[lower] - (r[lower] - 0.4)).max() < 0.05 * grid.spec.voxel_size


def test_self_intersecting_union_is_inside_where_either_part_is():
    a = trimesh.creation.box(extents=(0.6, 0.2, 0.2))
    b = trimesh.creation.box(extents=(0.2, 0.6, 0.2))      # overlaps a: the union is a cross
    v = np.vstack([a.vertices, b.vertices])
    f = np.vstack([a.faces, b.faces + len(a.vertices)])
    grid = compute_sdf(v, f, VoxelizeSettings(resolution=40, band=3.0, pad=0.1), "cpu")
    c = grid.spec.centres()
    exact = np.minimum(box_sdf(c, np.array([0.3, 0.1, 0.1])), box_sdf(c, np.array([0.1, 0.3, 0.1])))
    # inside the overlap the closest faces belong to the other box: pseudo-normals get it wrong
    deep = exact < -0.02
    assert deep.sum() > 50 and np.all(grid.sdf[deep] < 0)
    assert np.all(grid.sdf[exact > 0.02] > 0)


def test_inside_out_mesh_is_turned_outward():
    m = trimesh.creation.box(extents=(0.6, 0.4, 0.3))
    grid = compute_sdf(m.vertices, m.faces[:, ::-1], VoxelizeSettings(resolution=24), "cpu")
    exact = box_sdf(grid.spec.centres(), np.array([0.3, 0.2, 0.15]))
    band = np.abs(exact) < grid.far - 1e-6
    assert np.abs(grid.sdf[band] - exact[band]).max() < 1e-3 * grid.spec.voxel_size
    assert grid.normal[band][:, 2].max() > 0.99          # normals point outward (+z above the top)


def test_unsigned_sheet_is_a_slab_of_the_given_thickness():
    square = trimesh.Trimesh([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]],
                             [[0, 1, 2], [0, 2, 3]], process=False)
    settings = VoxelizeSettings(resolution=32, band=4.0, pad=0.2, sign="unsigned", sheet_thickness=2.0)
    grid = compute_sdf(square.vertices, square.faces, settings, "cpu")
    h = grid.spec.voxel_size
    c = grid.spec.centres()
    interior = (np.abs(c[..., 0]) < 0.4) & (np.abs(c[..., 1]) < 0.4) & (np.abs(c[..., 2]) < 3 * h)
    expected = np.abs(c[..., 2]) - h                   # thickness 2 voxels: d = |z| - 1 voxel
    assert np.abs(grid.sdf[interior] - expected[interior]).max() < 1e-5
    above = interior & (c[..., 2] > 0.5 * h)
    assert np.allclose(grid.normal[above], [0, 0, 1], atol=1e-5)
    below = interior & (c[..., 2] < -0.5 * h)
    assert np.allclose(grid.normal[below], [0, 0, -1], atol=1e-5)
    assert np.all(grid.sdf >= -h - 1e-6)               # never "inside" beyond the slab


def square(z: float, half: float = 0.3) -> trimesh.Trimesh:
    """A single-sided open square at height z (a sheet)."""
    return trimesh.Trimesh([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]],
                           [[0, 1, 2], [0, 2, 3]], process=False)


def test_split_sheets_tells_sheets_from_solids():
    from stainbake.sdf.build import split_sheets

    closed = sphere(0.3, 2)
    holed = trimesh.Trimesh(closed.vertices, closed.faces[closed.triangles_center[:, 2] < 0.25], process=False)
    bowl = trimesh.Trimesh(closed.vertices, closed.faces[closed.triangles_center[:, 2] < 0.0], process=False)
    plate = trimesh.creation.box(extents=(0.4, 0.4, 0.004))
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
    unwelded = trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3), np.arange(36).reshape(12, 3), process=False)
    cases = [(square(0.0), True), (closed, False), (holed, False), (bowl, True), (plate, True), (box, False),
             (unwelded, False)]
    for mesh, expected in cases:
        got = split_sheets(np.asarray(mesh.vertices, float), np.asarray(mesh.faces), 0.3, 0.01)
        assert np.all(got == expected), (mesh, expected)


def test_auto_makes_open_sheets_slabs_and_keeps_solids_signed():
    half = np.array([0.2, 0.2, 0.2])
    box = trimesh.creation.box(extents=2 * half)
    roof = square(0.35)                               # a single-sided sheet above the box
    v = np.vstack([box.vertices, roof.vertices])
    f = np.vstack([box.faces, roof.faces + len(box.vertices)])
    settings = VoxelizeSettings(resolution=40, band=3.0, pad=0.1, sheet_thickness=1.0)
    grid = compute_sdf(v, f, settings, "cpu")
    h = grid.spec.voxel_size
    c = grid.spec.centres()
    slab = np.abs(c[..., 2] - 0.35) - 0.5 * h
    exact = np.minimum(box_sdf(c, half), slab)
    near_roof = (np.abs(c[..., 0]) < 0.25) & (np.abs(c[..., 1]) < 0.25) & (np.abs(c[..., 2] - 0.35) < 2 * h)
    assert np.abs(grid.sdf[near_roof] - exact[near_roof]).max() < 1e-5
    above, below = near_roof & (c[..., 2] > 0.35 + 0.1 * h), near_roof & (c[..., 2] < 0.35 - 0.1 * h)
    assert np.allclose(grid.normal[above], [0, 0, 1], atol=1e-4)       # float32 closest points
    assert np.allclose(grid.normal[below], [0, 0, -1], atol=1e-4)
    band = (np.abs(box_sdf(c, half)) < grid.far - 1e-6) & (c[..., 2] < 0.2)
    assert np.abs(grid.sdf[band] - exact[band]).max() < 1e-3 * h
    # sampled along vertical lines through the roof, the slab is resolved (d < 0 inside it); with
    # plain winding numbers the sheet has no thickness and the samples stay >= 0
    rng = np.random.default_rng(4)
    xy = rng.uniform(-0.25, 0.25, (200, 2))
    z = 0.35 + np.linspace(-2 * h, 2 * h, 41)
    lines = np.c_[np.repeat(xy, len(z), axis=0), np.tile(z, len(xy))]
    auto_min = sample(grid, lines)[:, 0].reshape(len(xy), len(z)).min(axis=1)
    winding = compute_sdf(v, f, dataclasses.replace(settings, sign="winding"), "cpu")
    winding_min = sample(winding, lines)[:, 0].reshape(len(xy), len(z)).min(axis=1)
    assert np.all(auto_min < 0.0) and np.all(winding_min >= 0.0)


def test_sheet_deep_inside_a_solid_stays_inside():
    box = trimesh.creation.box(extents=(0.8, 0.8, 0.8))
    inner = square(0.0, 0.2)
    v = np.vstack([box.vertices, inner.vertices])
    f = np.vstack([box.faces, inner.faces + len(box.vertices)])
    grid = compute_sdf(v, f, VoxelizeSettings(resolution=32, band=3.0), "cpu")
    c = grid.spec.centres()
    exact = box_sdf(c, np.array([0.4, 0.4, 0.4]))
    deep = exact < -grid.far
    assert deep.sum() > 1000 and np.all(grid.sdf[deep] == np.float32(-grid.far))


def test_sparse_sampling_equals_dense_sampling(sphere_grid):
    _, _, grid = sphere_grid
    assert 0 < grid.brick_count < grid.table.size        # some bricks really are left out
    rng = np.random.default_rng(0)
    pts = rng.uniform(grid.spec.lower - 0.02, grid.spec.upper + 0.02, (4000, 3))
    out = sample(grid, pts)
    d_ref = trilinear(grid.sdf, grid.spec, pts, outside=grid.far)
    n_ref = trilinear(grid.normal, grid.spec, pts, outside=0.0)
    assert np.abs(out[:, 0] - d_ref).max() < 1e-6
    length = np.linalg.norm(n_ref, axis=1)
    keep = length >= 0.5 + 1e-4
    assert np.abs(out[keep, 1:] - n_ref[keep] / length[keep, None]).max() < 1e-5
    assert not out[length < 0.5 - 1e-4, 1:].any()


def test_dense_construction_and_cache_round_trip(sphere_grid):
    _, _, grid = sphere_grid
    again = SdfGrid(grid.spec, grid.sdf, grid.normal, grid.far)     # dense constructor (analytic fields)
    assert np.array_equal(again.table, grid.table)
    assert np.array_equal(again.brick_sdf, grid.brick_sdf)
    loaded = SdfGrid.from_arrays({k: np.array(v) for k, v in grid.to_arrays().items()})
    assert loaded.spec == grid.spec and loaded.far == grid.far
    assert np.array_equal(loaded.sdf, grid.sdf) and np.array_equal(loaded.normal, grid.normal)
    assert grid.nbytes < 0.8 * (grid.sdf.nbytes + grid.normal.nbytes)


def test_analytic_dense_field_with_odd_shape_samples_like_the_host():
    spec = GridSpec((-0.5, -0.4, -0.3), 0.05, (21, 13, 11))           # not multiples of the brick
    z = spec.centres()[..., 2]
    sdf = (z - 0.01).astype(np.float32)
    normal = np.zeros(spec.shape + (3,), np.float32)
    normal[..., 2] = 1.0
    grid = SdfGrid(spec=spec, sdf=sdf, normal=normal, far=1.0)
    pts = np.random.default_rng(2).uniform(spec.lower, spec.upper, (500, 3))
    out = sample(grid, pts)
    assert np.abs(out[:, 0] - (pts[:, 2] - 0.01)).max() < 1e-5
    assert np.allclose(out[:, 1:], [0, 0, 1], atol=1e-6)


ALTERNATIVES = {"resolution": 36, "band": 2.0, "pad": 0.15, "sign": "pseudonormal", "sheet_thickness": 3.0,
                "sheet_open_fraction": 0.9, "winding_accuracy": 1.0, "winding_threshold": 0.3}
#: settings that matter only for some sign modes: the modes that read them
NEEDS_SIGN = {"sheet_thickness": ("auto", "unsigned"), "sheet_open_fraction": ("auto",),
              "winding_accuracy": ("auto", "winding"), "winding_threshold": ("auto", "winding")}


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(VoxelizeSettings)])
def test_cache_key_covers_every_setting_that_changes_the_field(name):
    assert set(ALTERNATIVES) == {f.name for f in dataclasses.fields(VoxelizeSettings)}
    # a solid with a small hole (winding number near 0.5 there), an open bowl (open fraction 0.5:
    # a sheet for "auto" at 0.3, not at 0.9) and a closed plate thinner than a voxel: every setting
    # changes the field in each mode that reads it
    ball = sphere(0.4, 3)                     # open fraction < 0.3: solid for "auto"
    ball = trimesh.Trimesh(ball.vertices, ball.faces[ball.triangles_center[:, 2] < 0.25], process=False)
    bowl = sphere(0.12, 2)
    bowl = trimesh.Trimesh(bowl.vertices, bowl.faces[bowl.triangles_center[:, 2] < 0.0], process=False)
    bowl.apply_translation((0.0, 0.0, -0.6))
    plate = trimesh.creation.box(extents=(0.2, 0.2, 0.02))
    plate.apply_translation((0.6, 0.0, 0.0))
    parts = [ball, bowl, plate]
    v = np.vstack([p.vertices for p in parts])
    f = np.vstack([p.faces + sum(len(q.vertices) for q in parts[:i]) for i, p in enumerate(parts)])
    for sign in NEEDS_SIGN.get(name, ("auto",)):
        base = VoxelizeSettings(resolution=32, band=3.0, pad=0.1, sign=sign)
        changed = dataclasses.replace(base, **{name: ALTERNATIVES[name]})
        assert sdf_cache_params(changed) != sdf_cache_params(base)
        a = compute_sdf(v, f, base, "cpu")
        b = compute_sdf(v, f, changed, "cpu")
        assert a.spec != b.spec or a.far != b.far or not np.array_equal(a.sdf, b.sdf), (name, sign)
    # a setting of another sign mode stays out of the key (no needless recomputation)
    for sign in ("auto", "winding", "pseudonormal", "unsigned"):
        base = VoxelizeSettings(sign=sign)
        for other, modes in NEEDS_SIGN.items():
            if sign not in modes:
                assert sdf_cache_params(dataclasses.replace(base, **{other: ALTERNATIVES[other]})) == \
                    sdf_cache_params(base)


def test_same_key_same_field():
    m = sphere(0.4, 2)
    s = VoxelizeSettings(resolution=20)
    a, b = compute_sdf(m.vertices, m.faces, s, "cpu"), compute_sdf(m.vertices, m.faces, s, "cpu")
    assert np.array_equal(a.brick_sdf, b.brick_sdf) and np.array_equal(a.table, b.table)


def test_settings_are_checked():
    with pytest.raises(ConfigError, match="sign"):
        build(VoxelizeSettings, {"sign": "parity"}, "voxelize")
    with pytest.raises(ConfigError, match="resolution"):
        build(VoxelizeSettings, {"resolution": 4}, "voxelize")
    assert build(VoxelizeSettings, {"resolution": 64}, "voxelize").resolution == 64


def test_bad_meshes_are_input_errors():
    with pytest.raises(InputError):
        compute_sdf(np.zeros((3, 3)), np.array([[0, 1, 2]]), VoxelizeSettings(), "cpu")
    with pytest.raises(InputError):
        compute_sdf(np.eye(3), np.array([[0, 1, 5]]), VoxelizeSettings(), "cpu")
    with pytest.raises(InputError):
        compute_sdf(np.eye(3), np.zeros((0, 3), int), VoxelizeSettings(), "cpu")


def test_bunny_band_matches_brute_force_on_a_coarse_grid():
    m = trimesh.load(asset("stanford-bunny/stanford-bunny.obj"), force="mesh")
    v = np.asarray(m.vertices, float)
    v = (v - (v.min(0) + v.max(0)) / 2) / (v.max(0) - v.min(0)).max()
    settings = VoxelizeSettings(resolution=40, band=3.0)
    grid = compute_sdf(v, m.faces, settings, "cpu")
    _, ref, ref_normal = brute_force_sdf(v, m.faces, settings, "cpu")
    band = np.abs(ref) < grid.far
    assert np.abs(grid.sdf[band] - ref[band]).max() < 0.01 * grid.spec.voxel_size
    assert np.abs(grid.normal[band] - ref_normal[band]).max() < 1e-5
    # beyond the band the sign may differ from the winding number only next to the bunny's holes
    wrong = np.sign(grid.sdf) != np.sign(np.clip(ref, -grid.far, grid.far))
    assert wrong.sum() <= 1e-3 * wrong.size


def test_cuda_matches_cpu(sphere_grid, cuda_device):
    m, settings, grid = sphere_grid
    gpu = compute_sdf(m.vertices, m.faces, settings, cuda_device)
    h = grid.spec.voxel_size
    # float32 rounding differs (FMA): compare values, not which edge bricks were kept
    assert np.abs(gpu.sdf - grid.sdf).max() < 1e-4 * h
    # float32 pins the closest point down only to ~sqrt(2 * eps * |x| * d) along the surface, so the
    # direction (x - p) / d carries ~1e-3 of noise half a voxel off the surface (seen: 1.5e-3)
    off_surface = np.abs(grid.sdf) > 0.25 * h
    assert np.abs(gpu.normal[off_surface] - grid.normal[off_surface]).max() < 5e-3
    pts = np.random.default_rng(3).uniform(grid.spec.lower, grid.spec.upper, (2000, 3))
    a, b = sample(gpu, pts, cuda_device), sample(grid, pts, "cpu")
    assert np.abs(a[:, 0] - b[:, 0]).max() < 1e-4 * h


def test_cuda_bunny_matches_brute_force_and_cpu(cuda_device):
    m = trimesh.load(asset("stanford-bunny/stanford-bunny.obj"), force="mesh")
    v = np.asarray(m.vertices, float)
    v = (v - (v.min(0) + v.max(0)) / 2) / (v.max(0) - v.min(0)).max()
    settings = VoxelizeSettings(resolution=64, band=4.0)
    gpu = compute_sdf(v, m.faces, settings, cuda_device)
    cpu = compute_sdf(v, m.faces, settings, "cpu")
    _, ref, _ = brute_force_sdf(v, m.faces, settings, cuda_device)
    band = np.abs(ref) < gpu.far
    assert np.abs(gpu.sdf[band] - ref[band]).max() < 0.01 * gpu.spec.voxel_size
    # winding numbers within float rounding of 0.5 (next to the holes) may round either way
    differ = np.abs(gpu.sdf - cpu.sdf) > 1e-4 * gpu.spec.voxel_size
    assert differ.sum() <= 1e-4 * differ.size
