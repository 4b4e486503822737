"""The stage cache: atomic publish, integrity checks, concurrent writers, verify."""

import multiprocessing as mp

import numpy as np
import pytest

from stainbake.cache import Cache, FORMAT_VERSION, stage_key


def _artifact(n=1000):
    return {"x": np.arange(n, dtype=np.float32), "y": np.eye(3)}, {"note": "hi", "n": n}


def test_round_trip(tmp_path):
    cache = Cache(tmp_path)
    key = stage_key("s", 1, {"a": 1}, [])
    arrays, info = _artifact()
    cache.save("s", 1, key, arrays, info)
    hit = cache.load("s", 1, key)
    assert hit.hit and hit.info == info
    np.testing.assert_array_equal(hit.arrays["x"], arrays["x"])


def test_key_depends_on_every_part():
    base = stage_key("s", 1, {"a": 1}, ["k"])
    assert stage_key("t", 1, {"a": 1}, ["k"]) != base
    assert stage_key("s", 2, {"a": 1}, ["k"]) != base
    assert stage_key("s", 1, {"a": 2}, ["k"]) != base
    assert stage_key("s", 1, {"a": 1}, ["j"]) != base
    assert stage_key("s", 1, {"a": 1}, ["k"]) == base


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "empty"])
def test_damaged_artifact_is_a_miss(tmp_path, damage):
    cache = Cache(tmp_path)
    key = stage_key("s", 1, {}, [])
    cache.save("s", 1, key, *_artifact())
    path = cache.path("s", key)
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip":
        data[len(data) // 3] ^= 0xFF
    elif damage == "garbage":
        data = bytearray(np.random.default_rng(0).integers(0, 256, len(data), dtype=np.uint8).tobytes())
    else:
        data = bytearray()
    path.write_bytes(bytes(data))
    lookup = cache.load("s", 1, key)
    assert not lookup.hit and lookup.reason
    assert any(problem for _, _, problem in cache.verify())


def test_mismatched_key_or_version_is_a_miss(tmp_path):
    cache = Cache(tmp_path)
    a, b = stage_key("s", 1, {"a": 1}, []), stage_key("s", 1, {"a": 2}, [])
    cache.save("s", 1, a, *_artifact())
    cache.path("s", b).parent.mkdir(parents=True, exist_ok=True)
    cache.path("s", b).write_bytes(cache.path("s", a).read_bytes())  # right file, wrong name
    assert cache.load("s", 1, b).reason == "key mismatch"
    assert "version" in cache.load("s", 2, a).reason


def test_checksum_catches_silent_array_change(tmp_path):
    """A valid zip whose arrays no longer match the recorded checksum is detected."""
    cache = Cache(tmp_path)
    key = stage_key("s", 1, {}, [])
    path = cache.save("s", 1, key, *_artifact())
    with np.load(path) as npz:
        entries = {k: npz[k] for k in npz.files}
    entries["x"] = entries["x"] + 1
    with open(path, "wb") as fh:
        np.savez(fh, **entries)
    assert "checksum" in cache.load("s", 1, key).reason


def _writer(root, key, seed):
    cache = Cache(root)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        cache.save("s", 1, key, {"x": rng.random(200_000)}, {"seed": seed})


def test_concurrent_writers_leave_a_valid_artifact(tmp_path):
    key = stage_key("s", 1, {}, [])
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(str(tmp_path), key, s)) for s in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    assert Cache(tmp_path).load("s", 1, key).hit
    assert not list(tmp_path.rglob("*.tmp"))


def test_info_and_clear(tmp_path):
    cache = Cache(tmp_path)
    for i in range(3):
        cache.save("s", 1, stage_key("s", 1, {"i": i}, []), *_artifact())
    assert cache.info()["s"]["artifacts"] == 3
    assert cache.clear() > 0
    assert cache.info() == {}
    assert FORMAT_VERSION >= 1
