"""Content-addressed artifact store.

One file per artifact: ``<root>/<stage>/<key[:2]>/<key>.npz``.  It holds the artifact's arrays
and a ``__meta__`` entry (JSON: format version, stage, stage version, key, SHA-256 checksum of the
arrays, JSON-able info).  Publishing writes a temporary file in the same folder and moves it into
place with ``os.replace`` (atomic on POSIX), so readers never see half a file and two processes
writing the same key both leave a valid artifact.  Anything unreadable, truncated, of another
format or whose checksum or key does not match is a *miss* with a reason, never an error.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Bump when the on-disk layout of artifacts changes: every key changes with it.
FORMAT_VERSION = 1

META = "__meta__"

#: The cache folder's marker (https://bford.info/cachedir/): backup tools skip the folder, and
#: ``cache clear`` / ``verify --remove-bad`` delete only in a folder that carries it.
TAG_NAME = "CACHEDIR.TAG"
TAG = ("Signature: 8a477f597d28d172789f06886806bc55\n"
       "# This file is a cache directory tag created by stainbake.\n"
       "# For information about cache directory tags, see https://bford.info/cachedir/\n")


def default_cache_dir() -> Path:
    """The user's cache folder: $STAINBAKE_CACHE, else $XDG_CACHE_HOME/stainbake, else ~/.cache/stainbake."""
    if os.environ.get("STAINBAKE_CACHE"):
        return Path(os.environ["STAINBAKE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "stainbake"


def canonical_json(value) -> str:
    """Deterministic JSON for hashing: sorted keys, tuples as lists, floats as repr."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=_jsonable)


def _jsonable(value):
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, np.ndarray):
        return {"dtype": str(value.dtype), "shape": list(value.shape),
                "sha256": hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()}
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON-able in a cache key: {type(value).__name__}")


def stage_key(stage: str, version: int, params: dict, input_keys: list[str]) -> str:
    """hash(stage name, stage version, cache format, the stage's own params, its inputs' keys)."""
    blob = canonical_json({"stage": stage, "version": version, "format": FORMAT_VERSION,
                           "params": params, "inputs": list(input_keys)})
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def _c_order(value) -> np.ndarray:
    """``value`` as a C-contiguous array, keeping 0-d arrays 0-d (np.ascontiguousarray would not)."""
    a = np.asarray(value)
    return a if a.flags.c_contiguous else a.copy(order="C")


def arrays_checksum(arrays: dict[str, np.ndarray], info: dict) -> str:
    """SHA-256 over every array's name, dtype, shape and bytes (sorted by name) and the info JSON."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = _c_order(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(memoryview(a).cast("B") if a.size else b"")
    h.update(canonical_json(info).encode())
    return h.hexdigest()


def _meta_problem(meta: dict, stage: str, version: int, key: str) -> str:
    """'' when an artifact's meta says it is ``stage``/``version``/``key`` of this format."""
    if meta.get("format") != FORMAT_VERSION:
        return f"format version {meta.get('format')} != {FORMAT_VERSION}"
    if meta.get("stage") != stage or meta.get("key") != key:
        return "key mismatch"
    if meta.get("version") != version:
        return f"stage version {meta.get('version')} != {version}"
    return ""


@dataclass
class Lookup:
    """Result of a cache read: ``arrays``/``info`` on a hit, ``reason`` on a miss."""

    hit: bool
    arrays: dict | None = None
    info: dict | None = None
    reason: str = ""


class Cache:
    """A stage cache rooted at ``root`` (created, with its CACHEDIR.TAG, on first write)."""

    enabled = True

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def path(self, stage: str, key: str) -> Path:
        return self.root / stage / key[:2] / f"{key}.npz"

    def has(self, stage: str, key: str) -> bool:
        return self.path(stage, key).is_file()

    def tagged(self) -> bool:
        """Whether ``root`` carries our CACHEDIR.TAG (it is a folder stainbake made)."""
        try:
            return (self.root / TAG_NAME).read_text(encoding="utf-8", errors="replace").startswith(TAG[:43])
        except OSError:
            return False

    def prepare(self) -> None:
        """Create the folder and its tag; OSError when it cannot be written."""
        self.root.mkdir(parents=True, exist_ok=True)
        if not self.tagged():
            atomic_write_bytes(self.root / TAG_NAME, TAG.encode())

    def require_tag(self, action: str) -> None:
        """ConfigError unless the folder is ours: nothing is deleted in a folder we did not make."""
        from stainbake.errors import ConfigError

        if self.root.exists() and not self.tagged():
            raise ConfigError(f"{self.root} has no {TAG_NAME}, so it is not a stainbake cache; refusing to "
                              f"{action} (point --cache-dir at a stainbake cache, or delete it yourself)")

    def save(self, stage: str, version: int, key: str, arrays: dict[str, np.ndarray], info: dict) -> Path:
        """Publish an artifact atomically; returns its path."""
        final = self.path(stage, key)
        if not self.root.is_dir() or not (self.root / TAG_NAME).exists():
            self.prepare()
        final.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: _c_order(v) for k, v in arrays.items()}
        if META in arrays:
            raise ValueError(f"array name {META!r} is reserved")
        meta = {"format": FORMAT_VERSION, "stage": stage, "version": version, "key": key,
                "checksum": arrays_checksum(arrays, info), "created": time.time(), "info": info}
        meta_bytes = np.frombuffer(canonical_json(meta).encode(), dtype=np.uint8)
        tmp = final.parent / f".{key}.{uuid.uuid4().hex}.tmp"
        try:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays, **{META: meta_bytes})
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, final)
        finally:
            if tmp.exists():
                tmp.unlink()
        return final

    def read_meta(self, path: Path) -> dict:
        """The ``__meta__`` of an artifact file; raises on any damage."""
        with np.load(path, allow_pickle=False) as npz:
            return json.loads(bytes(npz[META]).decode())

    def peek(self, stage: str, version: int, key: str) -> str:
        """Cheap check of an artifact without reading its arrays: '' when its meta says it is this
        key's, else the reason ('not cached', unreadable, mismatch).  Truncation and garbage fail
        here already (the zip directory sits at the end of the file)."""
        path = self.path(stage, key)
        if not path.exists():
            return "not cached"
        if not path.is_file():
            return "not a file"
        try:
            meta = self.read_meta(path)
        except Exception as exc:
            return f"unreadable artifact ({type(exc).__name__})"
        return _meta_problem(meta, stage, version, key)

    def load(self, stage: str, version: int, key: str) -> Lookup:
        """Read and verify an artifact; any damage or mismatch is a miss with a reason."""
        path = self.path(stage, key)
        if not path.exists():
            return Lookup(False, reason="not cached")
        if not path.is_file():
            return Lookup(False, reason="not a file")
        try:
            with np.load(path, allow_pickle=False) as npz:
                meta = json.loads(bytes(npz[META]).decode())
                arrays = {name: npz[name] for name in npz.files if name != META}
        except Exception as exc:  # truncated zip, bad header, garbage: all a miss
            return Lookup(False, reason=f"unreadable artifact ({type(exc).__name__})")
        problem = self._check(meta, stage, version, key, arrays)
        if problem:
            return Lookup(False, reason=problem)
        return Lookup(True, arrays=arrays, info=meta.get("info", {}))

    @staticmethod
    def _check(meta: dict, stage: str, version: int, key: str, arrays: dict) -> str:
        problem = _meta_problem(meta, stage, version, key)
        if not problem and meta.get("checksum") != arrays_checksum(arrays, meta.get("info", {})):
            problem = "checksum mismatch (corrupt artifact)"
        return problem

    def entries(self):
        """Yield (stage, path) for every artifact file."""
        if not self.root.exists():
            return
        for stage_dir in sorted(p for p in self.root.iterdir() if p.is_dir()):
            for path in sorted(stage_dir.glob("*/*.npz")):
                yield stage_dir.name, path

    def info(self) -> dict[str, dict]:
        """Per stage: number of artifacts and bytes on disk."""
        out: dict[str, dict] = {}
        for stage, path in self.entries():
            row = out.setdefault(stage, {"artifacts": 0, "bytes": 0})
            row["artifacts"] += 1
            row["bytes"] += path.stat().st_size
        return out

    def verify(self, remove_bad: bool = False) -> list[tuple[str, Path, str]]:
        """Check every artifact; returns (stage, path, problem or '') rows.  ``remove_bad``
        deletes damaged artifact files (only in a tagged cache; folders are left alone)."""
        if remove_bad:
            self.require_tag("remove files in it")
        rows = []
        for stage, path in self.entries():
            try:
                meta = self.read_meta(path)
                lookup = self.load(stage, meta.get("version"), path.stem)
                problem = "" if lookup.hit else lookup.reason
            except Exception as exc:
                problem = f"unreadable artifact ({type(exc).__name__})"
            if problem and remove_bad and path.is_file():
                path.unlink(missing_ok=True)
            rows.append((stage, path, problem))
        if remove_bad:
            for path in self.root.glob("*/*/.*.tmp"):    # left by a writer that was killed
                if path.is_file() and time.time() - path.stat().st_mtime > 3600:
                    path.unlink(missing_ok=True)
        return rows

    def clear(self) -> int:
        """Delete every artifact (only in a tagged cache); returns the number of bytes freed."""
        self.require_tag("clear it")
        freed = sum(p.stat().st_size for _, p in self.entries() if p.is_file())
        if self.root.exists():
            for child in self.root.iterdir():
                if child.is_dir() and not child.is_symlink():
                    shutil.rmtree(child)
        return freed


class NoCache(Cache):
    """No caching (the cache folder cannot be used): every look-up misses, nothing is written."""

    enabled = False

    def has(self, stage: str, key: str) -> bool:
        return False

    def save(self, stage, version, key, arrays, info):
        return None

    def peek(self, stage, version, key):
        return "not cached"

    def load(self, stage, version, key):
        return Lookup(False, reason="not cached")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
