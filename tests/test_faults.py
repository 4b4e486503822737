"""Bad input and faults: every bad file or setting ends with a one-line error, exit code 2 and no
output; the memory budget refuses presets that cannot fit; the cache detects damaged artifacts,
says so in bake.json and recomputes them; concurrent bakes on one cache both succeed.

The bad-input cases (:data:`BAD_INPUTS`) are shared with ``tests/fault_table.py``, which runs them
through the real command line and prints the table of docs/faults.md.
"""

from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import TINY, ledge_tower

ROOT = Path(__file__).resolve().parent.parent


# --- files with one thing wrong ------------------------------------------------------------------

def tower(d: Path, suffix: str = ".obj") -> Path:
    return ledge_tower(d / f"tower{suffix}")


def random_bytes(n: int, seed: int = 0) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


def truncated(path: Path, fraction: float = 0.5) -> Path:
    data = path.read_bytes()
    out = path.with_name(f"cut_{path.name}")
    out.write_bytes(data[: int(len(data) * fraction)])
    return out


def embedded_gltf(d: Path) -> Path:
    """The ledge tower as a .gltf with its buffer embedded as a data: URI."""
    import trimesh

    mesh = trimesh.load(tower(d), force="mesh")
    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(mesh), embed_buffers=True)
    path = d / "tower.gltf"
    path.write_bytes(files["model.gltf"])
    return path


def textured_obj(d: Path) -> Path:
    """A quad with UVs and no material (what --base-texture is for)."""
    path = d / "quad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
                    "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    return path


def glb_with_garbage_image(d: Path) -> Path:
    """A textured box .glb whose embedded PNG bytes are replaced by random bytes."""
    import trimesh
    from PIL import Image

    box = trimesh.creation.box()
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    image = Image.fromarray(np.full((16, 16, 3), 180, np.uint8))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=image)
    data = bytearray(trimesh.Scene(box).export(file_type="glb"))
    json_len = int.from_bytes(data[12:16], "little")
    doc = json.loads(data[20:20 + json_len])
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    start = 20 + json_len + 8 + view.get("byteOffset", 0)
    data[start:start + view["byteLength"]] = random_bytes(view["byteLength"], 3)
    path = d / "garbage_texture.glb"
    path.write_bytes(bytes(data))
    return path


def write(d: Path, name: str, content: str | bytes) -> Path:
    path = d / name
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return path


def ply_points(d: Path) -> Path:
    pts = np.random.default_rng(0).random((50, 3))
    header = "ply\nformat ascii 1.0\nelement vertex 50\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    return write(d, "cloud.ply", header + "\n".join(" ".join(f"{v:.4f}" for v in p) for p in pts) + "\n")


def ply_bad_index(d: Path) -> Path:
    header = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
              "element face 1\nproperty list uchar int vertex_indices\nend_header\n")
    return write(d, "bad_index.ply", header + "0 0 0\n1 0 0\n0 1 0\n3 0 1 99\n")


def preset_file(d: Path, text: str) -> Path:
    return write(d, "preset.toml", text)


#: name -> (make(folder) -> extra argv, words the one-line message must contain).
BAD_INPUTS = {
    "missing file": (lambda d: [str(d / "nope.obj")], "does not exist"),
    "folder instead of file": (lambda d: [str(d)], "folder"),
    "unsupported extension": (lambda d: [str(write(d, "model.fbx", b"Kaydara FBX Binary"))], "unsupported format"),
    "empty file (0 bytes)": (lambda d: [str(write(d, "empty.obj", b""))], "empty"),
    "OBJ with no faces": (lambda d: [str(write(d, "nofaces.obj", "# nothing here\no thing\n"))], "no triangles"),
    "PLY with zero faces": (lambda d: [str(write(d, "zero.ply", "ply\nformat ascii 1.0\nelement vertex 0\n"
                                                 "property float x\nproperty float y\nproperty float z\n"
                                                 "element face 0\nproperty list uchar int vertex_indices\n"
                                                 "end_header\n"))], "no triangles"),
    "point cloud (PLY, vertices only)": (lambda d: [str(ply_points(d))], "point"),
    **{f"random bytes {ext}": ((lambda ext: lambda d: [str(write(d, f"noise{ext}", random_bytes(4096, 1)))])(ext),
                               "") for ext in (".obj", ".ply", ".stl", ".gltf", ".glb")},
    **{f"truncated {ext}": ((lambda ext: lambda d: [str(truncated(tower(d, ext), 0.6))])(ext), "")
       for ext in (".obj", ".ply", ".stl", ".glb")},
    "truncated .gltf": (lambda d: [str(truncated(embedded_gltf(d), 0.6))], ""),
    "NaN vertex": (lambda d: [str(write(d, "nan.obj", "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n"))], "NaN"),
    "infinite vertex": (lambda d: [str(write(d, "inf.obj", "v 0 0 0\nv 1 0 0\nv inf 1 0\nf 1 2 3\n"))], "infinite"),
    "zero extent (all vertices at one point)": (
        lambda d: [str(write(d, "point.obj", "v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n"))], "zero extent"),
    "face index out of range (OBJ)": (lambda d: [str(write(d, "oob.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"))],
                                      "range"),
    "face index out of range (PLY)": (lambda d: [str(ply_bad_index(d))], "range"),
    "--base-texture is garbage": (lambda d: [str(textured_obj(d)), "--base-texture",
                                             str(write(d, "garbage.png", random_bytes(2000, 2)))], "texture"),
    "--base-texture missing": (lambda d: [str(textured_obj(d)), "--base-texture", str(d / "none.png")],
                               "does not exist"),
    "glTF with a garbage embedded image": (lambda d: [str(glb_with_garbage_image(d))], "embedded texture"),
    "unknown preset key": (lambda d: [str(tower(d)), "--set", "simulate.bogus=1"], "unknown key simulate.bogus"),
    "unknown preset table (file)": (lambda d: [str(tower(d)), "--preset", str(preset_file(d, "[render]\nx = 1\n"))],
                                    "unknown key 'render'"),
    "unknown key in a preset file": (lambda d: [str(tower(d)), "--preset",
                                                str(preset_file(d, "[voxelize]\nresolutoin = 64\n"))],
                                     "unknown key voxelize.resolutoin"),
    "wrong type (string for int)": (lambda d: [str(tower(d)), "--set", "simulate.max_particles=many"],
                                    "must be an integer"),
    "wrong type (float for int)": (lambda d: [str(tower(d)), "--set", "voxelize.resolution=1.5"],
                                   "must be an integer"),
    "wrong type (table for number)": (lambda d: [str(tower(d)), "--preset",
                                                 str(preset_file(d, "simulate = 3\n"))], "must be a table"),
    "out of range value": (lambda d: [str(tower(d)), "--set", "bake.texture_size=100000"], "out of range"),
    "negative duration": (lambda d: [str(tower(d)), "--set", "simulate.duration=-1"], "out of range"),
    "not TOML": (lambda d: [str(tower(d)), "--preset", str(preset_file(d, "[voxelize\nresolution=\n"))],
                 "not valid TOML"),
    "unknown scene": (lambda d: [str(tower(d)), "--scene", "nope"], "unknown scene"),
    "malformed --set": (lambda d: [str(tower(d)), "--set", "resolution"], "TABLE.KEY=VALUE"),
    "preset needs more memory than the machine has": (
        lambda d: [str(tower(d)), "--set", "accumulate.resolution=1024"], "lower accumulate.resolution"),
}


def run_cli(argv: list[str], timeout: float = 120, env: dict | None = None,
            wrapper: list[str] = ()) -> subprocess.CompletedProcess:
    """``stainbake ARGV`` in a fresh interpreter (started by ``python WRAPPER...`` when given)."""
    return subprocess.run([sys.executable, *wrapper, "-m", "stainbake.cli", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env={**os.environ, **(env or {})})


def bad_input_argv(name: str, folder: Path) -> tuple[list[str], str, Path]:
    """(argv, expected words, -o folder) of one :data:`BAD_INPUTS` case."""
    make, words = BAD_INPUTS[name]
    out = folder / "out"
    # TINY first: a case's own --preset / --set must win over it
    return [*TINY, "-o", str(out), "--cache-dir", str(folder / "cache"), *make(folder)], words, out


# --- bad input: one line, exit 2, nothing written -------------------------------------------------

#: cases the code does not handle yet (name -> reason); each is xfail(strict) until its fix lands
KNOWN_GAPS: dict[str, str] = {}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_GAPS[n]))
                                  if n in KNOWN_GAPS else n for n in BAD_INPUTS])
def test_bad_input_one_line_exit_2_no_output(tmp_path, capsys, name):
    from stainbake.cli import main

    argv, words, out = bad_input_argv(name, tmp_path)
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, (code, err)
    assert len(err.splitlines()) == 1 and err.startswith("stainbake: error: "), err
    assert words.lower() in err.lower(), err
    assert "Traceback" not in err
    assert not out.exists(), f"{out} was created"
    assert not any((tmp_path / "cache").rglob("*.npz")), "a failed input left cache artifacts"


def test_bad_input_keeps_existing_outputs(tmp_path):
    """A bad rebake into an existing output folder leaves it exactly as it was."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "tower.glb").write_bytes(b"old glb")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    from stainbake.cli import main

    assert main([str(write(tmp_path, "noise.glb", random_bytes(999))), "-o", str(out), *TINY]) == 2
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_bad_input_through_the_real_process(tmp_path):
    """The same contract seen from outside: exit status 2, one stderr line, no traceback."""
    argv, words, out = bad_input_argv("truncated .glb", tmp_path)
    proc = run_cli(argv)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not out.exists()


# --- memory budget -------------------------------------------------------------------------------

def _job(overrides: dict, device: str = "cpu"):
    from stainbake.config import load_preset, load_scene
    from stainbake.job import Job

    return Job(model=Path("m.obj"), scene=load_scene("default"), preset=load_preset("standard", overrides),
               device=device)


def test_budget_names_the_setting_to_lower():
    from stainbake.budget import check_memory
    from stainbake.errors import ConfigError

    cases = {"accumulate.resolution": {"accumulate": {"resolution": 1024}},
             "voxelize.resolution": {"voxelize": {"resolution": 1024}},
             "simulate.max_particles": {"simulate": {"max_particles": 50_000_000}},
             "bake.texture_size": {"bake": {"texture_size": 8192}}}
    for setting, overrides in cases.items():
        with pytest.raises(ConfigError) as err:
            check_memory(_job(overrides), ram=4e9)
        message = str(err.value)
        assert f"lower {setting}" in message and "needs ~" in message and "4.0 GB available" in message, message
        assert len(message.splitlines()) == 1


def test_budget_passes_shipped_presets():
    """Every shipped preset fits a 4 GB machine (final: a 4 GB GPU too); each term grows with its setting."""
    from stainbake.budget import check_memory, estimate_memory
    from stainbake.config import list_presets, load_preset, load_scene
    from stainbake.job import Job

    for name in list_presets():
        for device in ("cpu", "cuda:0"):
            check_memory(Job(model=Path("m.obj"), scene=load_scene("default"), preset=load_preset(name),
                             device=device), ram=4e9, device_memory=4e9)

    def total(overrides):
        return sum(p.total() for p in estimate_memory(_job(overrides).preset))

    for table, key, small, large in [("accumulate", "resolution", 64, 128), ("voxelize", "resolution", 64, 512),
                                     ("simulate", "max_particles", 10_000, 1_000_000),
                                     ("bake", "texture_size", 512, 4096)]:
        assert total({table: {key: large}}) > total({table: {key: small}})
    # the stain grid term scales with resolution^3
    grid = {p.setting.split("=")[0]: p.total() for p in estimate_memory(_job({"accumulate": {"resolution": 200}}).preset)}
    grid2 = {p.setting.split("=")[0]: p.total() for p in estimate_memory(_job({"accumulate": {"resolution": 400}}).preset)}
    assert grid2["accumulate.resolution"] == pytest.approx(8 * grid["accumulate.resolution"])


def test_budget_sparse_sdf_is_bounded_by_the_dense_grid():
    from stainbake.budget import sdf_bricks

    for res in (8, 64, 128, 256, 1024):
        dense = math.ceil(res / 8) ** 3
        assert 0 < sdf_bricks(res, 6.0) <= dense
    assert sdf_bricks(1024, 6.0) < 0.7 * math.ceil(1024 / 8) ** 3     # sparse at high resolution
    assert sdf_bricks(64, 6.0) == 8 ** 3                             # dense when the band fills the grid


def test_budget_reads_this_machines_memory():
    from stainbake.budget import available_device_memory, available_ram

    ram = available_ram()
    assert 1e8 < ram < 1e14
    assert available_device_memory("cpu") == math.inf


def test_budget_checks_gpu_memory_separately():
    """On a GPU the particle and grid arrays count against device memory, not RAM."""
    from stainbake.budget import check_memory
    from stainbake.errors import ConfigError

    job = _job({"simulate": {"max_particles": 20_000_000}}, device="cuda:0")
    check_memory(job, ram=64e9, device_memory=40e9)
    with pytest.raises(ConfigError, match=r"GPU cuda:0 has 2\.0 GB available; lower simulate\.max_particles"):
        check_memory(job, ram=64e9, device_memory=2e9)


def test_budget_gpu_free_memory_from_warp(cuda_device):
    from stainbake.budget import available_device_memory

    free = available_device_memory(cuda_device)
    assert 1e8 < free < 1e13


def test_budget_estimate_is_an_upper_bound_of_the_measured_peak(tmp_path):
    """Measured peak RSS of a real bake with a large stain grid stays below the estimate."""

    from stainbake.budget import BASE_BYTES, estimate_memory
    from stainbake.config import load_preset

    model = tower(tmp_path)
    sets = ["--set", "accumulate.resolution=144"]
    # measured in a fresh parent: this process's RUSAGE_CHILDREN also holds earlier tests'
    # children (the glTF validator on 2048 px textures peaks above this bake)
    probe = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]); "
             "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); sys.exit(r.returncode)")
    proc = run_cli([str(model), "-o", str(tmp_path / "out"), "--cache-dir", str(tmp_path / "cache"), *TINY, *sets],
                   wrapper=["-c", probe, sys.executable])
    assert proc.returncode == 0, proc.stderr
    peak = int(proc.stdout.split()[-1]) * 1024
    overrides = {"simulate": {"duration": 0.4}, "bake": {"texture_size": 128}, "voxelize": {"resolution": 48},
                 "accumulate": {"resolution": 144}}
    estimate = BASE_BYTES + sum(p.total() for p in estimate_memory(load_preset("draft", overrides)))
    assert peak < estimate, (peak / 1e9, estimate / 1e9)
    assert estimate < 6 * peak, "the estimate is so loose it would refuse bakes that fit"


# --- cache integrity -----------------------------------------------------------------------------

def bake(model: Path, out: Path, cache: Path, *extra: str) -> tuple[int, dict | None]:
    from stainbake.cli import main

    code = main([str(model), "-o", str(out), "--cache-dir", str(cache), *TINY, *extra])
    report = out / "bake.json"
    return code, json.loads(report.read_text()) if report.exists() else None


def stage_rows(report: dict) -> dict[str, dict]:
    return {s["name"]: s for s in report["stages"]}


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """One complete tiny bake: (folder, model, cache, report)."""
    root = tmp_path_factory.mktemp("faults_cache")
    model = tower(root)
    code, report = bake(model, root / "out", root / "cache")
    assert code == 0
    return root, model, root / "cache", report


def test_every_artifact_carries_key_format_and_checksum(baked):
    from stainbake.cache import FORMAT_VERSION, Cache, arrays_checksum

    _, _, cache_dir, report = baked
    cache = Cache(cache_dir)
    rows = stage_rows(report)
    seen = set()
    for stage, path in cache.entries():
        with np.load(path, allow_pickle=False) as npz:
            meta = json.loads(bytes(npz["__meta__"]).decode())
            arrays = {k: npz[k] for k in npz.files if k != "__meta__"}
        assert meta["key"] == path.stem and meta["stage"] == stage and meta["format"] == FORMAT_VERSION
        assert meta["checksum"] == arrays_checksum(arrays, meta["info"])
        seen.add(stage)
        if rows[stage]["key"] == path.stem:
            assert path.parent.name == path.stem[:2]
    assert seen == set(rows)


def _copy_cache(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _damage(path: Path, how: str, other: Path | None = None) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncated":
        data = data[: len(data) * 2 // 3]
    elif how == "byte flip":
        rng = random.Random(7)
        for _ in range(8):
            i = rng.randrange(len(data) // 4, len(data) - 64)
            data[i] ^= 0xFF
    elif how == "zeroed":
        data = bytearray(len(data))
    elif how == "mismatched":          # a valid artifact of another key under this name
        data = bytearray(other.read_bytes())
    path.write_bytes(bytes(data))


def _resave_under_other_key(cache, stage: str, key: str) -> Path:
    """A valid artifact of ``stage`` saved under another key (what a mis-filed copy looks like)."""
    with np.load(cache.path(stage, key), allow_pickle=False) as npz:
        meta = json.loads(bytes(npz["__meta__"]).decode())
        arrays = {k: npz[k] for k in npz.files if k != "__meta__"}
    return cache.save(stage, meta["version"], "f" * 32, arrays, meta["info"])


#: settings that make each damaged stage's dependants rerun, so the damaged artifact is read
READS = {"simulate": ["--set", "accumulate.blur=0.6"], "voxelize": ["--set", "accumulate.blur=0.6"],
         "export": [], "unwrap": ["--set", "bake.texture_size=64"]}


@pytest.mark.parametrize("stage, how", [("simulate", "byte flip"), ("voxelize", "truncated"),
                                        ("export", "zeroed"), ("unwrap", "mismatched")])
def test_damaged_artifact_is_reported_and_recomputed(baked, tmp_path, stage, how):
    from stainbake.cache import Cache

    _, model, cache_dir, report = baked
    cache = Cache(_copy_cache(cache_dir, tmp_path / "cache"))
    key = stage_rows(report)[stage]["key"]
    other = _resave_under_other_key(cache, stage, key) if how == "mismatched" else None
    _damage(cache.path(stage, key), how, other)
    code, after = bake(model, tmp_path / "out", cache.root, *READS[stage])
    assert code == 0
    row = stage_rows(after)[stage]
    assert row["status"] == "recomputed", row
    assert row["reason"] and row["reason"] != "not cached", row
    if how == "mismatched":
        assert row["reason"] == "key mismatch"
    assert cache.load(stage, after["stages"] and _version(cache, stage, key), key).hit, "not rewritten"


def _version(cache, stage: str, key: str) -> int:
    return json.loads(bytes(np.load(cache.path(stage, key))["__meta__"]).decode())["version"]


def test_cached_status_never_claims_a_damaged_artifact(baked, tmp_path):
    """A stage the rerun does not need is reported 'cached' only if its artifact is readable."""
    from stainbake.cache import Cache

    _, model, cache_dir, report = baked
    cache = Cache(_copy_cache(cache_dir, tmp_path / "cache"))
    _damage(cache.path("voxelize", stage_rows(report)["voxelize"]["key"]), "zeroed")
    code, after = bake(model, tmp_path / "out", cache.root)      # all hits: only export is read
    assert code == 0
    row = stage_rows(after)["voxelize"]
    assert row["status"] == "damaged" and "unreadable" in row["reason"], row
    assert stage_rows(after)["export"]["status"] == "hit"


def test_cache_verify_reports_damage_and_remove_bad_cleans_it(baked, tmp_path):
    from stainbake.cache import Cache

    _, _, cache_dir, report = baked
    cache_dir = _copy_cache(cache_dir, tmp_path / "cache")
    cache = Cache(cache_dir)
    ok = run_cli(["cache", "verify", "--cache-dir", str(cache_dir)])
    assert ok.returncode == 0 and "0 damaged" in ok.stdout, ok.stdout + ok.stderr
    rows = stage_rows(report)
    _damage(cache.path("simulate", rows["simulate"]["key"]), "byte flip")
    _damage(cache.path("unwrap", rows["unwrap"]["key"]), "truncated")
    bad = run_cli(["cache", "verify", "--cache-dir", str(cache_dir)])
    assert bad.returncode == 1, bad.stdout + bad.stderr
    assert "2 damaged" in bad.stdout and "simulate" in bad.stdout and "unwrap" in bad.stdout, bad.stdout
    clean = run_cli(["cache", "verify", "--remove-bad", "--cache-dir", str(cache_dir)])
    assert clean.returncode == 0 and clean.stdout.count("(removed)") == 2, clean.stdout
    assert not cache.path("simulate", rows["simulate"]["key"]).exists()
    again = run_cli(["cache", "verify", "--cache-dir", str(cache_dir)])
    assert again.returncode == 0 and "0 damaged" in again.stdout


def test_two_bakes_at_once_on_one_cache(tmp_path):
    """Two processes baking the same key into one cache both finish with valid artifacts."""
    model = tower(tmp_path)
    cache = tmp_path / "cache"
    cmds = [[sys.executable, "-m", "stainbake.cli", str(model), "-o", str(tmp_path / f"out{i}"),
             "--cache-dir", str(cache), *TINY] for i in range(2)]
    procs = [subprocess.Popen(c, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for c in cmds]
    results = [p.communicate(timeout=180) for p in procs]
    for p, (_, err) in zip(procs, results):
        assert p.returncode == 0, err
    reports = [json.loads((tmp_path / f"out{i}" / "bake.json").read_text()) for i in range(2)]
    assert [s["key"] for s in reports[0]["stages"]] == [s["key"] for s in reports[1]["stages"]]
    assert (tmp_path / "out0" / "tower.glb").read_bytes() == (tmp_path / "out1" / "tower.glb").read_bytes()
    verify = run_cli(["cache", "verify", "--cache-dir", str(cache)])
    assert verify.returncode == 0, verify.stdout
    assert not list(cache.rglob("*.tmp")), "temporary files left in the cache"


def test_the_accumulate_blur_buffers_count_on_a_gpu_only():
    """Expected: the final preset's accumulate term on cuda exceeds the cpu one by exactly
    BLUR_DEVICE_BYTES a cell (the blur runs in scipy on the CPU and allocates nothing there)."""
    from stainbake.budget import BLUR_DEVICE_BYTES, estimate_memory
    from stainbake.config import load_preset

    preset = load_preset("final")

    def acc(device):
        return next(p.device_bytes for p in estimate_memory(preset, None, device) if p.setting.startswith("accumulate"))

    assert acc("cuda:0") - acc("cpu") == BLUR_DEVICE_BYTES * preset.accumulate.resolution ** 3
    assert acc(None) == acc("cuda:0")
