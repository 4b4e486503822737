"""Red team: hostile and careless inputs through the real command, each in its own sandbox.

Every case builds its inputs in ``sandbox/model`` (and, where it tries to escape, a target in
``sandbox/secret``), runs ``stainbake`` in a subprocess whose ``open`` calls are recorded by an
audit hook, and checks: the exit code, exactly one line on stderr and no traceback, no file under
the sandbox opened outside the model, output and cache folders, no input or unrelated file
changed, and no process of the run left behind.  docs/faults.md lists the cases and outcomes.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
import uuid
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import ROOT, TINY, ledge_tower

WRAPPER = r"""
import os, sys
opened = []
def hook(event, args):
    if event == "open" and args and isinstance(args[0], (str, bytes)):
        path = os.fsdecode(args[0])
        if os.path.isabs(path) or os.sep in path:   # a bare name is relative to a dir_fd (rmtree)
            opened.append(os.path.abspath(path))
sys.addaudithook(hook)
from stainbake.cli import main
code = 1
try:
    code = main(sys.argv[1:])
finally:
    import resource
    resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
    with open(os.environ["REDTEAM_LOG"], "w") as fh:
        fh.write("\n".join(opened))
sys.exit(code)
"""

QUAD = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "usemtl paint\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")


@dataclass
class Sandbox:
    root: Path
    mark: str = field(default_factory=lambda: uuid.uuid4().hex)

    def __post_init__(self):
        for name in ("model", "secret", "elsewhere"):
            (self.root / name).mkdir(parents=True, exist_ok=True)
        png(self.secret / "secret.png")
        (self.secret / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")

    model = property(lambda self: self.root / "model")
    secret = property(lambda self: self.root / "secret")
    out = property(lambda self: self.root / "out")
    cache = property(lambda self: self.root / "cache")

    def snapshot(self) -> dict[str, str]:
        """sha256 of every file outside the output and cache folders."""
        found = {}
        for path in sorted(self.root.rglob("*")):
            if path.is_file() and not path.is_symlink() and not _under(path, (self.out, self.cache)):
                found[str(path.relative_to(self.root))] = hashlib.sha256(path.read_bytes()).hexdigest()
        return found


@dataclass
class Result:
    code: int
    err: str
    opened: list[str]


def _under(path: Path, folders) -> bool:
    return any(Path(path).is_relative_to(f) for f in folders)


def png(path: Path, size=(8, 8)) -> Path:
    pixels = np.zeros((size[1], size[0], 3), np.uint8)
    pixels[:, size[0] // 2:] = (200, 30, 10)
    Image.fromarray(pixels).save(path)
    return path


def start(box: Sandbox, *args, env: dict | None = None, **popen) -> subprocess.Popen:
    full = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
            "REDTEAM_MARK": box.mark, "REDTEAM_LOG": str(box.root / f".opened.{uuid.uuid4().hex}"),
            **(env or {})}
    proc = subprocess.Popen([sys.executable, "-c", WRAPPER, *map(str, args)], cwd=box.root, env=full,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)
    proc.log = Path(full["REDTEAM_LOG"])
    return proc


def finish(box: Sandbox, proc: subprocess.Popen, timeout: float = 240) -> Result:
    _, err = proc.communicate(timeout=timeout)
    opened = proc.log.read_text().split("\n") if proc.log.exists() else []
    proc.log.unlink(missing_ok=True)
    return Result(proc.returncode, err, [p for p in opened if p])


def run(box: Sandbox, *args, **kw) -> Result:
    return finish(box, start(box, *args, **kw))


def survivors(mark: str, wait: float = 5.0) -> list[int]:
    """Pids of processes carrying the sandbox's marker (so started by its run), after ``wait`` s."""
    deadline = time.time() + wait
    while True:
        found = []
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                if f"REDTEAM_MARK={mark}".encode() in Path(f"/proc/{pid}/environ").read_bytes():
                    found.append(int(pid))
            except OSError:
                continue
        if not found or time.time() > deadline:
            return found
        time.sleep(0.2)


def check(box: Sandbox, result: Result, code: int, *words: str, before: dict | None = None,
          extra_allowed=()) -> None:
    """The contract: exit code, one line on stderr (when failing), no traceback, nothing opened
    under the sandbox but the model, out and cache folders, inputs unchanged, nobody left."""
    err = result.err.strip()
    if os.environ.get("REDTEAM_REPORT"):      # docs/faults.md's table: REDTEAM_REPORT=FILE pytest ...
        with open(os.environ["REDTEAM_REPORT"], "a") as fh:
            case = os.environ.get("PYTEST_CURRENT_TEST", "").split("::")[-1].split(" (")[0]
            fh.write(json.dumps({"case": case, "code": result.code, "err": err.replace(str(box.root), "<box>")}) + "\n")
    assert result.code == code, (result.code, err)
    assert "Traceback" not in err, err
    if code != 0:
        assert len(err.splitlines()) == 1 and err.startswith("stainbake:"), err
    for word in words:
        assert word in err, (word, err)
    allowed = (box.model, box.out, box.cache, *extra_allowed)
    stray = [p for p in result.opened if _under(p, [box.root]) and not _under(p, allowed)
             and not Path(p).name.startswith(".opened.")]
    assert not stray, f"opened outside the intended folders: {stray}"
    if before is not None:
        assert box.snapshot() == before, "an input or unrelated file changed"
    assert not survivors(box.mark), "a process of the run is still alive"


def bake_args(box: Sandbox, model: Path, *extra) -> list:
    return [model, "-o", box.out, "--cache-dir", box.cache, *TINY, *extra]


@pytest.fixture
def box(tmp_path):
    sandbox = Sandbox(tmp_path)
    yield sandbox
    for pid in survivors(sandbox.mark, wait=0):     # a failed case must not leave processes either
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


# ------------------------------------------------------------------------ paths that escape


def obj_with(box: Sandbox, mtl_text: str, mtllib: str = "q.mtl") -> Path:
    (box.model / "q.mtl").write_text(mtl_text)
    path = box.model / "q.obj"
    path.write_text(f"mtllib {mtllib}\n" + QUAD)
    return path


def gltf_with(box: Sandbox, image_uri: str | None = None, buffer_uri: str | None = None) -> Path:
    """A textured quad as .gltf with embedded buffers; the image (and first buffer) URI replaced."""
    import trimesh

    mesh = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    mesh.visual = trimesh.visual.TextureVisuals(uv=[[0, 0], [1, 0], [1, 1], [0, 1]],
                                                image=Image.open(png(box.root / "t.png")))
    doc = json.loads(trimesh.exchange.gltf.export_gltf(trimesh.Scene(mesh), embed_buffers=True)["model.gltf"])
    if image_uri is not None:
        image = doc["images"][0]
        image.pop("bufferView", None)
        image["uri"] = image_uri
    if buffer_uri is not None:
        doc["buffers"][0]["uri"] = buffer_uri
    path = box.model / "quad.gltf"
    path.write_text(json.dumps(doc))
    (box.root / "t.png").unlink()
    return path


ESCAPES = {
    "mtllib climbs out": lambda b: obj_with(b, "", mtllib="../secret/x.mtl"),
    "mtllib absolute": lambda b: obj_with(b, "", mtllib=str(b.secret / "passwd")),
    "map_Kd climbs out": lambda b: obj_with(b, "newmtl paint\nmap_Kd ../secret/secret.png\n"),
    "map_Kd absolute with options": lambda b: obj_with(b, f"newmtl paint\nmap_Kd -s 1 1 1 {b.secret / 'secret.png'}\n"),
    "glTF image climbs out": lambda b: gltf_with(b, image_uri="../secret/secret.png"),
    "glTF image escaped climb": lambda b: gltf_with(b, image_uri="%2E%2E/secret/secret.png"),
    "glTF image absolute": lambda b: gltf_with(b, image_uri=str(b.secret / "secret.png")),
    "glTF buffer absolute (passwd)": lambda b: gltf_with(b, buffer_uri=str(b.secret / "passwd")),
    "glTF buffer file: URI": lambda b: gltf_with(b, buffer_uri=f"file://{b.secret / 'passwd'}"),
}


@pytest.mark.parametrize("name", sorted(ESCAPES))
def test_references_outside_the_model_are_refused_unread(box, name):
    model = ESCAPES[name](box)
    before = box.snapshot()
    result = run(box, *bake_args(box, model))
    words = ("outside the model's folder",) if "file:" not in name else ("URI scheme",)
    check(box, result, 2, *words, before=before)
    assert not box.out.exists()


def test_symlink_in_the_folder_pointing_out_is_refused(box):
    os.symlink(box.secret / "secret.png", box.model / "tex.png")
    model = obj_with(box, "newmtl paint\nmap_Kd tex.png\n")
    result = run(box, *bake_args(box, model))
    check(box, result, 2, "outside the model's folder", before=box.snapshot())


def test_message_does_not_tell_whether_an_outside_file_exists(box):
    model = obj_with(box, "newmtl paint\nmap_Kd ../secret/secret.png\n")
    there = run(box, *bake_args(box, model)).err
    model = obj_with(box, "newmtl paint\nmap_Kd ../secret/absent.png\n")
    absent = run(box, *bake_args(box, model)).err
    assert there.replace("secret.png", "X") == absent.replace("absent.png", "X")


def test_allow_outside_refs_reads_them(box):
    model = obj_with(box, "newmtl paint\nmap_Kd ../secret/secret.png\n")
    result = run(box, *bake_args(box, model, "--allow-outside-refs", "--texture-size", "64"))
    check(box, result, 0, extra_allowed=(box.secret,))
    assert (box.out / "q.glb").is_file()


# ------------------------------------------------------------------------- bombs and numbers


def png_bomb(path: Path, side: int = 60000) -> Path:
    """A PNG that declares side x side pixels in a few bytes."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
                     + chunk(b"IEND", b""))
    return path


def nested_glb(box: Sandbox) -> Path:
    text = b'{"asset": {"version": "2.0"}, "extras": ' + b"[" * 100000 + b"]" * 100000 + b"}"
    text += b" " * (-len(text) % 4)
    path = box.model / "nested.glb"
    path.write_bytes(b"glTF" + struct.pack("<II", 2, 20 + len(text)) + struct.pack("<I", len(text)) + b"JSON" + text)
    return path


def obj_text(box: Sandbox, name: str, text: str) -> Path:
    path = box.model / name
    path.write_text(text)
    return path


HOSTILE_MODELS = {
    "texture decompression bomb": (lambda b: (png_bomb(b.model / "bomb.png"),
                                              obj_with(b, "newmtl paint\nmap_Kd bomb.png\n"))[1],
                                   ("bomb.png", "cannot be read")),
    "deeply nested glTF JSON": (nested_glb, ("nested.glb",)),
    "coordinates overflow float32": (lambda b: obj_text(b, "big.obj", "v 0 0 0\nv 1e39 0 0\nv 0 1e39 0\nf 1 2 3\n"),
                                     ("32-bit floats",)),
    "every face has zero area": (lambda b: obj_text(b, "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\n"
                                                                   "f 1 2 3\nf 2 3 4\n"), ("zero area",)),
    "model is a directory": (lambda b: (b.model / "dir.obj").mkdir() or b.model / "dir.obj", ("is a folder",)),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_MODELS))
def test_hostile_models_are_one_line_errors(box, name):
    make, words = HOSTILE_MODELS[name]
    model = make(box)
    before = box.snapshot()
    check(box, run(box, *bake_args(box, model)), 2, *words, before=before)
    assert not box.out.exists()


def test_overflowing_node_scale_is_refused(box):
    """Finite vertices whose node transform sends them past float32: no glb with inf."""
    import trimesh

    mesh = trimesh.creation.box()
    scene = trimesh.Scene()
    scene.add_geometry(mesh, transform=np.diag([1e38, 1e38, 1e38, 1.0]))
    model = box.model / "scaled.glb"
    model.write_bytes(trimesh.exchange.gltf.export_glb(scene))
    check(box, run(box, *bake_args(box, model)), 2, "32-bit floats", before=box.snapshot())


SETTINGS = {
    "scene is a directory": (lambda b: (b.model / "scene.toml").mkdir() or ["--scene", b.model / "scene.toml"],
                             ("not a file",)),
    "deeply nested scene TOML": (lambda b: ["--scene", obj_text(b, "deep.toml", "x = " + "[" * 5000 + "]" * 5000)],
                                 ("nested too deeply",)),
    "--set unknown table": (lambda b: ["--set", "render.size=2"], ("unknown table 'render'", "effects.<effect>")),
    "--set a string key's table": (lambda b: ["--set", "description.x=1"], ("unknown table 'description'",)),
    "--set effects without a key": (lambda b: ["--set", "effects.adhesion=1"], ("effects.<effect>.<key>",)),
}


@pytest.mark.parametrize("name", sorted(SETTINGS))
def test_bad_settings_are_one_line_errors(box, name):
    make, words = SETTINGS[name]
    model = ledge_tower(box.model / "tower.obj")
    extra = make(box)
    before = box.snapshot()
    check(box, run(box, *bake_args(box, model), *extra), 2, *words, before=before)


# ------------------------------------------------------------------------------ bad outputs


def readonly(path: Path) -> None:
    """Make ``path`` (an empty folder) read-only, for root too (a read-only tmpfs)."""
    if os.geteuid() == 0:
        if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(path)],
                          capture_output=True).returncode != 0:
            pytest.skip("root cannot mount a read-only tmpfs here")
    else:
        path.chmod(0o555)


def unmount(path: Path) -> None:
    if os.geteuid() == 0:
        subprocess.run(["umount", str(path)], capture_output=True)
    else:
        path.chmod(0o755)


def test_output_file_dangling_link_and_inside_a_file(box):
    model = ledge_tower(box.model / "tower.obj")
    (box.root / "afile").write_text("mine")
    os.symlink(box.root / "nowhere", box.root / "dangling")
    before = box.snapshot()
    for out, words in ((box.root / "afile", "is a file"), (box.root / "dangling", "broken symbolic link"),
                       (box.root / "afile" / "sub", "is a file")):
        result = run(box, model, "-o", out, "--cache-dir", box.cache, *TINY)
        check(box, result, 2, *words, before=before, extra_allowed=(out,))
    assert (box.root / "afile").read_text() == "mine" and os.path.islink(box.root / "dangling")


def test_read_only_output_folder(box):
    model = ledge_tower(box.model / "tower.obj")
    ro = box.root / "ro"
    ro.mkdir()
    readonly(ro)
    try:
        check(box, run(box, model, "-o", ro / "out", "--cache-dir", box.cache, *TINY), 2, "not writable",
              extra_allowed=(ro,))
    finally:
        unmount(ro)


def test_output_into_the_model_folder_never_overwrites_the_input(box):
    import trimesh

    model = box.model / "box.glb"
    model.write_bytes(trimesh.exchange.gltf.export_glb(trimesh.Scene(trimesh.creation.box())))
    before = box.snapshot()
    check(box, run(box, model, "-o", box.model, "--cache-dir", box.cache, *TINY), 2,
          "would overwrite the input file box.glb", before=before)


def test_output_into_the_model_folder_keeps_a_texture_named_like_a_map(box):
    png(box.model / "q_albedo.png")
    model = obj_with(box, "newmtl paint\nmap_Kd q_albedo.png\n")
    check(box, run(box, model, "-o", box.model, "--cache-dir", box.cache, *TINY), 2,
          "would overwrite the input file q_albedo.png", before=box.snapshot())


def test_output_on_a_full_disk(box):
    """A 1 MB tmpfs as -o (root only): refused before any stage runs."""
    if os.geteuid() != 0:
        pytest.skip("needs root to mount a small tmpfs")
    small = box.root / "small"
    small.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(small)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        model = ledge_tower(box.model / "tower.obj")
        check(box, run(box, model, "-o", small / "out", "--cache-dir", box.cache, *TINY), 2, "MB free",
              before=box.snapshot(), extra_allowed=(small,))
        assert not (small / "out").exists()
    finally:
        unmount(small)


def test_writes_that_fail_midway_are_one_line_exit_1(box):
    """Every write past 12 kB fails (RLIMIT_FSIZE, as on a disk that fills up during the bake):
    the cache degrades to a warning, publishing fails with one line, nothing half-written."""
    import resource

    model = ledge_tower(box.model / "tower.obj")
    limit = lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (12 * 1024, resource.RLIM_INFINITY))  # noqa: E731
    result = finish(box, start(box, *bake_args(box, model), preexec_fn=limit))
    check(box, result, 1, "cannot write the outputs", before=None)
    assert not list(box.out.glob("*")) if box.out.exists() else True


# ------------------------------------------------------------------------------------ cache


def test_unusable_cache_degrades_to_a_warning(box):
    model = ledge_tower(box.model / "tower.obj")
    (box.root / "cachefile").write_text("not a folder")
    result = run(box, model, "-o", box.out, "--cache-dir", box.root / "cachefile", *TINY)
    check(box, result, 0, extra_allowed=(box.root / "cachefile",))
    report = json.loads((box.out / "bake.json").read_text())
    assert any("baked without caching" in w for w in report["warnings"])
    assert (box.root / "cachefile").read_text() == "not a folder"


def test_cache_artifact_that_is_a_folder_is_recomputed(box):
    model = ledge_tower(box.model / "tower.obj")
    assert run(box, *bake_args(box, model)).code == 0
    export = next((box.cache / "export").glob("*/*.npz"))
    export.unlink()
    export.mkdir()
    (export / "keep").write_text("x")
    result = run(box, *bake_args(box, model))
    check(box, result, 0)
    report = json.loads((box.out / "bake.json").read_text())
    assert {r["name"]: r["status"] for r in report["stages"]}["export"] == "recomputed"
    assert any("export was not cached" in w for w in report["warnings"])


@pytest.mark.parametrize("argv", [["clear"], ["verify", "--remove-bad"]])
def test_cache_commands_refuse_a_folder_that_is_not_a_cache(box, argv):
    mine = box.root / "photos"
    (mine / "2024").mkdir(parents=True)
    (mine / "2024" / "a.jpg").write_text("holiday")
    (mine / "data").mkdir()
    (mine / "data" / "aa").mkdir()
    (mine / "data" / "aa" / "results.npz").write_bytes(b"PK\x03\x04 not ours")
    before = box.snapshot()
    result = run(box, "cache", *argv, "--cache-dir", mine)
    check(box, result, 2, "CACHEDIR.TAG", before=before, extra_allowed=(mine,))


def test_bake_tags_its_cache_and_clear_keeps_working(box):
    model = ledge_tower(box.model / "tower.obj")
    assert run(box, *bake_args(box, model)).code == 0
    assert (box.cache / "CACHEDIR.TAG").read_text().startswith("Signature: 8a477f597d28d172789f06886806bc55")
    check(box, run(box, "cache", "clear", "--cache-dir", box.cache), 0)
    assert (box.cache / "CACHEDIR.TAG").exists() and not list(box.cache.glob("*/*/*.npz"))


# ---------------------------------------------------------------------------------- preview


def test_preview_bad_map_and_folder_output(box):
    (box.root / "x.glb").write_bytes(b"glTF")
    for args, words in ((["--map", "../../secret/secret"], "not a baked map"),
                        (["-o", box.model], "is a folder")):
        result = run(box, "preview", box.root / "x.glb", *args)
        check(box, result, 2, words, extra_allowed=(box.root / "x.glb",))


# ----------------------------------------------------------------------------- concurrency


def test_concurrent_bakes_into_one_folder_both_succeed_with_a_whole_set(box):
    model = ledge_tower(box.model / "tower.obj")
    procs = [start(box, *bake_args(box, model, "--seed", str(seed))) for seed in (1, 2)]
    results = [finish(box, p) for p in procs]
    for result in results:
        check(box, result, 0)
    report = json.loads((box.out / "bake.json").read_text())
    glb = (box.out / "tower.glb").read_bytes()
    assert report["seed"] in (1, 2)
    assert not list(box.out.glob(".stainbake-*")), "a staging folder was left"
    assert hashlib.sha256(glb).hexdigest() != "", glb


def test_publish_race_with_a_slow_rename(tmp_path, monkeypatch):
    """Two publishes into one folder, one rename delayed (how the rare FileNotFoundError was
    reproduced): both succeed and the folder holds one whole set."""
    from stainbake import bakery

    real_rename = os.rename

    def slow_rename(src, dst):
        real_rename(src, dst)
        time.sleep(0.3)             # the other publish sees a ready set meanwhile

    monkeypatch.setattr(bakery.os, "rename", slow_rename)
    out, errors = tmp_path / "out", []

    def publish(tag: str):
        files = {".glb": tag.encode() * 100, "_dirt.png": tag.encode(), "bake.json": tag.encode()}
        try:
            bakery.publish(out, "m", files)
        except Exception as exc:    # what the race used to raise
            errors.append(exc)

    for _ in range(3):
        threads = [threading.Thread(target=publish, args=(t,)) for t in ("a", "b")]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        tags = {(out / n).read_bytes()[:1] for n in ("m.glb", "m_dirt.png", "bake.json")}
        assert len(tags) == 1, "a mixed set"
        assert not list(out.glob(".stainbake-*"))


# --------------------------------------------------------------------------------- signals


def _wait_for(path_glob, root: Path, timeout: float = 120.0) -> bool:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if list(root.glob(path_glob)):
            return True
        time.sleep(0.05)
    return False


def test_sigterm_stops_cleanly_and_keeps_finished_stages(box):
    model = ledge_tower(box.model / "tower.obj")
    proc = start(box, *bake_args(box, model, "--set", "simulate.duration=3"))
    assert _wait_for("voxelize/*/*.npz", box.cache), "the bake never got past voxelize"
    proc.send_signal(signal.SIGTERM)
    result = finish(box, proc)
    check(box, result, 143, "stopped by SIGTERM", "finished stages stay in the cache")
    assert list(box.cache.glob("load/*/*.npz")) and list(box.cache.glob("voxelize/*/*.npz"))
    assert not box.out.exists()


def test_sigkill_leaves_no_worker_or_resource_tracker(box):
    """The unwrap worker and multiprocessing's resource tracker die with a SIGKILLed bake."""
    model = ledge_tower(box.model / "tower.obj")
    proc = start(box, *bake_args(box, model, "--set", "simulate.duration=3", "--uv", "auto"))
    assert _wait_for("load/*/*.npz", box.cache), "the bake never finished load"
    deadline = time.time() + 30
    while len(survivors(box.mark, wait=0)) < 2 and time.time() < deadline:   # the worker is up
        time.sleep(0.05)
    assert len(survivors(box.mark, wait=0)) >= 2, "no background worker was started"
    proc.kill()
    proc.wait()          # not communicate(): a surviving worker would hold the pipes open
    assert not survivors(box.mark, wait=10.0), "a worker outlived its SIGKILLed parent"
    proc.stdout.close()
    proc.stderr.close()


# -------------------------------------------------------------------------------------- batch


def test_batch_gives_x_obj_and_x_OBJ_their_own_folders(tmp_path):
    from stainbake.batch import output_dirs

    src = tmp_path / "src"
    (src / "A").mkdir(parents=True)
    (src / "a").mkdir()
    models = [src / "x.obj", src / "x.OBJ", src / "A" / "t.obj", src / "a" / "t.obj"]
    dirs = output_dirs(src, tmp_path / "out", models)
    assert len({str(d).casefold() for d in dirs.values()}) == len(models), dirs
