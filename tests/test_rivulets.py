"""Effect rivulets: the runoff continued as surface drops draws streaks at texel scale.

Pattern tests with the rain off as the control (the streaks must come from the rain's water).
Bakes at the draft preset on the shipped vertical plate with a protruding block, with the
streaks scene's effects under vertical rain: the walls are then wetted only by runoff from
above, so each drop's trail and where the geometry leads the water can be measured (under the
scene's driving rain the walls' own rain washes them evenly, docs/physics.md 5.5)."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest
import warp as wp

from conftest import ROOT, SAMPLES
from stainbake import patterns as pt
from stainbake.effects.rivulets import ratio_at

SCENE = ROOT / "pipelines" / "scenes" / "streaks.toml"


def _bake(tmp_path, name, rate, model="plate.obj", *extra):
    scene = tmp_path / f"{name}.toml"
    text = SCENE.read_text().replace("rate = 30.0", f"rate = {rate}")
    text = re.sub(r"direction = \[[^]]*\]", "direction = [0.0, 0.0, -1.0]", text)
    text = re.sub(r"\nazimuths = \d+", "\n", text)
    assert "[0.0, 0.0, -1.0]" in text and "azimuths" not in text
    scene.write_text(text)
    out = tmp_path / name
    proc = subprocess.run([sys.executable, "-m", "stainbake.cli", str(SAMPLES / model), "--scene", str(scene),
                           "--preset", "draft", "--set", "effects.rivulets.drops=4000", "-o", str(out),
                           "--cache-dir", str(tmp_path / "cache"), "--quiet", *extra],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    root = tmp_path_factory.mktemp("rivulets")
    return {rate: _bake(root, f"rate{int(rate)}", rate) for rate in (30.0, 0.0)}


def _streak_correlation(out):
    surface = pt.read_baked(out / "plate.glb")
    image = pt.read_map(out / "plate_streak.png")
    grids = pt.vertical_face_grids(surface, (0.0, 1.0, 0.0), spacing=0.004, min_area=0.05)
    values = [(g.values(surface, image), g.mask) for g in grids]
    return pt.correlation_lengths(values, 0.004), max(float(v[m].max()) for v, m in values)


def test_streaks_run_down_the_wall_and_only_with_rain(bakes):
    """Expected with rain: the streak map on the plate's vertical faces is non-zero and its
    vertical correlation length is > 3x its horizontal one (narrow vertical trails, here
    measured ~4 mm wide against > 2 cm long); with the rain off there is no streak at all."""
    on, peak = _streak_correlation(bakes[30.0])
    assert peak > 0.2 and on.ratio > 3.0, (peak, on)
    assert on.horizontal < 0.012, on          # narrower than one SPH particle spacing (draft: 20 mm)
    _, peak_off = _streak_correlation(bakes[0.0])
    assert peak_off == 0.0


#: The block of sample_meshes/plate.obj in the baked model's frame (x, height): x in [0.4, 0.6],
#: its underside at height 0.55, on the wall's front face (normal +z).
BLOCK_X, BLOCK_BOTTOM = (0.4, 0.6), 0.55


def streaks_below_block(out, spacing=0.0005, depth=0.3, margin=0.006, level=0.2, occupancy=0.3):
    """The streaks on the wall below the plate's block: the streak map on a grid of ``spacing``
    m over x in the block's span +- ``margin``, from 2 mm to ``depth`` m below its underside;
    a column is in a streak where the map exceeds ``level`` in more than ``occupancy`` of its
    rows, adjacent columns are one streak.  [(x of its left edge, width m, longest run down m)]."""
    surface = pt.read_baked(out / "plate.glb")
    image = pt.read_map(out / "plate_streak.png")
    grid = pt.vertical_face_grids(surface, (0.0, 1.0, 0.0), spacing=spacing, min_area=0.5, facing=(0, 0, 1))[0]
    values = grid.values(surface, image)                         # rows go up
    h = grid.origin @ grid.up + np.arange(values.shape[0]) * spacing
    x = grid.origin @ grid.along + np.arange(values.shape[1]) * spacing
    cols = (x >= BLOCK_X[0] - margin) & (x <= BLOCK_X[1] + margin)
    rows = (h >= BLOCK_BOTTOM - depth) & (h <= BLOCK_BOTTOM - 0.002)
    above = values[np.ix_(rows, cols)] > level
    on = above.mean(axis=0) > occupancy
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(int), 0]))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        run = np.diff(np.flatnonzero(np.diff(np.r_[0, above[:, a:b].any(axis=1).astype(int), 0])))[::2]
        out.append((float(x[cols][a]), (b - a) * spacing, float(run.max() * spacing)))
    return out


def test_runoff_diverted_by_the_block_leaves_its_lower_corners_as_streaks(bakes):
    """The wall water the block's top catches drains along the corner where the top meets the
    wall, down the corners of its sides with the wall, and on down the wall from the block's
    lower corners (docs/physics.md 5.5): expected with rain, a streak within 1 cm of a lower
    corner (x = 0.4 or 0.6 m) and none elsewhere below the block, each narrower than 15 mm (the
    rivulet is at most 2 l_c = 5.4 mm wide; the 512 px draft map blurs it) and more than 10x
    longer than wide (measured: 5.5-13.5 mm x 0.22-0.3 m of the 0.3 m looked at); with the rain off
    (control) no streak below the block at all.  The top is level, so which end of its corner
    the water leaves by, or both, is the realisation's: measured at the draft preset, seed 0
    drains at the left end (at the standard preset at the right; with the nearest stain cell's
    arrival read for the seeding, at both ends; with the drops seeded independently and
    area-uniform, seeds 0 and 1 at the right end only, seed 2 at both; the hash-grid code before
    951b026: both on the CPU, the left only on CUDA); three streaks is the strict target below."""
    on = streaks_below_block(bakes[30.0])
    at_corner = [s for s in on if min(abs(s[0] + 0.5 * s[1] - c) for c in BLOCK_X) < 0.01]
    assert at_corner and at_corner == on, on
    for x, width, length in on:
        assert width < 0.015 and length > 10 * width, on
    assert streaks_below_block(bakes[0.0]) == []


@pytest.mark.xfail(strict=True, reason="issue 19 target not met: the block's front water drips from its lower "
                   "edge (Gibbs: it holds 1.5 gamma w, more than the underside's gamma w) and the underside/wall "
                   "corner line is fed only at its ends, by the side corners (docs/physics.md 5.5)")
def test_at_least_three_streaks_below_the_block(bakes):
    """Issue 19's target: at least 3 distinct streaks below the block, each narrow and more than
    10x longer than wide.  Width is read on the 512 px draft map (a texel ~2 mm: the issue's 3
    texels at 2048 px, 1.5 mm, cannot be resolved there), so narrow means < 15 mm here.
    Measured with rain (the fixture's bake): 1 streak, 11.5 mm x 298 mm, at the left lower corner
    (with the nearest stain cell's arrival read for the seeding: 2, 5.5 mm x 225 mm and 13 mm x
    298 mm, one at each lower corner, as on main before the pinning and the drip cells).  The
    block's front drops are pinned at its lower edge until they drip (~60 uL), none wraps onto
    the underside, and the corner
    under the block is fed only at its ends, by the side corners, whose water passes straight
    down (heavier than the corner holds), so none of its drip cells drips.  Control: with the
    rain off no streak at all (expected 0, measured 0; also asserted, without xfail, by the
    corner test above)."""
    on = streaks_below_block(bakes[30.0])
    narrow = [s for s in on if s[1] < 0.015 and s[2] > 10 * s[1]]
    assert streaks_below_block(bakes[0.0]) == []
    assert len(narrow) >= 3, on


def test_streaks_wash_the_dirt_they_run_over(bakes):
    """Where the streak map is strong the dirt map is lighter than where it is zero (expected:
    > 5 % of the dirt, sign: washed); the drops' water ledger closes; they picked up > 10 % of
    the plate's pre-deposit (measured ~80 %: most runs off the plate's foot) with a dirt ledger
    closed to 1e-9; with the rain off there are no drops and no dirt books."""
    out = bakes[30.0]
    streak, dirt = pt.read_map(out / "plate_streak.png"), pt.read_map(out / "plate_dirt.png")
    covered = dirt > 0
    strong, none = covered & (streak > 0.5), covered & (streak == 0)
    assert strong.sum() > 50 and none.sum() > 50
    assert dirt[strong].mean() < 0.95 * dirt[none].mean(), (dirt[strong].mean(), dirt[none].mean())
    report = json.loads((out / "bake.json").read_text())["exposure"]["rivulets"]
    assert report["water_ledger_relative_error"] < 1e-6 and report["drops"] == 4000
    dirt = report["dirt_kg"]                     # the drops carried dirt, and the books close
    assert dirt["picked"] > 0.1 * dirt["initial"] and report["dirt_ledger_relative_error"] < 1e-9, dirt
    assert "dirt_kg" not in json.loads((bakes[0.0] / "bake.json").read_text())["exposure"]["rivulets"]


def test_no_texel_keeps_more_dirt_than_landed_on_it(bakes):
    """The drops' ratio r moves a cell's surviving dirt between its texels (r = 20 where they
    missed a texel among washed ones) but a texel keeps at most what landed on it: its survived
    share times r is capped at 1 (bake/raster.py, apply_deposit).  Expected: the insoluble map
    with rain exceeds the rain-off bake's (everything that landed, none washed) nowhere by more
    than the redeposit where water lingers: < 0.15 in the map's units (measured 0.086; 0.36
    when r scaled the amount unbounded)."""
    on = pt.read_map(bakes[30.0] / "plate_dirt_insoluble.png")
    off = pt.read_map(bakes[0.0] / "plate_dirt_insoluble.png")
    covered = off > 0
    assert covered.sum() > 1000
    assert (on - off)[covered].max() < 0.15, (on - off)[covered].max()


def test_only_a_scene_with_rivulets_puts_the_texel_size_in_the_exposure_key():
    from stainbake.config import load_preset, load_scene
    from stainbake.job import Job
    from stainbake.stages import expose

    job = Job(model=SAMPLES / "plate.obj", scene=load_scene("default"), preset=load_preset("draft"), device="cpu")
    assert "fine_cell" not in expose._params(job)          # the texture size does not rerun expose
    streaks = Job(model=SAMPLES / "plate.obj", scene=load_scene("streaks"), preset=load_preset("draft"), device="cpu")
    assert expose._params(streaks)["fine_cell"] == pytest.approx(1.0 / 512)


@pytest.mark.parametrize("name", ["thin_plate", "knife_edge", "deep_bowl", "messy_duplicates", "inverted", "scan"])
def test_drops_stay_finite_and_keep_their_water_on_hard_meshes(name):
    """The stress meshes (and the messy bunny scan: holes, duplicates, slivers): 2000 drops for
    400 steps; no drop becomes non-finite and the water ledger closes to 1e-6."""
    import trimesh

    import stress_meshes as sm
    from conftest import asset
    from stainbake.drops import DropMesh, DropSim

    if name == "scan":
        mesh = trimesh.load(asset("bunny-scan-res2-messy/bun_zipper_res2.ply"), force="mesh")
        mesh.apply_scale(1.0 / mesh.extents.max())
    elif name == "inverted":
        mesh = sm.inverted(sm.ledge_overhang())
    else:
        mesh = getattr(sm, name)()
    rng = np.random.default_rng(5)
    points, face = trimesh.sample.sample_surface(mesh, 2000, seed=5)
    sim = DropSim(DropMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)))
    sim.seed(points, rng.uniform(5e-6, 8e-5, len(points)), faces=face)
    sim.run(400)
    state, ledger = sim.state(), sim.ledger()
    assert np.isfinite(state.position).all() and np.isfinite(state.velocity).all()
    assert sim.counters()["nonfinite"] == 0
    assert ledger["relative"] < 1e-6, ledger


def test_the_concentration_says_where_runoff_goes_not_how_much():
    """Drop runoff in 2 mm stripes 10 mm apart on a plate: r > 3 in the stripes, r < 0.3 between,
    and its area-weighted mean over the plate's middle is 1 within 10 % (r only redistributes);
    scaling the runoff by 7 leaves r unchanged."""
    import trimesh

    from stainbake.effects.rivulets import concentration
    from stainbake.fine import FineStore
    from stainbake.grid import GridSpec

    plate = trimesh.creation.box(extents=(0.2, 0.2, 0.004))
    store = FineStore.from_mesh(plate.vertices, plate.faces, cell=0.001)
    centres, axes = store.entry_geometry()
    top = axes[:, 2] > 0.5
    stripe = top & (np.mod(centres[:, 0] + 0.1, 0.01) < 0.002)
    flow = np.where(stripe, 1.0, 0.0) * store.area
    spec = GridSpec.around(np.full(3, -0.15), np.full(3, 0.15), 31, 0.0)          # 10 mm cells
    reference = np.zeros(tuple(spec.shape) + (3,))
    reference[..., 2] = 1.0                      # the underside is the cells' other side
    r = concentration(store, flow, spec, reference, sigma=0.02)
    middle = top & (np.abs(centres[:, 0]) < 0.05) & (np.abs(centres[:, 1]) < 0.05)
    assert r[stripe & middle].mean() > 3.0 and r[middle & ~stripe].mean() < 0.3
    assert np.average(r[middle], weights=store.area[middle]) == pytest.approx(1.0, rel=0.1)
    assert np.allclose(concentration(store, 7.0 * flow, spec, reference, sigma=0.02), r, rtol=1e-5)


# --- the car: streaks below the mirror -------------------------------------------------------

#: The car's mirror (sample_meshes/make_samples.py CAR_MIRROR) in the baked frame (y up, the door
#: facing +z): x span of its base, m.
MIRROR_X = (0.095, 0.205)


def door_streak_columns(out, spacing=0.0005, heights=(-0.115, -0.017), level=0.2, occupancy=0.3):
    """The streak map on the car's door seen from the side (rays along -z onto faces whose normal
    is within 25 deg of +z), over x in [-0.4, 0.4] m and ``heights`` m (2 mm to 10 cm below the
    lowest point of the mirror's base, at -0.015 m); a column is in a streak where the map
    exceeds ``level`` at more than ``occupancy`` of its door points.  (x (K,), in a streak (K,))."""
    import trimesh

    surface = pt.read_baked(out / "car.glb")
    image = pt.read_map(out / "car_streak.png")
    mesh = trimesh.Trimesh(surface.vertices, surface.faces, process=False)
    xs = np.arange(-0.4, 0.4, spacing)
    hs = np.arange(heights[0], heights[1], spacing)
    gx, gh = np.meshgrid(xs, hs)
    origins = np.c_[gx.ravel(), gh.ravel(), np.ones(gx.size)]
    tri, ray, loc = mesh.ray.intersects_id(origins, np.tile([0.0, 0.0, -1.0], (len(origins), 1)),
                                           multiple_hits=False, return_locations=True)
    door = mesh.face_normals[tri][:, 2] > 0.9
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri[door]], loc[door])
    above = np.zeros(len(origins))
    seen = np.zeros(len(origins))
    above[ray[door]] = pt.map_at(surface, image, tri[door], bary) > level
    seen[ray[door]] = 1.0
    share = above.reshape(gx.shape).sum(axis=0) / np.maximum(seen.reshape(gx.shape).sum(axis=0), 1)
    return xs, share > occupancy


@pytest.fixture(scope="module")
def car_bakes(tmp_path_factory):
    root = tmp_path_factory.mktemp("rivulets_car")
    return {rate: _bake(root, f"car{int(rate)}", rate, model="car.obj") for rate in (30.0, 0.0)}


def mirror_shares(out):
    """(a streak column more than 1 cm inside the mirror's base span, the share of streak columns
    below the mirror: x in the span, the share beside it: x more than 6 cm outside it, in
    [-0.4, 0.035] and [0.265, 0.4])."""
    xs, on = door_streak_columns(out)
    inner = (xs > MIRROR_X[0] + 0.01) & (xs < MIRROR_X[1] - 0.01)
    below = (xs >= MIRROR_X[0]) & (xs <= MIRROR_X[1])
    beside = (xs <= MIRROR_X[0] - 0.06) | (xs >= MIRROR_X[1] + 0.06)
    return bool(on[inner].any()), float(on[below].mean()), float(on[beside].mean())


def test_streaks_form_below_the_mirror_only_with_rain(car_bakes):
    """The car's mirror leads its water to the door (draft, 4000 drops; the two bakes ~1.5 min):
    rain on the housing's top runs out, round its rounded nose and back along its underside
    (rising out at 50 deg) to the crease where it meets the door, whose drip cells send it down
    the door (docs/physics.md 5.5).  Below the mirror: the door under the housing, 2 mm to 10 cm
    below its base's lowest point, x in the base's span (0.095-0.205 m).  Expected with rain: a
    streak column more than 1 cm inside the span (not only the water running down beside the
    housing) and more than 15 % of the columns below in a streak (measured at seeds 0 / 1 / 2:
    41 / 46 / 56 %; at the standard preset 36 / 37 / 40 %; the housing before it led its water
    back, a bump meeting the door in a crease with a faceted rim: 3.6 %, one run at the span's
    edge).
    Control: with the rain off no streak column anywhere (expected 0)."""
    inner, below, _ = mirror_shares(car_bakes[30.0])
    assert inner and below > 0.15, (inner, below)
    xs, off = door_streak_columns(car_bakes[0.0])
    assert not off.any()


@pytest.fixture(scope="module")
def car_seed_bakes(tmp_path_factory):
    root = tmp_path_factory.mktemp("rivulets_car_seeds")
    return [_bake(root, f"car_seed{seed}", 30.0, "car.obj", "--seed", str(seed)) for seed in (1, 2)]


def test_the_mirror_streaks_stand_out_from_the_rest_of_the_door(car_bakes, car_seed_bakes):
    """Issue 19's target on the car, "streaks below the protrusion and not elsewhere", held on
    three realisations (seeds 0, 1, 2: the drops' paths are the rain's draw): the share of
    streak columns below the mirror more than 3x the share beside it.  Measured: 41 % / 6.9 %
    (6.0x), 46 % / 7.7 % (5.9x), 56 % / 14.6 % (3.8x); at the standard preset (not run here:
    issue 19 asks for it there too) 11.2x, 11.5x, 18.2x.  With the glass faceted at 5 cm (its
    facets pinned a row of drops and held its water) 11x, 27x, 6.9x, and with the nearest stain
    cell's arrival read for the seeding as well 8.0x, 5.3x, 4.7x (3.4x, 5.9x, 8.9x at
    standard).  Beside it run trails of the door's own rain.  History (docs/physics.md 5.5): with a level belt ledge 6.3x, 5.9x, 5.5x and 2.3x at
    standard (the SPH's water spilled over the ledge onto the door); with the drops seeded by
    independent draws (an eighth of them on another's point, merging where they start) and
    area-uniform within a stain cell, 4.6x, 3.3x, 1.3x; with a 13 mm ledge the glass's runoff
    crossed it.  Control: with the rain off no streak column (asserted by the test above)."""
    for out in [car_bakes[30.0], *car_seed_bakes]:
        _, below, beside = mirror_shares(out)
        assert below > 3.0 * beside, (out.name, below, beside)


def test_drops_are_seeded_evenly_in_proportion_to_the_arrival():
    """seed_points on a 1 m square: no point drawn twice (independent draws with replacement
    put ~1/8 of 4000 drops on another's point); the density follows the weight (3:1 on the two
    halves: expected 3 within 10 %); and the points cover the square more evenly than
    independent uniform points: the share of the square farther than 0.75 spacings from every
    point (expected for independent points exp(-0.5625 pi) = 0.17; measured 0.09 for the whole
    draw and 0.07 for one wave of four) is below 0.7 of theirs, for the draw and for each wave."""
    from scipy.spatial import cKDTree

    from stainbake.effects.rivulets import seed_points

    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float), np.array([[0, 1, 2], [0, 2, 3]])
    rng = np.random.default_rng(1)
    n, waves = 2000, 4
    points, _ = seed_points(*square, lambda p, normals: np.ones(len(p)), n, rng, waves)
    assert len(points) == n and len(np.unique(points, axis=0)) == n
    grid = np.stack(np.meshgrid(np.linspace(0.02, 0.98, 200), np.linspace(0.02, 0.98, 200)), -1).reshape(-1, 2)

    def empty(p):
        return float((cKDTree(p[:, :2]).query(grid)[0] > 0.75 / np.sqrt(len(p))).mean())

    independent = rng.random((n, 2))
    assert empty(points) < 0.7 * empty(independent), (empty(points), empty(independent))
    for wave in np.array_split(points, waves):
        assert empty(wave) < 0.7 * empty(independent[: len(wave)]), (empty(wave), empty(independent[: len(wave)]))
    halves, _ = seed_points(*square, lambda p, normals: np.where(p[:, 0] < 0.5, 3.0, 1.0), n, rng)
    assert (halves[:, 0] < 0.5).sum() / (halves[:, 0] >= 0.5).sum() == pytest.approx(3.0, rel=0.1)


def test_the_streak_sink_shared_among_lanes_splats_the_same_trails(device):
    """Six 30 uL drops run down a vertical wall (a 10 x 1 x 20 cm box's +y face, 5 mm faces)
    splatting into a 1 mm fine store with the streak sink, once with one thread per drop and
    once with K.GPU_LANES threads sharing each drop's points (the GPU default): the trails are
    drawn (flow on > 100 entries) and the two runs' flow and wet channels agree to float
    summation order (1e-5 of their largest entry; on a GPU, concurrent atomic adds)."""
    import trimesh

    from stainbake.drops import DropMesh, DropParams, DropSim
    from stainbake.effects.rivulets import make_streak_sink, streak_sink
    from stainbake.fine import FineStore
    from stainbake.kernels import drops as K

    box = trimesh.creation.box(extents=(0.1, 0.01, 0.2))
    store = FineStore.from_mesh(box.vertices, box.faces, cell=0.001)
    params = DropParams()
    mesh = DropMesh(np.asarray(box.vertices), np.asarray(box.faces), max_edge=0.005)
    runs = {}
    for lanes in (1, K.GPU_LANES):
        sink = make_streak_sink(store, params, device)
        sim = DropSim(mesh, params, device, sink=streak_sink, sink_state=sink, lanes=lanes)
        starts = [(x, 0.005, 0.08) for x in np.linspace(-0.04, 0.04, 6)]
        sim.seed(starts, np.full(6, 3.0e-5), spread=0.004)
        sim.run(400)
        runs[lanes] = sink.flow.numpy(), sink.wet.numpy()
    (f1, w1), (fn, wn) = runs[1], runs[K.GPU_LANES]
    assert (f1 > 0).sum() > 100, (f1 > 0).sum()
    assert np.abs(fn - f1).max() <= 1e-5 * f1.max()
    assert np.abs(wn - w1).max() <= 1e-5 * w1.max()


def test_a_footprint_each_half_cell_draws_the_trails_of_a_footprint_each_step(device):
    """The lanes test's wall and drops, drawn with the streak sink each step and each half fine
    cell run (footprint_distance 0.5 mm, as the effect does): the total flow agrees within 3 %
    (the last half cell of each trail is not drawn), and the two maps correlate > 0.95 (the
    same trails)."""
    import trimesh

    from stainbake.drops import DropMesh, DropParams, DropSim
    from stainbake.effects.rivulets import make_streak_sink, streak_sink
    from stainbake.fine import FineStore

    box = trimesh.creation.box(extents=(0.1, 0.01, 0.2))
    store = FineStore.from_mesh(box.vertices, box.faces, cell=0.001)
    mesh = DropMesh(np.asarray(box.vertices), np.asarray(box.faces), max_edge=0.005)
    flows = {}
    for distance in (0.0, 0.5 * store.cell):
        params = DropParams(footprint_distance=distance)
        sink = make_streak_sink(store, params, device)
        sim = DropSim(mesh, params, device, sink=streak_sink, sink_state=sink)
        sim.seed([(x, 0.005, 0.08) for x in np.linspace(-0.04, 0.04, 6)], np.full(6, 3.0e-5), spread=0.004)
        sim.run(400)
        flows[distance] = sink.flow.numpy().astype(np.float64)
    each_step, each_half_cell = flows[0.0], flows[0.5 * store.cell]
    assert (each_step > 0).sum() > 100
    assert each_half_cell.sum() == pytest.approx(each_step.sum(), rel=0.03)
    assert np.corrcoef(each_step, each_half_cell)[0, 1] > 0.95


@wp.kernel(enable_backward=False)
def _read_ratio(top: wp.array4d(dtype=float), bottom: wp.array4d(dtype=float), lower: wp.vec3d,
                voxel: wp.float64, points: wp.array(dtype=wp.vec3d), side: wp.array(dtype=int),
                out: wp.array(dtype=wp.float64)):
    i = wp.tid()
    out[i] = ratio_at(top, bottom, lower, voxel, points[i], side[i])


def test_the_concentrations_device_read_is_the_host_trilinear_ratio(device):
    """The concentration's read (rivulets.ratio_at, here in a kernel over points) against
    grid.trilinear (the host reference) on a two-sided field,
    at 20,000 random points (a quarter outside the grid, where both give 0; a third of the
    bottom field 0): the same to the bit on the CPU (the same float64 operations in the same
    order), to 1e-12 relative on a GPU (fused multiply-adds)."""
    import warp as wp

    from stainbake.grid import GridSpec, trilinear

    rng = np.random.default_rng(1)
    spec = GridSpec((-0.1, -0.2, 0.0), 0.01, (20, 31, 17))
    top = rng.random((2, 20, 31, 17)).astype(np.float32)
    bottom = rng.random((2, 20, 31, 17)).astype(np.float32)
    bottom[bottom < 0.3] = 0.0
    points = spec.lower + rng.random((20000, 3)) * (np.array(spec.shape) * 0.0105) - 0.002
    side = rng.integers(0, 2, len(points))
    expected = np.zeros(len(points))
    for s in range(2):
        on = side == s
        den = trilinear(bottom[s], spec, points[on])
        expected[on] = np.where(den > 0, trilinear(top[s], spec, points[on]) / np.maximum(den, 1e-30), 0.0)
    out = wp.zeros(len(points), dtype=wp.float64, device=device)
    wp.launch(_read_ratio, dim=len(points), device=device, inputs=[
        wp.array(top, dtype=float, device=device), wp.array(bottom, dtype=float, device=device),
        wp.vec3d(*[float(v) for v in spec.lower]), float(spec.voxel_size),
        wp.array(points, dtype=wp.vec3d, device=device), wp.array(side.astype(np.int32), dtype=int, device=device), out])
    got = out.numpy()
    assert 0.15 < (expected == 0).mean() < 0.6
    if wp.get_device(device).is_cuda:
        assert np.allclose(got, expected, rtol=1e-12, atol=0.0)
    else:
        assert np.array_equal(got, expected)


def test_the_concentration_on_the_device_is_the_host_reference(device):
    """concentration_terms (the entries' slots and mean reads in kernels over the store's blocks)
    against the plain host method (entry centres, their slots by np.rint and the reference's
    side, bincounts, the same blurs, grid.trilinear's ratio, the prior) on a sphere's store with
    random reference normals: the same to the bit on the CPU, to 1e-12 relative on a GPU."""
    import trimesh
    import warp as wp

    from stainbake.effects.rivulets import PRIOR_SHARE, concentration_terms
    from stainbake.fine import FineStore
    from stainbake.grid import SIDES, GridSpec, sided_shape, trilinear
    from stainbake.stain import _masked_blur

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    store = FineStore.from_mesh(sphere.vertices, sphere.faces, cell=0.002)
    spec = GridSpec.around(np.full(3, -0.06), np.full(3, 0.06), 13, 0.0)
    rng = np.random.default_rng(4)
    reference = rng.normal(size=tuple(spec.shape) + (3,))
    base = store.area.astype(np.float64) * rng.uniform(0.5, 1.5, store.entries)
    flow = base * rng.random(store.entries) ** 3
    num, den = concentration_terms(store, flow, spec, reference, 0.015, base=base, device=device)

    centres, layer = store.entry_cells()
    ijk = np.clip(np.rint((centres - spec.lower) / spec.voxel_size).astype(np.int64), 0, np.asarray(spec.shape) - 1)
    cell = np.ravel_multi_index(ijk.T, spec.shape)
    along = reference.reshape(-1, 3)[cell, layer // 2]
    side = (np.where(layer % 2 == 0, along, -along) < 0).astype(np.int64)
    slot = cell + side * int(np.prod(spec.shape))
    sums = [np.bincount(slot, weights=w, minlength=SIDES * int(np.prod(spec.shape))).reshape(sided_shape(spec))
            for w in (flow, base)]
    mask = sums[1] > 0
    blurred = [_masked_blur(s.astype(np.float32), mask, 0.015 / spec.voxel_size) for s in sums]
    mean = np.zeros(store.entries)
    for s in range(SIDES):
        on = side == s
        bottom = trilinear(blurred[1][s], spec, centres[on])
        mean[on] = np.where(bottom > 0, trilinear(blurred[0][s], spec, centres[on]) / np.maximum(bottom, 1e-30), 0.0)
    wetted = mean > 0
    prior = PRIOR_SHARE * np.average(mean[wetted], weights=base[wetted])
    expected_num, expected_den = flow + prior * base, (mean + prior) * base
    assert 0.05 < side.mean() < 0.95 and wetted.mean() > 0.9
    if wp.get_device(device).is_cuda:
        assert np.allclose(num, expected_num, rtol=1e-12, atol=0.0)
        assert np.allclose(den, expected_den, rtol=1e-12, atol=0.0)
    else:
        assert np.array_equal(num, expected_num) and np.array_equal(den, expected_den)


def test_a_drop_that_jitters_in_place_is_at_rest():
    """rivulets.moving: with positions from the last check, an attached drop is on its way only
    if it advanced more than ``rest`` since (a drop jittering in a corner has a speed but no
    way); airborne drops always are; without positions, any attached drop with a speed is."""
    from types import SimpleNamespace

    from stainbake.effects.rivulets import moving

    before = np.zeros((4, 3))
    state = SimpleNamespace(position=np.array([[0.0, 0.0, 1e-5], [0.0, 0.003, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
                            velocity=np.array([[0.0, 0.0, 1.5], [0.0, 0.01, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
                            status=np.array([0, 0, 0, 1]))
    sim = SimpleNamespace(state=lambda: state)
    assert moving(sim) == 3                                   # by speed: the jitterer counts
    assert moving(sim, before, rest=0.00025) == 2             # by way: the runner and the airborne
    assert moving(sim, before, rest=0.005) == 1               # none attached advanced 5 mm


def test_a_look_change_rereads_the_fine_store_from_the_cached_exposure(bakes):
    """The rain-on bake again with only the look changed (same cache): simulate, expose and
    accumulate are hits, resample reruns and reads the drops' fine store from the expose
    artifact (accumulate does not copy it): the streak map is the first bake's to the bit
    (and not empty)."""
    first = bakes[30.0]
    before = pt.read_map(first / "plate_streak.png")
    again = _bake(first.parent, "rate30", 30.0, "plate.obj", "--set", "look.strength=0.5")
    report = json.loads((again / "bake.json").read_text())
    status = {s["name"]: s["hit"] for s in report["stages"]}
    assert status["expose"] and status["accumulate"] and not status["resample"], status
    assert before.max() > 0.2 and np.array_equal(pt.read_map(again / "plate_streak.png"), before)


def test_the_rain_lands_on_the_faces_that_face_it_within_a_cell():
    """rain_exposure against closed forms: a roof under vertical rain 1, a wall leaning back by
    20 deg sin(20 deg), an overhang's underside 0; rain 27 deg from vertical from 8 sides on a
    vertical wall: the mean of max(0, sin 27 deg cos(k pi / 4)) over k = (1 + sqrt 2) sin 27 deg / 8.
    within_cell_share keeps each cell's total (its samples' shares sum to their count), gives a
    cell's roof and wall samples shares as 1 : sin(20 deg), and a cell facing away from the
    rain area-uniform shares (1).  rain_directions follows the emitter: 2 m/s rain in a 2 m/s
    wind falls at 45 deg."""
    from stainbake.effects import parse_effects
    from stainbake.effects.rivulets import rain_directions, rain_exposure, within_cell_share

    windy = parse_effects({"rain": {"speed": 2.0}, "wind": {"velocity": [2.0, 0.0, 0.0]}}, "effects")
    assert rain_directions(windy) == pytest.approx(np.array([[2 ** -0.5, 0.0, -(2 ** -0.5)]]))

    lean = np.radians(20.0)
    normals = np.array([[0, 0, 1.0], [np.cos(lean), 0, np.sin(lean)], [0, 0, -1.0], [1.0, 0, 0]])
    down = np.array([[0, 0, -1.0]])
    assert rain_exposure(normals, down)[:3] == pytest.approx([1.0, np.sin(lean), 0.0])
    tilt = np.radians(27.0)
    turns = 2 * np.pi * np.arange(8) / 8
    slanted = np.c_[np.sin(tilt) * np.cos(turns), np.sin(tilt) * np.sin(turns), -np.full(8, np.cos(tilt))]
    slanted[:, 0] = -slanted[:, 0]                  # toward -x: the +x-facing wall's first share faces it
    assert rain_exposure(normals[3:], slanted)[0] == pytest.approx((1 + np.sqrt(2)) * np.sin(tilt) / 8)
    cell = np.array([0, 0, 0, 0, 1, 1])
    exposure = rain_exposure(normals[[0, 0, 1, 1, 2, 2]], down)
    share = within_cell_share(cell, exposure)
    assert share[:4].sum() == pytest.approx(4.0) and share[0] / share[2] == pytest.approx(1 / np.sin(lean))
    assert share[4:] == pytest.approx([1.0, 1.0])


def test_the_rain_per_area_is_read_trilinearly_so_seeding_has_no_step_at_cell_edges():
    """arrival_per_area against closed forms on a row of stain cells 1 cm apart: at a cell's
    centre its own arrival per area (2, 6 kg/(m^2 s)); between two centres the ratio of the
    linear reads of kg and m^2 (a quarter of the way from a 1e-4 m^2 cell to a 3e-4 m^2 one:
    (0.75 x 2e-4 + 0.25 x 18e-4) / (0.75 x 1e-4 + 0.25 x 3e-4) = 4.0, no step where the
    nearest cell changes); a cell with no surface counts in neither (its neighbour's value all
    the way to it); 0 where no surface is near."""
    from stainbake.effects.rivulets import arrival_per_area
    from stainbake.grid import GridSpec

    spec = GridSpec(origin=(0.0, 0.0, 0.0), voxel_size=0.01, shape=(4, 2, 2))
    flat = lambda i: np.ravel_multi_index((i, 0, 0), spec.shape)
    cells = np.array([flat(0), flat(1), flat(1)])               # repeats sum
    arrival = np.array([2e-4, 9e-4, 9e-4])                       # kg/s
    area = np.array([1e-4, 1.5e-4, 1.5e-4])                      # m^2: 2 and 6 kg/(m^2 s)
    at = arrival_per_area(cells, arrival, area, spec)
    lower = np.asarray(spec.lower)
    x = lambda i: lower + [0.01 * i, 0.0, 0.0]
    got = at(np.array([x(0), x(1), x(0.25), x(0.5 - 1e-6), x(0.5 + 1e-6), x(1.5), x(2.5)]))
    assert got[:3] == pytest.approx([2.0, 6.0, 4.0])
    assert got[3] == pytest.approx(got[4], abs=1e-3)             # continuous across the edge
    assert got[5] == pytest.approx(6.0) and got[6] == 0.0        # the empty cell counts in neither
