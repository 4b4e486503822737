"""`stainbake batch DIR`: discovery, skips and resume, failures, crashes, concurrency, Ray."""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import trimesh
from PIL import Image

from conftest import ROOT, TEST_DEVICE, ledge_tower
from stainbake.batch import Batch, find_models, main, output_dirs, run_batch, staleness, write_contact_sheet
from stainbake.cache import Cache
from stainbake.cli import main as cli_main
from stainbake.errors import ConfigError, InputError
from stainbake.executors import run_local, run_ray

#: Bakes of about two seconds each on one CPU core (the draft preset, shrunk further).
TINY_SET = {"simulate": {"duration": 0.2, "particle_spacing": 0.03}, "bake": {"texture_size": 128},
            "voxelize": {"resolution": 32}, "accumulate": {"resolution": 32}}
TINY = ["--preset", "draft", "--device", TEST_DEVICE, "--quiet"] + [
    arg for table, values in TINY_SET.items() for key, value in values.items()
    for arg in ("--set", f"{table}.{key}={value}")]
MAPS = ("albedo", "dirt", "wetness", "flow")
GARBAGE = bytes(range(256)) * 8


def good_assets(root: Path) -> Path:
    """root/tower.obj, root/sub/block.stl: two small models that bake."""
    (root / "sub").mkdir(parents=True, exist_ok=True)
    ledge_tower(root / "tower.obj")
    block = trimesh.creation.box(extents=(0.6, 0.3, 0.4))
    block.export(root / "sub" / "block.stl")
    return root


def asset_folder(root: Path) -> Path:
    """Good, broken and duplicate models, plus files the batch must leave alone."""
    good_assets(root)
    (root / "sub" / "tower_copy.obj").write_bytes((root / "tower.obj").read_bytes())
    (root / "broken").mkdir()
    (root / "broken" / "garbage.obj").write_bytes(GARBAGE)
    (root / "broken" / "empty.ply").write_bytes(b"")
    (root / "tower_stained").mkdir()                      # an earlier single bake's output
    (root / "tower_stained" / "tower.glb").write_bytes(GARBAGE)
    (root / "notes.txt").write_text("not a model")
    return root


def rows(report: dict) -> dict[str, dict]:
    return {r["asset"]: r for r in report["assets"]}


def batch(src, out, cache, *extra) -> tuple[int, dict]:
    code = main([str(src), "-o", str(out), "--cache-dir", str(cache), *TINY, *extra])
    return code, json.loads((Path(out) / "batch.json").read_text())


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    base = tmp_path_factory.mktemp("batch")
    src = asset_folder(base / "assets")
    t0 = time.perf_counter()
    code, report = batch(src, base / "out", base / "cache", "--jobs", "2")
    print(f"first batch: {time.perf_counter() - t0:.1f} s")
    return base, src, code, report


# ------------------------------------------------------------------------ planning (no bakes)


def test_find_models_skips_outputs_hidden_and_other_files(tmp_path):
    src = asset_folder(tmp_path / "assets")
    out = src / "results"                               # OUT inside DIR is skipped too
    out.mkdir()
    (out / "tower.glb").write_bytes(GARBAGE)
    (src / ".hidden").mkdir()
    (src / ".hidden" / "x.obj").write_bytes(GARBAGE)
    names = [p.relative_to(src).as_posix() for p in find_models(src, out)]
    assert names == ["broken/empty.ply", "broken/garbage.obj", "sub/block.stl", "sub/tower_copy.obj",
                     "tower.obj"]
    assert [p.name for p in find_models(src, out, "*.obj")] == ["garbage.obj", "tower_copy.obj", "tower.obj"]
    assert [p.name for p in find_models(src, out, "sub/*")] == ["block.stl", "tower_copy.obj"]
    assert [p.name for p in find_models(src, out, ["*.stl", "broken/e*"])] == ["empty.ply", "block.stl"]


def test_output_dirs_mirror_the_tree_and_never_collide(tmp_path):
    src = tmp_path / "src"
    (src / "a").mkdir(parents=True)
    for name in ("a/chair.obj", "a/chair.PLY", "a/table.glb", "lamp.stl"):
        (src / name).write_bytes(b"x")
    dirs = output_dirs(src, tmp_path / "out", find_models(src))
    got = {m.relative_to(src).as_posix(): d.relative_to(tmp_path / "out").as_posix() for m, d in dirs.items()}
    assert got == {"a/chair.PLY": "a/chair_ply", "a/chair.obj": "a/chair_obj", "a/table.glb": "a/table",
                   "lamp.stl": "lamp"}


@pytest.mark.parametrize("argv, error", [
    (["{tmp}/missing"], InputError),                       # no such folder
    (["{tmp}/empty"], InputError),                         # no models in it
    (["{tmp}/src", "-o", "{tmp}/src"], ConfigError),       # OUT would be read as input
    (["{tmp}/src", "-o", "{tmp}"], ConfigError),           # OUT contains DIR
    (["{tmp}/src", "--jobs", "0"], ConfigError),
    (["{tmp}/src", "--preset", "nonesuch"], ConfigError),
    (["{tmp}/src", "--executor", "slurm"], ConfigError),
    (["{tmp}/src", "--set", "simulate.nonesuch=1"], ConfigError),
])
def test_bad_arguments_exit_2(tmp_path, argv, error, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "src").mkdir()
    ledge_tower(tmp_path / "src" / "tower.obj")
    argv = [a.format(tmp=tmp_path) for a in argv]
    with pytest.raises(error):
        main(argv + ["--quiet", "--cache-dir", str(tmp_path / "cache")])
    assert cli_main(["batch", *argv, "--quiet", "--cache-dir", str(tmp_path / "cache")]) == 2
    assert "stainbake: error:" in capsys.readouterr().err
    assert not (tmp_path / "src_stained").exists(), "nothing written for bad arguments"


# ------------------------------------------------------------------------------ local batch


def test_good_assets_baked_broken_reported_exit_1(baked):
    base, src, code, report = baked
    assert code == 1
    r = rows(report)
    assert set(r) == {"tower.obj", "sub/block.stl", "sub/tower_copy.obj", "broken/garbage.obj",
                      "broken/empty.ply"}
    assert report["counts"] == {"ok": 3, "failed": 2, "skipped": 0, "pending": 0}
    for name, stem, folder in (("tower.obj", "tower", "tower"), ("sub/block.stl", "block", "sub/block"),
                               ("sub/tower_copy.obj", "tower_copy", "sub/tower_copy")):
        row = r[name]
        assert row["status"] == "ok" and row["error"] == "" and row["seconds"] > 0
        out_dir = base / "out" / folder
        assert (out_dir / f"{stem}.glb").stat().st_size > 1000
        assert f"{folder}/{stem}.glb" in row["outputs"] and f"{folder}/bake.json" in row["outputs"]
        bake_json = json.loads((out_dir / "bake.json").read_text())
        assert bake_json["stages"][-1]["name"] == "export"
        assert bake_json["stages"][-1]["key"] == row["export_key"]
        assert not list(out_dir.glob(".stainbake-*"))
    for name in ("broken/garbage.obj", "broken/empty.ply"):
        row = r[name]
        assert row["status"] == "failed" and row["outputs"] == []
        assert row["error"] and "\n" not in row["error"] and Path(name).name in row["error"]
        assert not (base / "out" / "broken" / Path(name).stem).exists()
    assert "tower_stained/tower.glb" not in r, "our own output folders are not inputs"
    assert r["tower.obj"]["duplicate_of"] == "sub/tower_copy.obj"


def test_duplicates_bake_to_identical_maps(baked):
    base = baked[0]
    for m in MAPS:
        assert (base / f"out/tower/tower_{m}.png").read_bytes() == \
            (base / f"out/sub/tower_copy/tower_copy_{m}.png").read_bytes(), m


def test_report_files_and_contact_sheet(baked):
    base, _, _, report = baked
    md = (base / "out" / "batch.md").read_text()
    assert "3 baked, 0 up to date, 2 failed" in md
    for row in report["assets"]:
        line = next(line for line in md.splitlines() if line.startswith(f"| {row['asset']} |"))
        assert f"| {row['status']} |" in line
        if row["status"] == "failed":
            assert row["error"] in line
    assert report["contact_sheet"] == str(base / "out" / "contact_sheet.png")
    assert report["contact_sheet_note"] == ""
    sheet = Image.open(base / "out" / "contact_sheet.png")
    assert sheet.size[0] == 3 * 640 + 2 * 6 and 240 < sheet.size[1] < 2 * 240   # 3 tiles in one row
    tile = sheet.crop((0, 0, 640, 240)).convert("L")
    assert tile.getextrema()[0] < 200, "the tile shows a rendered model, not a blank"
    assert not list((base / "out").glob(".*.tmp*")), "no temporary report files left"


def test_contact_sheet_notes_a_preview_that_fails(baked, tmp_path):
    base, src, _, report = baked
    sheet_batch = Batch(src, tmp_path, report["settings"], quiet=True)
    good = rows(report)["tower.obj"]
    sheet_batch.add("tower.obj", good["model"], good["out_dir"], status="ok", export_key=good["export_key"])
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "bad.glb").write_bytes(GARBAGE)                 # unreadable: no preview
    sheet_batch.add("bad.obj", ledge_tower(tmp_path / "bad.obj"), tmp_path / "bad", status="ok", export_key="bad")
    sheet_batch.add("broken.obj", src / "broken" / "garbage.obj", tmp_path / "x", status="failed")
    path, note = write_contact_sheet(sheet_batch, "y")
    assert path == tmp_path / "contact_sheet.png"
    assert note.startswith("1 preview(s) failed: bad.obj: cannot read")   # the glb, not a missing file
    assert Image.open(path).size == (2 * 640 + 6, 240 + 22), "two tiles: failed assets have none"


def test_rerun_skips_what_is_up_to_date(baked):
    base, src, _, _ = baked
    before = {p: p.stat().st_mtime_ns for p in (base / "out").rglob("bake.json")}
    t0 = time.perf_counter()
    code, report = batch(src, base / "out", base / "cache")
    seconds = time.perf_counter() - t0
    r = rows(report)
    assert code == 1                                      # the broken ones still fail
    assert {n for n, row in r.items() if row["status"] == "skipped"} == \
        {"tower.obj", "sub/block.stl", "sub/tower_copy.obj"}
    assert {n for n, row in r.items() if row["status"] == "failed"} == {"broken/garbage.obj", "broken/empty.ply"}
    assert {p: p.stat().st_mtime_ns for p in (base / "out").rglob("bake.json")} == before
    assert r["tower.obj"]["outputs"], "a skipped asset still lists its outputs"
    print(f"rerun: {seconds:.1f} s")


def test_changed_setting_rebakes_from_the_cache(baked, tmp_path):
    base, src, _, first = baked
    out = tmp_path / "out"                                 # a copy: the module's outputs stay as they are
    shutil.copytree(base / "out" / "tower", out / "tower")
    code, report = batch(src, out, base / "cache", "--pattern", "tower.obj", "--set", "bake.texture_size=64")
    row = rows(report)["tower.obj"]
    assert code == 0 and list(rows(report)) == ["tower.obj"]
    assert row["status"] == "ok" and row["reason"] == "inputs or settings changed"
    assert row["stages"]["simulate"] in ("hit", "cached") and row["stages"]["resample"] == "miss"
    assert row["export_key"] != rows(first)["tower.obj"]["export_key"]
    assert Image.open(out / "tower" / "tower_albedo.png").size == (64, 64)
    assert staleness(out / "tower", "tower", rows(first)["tower.obj"]["export_key"]) == "inputs or settings changed"
    (out / "tower" / "tower.glb").unlink()
    assert staleness(out / "tower", "tower", row["export_key"]) == "outputs missing"


# -------------------------------------------------------------------------- crash isolation


def crashy_work(task: str) -> dict:
    """A worker that segfaults on 'segfault' and exits on 'exit' (run in spawned workers)."""
    if task == "segfault":
        ctypes.string_at(0)
    if task == "exit":
        os._exit(3)
    return {"status": "ok", "pid": os.getpid(), "gpu": os.environ.get("CUDA_VISIBLE_DEVICES")}


def test_worker_crash_fails_only_its_asset():
    results = {}
    tasks = ["a", "segfault", "b", "exit", "c", "d"]
    run_local(tasks, 2, lambda task, result: results.setdefault(task, result), crashy_work,
              worker_env=lambda slot: {"CUDA_VISIBLE_DEVICES": str(slot)})
    assert set(results) == set(tasks)
    assert results["segfault"]["status"] == "failed" and "SIGSEGV" in results["segfault"]["error"]
    assert results["exit"]["status"] == "failed" and "exited with code 3" in results["exit"]["error"]
    for t in ("a", "b", "c", "d"):
        assert results[t]["status"] == "ok"
    assert {results[t]["gpu"] for t in "abcd"} <= {"0", "1"}


# -------------------------------------------------------------------------- kill and resume


def _descendants(pid: int) -> set[int]:
    """Children, grandchildren, ... of ``pid`` (Linux /proc; empty elsewhere)."""
    found = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    for child in list(found):
        found |= _descendants(child)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _bake_reports(out):
    """The bake.json files under ``out``, scanned again when a folder being published is renamed
    under the scan (a staging folder becomes its ready name, then the asset's)."""
    while True:
        try:
            return list(out.rglob("bake.json"))
        except FileNotFoundError:
            continue


def test_killed_batch_resumes_without_redoing_finished_assets(tmp_path):
    src = good_assets(tmp_path / "src")
    ledge_tower(src / "sub" / "tower2.obj")
    trimesh.creation.box(extents=(0.3, 0.3, 0.9)).export(src / "post.obj")
    out, cache = tmp_path / "out", tmp_path / "cache"
    cmd = [sys.executable, "-m", "stainbake.cli", "batch", str(src), "-o", str(out), "--cache-dir", str(cache),
           "--jobs", "1", *TINY]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline, children = time.time() + 120, set()
    while not _bake_reports(out):
        children |= _descendants(proc.pid)
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.time() < deadline, "no asset finished in time"
        time.sleep(0.05)
    children |= _descendants(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = {p.parent: p.read_bytes() for p in _bake_reports(out)}
    assert 1 <= len(finished) < 4
    deadline = time.time() + 10                            # workers notice and exit too
    while any(_alive(c) for c in children) and time.time() < deadline:
        time.sleep(0.1)
    assert not [c for c in children if _alive(c)], "worker processes outlived the killed batch"

    code, report = batch(src, out, cache, "--no-contact-sheet")
    r = rows(report)
    assert code == 0
    done_before = {row["asset"] for row in r.values() if Path(row["out_dir"]) in finished}
    assert done_before and all(r[n]["status"] == "skipped" for n in done_before)
    assert all(row["status"] == "ok" for n, row in r.items() if n not in done_before)
    assert len(r) == 4
    for folder, data in finished.items():
        assert (folder / "bake.json").read_bytes() == data, "a finished asset was baked again"

    trimesh.creation.box(extents=(0.3, 0.4, 0.9)).export(src / "post.obj")     # edit one model
    code, report = batch(src, out, cache, "--no-contact-sheet")
    r = rows(report)
    assert code == 0 and r["post.obj"]["status"] == "ok"
    assert r["post.obj"]["reason"] == "inputs or settings changed" and r["post.obj"]["stages"]["load"] == "miss"
    assert all(row["status"] == "skipped" for n, row in r.items() if n != "post.obj")


# --------------------------------------------------------------------- concurrent batches


def test_two_concurrent_batches_on_one_cache(tmp_path):
    src = good_assets(tmp_path / "src")
    cache = tmp_path / "cache"
    procs = [subprocess.Popen([sys.executable, "-m", "stainbake.cli", "batch", str(src), "-o", str(tmp_path / f"out{i}"),
                               "--cache-dir", str(cache), "--jobs", "1", "--no-contact-sheet", *TINY],
                              cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for i in (1, 2)]
    for p in procs:
        _, err = p.communicate(timeout=180)
        assert p.returncode == 0, err.decode()
    reports = [json.loads((tmp_path / f"out{i}" / "batch.json").read_text()) for i in (1, 2)]
    for rep in reports:
        assert rep["counts"]["ok"] == 2
    for folder, stem in (("tower", "tower"), ("sub/block", "block")):
        for m in MAPS + ("",):
            name = f"{stem}_{m}.png" if m else f"{stem}.glb"
            assert (tmp_path / "out1" / folder / name).read_bytes() == (tmp_path / "out2" / folder / name).read_bytes()
        keys = [json.loads((tmp_path / f"out{i}" / folder / "bake.json").read_text())["stages"] for i in (1, 2)]
        assert [s["key"] for s in keys[0]] == [s["key"] for s in keys[1]]
    problems = [(stage, path.name, why) for stage, path, why in Cache(cache).verify() if why]
    assert problems == []
    assert not list(cache.rglob("*.tmp"))


# ------------------------------------------------------------------------------------ Ray


def test_ray_executor_gives_the_same_outputs(baked, tmp_path):
    ray = pytest.importorskip("ray")
    base, src, _, local = baked
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        report = run_batch(src, tmp_path / "out", preset="draft", overrides=TINY_SET, device=TEST_DEVICE,
                           cache_dir=tmp_path / "cache", executor="ray", quiet=True, contact_sheet=False)
        if not ray.cluster_resources().get("GPU"):
            with pytest.raises(ConfigError, match="0 GPUs"):  # rather than wait forever
                run_batch(src, tmp_path / "out_gpu", preset="draft", overrides=TINY_SET, device="cuda",
                          executor="ray", quiet=True, contact_sheet=False)
        crashes = {}     # a lambda travels to the Ray workers by value (this module is not on their path)
        run_ray(["segfault", "fine"], None, lambda task, result: crashes.setdefault(task, result),
                lambda task: ctypes.string_at(0) if task == "segfault" else {"status": "ok"})
    finally:
        ray.shutdown()
    assert crashes["fine"] == {"status": "ok"}
    assert crashes["segfault"]["status"] == "failed" and "Ray" in crashes["segfault"]["error"]
    r, lr = rows(report), rows(local)
    assert {n: row["status"] for n, row in r.items()} == {n: row["status"] for n, row in lr.items()}
    for name in ("broken/garbage.obj", "broken/empty.ply"):
        assert r[name]["error"] == lr[name]["error"]
    for name, folder, stem in (("tower.obj", "tower", "tower"), ("sub/block.stl", "sub/block", "block")):
        assert r[name]["export_key"] == lr[name]["export_key"]
        assert r[name]["cache_hits"] == 0, "a fresh cache: the Ray workers really baked"
        for m in MAPS:
            assert (tmp_path / "out" / folder / f"{stem}_{m}.png").read_bytes() == \
                (base / "out" / folder / f"{stem}_{m}.png").read_bytes(), (name, m)


# ----------------------------------------------------------------------------------- CUDA


@pytest.mark.cuda
@pytest.mark.parametrize("executor", ["local", "ray"])
def test_batch_on_cuda(cuda_device, tmp_path, executor):
    if executor == "ray":
        pytest.importorskip("ray")
    src = good_assets(tmp_path / "src")
    report = run_batch(src, tmp_path / "out", preset="draft", overrides=TINY_SET, device="cuda",
                       cache_dir=tmp_path / "cache", executor=executor, quiet=True, contact_sheet=False)
    assert report["counts"]["ok"] == 2
    for row in report["assets"]:
        bake_json = json.loads((Path(row["out_dir"]) / "bake.json").read_text())
        assert bake_json["device"] == "cuda:0", "each worker bakes on the one GPU it was given"
