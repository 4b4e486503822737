"""The files a model references, found one way for loading, checking and the cache key.

An OBJ names MTL libraries (``mtllib``) whose ``map_*`` lines name textures, with options such as
``-s 1 1 1`` before a file name that may hold spaces; a glTF names buffers and images by URI,
percent-encoded (``my%20tex.png``) or ``data:``.  :func:`find_refs` lists them all as
:class:`Ref`; :func:`open_ref` reads one.  A reference is honoured only inside the model's folder
(after following symlinks) unless ``allow_outside`` is set, and a refused one is never opened or
even looked at, so no message tells whether a file outside the folder exists.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, unquote_to_bytes

from stainbake.errors import InputError

#: MTL map options and how many arguments each takes (-o/-s/-t take 1 to 3 numbers).
MTL_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1,
               "-imfchan": 1, "-texres": 1, "-type": 1, "-mm": 2, "-o": 3, "-s": 3, "-t": 3}

OUTSIDE_HINT = "copy it into the model's folder, or pass --allow-outside-refs"


@dataclass(frozen=True)
class Ref:
    """One referenced file.  kind: mtllib | texture | map (other MTL maps) | image | buffer.

    text: the reference as written; path: where it points (None for data: URIs); data: a data:
    URI's bytes; problem: '' or why it cannot be used ('outside', 'missing', 'scheme').
    """

    kind: str
    text: str
    path: Path | None = None
    data: bytes | None = None
    problem: str = ""
    note: str = ""          # a usable reference found another way (a warning in bake.json)

    def describe(self) -> str:
        return f"{self.kind} {self.text!r}"


def model_folder(model: Path) -> Path:
    return Path(os.path.realpath(Path(model).parent))


def locate(model: Path, text: str, kind: str, base: Path | None = None,
           allow_outside: bool = False) -> Ref:
    """The :class:`Ref` for ``text`` relative to ``base`` (default: the model's folder)."""
    if kind in ("image", "buffer") and text.startswith("data:"):
        return Ref(kind, text[:40], data=data_uri_bytes(text))
    if kind in ("image", "buffer") and re.match(r"[A-Za-z][A-Za-z0-9+.-]+:", text):
        return Ref(kind, text, problem="scheme")          # file:, http:...: never fetched
    name = unquote(text) if kind in ("image", "buffer") else text
    base = Path(base) if base is not None else Path(model).parent
    raw = base / name
    real = Path(os.path.realpath(raw))
    if not allow_outside and not real.is_relative_to(model_folder(model)):
        problem = "outside"
    else:
        problem = "" if real.is_file() else "missing"
    if not problem:
        return Ref(kind, text, real)
    # Exporters write absolute or foreign paths (C:\art\tex.png): a file of that name in the
    # model's own folder is used instead, with a note (only the folder is looked at).
    alt = Path(os.path.realpath(Path(model).parent / Path(name.replace("\\", "/")).name))
    if alt.name and alt.is_file() and alt.is_relative_to(model_folder(model)):
        return Ref(kind, text, alt, note=f"{kind} {text!r} is not in the model's folder as written; "
                                         f"used {alt.name} found there")
    return Ref(kind, text, raw, problem=problem)


def mtl_map_file(rest: str) -> str:
    """The file name of an MTL ``map_*`` line after its keyword: options skipped, spaces kept."""
    words = rest.split()
    i = 0
    while i < len(words) and words[i].lower() in MTL_OPTIONS:
        most = MTL_OPTIONS[words[i].lower()]
        i += 1
        for _ in range(most):
            if i < len(words) - 1 and (most == 1 or _is_number(words[i])):
                i += 1
    if i >= len(words):
        return ""
    # Keep the name's own spacing: cut the option words off the front of the text.
    text = rest.strip()
    for word in words[:i]:
        text = text[len(word):].lstrip()
    return text


def _is_number(word: str) -> bool:
    try:
        float(word)
        return True
    except ValueError:
        return False


def data_uri_bytes(uri: str) -> bytes:
    header, _, payload = uri.partition(",")
    try:
        return base64.b64decode(payload) if header.endswith(";base64") else unquote_to_bytes(payload)
    except ValueError:
        return b""


def find_refs(model: Path, allow_outside: bool = False) -> list[Ref]:
    """Every file ``model`` references, in file order; an unreadable model gives [] (the reader
    reports it).  Only MTL files that may be read are opened to find their textures."""
    model = Path(model)
    try:
        if model.suffix.lower() == ".obj":
            return _obj_refs(model, allow_outside)
        if model.suffix.lower() in (".gltf", ".glb"):
            return _gltf_refs(model, gltf_json(model.read_bytes(), model.suffix.lower()), allow_outside)
    except (OSError, ValueError, RecursionError):
        pass
    return []


def _obj_refs(model: Path, allow_outside: bool) -> list[Ref]:
    refs = []
    with open(model, "rb") as fh:
        libraries = [line.split(None, 1)[1].strip().decode(errors="replace")
                     for line in fh if line.startswith(b"mtllib") and len(line.split()) > 1]
    for library in libraries:
        mtl = locate(model, library, "mtllib", allow_outside=allow_outside)
        refs.append(mtl)
        if mtl.problem:
            continue
        for line in mtl.path.read_text(errors="replace").splitlines():
            words = line.split(None, 1)
            if len(words) == 2 and words[0].lower().startswith("map_"):
                name = mtl_map_file(words[1])
                if name:
                    kind = "texture" if words[0].lower() == "map_kd" else "map"
                    refs.append(locate(model, name, kind, base=mtl.path.parent, allow_outside=allow_outside))
    return refs


def gltf_json(data: bytes, suffix: str) -> dict:
    """The JSON document of a .gltf or .glb file's bytes; ValueError when there is none."""
    if suffix == ".glb":
        if data[:4] != b"glTF" or len(data) < 20:
            raise ValueError("not a GLB container")
        data = data[20:20 + int.from_bytes(data[12:16], "little")]
    doc = json.loads(data.decode("utf-8"))
    if not isinstance(doc, dict):
        raise ValueError("glTF JSON is not an object")
    return doc


def _gltf_refs(model: Path, doc: dict, allow_outside: bool) -> list[Ref]:
    refs = []
    for kind, key in (("buffer", "buffers"), ("image", "images")):
        items = doc.get(key, [])
        for item in items if isinstance(items, list) else []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and uri:
                refs.append(locate(model, uri, kind, allow_outside=allow_outside))
    return refs


def read_ref(model: Path, ref: Ref) -> bytes:
    """The bytes of a usable reference; a one-line InputError for a refused or missing one."""
    if ref.data is not None:
        return ref.data
    if ref.problem == "outside":
        raise InputError(f"{Path(model).name} references {ref.describe()} outside the model's folder; "
                         f"{OUTSIDE_HINT}")
    if ref.problem == "scheme":
        raise InputError(f"{Path(model).name} references {ref.describe()} by a URI scheme; only paths "
                         "relative to the model's folder are read: copy the file there and name it so")
    if ref.problem == "missing":
        raise InputError(f"{Path(model).name} references {ref.kind} {Path(ref.text).name}, which is missing "
                         f"at {ref.path}; copy it next to the model (keep the folder layout)")
    try:
        return ref.path.read_bytes()
    except OSError as exc:
        raise InputError(f"{Path(model).name}: cannot read {ref.describe()} ({exc.strerror}); "
                         "check the file's permissions") from None


def digest(model: Path, base_texture: Path | None = None, allow_outside: bool = False) -> str:
    """SHA-256 over the model file and every file it may read (so an edited texture is a miss);
    refused references enter by their text only, never read."""
    h = hashlib.sha256()

    def add(label: str, read) -> None:
        h.update(label.encode() + b"\0")
        try:
            h.update(read())
        except OSError:
            h.update(b"<unreadable>")

    add(Path(model).name, Path(model).read_bytes)
    for ref in find_refs(model, allow_outside):
        if ref.data is not None or not ref.problem:
            add(f"{ref.kind}:{ref.text}", lambda: read_ref(model, ref))
        else:
            h.update(f"{ref.kind}:{ref.text}:<{ref.problem}>\0".encode())
    if base_texture is not None:
        add(f"base:{Path(base_texture).name}", Path(base_texture).read_bytes)
    return h.hexdigest()


def trimesh_resolver(model: Path, allow_outside: bool = False):
    """A trimesh resolver that reads through :func:`locate`, so trimesh loads exactly the files
    the checks and the cache key saw, and nothing outside the folder."""
    from trimesh.resolvers import Resolver

    model = Path(model)
    obj = model.suffix.lower() == ".obj"

    class _Refs(Resolver):
        def __init__(self):
            self.mtl = None                   # the MTL trimesh read first; textures are relative to it
            self.file_name = model.name

        def get(self, name):
            if not obj:
                ref = locate(model, name, "buffer", allow_outside=allow_outside)
            elif self.mtl is None:
                ref = locate(model, name.strip(), "mtllib", allow_outside=allow_outside)
                if not ref.problem:
                    self.mtl = ref.path
            else:
                ref = locate(model, mtl_map_file(name), "texture", base=self.mtl.parent,
                             allow_outside=allow_outside)
            if ref.problem:
                raise FileNotFoundError(f"{ref.kind} {ref.text!r} not usable ({ref.problem})")
            return read_ref(model, ref)

        def write(self, name, data):
            raise OSError("read-only resolver")

        def namespaced(self, namespace):
            return self

        def keys(self):
            return iter(())

    return _Refs()
