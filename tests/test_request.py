"""One request: every table settable with --set, unknown tables named, cross-table rules checked
once, stages read only what they declare, and the referenced files found one way for loading and
for the cache key."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest
from PIL import Image

from conftest import TINY, asset, ledge_tower
from stainbake.bakery import make_job
from stainbake.cache import Cache
from stainbake.cli import main
from stainbake.errors import ConfigError
from stainbake.pipeline import Pipeline, view
from stainbake.progress import Reporter
from stainbake.request import ALWAYS_READABLE, JobView, Options, UndeclaredRead, build_job, parse_sets
from stainbake.stages import all_stages


def keys(job, tmp_path):
    return Pipeline(all_stages(), Cache(tmp_path / "cache"), Reporter(quiet=True)).keys(job)


def job_with(tmp_path, *sets, scene="default"):
    model = tmp_path / "tower.obj"
    if not model.exists():
        ledge_tower(model)
    return build_job(model, Options(scene=scene, preset="draft", overrides=parse_sets(list(sets)), device="cpu"))


# --- --set reaches every table ------------------------------------------------------------------

@pytest.mark.parametrize("item, table", [("foo.x=1", "foo"), ("render.size=3", "render"),
                                         ("name.x=1", "name"), ("description.x=1", "description")])
def test_set_unknown_table_exits_2_naming_the_valid_ones(tmp_path, capsys, item, table):
    model = ledge_tower(tmp_path / "tower.obj")
    code = main([str(model), "-o", str(tmp_path / "out"), "--cache-dir", str(tmp_path / "c"), *TINY,
                 "--set", item])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"unknown table {table!r}" in err
    for valid in ("voxelize", "simulate", "accumulate", "bake", "world", "look", "effects.<effect>"):
        assert valid in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("item, words", [
    ("simulate.bogus=1", ["unknown key simulate.bogus", "particle_spacing"]),
    ("effects.adhesion.bogus=1", ["unknown key effects.adhesion.bogus", "k_w"]),
    ("effects.nonesuch.x=1", ["unknown effect effects.nonesuch", "adhesion"]),
    ("effects.k_w=800", ["effects.<effect>.<key>"]),
    ("look.bogus=1", ["unknown key look.bogus", "strength"]),
    ("world.object_size=1000", ["world.object_size", "out of range"]),
    ("voxelize.sign=sideways", ["voxelize.sign", "winding"]),      # a string key: no traceback
    ("simulate.duration=fast", ["simulate.duration must be a number"]),
    ("simulate.=1", ["empty key"]),
])
def test_set_bad_key_or_value_is_one_line(tmp_path, capsys, item, words):
    model = ledge_tower(tmp_path / "tower.obj")
    code = main([str(model), "-o", str(tmp_path / "out"), *TINY, "--set", item])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, err


def test_scene_tables_are_overridable_and_change_only_their_stages(tmp_path):
    base = keys(job_with(tmp_path), tmp_path)
    kw = job_with(tmp_path, "effects.adhesion.k_w=800")
    assert kw.scene.effects["adhesion"].k_w == 800.0
    changed = keys(kw, tmp_path)
    assert [s for s in base if base[s] != changed[s]] == ["simulate", "expose", "accumulate", "resample", "export"]
    mm = keys(job_with(tmp_path, "world.rain_mm=2000"), tmp_path)        # the exposure: never the rain
    assert [s for s in base if base[s] != mm[s]] == ["expose", "accumulate", "resample", "export"]
    look = keys(job_with(tmp_path, "look.strength=2"), tmp_path)
    assert [s for s in base if base[s] != look[s]] == ["resample", "export"]
    size = job_with(tmp_path, "world.object_size=2")
    assert size.scene.world.object_size == 2.0
    assert keys(size, tmp_path)["load"] != base["load"]
    wind = job_with(tmp_path, "effects.rain.azimuths=1", "effects.wind.drag_time=0.5")   # naming an effect switches it on
    assert "wind" in wind.scene.effects
    with pytest.raises(ConfigError, match="azimuths = 1"):   # the default's wind rose and one wind: refused
        job_with(tmp_path, "effects.wind.drag_time=0.5")
    off = job_with(tmp_path, "effects.evaporation.enabled=false")
    assert "evaporation" not in off.scene.effects


def test_set_effect_reaches_bake_json(tmp_path):
    model = ledge_tower(tmp_path / "tower.obj")
    cache = tmp_path / "cache"
    assert main([str(model), "-o", str(tmp_path / "a"), "--cache-dir", str(cache), *TINY]) == 0
    assert main([str(model), "-o", str(tmp_path / "b"), "--cache-dir", str(cache), *TINY,
                 "--set", "effects.adhesion.k_w=800", "--set", "look.strength=2"]) == 0
    a, b = (json.loads((tmp_path / d / "bake.json").read_text()) for d in "ab")
    assert a["scene"]["effects"]["adhesion"]["k_w"] == 2500.0
    assert b["scene"]["effects"]["adhesion"]["k_w"] == 800.0 and b["scene"]["look"]["strength"] == 2.0
    key = {r["name"]: r["key"] for r in a["stages"]}, {r["name"]: r["key"] for r in b["stages"]}
    assert key[0]["simulate"] != key[1]["simulate"] and key[0]["voxelize"] == key[1]["voxelize"]
    assert {r["name"]: r["status"] for r in b["stages"]}["simulate"] == "miss"


def test_overrides_through_make_job_split_scene_and_preset(tmp_path):
    model = ledge_tower(tmp_path / "tower.obj")
    job = make_job(model, "default", "draft", {"simulate": {"duration": 1.0}, "look": {"strength": 0.5}},
                   "cpu", 0, "y", "keep", None)
    assert job.preset.simulate.duration == 1.0 and job.scene.look.strength == 0.5


# --- cross-table rules ----------------------------------------------------------------------------

def test_sdf_band_must_cover_the_kernel_support(tmp_path):
    with pytest.raises(ConfigError) as info:
        job_with(tmp_path, "voxelize.band=1", "voxelize.resolution=256", "simulate.particle_spacing=0.03")
    assert "voxelize.band >=" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(ConfigError):        # a small simulated object makes the voxels finer
        job_with(tmp_path, "world.object_size=0.1")
    for preset in ("draft", "standard", "final"):           # the shipped presets obey it
        build_job(tmp_path / "tower.obj", Options(preset=preset, device="cpu"), check_budget=False)


# --- stages read only what they declare ----------------------------------------------------------

def test_view_refuses_undeclared_reads_and_pickles():
    from types import SimpleNamespace as NS

    job = NS(preset=NS(simulate=NS(duration=2.0, spacing=0.1), bake=NS(size=64)), seed=3, device="cpu")
    v = JobView(job, ("preset.simulate.duration", "seed"))
    assert v.preset.simulate.duration == 2.0 and v.seed == 3 and v.device == "cpu"
    for read in (lambda: v.preset.bake, lambda: v.preset.simulate.spacing, lambda: v.model):
        with pytest.raises(UndeclaredRead):
            read()
    with pytest.raises(AttributeError):
        v.seed = 4
    again = pickle.loads(pickle.dumps(v))
    assert again.preset.simulate.duration == 2.0
    with pytest.raises(UndeclaredRead):
        again.preset.bake


def test_each_stage_key_reads_every_field_it_declares(tmp_path):
    """A declared read the key never looks at would let a changed setting reuse a stale result;
    an undeclared one raises (the bakes of the suite run every stage through its view)."""
    job = job_with(tmp_path)
    texture = tmp_path / "kw.png"
    Image.fromarray(np.full((4, 4), 128, np.uint8)).save(texture)
    scene = tmp_path / "kw.toml"
    scene.write_text(f'[effects.adhesion]\n[effects.adhesion_map]\ntexture = "{texture.name}"\n')
    textured = job_with(tmp_path, scene=str(scene))
    streaks = job_with(tmp_path, scene="streaks")          # rivulets: the texel size keys the exposure
    for stage in all_stages():
        seen = set()
        for j in (job, textured, streaks):
            v = JobView(j, stage.reads)
            stage.params(v)
            seen |= object.__getattribute__(v, "_seen")
        assert seen - set(ALWAYS_READABLE) == set(stage.reads), stage.name


def test_pipeline_hands_stages_a_view(tmp_path):
    job = job_with(tmp_path)
    unwrap = next(s for s in all_stages() if s.name == "unwrap")
    v = view(job, unwrap)
    assert v.preset.bake.atlas is False
    with pytest.raises(UndeclaredRead):
        v.preset.bake.texture_size                     # texture size must not reach unwrap


# --- one resolver for loading and the cache key ---------------------------------------------------

def _escaped_gltf(tmp_path):
    """BoxTextured as a .gltf whose texture is ``my tex.png`` and first buffer ``buf 0.bin``,
    both named by URL-escaped URIs (as exporters write them)."""
    import trimesh

    scene = trimesh.load(asset("box-textured/BoxTextured.glb"), force="scene")
    files = trimesh.exchange.gltf.export_gltf(scene, embed_buffers=False)
    doc = json.loads(files.pop("model.gltf"))
    folder = tmp_path / "box"
    folder.mkdir()
    image = doc["images"][0]
    png = files[doc["buffers"][doc["bufferViews"][image.pop("bufferView")]["buffer"]]["uri"]]
    (folder / "my tex.png").write_bytes(png)
    image["uri"] = "my%20tex.png"
    for name, data in files.items():
        (folder / name.replace("gltf_buffer_0", "buf 0")).write_bytes(data)
    doc["buffers"][0]["uri"] = "buf%200.bin"
    (folder / "box.gltf").write_text(json.dumps(doc))
    return folder / "box.gltf"


def test_url_escaped_texture_is_loaded_and_keyed(tmp_path):
    from stainbake.asset.load import load_model

    model = _escaped_gltf(tmp_path)
    part = load_model(model).parts[0]
    assert part.base_color is not None and part.base_color.size[0] > 2
    opts = Options(preset="draft", device="cpu")
    before = keys(build_job(model, opts), tmp_path)["load"]
    with Image.open(model.parent / "my tex.png") as im:
        flipped = im.convert("RGB").transpose(Image.Transpose.FLIP_LEFT_RIGHT)
    flipped.save(model.parent / "my tex.png")
    assert keys(build_job(model, opts), tmp_path)["load"] != before


def test_obj_map_options_and_spaces_in_names(tmp_path):
    from stainbake.asset.load import load_model
    from stainbake.asset.refs import find_refs, mtl_map_file

    assert mtl_map_file("-s 1 1 1 tex.png") == "tex.png"
    assert mtl_map_file("-bm 0.5 -o 0 0 my tex.png") == "my tex.png"
    assert mtl_map_file("-clamp on  two  spaces.png") == "two  spaces.png"
    pixels = np.zeros((8, 8, 3), np.uint8)
    pixels[:, 4:] = (200, 30, 10)
    for name, line in (("my tex.png", "map_Kd my tex.png"), ("t.png", "map_Kd -s 1 1 1 t.png")):
        d = tmp_path / name.replace(" ", "_")
        d.mkdir()
        Image.fromarray(pixels).save(d / name)
        (d / "q.mtl").write_text(f"newmtl paint\nKd 1 1 1\n{line}\n")
        (d / "q.obj").write_text("mtllib q.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\n"
                                 "vt 0 1\nusemtl paint\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
        assert [r.path.name for r in find_refs(d / "q.obj")] == ["q.mtl", name]
        part = load_model(d / "q.obj").parts[0]
        assert part.base_color is not None
        assert np.asarray(part.base_color)[0, 7, :3].tolist() == [200, 30, 10]


def test_reference_outside_the_folder_is_refused_without_saying_whether_it_exists(tmp_path):
    from stainbake.asset.load import load_model
    from stainbake.errors import InputError

    outside = tmp_path / "secret.png"
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(outside)
    messages = []
    for target in ("../secret.png", "../absent.png", str(outside)):
        d = tmp_path / f"m{len(messages)}"
        d.mkdir()
        (d / "q.mtl").write_text(f"newmtl paint\nmap_Kd {target}\n")
        (d / "q.obj").write_text("mtllib q.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 1 1\n"
                                 "usemtl paint\nf 1/1 2/2 3/3\n")
        with pytest.raises(InputError) as info:
            load_model(d / "q.obj")
        messages.append(str(info.value).replace(target, "X"))
        assert "outside the model's folder" in messages[-1] and "--allow-outside-refs" in messages[-1]
    assert messages[0] == messages[1], "the message must not tell whether the outside file exists"
    d = tmp_path / "m0"
    assert load_model(d / "q.obj", allow_outside_refs=True).parts[0] is not None


# --- one command layer ------------------------------------------------------------------------------

def test_bake_and_batch_share_their_options():
    from stainbake.batch import _parser as batch_parser
    from stainbake.cli import _bake_parser

    def options(parser):
        return {s for a in parser._actions for s in a.option_strings}

    shared = options(_bake_parser()) & options(batch_parser())
    for flag in ("--scene", "--preset", "--set", "--device", "--cache-dir", "--force", "--seed", "--up",
                 "--uv", "--texture-size", "--atlas", "--allow-outside-refs", "--quiet", "--debug"):
        assert flag in shared, flag


def test_batch_does_not_import_the_cli():
    import subprocess
    import sys

    code = "import sys, stainbake.batch, stainbake.bakery; sys.exit('stainbake.cli' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_debug_keeps_warp_warnings_through_a_bake(tmp_path):
    import warp as wp

    from stainbake.bakery import bake
    from stainbake.cli import setup_process

    if not hasattr(wp.config, "log_level"):
        pytest.skip("this Warp has no log levels")
    setup_process("bake", debug=True)
    assert wp.config.log_level == wp.LOG_WARNING
    model = ledge_tower(tmp_path / "tower.obj")
    bake(model, tmp_path / "out", preset="draft", device="cpu", cache_dir=str(tmp_path / "cache"), quiet=True,
         overrides=parse_sets(["simulate.duration=0.2", "bake.texture_size=64", "voxelize.resolution=32",
                               "accumulate.resolution=24", "simulate.particle_spacing=0.04"]))
    assert wp.config.log_level == wp.LOG_WARNING, "bake() reset Warp's log level"
    setup_process("bake", debug=False)
    assert wp.config.log_level == wp.LOG_ERROR


def test_foreign_absolute_path_uses_the_file_of_that_name_in_the_folder(tmp_path):
    """Exporters write C:\\art\\paint.png or /home/artist/paint.png: the copy beside the model is
    used, with a warning (nothing outside the folder is looked at)."""
    from stainbake.asset.load import load_model

    pixels = np.zeros((8, 8, 3), np.uint8)
    pixels[:, 4:] = (200, 30, 10)
    Image.fromarray(pixels).save(tmp_path / "paint.png")
    for i, written in enumerate(("C:\\art\\paint.png", "/home/artist/paint.png")):
        (tmp_path / f"q{i}.mtl").write_text(f"newmtl paint\nmap_Kd {written}\n")
        (tmp_path / f"q{i}.obj").write_text(f"mtllib q{i}.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvt 1 0\n"
                                            "vt 1 1\nusemtl paint\nf 1/1 2/2 3/3\n")
        model = load_model(tmp_path / f"q{i}.obj")
        assert np.asarray(model.parts[0].base_color)[0, 7, :3].tolist() == [200, 30, 10]
        assert any("used paint.png found there" in w for w in model.warnings), model.warnings
