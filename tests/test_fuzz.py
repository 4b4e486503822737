"""Fuzzing the readers: real files from the shared assets, damaged by hypothesis (truncation, byte
flips, header damage, random splices), fed to ``load_model`` — only InputError may come out — and,
for a few examples, to the command line — exit 0 or 2, never a traceback, hang or crash.

Derandomized (same examples every run) and bounded: ~60 loader examples, 5 CLI bakes.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import ASSETS, TINY

ROOT = Path(__file__).resolve().parent.parent

#: Small real files, one or more per format we read.
SOURCES = ["duck/Duck.glb", "box-textured/BoxTextured.glb", "teapot/teapot.stl",
           "bunny-scan-res2-messy/bun_zipper_res2.ply", "fandisk/fandisk.obj"]

_BYTES: dict[str, bytes] = {}


def source_bytes(relative: str) -> bytes:
    path = ASSETS / relative
    if not path.exists():
        pytest.skip(f"shared asset {relative} not available")
    if relative not in _BYTES:
        _BYTES[relative] = path.read_bytes()
    return _BYTES[relative]


@st.composite
def mutations(draw):
    """(source, description, damaged bytes) of one real asset."""
    source = draw(st.sampled_from(SOURCES))
    data = bytearray(source_bytes(source))
    n = len(data)
    kind = draw(st.sampled_from(["truncate", "flip", "header", "splice", "delete", "insert"]))
    if kind == "truncate":
        cut = draw(st.integers(0, n - 1))
        data = data[:cut]
        what = f"truncated to {cut} of {n} bytes"
    elif kind == "flip":
        positions = draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=16))
        for i in positions:
            data[i] ^= draw(st.integers(1, 255))
        what = f"{len(positions)} bytes changed"
    elif kind == "header":
        width = draw(st.integers(1, min(256, n)))
        data[:width] = draw(st.binary(min_size=width, max_size=width))
        what = f"first {width} bytes replaced"
    elif kind == "splice":                          # a chunk of the file copied over another place
        a, b = sorted(draw(st.lists(st.integers(0, n), min_size=2, max_size=2)))
        at = draw(st.integers(0, n - 1))
        data[at:at + (b - a)] = data[a:b]
        what = f"bytes {a}:{b} copied to {at}"
    elif kind == "delete":
        a, b = sorted(draw(st.lists(st.integers(0, n), min_size=2, max_size=2)))
        del data[a:b]
        what = f"bytes {a}:{b} deleted"
    else:
        at = draw(st.integers(0, n))
        junk = draw(st.binary(min_size=1, max_size=512))
        data[at:at] = junk
        what = f"{len(junk)} random bytes inserted at {at}"
    return source, what, bytes(data)


@contextmanager
def time_limit(seconds: int):
    """Raise TimeoutError when the block runs longer than ``seconds`` (a hang is a failure)."""
    def alarm(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=mutations())
def test_loader_raises_only_input_error(tmp_path, case):
    from stainbake.asset.load import load_model
    from stainbake.errors import InputError

    source, what, data = case
    path = tmp_path / f"fuzz{Path(source).suffix}"
    path.write_bytes(data)
    try:
        with time_limit(30):
            model = load_model(path)
    except InputError as exc:
        message = str(exc)
        assert message and "\n" not in message, f"{source} ({what}): multi-line message {message!r}"
        return
    except Exception as exc:  # noqa: BLE001 - this is what the test is looking for
        raise AssertionError(f"{source} ({what}): {type(exc).__name__}: {exc}") from exc
    assert model.parts, f"{source} ({what}): loaded with no parts"
    for part in model.parts:
        assert len(part.faces) and part.faces.max() < len(part.vertices)


@settings(max_examples=5, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=mutations())
def test_cli_exits_0_or_2_on_damaged_files(tmp_path_factory, case):
    source, what, data = case
    folder = tmp_path_factory.mktemp("fuzzcli")
    path = folder / f"fuzz{Path(source).suffix}"
    path.write_bytes(data)
    try:
        proc = subprocess.run([sys.executable, "-m", "stainbake.cli", *TINY, str(path), "-o", str(folder / "out"),
                               "--cache-dir", str(folder / "cache")], cwd=ROOT, capture_output=True,
                              text=True, timeout=180)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{source} ({what}): the bake hung") from None
    assert proc.returncode in (0, 2), f"{source} ({what}): exit {proc.returncode}\n{proc.stderr[-2000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    if proc.returncode == 2:
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert not (folder / "out").exists()
    else:
        assert (folder / "out" / "bake.json").exists()


@pytest.mark.slow
@settings(max_examples=500, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=mutations())
def test_loader_raises_only_input_error_long(tmp_path, case):
    """The same property over 500 examples (about a minute; run with -m slow)."""
    test_loader_raises_only_input_error.hypothesis.inner_test(tmp_path, case)


#: Damaged files hypothesis found, kept as fixed examples: (source, mutation, what went wrong).
REGRESSIONS = [
    # trimesh reads this as (V, 1) vertices; load_model raised ValueError before the shape check
    pytest.param("fandisk/fandisk.obj", ("splice", 4, 684, 0)),
    pytest.param("teapot/teapot.stl", ("truncate", 1000, 0, 0)),
    pytest.param("duck/Duck.glb", ("header", 12, 0, 0)),
]


@pytest.mark.parametrize("source, mutation", REGRESSIONS)
def test_loader_regressions(tmp_path, source, mutation):
    kind, a, b, at = mutation
    data = bytearray(source_bytes(source))
    if kind == "splice":
        data[at:at + (b - a)] = data[a:b]
    elif kind == "truncate":
        data = data[:a]
    elif kind == "header":
        data[:a] = bytes(a)
    test_loader_raises_only_input_error.hypothesis.inner_test(tmp_path, (source, kind, bytes(data)))
