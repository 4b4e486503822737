"""Stress suite, hard meshes: each baked through the real pipeline at TINY settings, then the
solver stepped on the pipeline's own wall field with every invariant checked every 10 steps.

Meshes (tests/stress_meshes.py): a plate thinner than a voxel, a knife edge, a deep concave bowl,
a ledge and an overhang, a box in a sharp inside corner, the non-watertight bunny scan, duplicate
and degenerate triangles, inverted normals; and one model baked at scale 1e-3, 1e4 and offset 1e5,
whose maps must match the unit model's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import stress_meshes as sm
from conftest import TINY, asset
from stainbake.asset.images import read_data_map
from stainbake.bakery import bake, make_job
from stainbake.cache import Cache
from stainbake.pipeline import Pipeline
from stainbake.progress import Reporter
from stainbake.sim.solver import Solver
from stainbake.stages import all_stages
from stainbake.stages.simulate import surface_grid


def tiny_overrides() -> dict:
    """The ``--set`` items of conftest.TINY as {table: {key: value}}."""
    import tomllib

    out: dict[str, dict] = {}
    for flag, item in zip(TINY, TINY[1:]):
        if flag == "--set":
            name, value = item.split("=", 1)
            table, key = name.split(".", 1)
            out.setdefault(table, {})[key] = tomllib.loads(f"v = {value}")["v"]
    return out


TINY_SETTINGS = tiny_overrides()
SOLVER_STEPS = 200

MESHES = {
    "thin_plate": sm.thin_plate,
    "deep_bowl": sm.deep_bowl,
    "ledge_overhang": sm.ledge_overhang,
    "box_in_corner": sm.box_in_corner,
    "duplicates_degenerate": sm.messy_duplicates,
    "inverted_normals": lambda: sm.inverted(sm.ledge_overhang()),
}


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("stress_cache")


def bake_tiny(model: Path, out: Path, cache: Path, up: str = "z", seed: int = 0,
              overrides: dict = TINY_SETTINGS, scene: str = "default") -> dict:
    return bake(model, out, scene=scene, preset="draft", overrides=overrides, device="cpu",
                cache_dir=str(cache), quiet=True, up=up, seed=seed)


def pipeline_artifacts(model: Path, cache: Path, up: str, target: str, overrides: dict = TINY_SETTINGS):
    """Artifacts of the (cached) pipeline up to ``target`` for the TINY job, and the job."""
    job = make_job(model, "default", "draft", overrides, "cpu", 0, up, "keep", None)
    result = Pipeline(all_stages(), Cache(cache), Reporter(quiet=True)).run(job, target)
    return job, result.artifacts


def solver_on_pipeline_wall(model: Path, cache: Path, up: str, overrides: dict = TINY_SETTINGS) -> Solver:
    """A Solver on the wall field the pipeline made for ``model`` with the TINY job's settings."""
    job, artifacts = pipeline_artifacts(model, cache, up, "voxelize", overrides)
    wall = artifacts["voxelize"]
    surface = surface_grid(wall.spec, job.preset.accumulate.resolution)
    return Solver(wall, surface, job.preset.simulate, job.scene.effects, job.seed, job.device)


def check_mesh_case(model: Path, tmp_path: Path, cache: Path, up: str = "z",
                    overrides: dict = TINY_SETTINGS) -> dict:
    """Bake ``model``, check the bake's invariants, then step a solver on its wall, checked."""
    out = tmp_path / "out"
    report = bake_tiny(model, out, cache, up, overrides=overrides)
    volume = pipeline_artifacts(model, cache, up, "accumulate", overrides)[1]["accumulate"]
    sim = pipeline_artifacts(model, cache, up, "simulate", overrides)[1]["simulate"]
    sm.check_bake(report, out, model.stem, volume, sim)
    assert sim.fields["wetness"].max() > 0.0, "rain must reach the model"
    solver = solver_on_pipeline_wall(model, cache, up, overrides)
    worst = sm.run_checked(solver, SOLVER_STEPS)
    assert worst["live"] > 0
    d = report["simulation"]
    print(f"{model.stem}: emitted {d['particles_emitted']}, clamped {d['clamped_lookups']}, blocked "
          f"{d.get('blocked_moves')}, dt limited by {d.get('dt_limited_by')}, warnings {report['warnings']}; "
          f"solver run: {worst}")
    return worst


@pytest.mark.parametrize("name", sorted(MESHES))
def test_mesh_case(name, tmp_path, cache_dir):
    model = tmp_path / f"{name}.obj"
    MESHES[name]().export(model)
    check_mesh_case(model, tmp_path, cache_dir)


def test_messy_bunny_scan(tmp_path, cache_dir):
    """The non-watertight, hole-riddled scan (y up, as shipped)."""
    check_mesh_case(asset("bunny-scan-res2-messy/bun_zipper_res2.ply"), tmp_path, cache_dir, up="y")


def test_wind_scene_rains_on_the_model(tmp_path, cache_dir):
    """The shipped slanted-rain scene through the pipeline: rain arrives (through the upwind side
    of the domain too), wets the model, and every bake invariant holds."""
    model = tmp_path / "ledge_overhang.obj"
    sm.ledge_overhang().export(model)
    out = tmp_path / "out"
    report = bake_tiny(model, out, cache_dir, scene="wind")
    sm.check_bake(report, out, model.stem)
    assert report["simulation"]["particles_emitted"] > 50, report["simulation"]["emitter"]
    assert not [w for w in report["warnings"] if "rain" in w], report["warnings"]


def test_inverted_normals_bake_like_the_original(tmp_path, cache_dir):
    """Reversing every face's winding must not turn the model inside out: same wall field."""
    a, b = tmp_path / "a.obj", tmp_path / "b.obj"
    sm.ledge_overhang().export(a)
    sm.inverted(sm.ledge_overhang()).export(b)
    wall_a = pipeline_artifacts(a, cache_dir, "z", "voxelize")[1]["voxelize"]
    wall_b = pipeline_artifacts(b, cache_dir, "z", "voxelize")[1]["voxelize"]
    assert wall_a.spec == wall_b.spec
    np.testing.assert_allclose(wall_a.sdf, wall_b.sdf, atol=1e-6)
    assert (wall_a.sdf < 0).sum() > 100, "the model has an inside"


def drop_on_the_blade(solver: Solver, model: Path, cache: Path, rows: int = 12) -> None:
    """Particles two voxels straight above the knife's apex line, falling at the speed cap."""
    vertices, _, _ = pipeline_artifacts(model, cache, "z", "load")[1]["load"].sim_mesh()
    apex = vertices[vertices[:, 2] > vertices[:, 2].max() - 1e-9]
    start, end = apex[apex[:, 1].argmin()], apex[apex[:, 1].argmax()]
    x = start + np.linspace(0.05, 0.95, rows)[:, None] * (end - start)
    x[:, 2] += 2.0 * solver.wall.spec.voxel_size
    solver.place(x, np.tile([0.0, 0.0, -solver.settings.speed_cap], (rows, 1)))


def test_knife_edge(tmp_path, cache_dir):
    """A 4 degree blade: besides the rain, a row of drops lands exactly on the apex."""
    model = tmp_path / "knife_edge.obj"
    sm.knife_edge().export(model)
    out = tmp_path / "out"
    report = bake_tiny(model, out, cache_dir)
    sm.check_bake(report, out, model.stem)
    solver = solver_on_pipeline_wall(model, cache_dir, "z")
    drop_on_the_blade(solver, model, cache_dir)
    sm.run_checked(solver, SOLVER_STEPS, every=5)


# --- scale and offset independence -----------------------------------------------------------

VARIANTS = {"unit": (1.0, (0.0, 0.0, 0.0)), "scale_1e-3": (1e-3, (0.0, 0.0, 0.0)),
            "scale_1e4": (1e4, (0.0, 0.0, 0.0)), "offset_1e5": (1.0, (1e5, -1e5, 1e5))}
MAPS = ("dirt", "wetness", "flow")
#: Tolerances on map differences (values 0..1, in 8-bit grey levels; the maps are 16-bit).  The loader maps every variant into
#: the same sim frame in float64; the residual is ~1e-16 relative (scale) and ~1e5 * 1e-16 = 1e-11 m
#: (offset), four orders below the float32 resolution of the sim (1e-7 m at 1 m), so the runs are
#: identical up to an occasional ulp; an ulp may still flip one trajectory in a chaotic splash.
#: Allowed: mean |diff| under half a grey level, and under 1 % of texels off by more than 2 levels.
#: The negative control (another rain seed, same model) must exceed them by far.
MEAN_TOL = 0.5 / 255
OUTLIER_LEVEL, OUTLIER_FRACTION = 2.5 / 255, 0.01


def map_difference(a: dict, b: dict) -> dict:
    out = {}
    for name in MAPS:
        diff = np.abs(a[name] - b[name])
        out[name] = (float(diff.mean()), float((diff > OUTLIER_LEVEL).mean()))
    return out


def within_tolerance(diff: dict) -> bool:
    return all(mean <= MEAN_TOL and outliers <= OUTLIER_FRACTION for mean, outliers in diff.values())


def test_maps_independent_of_scale_and_offset(tmp_path, cache_dir):
    base = sm.ledge_overhang()
    maps, reports = {}, {}
    runs = [(name, *variant, 0) for name, variant in VARIANTS.items()] + [("unit_seed1", 1.0, (0, 0, 0), 1)]
    for name, scale, offset, seed in runs:
        model = sm.write_obj_with_uv(base, tmp_path / f"{name}.obj", uv_source=base, scale=scale, offset=offset)
        out = tmp_path / f"out_{name}"
        reports[name] = bake_tiny(model, out, cache_dir, seed=seed)
        sm.check_bake(reports[name], out, model.stem)
        maps[name] = {m: read_data_map(out / f"{model.stem}_{m}.png") for m in MAPS}
    for name in VARIANTS:
        assert maps[name]["dirt"].shape == maps["unit"]["dirt"].shape
        diff = map_difference(maps[name], maps["unit"])
        assert within_tolerance(diff), (name, diff)
        ledger = reports[name]["ledgers"]["insoluble"]
        unit = reports["unit"]["ledgers"]["insoluble"]
        assert ledger["initial"] == pytest.approx(unit["initial"], rel=1e-6), "same pre-deposit in the sim frame"
    control = map_difference(maps["unit_seed1"], maps["unit"])
    assert not within_tolerance(control), ("the tolerance must be able to fail", control)
    assert max(mean for mean, _ in control.values()) > 10 * MEAN_TOL


# --- slow: finer grids, real scans, long runs on hard meshes ----------------------------------

FINE = {"voxelize": {"resolution": 128, "band": 6.0}, "accumulate": {"resolution": 96},
        "simulate": {"particle_spacing": 0.02, "duration": 0.6, "max_particles": 12000},
        "bake": {"texture_size": 256}}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["thin_plate", "knife_edge", "box_in_corner", "deep_bowl"])
def test_mesh_case_fine_grid(name, tmp_path, cache_dir):
    """The hard meshes at a voxel of l0 / 2.3 (the SDF resolves the features; more particles)."""
    model = tmp_path / f"{name}.obj"
    {**MESHES, "knife_edge": sm.knife_edge}[name]().export(model)
    fine = {t: {**TINY_SETTINGS.get(t, {}), **FINE.get(t, {})} for t in set(TINY_SETTINGS) | set(FINE)}
    print(name, check_mesh_case(model, tmp_path, cache_dir, overrides=fine))


@pytest.mark.slow
@pytest.mark.parametrize("relative", ["stanford-bunny/stanford-bunny.obj", "spot/spot_triangulated.obj",
                                      "fandisk/fandisk.obj"])
def test_real_meshes(relative, tmp_path, cache_dir):
    """Shared real meshes (69k-face bunny with holes, spot, the sharp-edged fandisk), y up."""
    path = asset(relative)
    check_mesh_case(path, tmp_path, cache_dir, up="y")


@pytest.mark.slow
def test_long_pooling_in_the_bowl(tmp_path, cache_dir):
    """3000 substeps of heavy rain into the deep bowl: water pools (hydrostatic pressure, dense
    bulk), the densities stay below 1.5 rho0 and nothing leaks into the walls."""
    from stainbake.params import build
    from stainbake.sim import SimSettings, parse_effects

    model = tmp_path / "deep_bowl.obj"
    sm.deep_bowl().export(model)
    job, artifacts = pipeline_artifacts(model, cache_dir, "z", "voxelize")
    wall = artifacts["voxelize"]
    effects = parse_effects({"rain": {"rate": 150.0, "margin": 0.0}, "adhesion": {}, "insoluble_dirt": {},
                             "soluble_dirt": {}, "evaporation": {"rate": 0.05}}, "effects")
    settings = build(SimSettings, {"particle_spacing": 0.03, "max_particles": 8000, "max_lifetime": 60.0},
                     "simulate")
    solver = Solver(wall, surface_grid(wall.spec, 40), settings, effects, 0, "cpu")
    worst = sm.run_checked(solver, 3000, every=100)
    print("bowl", solver.diagnostics()["simulated_time_s"], worst)
    assert worst["live"] > 1000, "water must pool in the bowl"
    assert worst["rho_max_over_rho0"] > 0.9
