"""The fine stain store (stainbake.fine): area-true, two-sided, texel-sharp, against closed forms."""

import numpy as np
import pytest
import trimesh

from stainbake.fine import FineStore, layer_weights

TEXEL_2048 = 1.0 / 2048          # m: a texel of a 2048 px map on a 1 m model (the final preset)


def _plate(size=0.2, thickness=0.0004):
    return trimesh.creation.box(extents=(size, size, thickness))


def test_layer_weights_are_a_partition_of_unity_and_opposite_normals_share_none():
    n = np.random.default_rng(0).normal(size=(1000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    w, w_back = layer_weights(n), layer_weights(-n)
    assert np.allclose(w.sum(axis=1), 1.0)
    assert np.all(w * w_back == 0.0)


@pytest.mark.parametrize("mesh", ["sphere", "tilted_plate"])
def test_a_uniform_amount_per_area_reads_back_exactly(mesh):
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.05) if mesh == "sphere" else _plate(0.1, 0.004)
    if mesh == "tilted_plate":
        m.apply_transform(trimesh.transformations.rotation_matrix(0.5, (1.0, 0.4, 0.0)))
    store = FineStore.from_mesh(m.vertices, m.faces, cell=0.001)
    store.channels["dirt"] = 0.004 * store.area                  # kg/m^2 x m^2 per entry
    points, face = trimesh.sample.sample_surface(m, 5000, seed=2)
    values = store.read("dirt", points, m.face_normals[face])
    assert values.min() > 0 and values.std() / values.mean() < 0.01
    assert values.mean() == pytest.approx(0.004, rel=1e-3)


def test_a_line_two_millimetres_wide_comes_back_no_wider_than_two_texels_more():
    """A 2 mm line of deposit on a plate at the final preset's texel (0.49 mm): the read's
    half-maximum width is within 2 mm + 2 texels, and nothing reads 3 texels beyond it."""
    plate = _plate(0.06)
    store = FineStore.from_mesh(plate.vertices, plate.faces, cell=TEXEL_2048)
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(-0.001, 0.001, 200000), rng.uniform(-0.02, 0.02, 200000), np.full(200000, 0.0002)]
    up = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    assert store.splat("dirt", pts, up, np.full(len(pts), 1e-9)) == 0
    x = np.linspace(-0.005, 0.005, 401)
    probe = np.c_[x, np.zeros_like(x), np.full_like(x, 0.0002)]
    profile = store.read("dirt", probe, np.tile([0.0, 0.0, 1.0], (len(x), 1)))
    inside = profile > 0.5 * profile.max()
    width = x[inside].max() - x[inside].min()
    assert 0.002 - TEXEL_2048 <= width <= 0.002 + 2 * TEXEL_2048, width
    assert profile[np.abs(x) > 0.001 + 3 * TEXEL_2048].max() == 0.0


def test_the_underside_of_a_thin_sheet_keeps_its_own_stain():
    """Deposit on the top face of a 0.4 mm sheet (thinner than a fine cell): the underside reads 0."""
    plate = _plate(0.05)
    store = FineStore.from_mesh(plate.vertices, plate.faces, cell=0.001)
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(-0.02, 0.02, (20000, 2)), np.full(20000, 0.0002)]
    store.splat("dirt", pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), np.full(len(pts), 1e-8))
    probe = np.c_[rng.uniform(-0.015, 0.015, (500, 2)), np.zeros(500)]
    top = store.read("dirt", probe + [0, 0, 0.0002], np.tile([0.0, 0.0, 1.0], (500, 1)))
    under = store.read("dirt", probe - [0, 0, 0.0002], np.tile([0.0, 0.0, -1.0], (500, 1)))
    assert top.min() > 0 and np.all(under == 0.0)


def test_memory_of_a_texel_fine_store_on_the_bunny_fits_the_budget():
    """1024 px on a 1 m bunny (1 mm cells): under 200 MB with three channels."""
    from conftest import asset

    bunny = trimesh.load(asset("stanford-bunny/stanford-bunny.obj"), force="mesh")
    bunny.apply_scale(1.0 / bunny.extents.max())
    store = FineStore.from_mesh(bunny.vertices, bunny.faces, cell=1.0 / 1024, samples_per_cell=3)
    for name in ("a", "b", "c"):
        store.channels[name] = np.zeros(store.entries, np.float32)
    assert 0.5 * bunny.area / (1.0 / 1024) ** 2 < store.entries < 4 * bunny.area / (1.0 / 1024) ** 2
    assert store.nbytes() < 200e6, store.nbytes()
    from stainbake.budget import fine_store_part

    assert store.nbytes() < fine_store_part(1024).host_bytes < 20 * store.nbytes()   # the budget bounds it
    round_trip = FineStore.from_arrays(store.to_arrays())
    assert round_trip.entries == store.entries and np.array_equal(round_trip.local, store.local)


def _reference_entries(vertices, faces, cell, samples_per_cell=6.0, seed=0):
    """The store's entries by the plain host method: every sample at once in numpy, its keys
    from its nearest cell and its face's layers, summed per key (np.unique): (keys, areas)."""
    from stainbake.fine import BLOCK, LAYERS, face_layers
    from stainbake.kernels.fine import R2
    from stainbake.mesh import face_geometry, points_on_faces

    tri, area, normals = face_geometry(np.asarray(vertices, np.float64), faces)
    origin = np.asarray(vertices).min(axis=0) - cell
    shape = np.ceil((np.asarray(vertices).max(axis=0) + cell - origin) / cell).astype(int) + 1
    rng = np.random.default_rng(seed)
    share = area / cell ** 2 * samples_per_cell
    per_face = np.maximum(np.floor(share).astype(np.int64) + (rng.random(len(area)) < share % 1.0), area > 0)
    shift = rng.random((len(area), 2))
    face = np.repeat(np.arange(len(area)), per_face)
    k = np.arange(len(face)) - np.repeat(np.r_[0, np.cumsum(per_face)[:-1]], per_face)
    r1, r2 = np.mod(shift[face, 0] + k * R2[0], 1.0), np.mod(shift[face, 1] + k * R2[1], 1.0)
    ijk = np.floor((points_on_faces(tri, face, r1, r2) - origin) / cell + 0.5).astype(np.int64)
    blocks = -(-shape // BLOCK)
    b = (ijk[:, 0] // BLOCK * blocks[1] + ijk[:, 1] // BLOCK) * blocks[2] + ijk[:, 2] // BLOCK
    low = ijk % BLOCK
    c = (low[:, 0] * BLOCK + low[:, 1]) * BLOCK + low[:, 2]
    layers, weights = face_layers(normals)
    row, slot = np.nonzero(weights[face] > 0)
    keys = b[row] * (BLOCK ** 3 * LAYERS) + c[row] * LAYERS + layers[face[row], slot]
    amounts = (area / np.maximum(per_face, 1))[face[row]] * weights[face[row], slot]
    unique, inverse = np.unique(keys, return_inverse=True)
    return unique, np.bincount(inverse, weights=amounts)


@pytest.mark.parametrize("chunk", [2_000_000, 997])
def test_the_entries_built_on_the_device_are_the_plain_host_methods(monkeypatch, chunk):
    """The kernel-built store (chunks of samples, sorted and reduced on the device, merged) has
    the plain method's keys exactly and its areas to float32 round-off, also when chunks split a
    face's samples (chunk 997: a box's big faces span many chunks) and in one thread or two."""
    from stainbake import fine
    from stainbake.fine import BLOCK, LAYERS

    monkeypatch.setattr(fine, "CHUNK", chunk)
    box = trimesh.creation.box(extents=(0.05, 0.03, 0.02))
    box.apply_transform(trimesh.transformations.rotation_matrix(0.4, (1.0, 0.3, 0.2)))
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.02)
    for mesh in (box, sphere):
        keys, areas = _reference_entries(mesh.vertices, mesh.faces, 0.001)
        for threads in (1, 2):
            monkeypatch.setattr(fine, "BUILD_THREADS", threads)
            store = FineStore.from_mesh(mesh.vertices, mesh.faces, cell=0.001)
            block = np.repeat(np.arange(len(store.block_start) - 1), np.diff(store.block_start))
            built = block.astype(np.int64) * (BLOCK ** 3 * LAYERS) + store.local
            assert np.array_equal(built, keys)
            assert np.allclose(store.area, areas, rtol=1e-6, atol=0.0)
            assert store.area.sum() == pytest.approx(mesh.area, rel=1e-6)
