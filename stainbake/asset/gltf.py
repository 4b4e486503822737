"""The source glTF carried through the bake, and the GLB written from it.

:func:`read_source` keeps a glTF/GLB file's JSON and its buffers and images as bytes; the
loader builds parts from it (:func:`instances`, :func:`accessor`), and :func:`write_glb` writes
it back with only the stained primitives changed: their materials point at the baked maps (same
names, every other map and setting kept) and, where the bake needed a new UV layout, the
primitive's vertices are split along the new seams with every attribute copied and the layout
added as a further UV set (``TEXCOORD_1`` beside the file's ``TEXCOORD_0``).  Nodes, names,
transforms, instancing, animations, skins, cameras, lights and extras are the source's.
Plain JSON handling, no glTF library.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
#: The sampler of the baked maps: linear, mip-mapped, repeat (the glTF default).
SAMPLER = {"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}
#: Extensions whose data references no accessor or buffer view (so unused ones can be pruned).
_PRUNE_SAFE = ("KHR_texture_transform", "KHR_lights_punctual", "KHR_materials_", "KHR_mesh_quantization",
               "KHR_texture_basisu", "EXT_texture_webp", "EXT_texture_avif")


@dataclass
class GltfSource:
    """A glTF file as read: ``doc`` the JSON (dict), ``buffers[i]`` the bytes of buffer i (GLB
    BIN chunk, data: URI or .bin file), ``image_files[i]`` the bytes of image i when the file
    gives it by URI (external or data:), so the output GLB can embed it."""

    doc: dict
    buffers: list[bytes] = field(default_factory=list)
    image_files: dict[int, bytes] = field(default_factory=dict)

    def view_bytes(self, index: int) -> bytes:
        view = self.doc["bufferViews"][index]
        data = self.buffers[view["buffer"]]
        start = int(view.get("byteOffset", 0))
        return data[start:start + int(view["byteLength"])]

    def image_bytes(self, index: int) -> bytes:
        if index in self.image_files:
            return self.image_files[index]
        return self.view_bytes(self.doc["images"][index]["bufferView"])


def read_source(path: Path, allow_outside: bool = False) -> GltfSource:
    """The JSON, buffers and URI images of a .gltf/.glb file, the files found and read through
    :mod:`stainbake.asset.refs` (raises ValueError/OSError/KeyError on a damaged file and a
    one-line InputError on a refused or missing reference)."""
    from stainbake.asset import refs

    path = Path(path)
    data = path.read_bytes()
    binary = b""
    if data[:4] == b"glTF":
        length = int.from_bytes(data[12:16], "little")
        rest = data[20 + length:]
        if len(rest) >= 8 and rest[4:8] == b"BIN\0":
            binary = rest[8:8 + int.from_bytes(rest[0:4], "little")]
        data = data[20:20 + length]
    doc = json.loads(data.decode("utf-8"))
    if not isinstance(doc, dict):
        raise ValueError("the glTF JSON is not an object")
    buffers = []
    for buffer in doc.get("buffers", []):
        uri = buffer.get("uri")
        blob = binary if uri is None else refs.read_ref(path, refs.locate(path, uri, "buffer", allow_outside=allow_outside))
        if len(blob) < int(buffer.get("byteLength", 0)):
            raise ValueError("a buffer is shorter than its byteLength")
        buffers.append(blob)
    images = {i: refs.read_ref(path, refs.locate(path, image["uri"], "image", allow_outside=allow_outside))
              for i, image in enumerate(doc.get("images", [])) if isinstance(image, dict) and image.get("uri")}
    return GltfSource(doc=doc, buffers=buffers, image_files=images)


# --- reading ------------------------------------------------------------------------------------

def accessor(src: GltfSource, index: int, as_float: bool = True) -> np.ndarray:
    """Accessor ``index`` as a (count, width) array: its stored type, or float64 with normalized
    integers mapped to [0, 1] / [-1, 1] when ``as_float``.  Sparse accessors are applied."""
    acc = src.doc["accessors"][index]
    dtype = np.dtype(COMPONENT[acc["componentType"]])
    width, count = WIDTH[acc["type"]], int(acc["count"])
    if "bufferView" in acc:
        view = src.doc["bufferViews"][acc["bufferView"]]
        blob = src.view_bytes(acc["bufferView"])
        stride = int(view.get("byteStride", 0)) or dtype.itemsize * width
        start = int(acc.get("byteOffset", 0))
        if count and start + stride * (count - 1) + dtype.itemsize * width > len(blob):
            raise ValueError(f"accessor {index} reads past its buffer view")
        rows = np.frombuffer(blob, dtype=np.uint8, count=max(stride * (count - 1) + dtype.itemsize * width, 0),
                             offset=start) if count else np.zeros(0, np.uint8)
        padded = np.zeros(stride * count, dtype=np.uint8)
        padded[:len(rows)] = rows
        values = padded.reshape(count, stride)[:, :dtype.itemsize * width].copy().view(dtype).reshape(count, width)
    else:
        values = np.zeros((count, width), dtype=dtype)
    sparse = acc.get("sparse")
    if sparse:
        n = int(sparse["count"])
        idx_type = np.dtype(COMPONENT[sparse["indices"]["componentType"]])
        idx = np.frombuffer(src.view_bytes(sparse["indices"]["bufferView"]), dtype=idx_type, count=n,
                            offset=int(sparse["indices"].get("byteOffset", 0)))
        vals = np.frombuffer(src.view_bytes(sparse["values"]["bufferView"]), dtype=dtype, count=n * width,
                             offset=int(sparse["values"].get("byteOffset", 0))).reshape(n, width)
        values = values.copy()
        values[idx.astype(np.int64)] = vals
    if not as_float:
        return values
    out = values.astype(np.float64)
    if acc.get("normalized") and dtype.kind in "iu":
        out = out / float(np.iinfo(dtype).max)
        if dtype.kind == "i":
            out = np.maximum(out, -1.0)
    return out


def node_matrix(node: dict) -> np.ndarray:
    """(4, 4) float64 local transform of a glTF node (``matrix`` or translation/rotation/scale)."""
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
    x, y, z, w = (float(v) for v in node.get("rotation", (0, 0, 0, 1)))
    rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = rotation * np.asarray(node.get("scale", (1, 1, 1)), dtype=np.float64)[None, :]
    m[:3, 3] = np.asarray(node.get("translation", (0, 0, 0)), dtype=np.float64)
    return m


def instances(doc: dict) -> list[tuple[int, int, np.ndarray]]:
    """(node, mesh, (4, 4) world transform) of every mesh instance of the default scene, in
    depth-first order (all root nodes when the file has no scene)."""
    nodes = doc.get("nodes", [])
    scenes = doc.get("scenes", [])
    if scenes:
        roots = scenes[int(doc.get("scene", 0))].get("nodes", [])
    else:
        children = {c for n in nodes for c in n.get("children", [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    out, stack, seen = [], [(int(r), np.eye(4)) for r in reversed(roots)], set()
    while stack:
        index, parent = stack.pop()
        if index in seen:            # a cycle or a node used twice: glTF forbids both
            raise ValueError(f"node {index} appears twice in the scene graph")
        seen.add(index)
        node = nodes[index]
        world = parent @ node_matrix(node)
        if "mesh" in node:
            out.append((index, int(node["mesh"]), world))
        for child in reversed(node.get("children", [])):
            stack.append((int(child), world))
    return out


def triangles(src: GltfSource, primitive: dict, vertex_count: int) -> np.ndarray | None:
    """(M, 3) int64 triangles of a primitive (modes 4, 5, 6), or None for points and lines."""
    mode = int(primitive.get("mode", 4))
    if mode not in (4, 5, 6):
        return None
    if "indices" in primitive:
        idx = accessor(src, primitive["indices"], as_float=False).reshape(-1).astype(np.int64)
    else:
        idx = np.arange(vertex_count, dtype=np.int64)
    if mode == 4:
        return idx[:len(idx) // 3 * 3].reshape(-1, 3)
    if len(idx) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    k = np.arange(len(idx) - 2)
    if mode == 5:      # strip: every other triangle flips its winding
        even = k % 2 == 0
        return np.where(even[:, None], np.c_[idx[k], idx[k + 1], idx[k + 2]], np.c_[idx[k + 1], idx[k], idx[k + 2]])
    return np.c_[np.full(len(k), idx[0]), idx[k + 1], idx[k + 2]]


def texture_transform(info: dict | None, uv_gltf: np.ndarray) -> np.ndarray:
    """UVs (glTF convention) through a textureInfo's KHR_texture_transform (identity if none)."""
    t = ((info or {}).get("extensions") or {}).get("KHR_texture_transform")
    if not t:
        return uv_gltf
    sx, sy = t.get("scale", (1.0, 1.0))
    r = float(t.get("rotation", 0.0))
    ox, oy = t.get("offset", (0.0, 0.0))
    u, v = uv_gltf[:, 0] * sx, uv_gltf[:, 1] * sy
    c, s = np.cos(r), np.sin(r)
    return np.c_[c * u + s * v + ox, -s * u + c * v + oy]


# --- writing ------------------------------------------------------------------------------------

@dataclass
class TextureSet:
    """One set of baked maps as the GLB uses it: ``images`` name -> PNG bytes ("albedo",
    "metallic_roughness"), ``tile`` its UDIM tile (0: none), ``name`` for the images' names;
    ``alpha``: the albedo carries the base colour's alpha (its factor included)."""

    images: dict[str, bytes]
    tile: int = 0
    name: str = ""
    alpha: bool = False


class _Bin:
    """The output BIN chunk: buffer views appended 4-byte aligned."""

    def __init__(self, doc: dict):
        self.doc, self.data = doc, bytearray()

    def view(self, blob: bytes, stride: int = 0, target: int | None = None) -> int:
        self.data += bytes(-len(self.data) % 4)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(blob)}
        if stride:
            view["byteStride"] = stride
        if target:
            view["target"] = target
        self.data += blob
        self.doc["bufferViews"].append(view)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, values: np.ndarray, like: dict | None = None, kind: str = "attribute") -> int:
        """Append ``values`` (count, width) as an accessor typed like ``like`` (else float32
        VECn); vertex attributes are padded to a 4-byte stride, min/max recomputed."""
        values = np.asarray(values)
        if like is not None:
            dtype, ctype, atype = np.dtype(COMPONENT[like["componentType"]]), like["componentType"], like["type"]
        else:
            dtype, ctype = np.dtype(values.dtype), {np.dtype(np.float32): 5126, np.dtype(np.uint32): 5125,
                                                     np.dtype(np.uint16): 5123}[np.dtype(values.dtype)]
            atype = "SCALAR" if values.ndim == 1 or values.shape[1] == 1 else f"VEC{values.shape[1]}"
        rows = np.ascontiguousarray(values.reshape(len(values), -1).astype(dtype))
        element = rows.shape[1] * dtype.itemsize
        stride = 0
        if kind == "attribute" and element % 4:
            stride = element + (-element % 4)
            raw = np.zeros((len(rows), stride), dtype=np.uint8)
            raw[:, :element] = rows.view(np.uint8).reshape(len(rows), element)
            blob = raw.tobytes()
        else:
            blob = rows.tobytes()
        target = 34962 if kind == "attribute" else 34963 if kind == "indices" else None
        acc = {"bufferView": self.view(blob, stride, target), "componentType": ctype,
               "count": len(rows), "type": atype}
        if like is not None and like.get("normalized"):
            acc["normalized"] = True
        if len(rows) and (like is None or "min" in like):        # POSITION always has them
            lo, hi = rows.min(axis=0), rows.max(axis=0)
            acc["min"] = [v.item() for v in lo]
            acc["max"] = [v.item() for v in hi]
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1


def write_glb(src: GltfSource, parts: list, part_set: list[int], sets: list[TextureSet]) -> bytes:
    """GLB bytes of ``src`` with its stained primitives rewritten.

    parts: the model's parts (``source``, ``source_index``, ``faces``, ``uv``, ``base_uv``,
    ``normals``, ``udim``); part i's maps are ``sets[part_set[i]]``.  Instances of one primitive
    share one texture set (and layout); a primitive whose parts come per UDIM tile becomes one
    primitive per tile.  Every other object of the file is kept as it was.
    """
    doc = copy.deepcopy(src.doc)
    out = _Bin(doc)
    old_views = doc.get("bufferViews", [])
    doc["bufferViews"] = []
    for i, view in enumerate(old_views):               # the source's views, same indices
        new = out.view(src.view_bytes(i), int(view.get("byteStride", 0)), view.get("target"))
        for key in ("name", "extras", "extensions"):
            if key in view:
                doc["bufferViews"][new][key] = view[key]
    doc.setdefault("accessors", [])
    for i in sorted(src.image_files):                  # URI images are embedded
        image = doc["images"][i]
        uri = image.pop("uri")
        image["bufferView"] = out.view(src.image_files[i])
        image.setdefault("mimeType", _mime(src.image_files[i], uri))
    doc.setdefault("samplers", []).append(dict(SAMPLER))
    sampler = len(doc["samplers"]) - 1
    textures = _add_sets(doc, out, sets, sampler)

    groups: dict[tuple[int, int], list[int]] = {}
    for i, part in enumerate(parts):
        groups.setdefault(tuple(part.source[1:]), []).append(i)
    materials: dict[tuple, int] = {}
    used_materials: set[int] = set()
    tiles_of: dict = {}          # source material -> the UDIM tiles its parts bake to
    for part in parts:
        prim = doc["meshes"][part.source[1]]["primitives"][part.source[2]]
        tiles_of.setdefault(prim.get("material"), set()).add(part.udim)
    rebuilt: dict[int, dict[int, list[dict]]] = {}
    for (m, p), members in groups.items():
        prim = doc["meshes"][m]["primitives"][p]
        by_tile: dict[int, int] = {}
        for i in members:                              # one representative part per tile
            by_tile.setdefault(parts[i].udim, i)
        new_prims = []
        for tile, i in sorted(by_tile.items()):
            part = parts[i]
            new_layout = part.base_uv is not None or "TEXCOORD_0" not in prim.get("attributes", {})
            uv_set = _uv_set(prim) if new_layout and not tile else None
            material = _material(src, doc, prim.get("material"), part_set[i], textures, sets,
                                 0 if uv_set is None else uv_set, materials, used_materials,
                                 split=len(tiles_of[prim.get("material")]) > 1)
            if _unchanged(src, prim, part) and uv_set is None and not tile:
                new = dict(prim)
            else:
                new = _rebuilt(src, out, prim, part, uv_set)
            new["material"] = material
            new_prims.append(new)
        rebuilt.setdefault(m, {})[p] = new_prims
    for m, prims in rebuilt.items():
        old = doc["meshes"][m]["primitives"]
        doc["meshes"][m]["primitives"] = [q for p, prim in enumerate(old) for q in prims.get(p, [prim])]
    if any(s.tile for s in sets):
        _use_extension(doc, "KHR_texture_transform")
    return _glb(doc, bytes(out.data), _prune(doc))


def _mime(blob: bytes, uri: str) -> str:
    if blob[:8] == b"\x89PNG\r\n\x1a\n":
        return "image/png"
    if blob[:3] == b"\xff\xd8\xff":
        return "image/jpeg"
    if uri.startswith("data:"):
        return uri[5:].split(";")[0].split(",")[0]
    return "image/webp" if blob[8:12] == b"WEBP" else "image/png"


def _add_sets(doc: dict, out: _Bin, sets: list[TextureSet], sampler: int) -> list[dict[str, int]]:
    """Images and textures of every texture set; returns per set name -> texture index."""
    doc.setdefault("images", [])
    doc.setdefault("textures", [])
    textures = []
    for k, s in enumerate(sets):
        entry = {}
        for name, png in s.images.items():
            label = f"{s.name or 'stainbake'}_{name}" + (f".{s.tile}" if s.tile else "")
            doc["images"].append({"bufferView": out.view(png), "mimeType": "image/png", "name": label})
            doc["textures"].append({"sampler": sampler, "source": len(doc["images"]) - 1, "name": label})
            entry[name] = len(doc["textures"]) - 1
        textures.append(entry)
    return textures


def _uv_set(prim: dict) -> int:
    """The first TEXCOORD_n the primitive does not have (where the bake layout goes)."""
    n = 0
    while f"TEXCOORD_{n}" in prim.get("attributes", {}):
        n += 1
    return n


def _unchanged(src: GltfSource, prim: dict, part) -> bool:
    """True when the part is the primitive's own vertices and triangles (file UVs kept)."""
    count = int(src.doc["accessors"][prim["attributes"]["POSITION"]]["count"])
    if part.source_index is None or len(part.source_index) != count:
        return False
    if not np.array_equal(part.source_index, np.arange(count)):
        return False
    faces = triangles(src, prim, count)
    return faces is not None and np.array_equal(faces, part.faces)


def _rebuilt(src: GltfSource, out: _Bin, prim: dict, part, uv_set: int | None) -> dict:
    """The primitive on the part's vertices: every attribute (and morph target) gathered through
    ``part.source_index``, its normals (repaired ones included), the bake UVs as ``TEXCOORD_<uv_set>``."""
    rows = np.asarray(part.source_index, dtype=np.int64)
    new = {k: copy.deepcopy(v) for k, v in prim.items() if k not in ("attributes", "indices", "targets", "mode")}
    attributes = {}
    for name, index in prim["attributes"].items():
        like = src.doc["accessors"][index]
        if name == "NORMAL" and part.normals is not None:
            values = np.asarray(part.normals, dtype=np.float32)
            like = {**like, "componentType": 5126, "normalized": False}
        else:
            values = accessor(src, index, as_float=False)[rows]
        attributes[name] = out.accessor(values, like)
    if uv_set is not None:
        uv = np.asarray(part.uv, dtype=np.float64)
        attributes[f"TEXCOORD_{uv_set}"] = out.accessor(np.c_[uv[:, 0], 1.0 - uv[:, 1]].astype(np.float32))
    new["attributes"] = attributes
    if "targets" in prim:
        new["targets"] = [{name: out.accessor(accessor(src, index, as_float=False)[rows],
                                              src.doc["accessors"][index])
                           for name, index in target.items()} for target in prim["targets"]]
    faces = np.asarray(part.faces, dtype=np.int64).reshape(-1)
    dtype = np.uint16 if len(rows) < 65535 else np.uint32
    new["indices"] = out.accessor(faces.astype(dtype), kind="indices")
    new["mode"] = 4
    return new


def _material(src: GltfSource, doc: dict, source: int | None, k: int, textures: list[dict[str, int]],
              sets: list[TextureSet], tex_coord: int, made: dict, used: set, split: bool = False) -> int:
    """The material of texture set ``k`` made from the source's material ``source`` (its name and
    every map it has, base colour and metallic-roughness replaced by the baked ones); the first use of a
    source material keeps its index, later sets get a copy.  ``split``: the material's parts
    bake to several UDIM tiles, so each tile's material is named ``<name>.<tile>``."""
    key = (source, k, tex_coord, split)
    if key in made:
        return made[key]
    base = copy.deepcopy(src.doc["materials"][source]) if source is not None else {"name": "stainbake"}
    pbr = base.setdefault("pbrMetallicRoughness", {})
    alpha = float((pbr.get("baseColorFactor") or [1, 1, 1, 1])[3])
    tile = sets[k].tile
    for slot, name in (("baseColorTexture", "albedo"), ("metallicRoughnessTexture", "metallic_roughness")):
        info = {"index": textures[k][name]}
        if tex_coord:
            info["texCoord"] = tex_coord
        if tile:    # tile 1001 + u + 10 v holds UVs [u, u + 1] x [v, v + 1]; glTF's v points down
            u, v = (tile - 1001) % 10, (tile - 1001) // 10
            info["extensions"] = {"KHR_texture_transform": {"offset": [-float(u), float(v)]}}
        pbr[slot] = info
    pbr["baseColorFactor"] = [1.0, 1.0, 1.0, 1.0 if sets[k].alpha else alpha]
    pbr["metallicFactor"] = 1.0
    pbr["roughnessFactor"] = 1.0
    if tile and split and base.get("name"):
        base["name"] = f"{base['name']}.{tile}"
    doc.setdefault("materials", [])
    if source is not None and source not in used:
        used.add(source)
        doc["materials"][source] = base
        index = source
    else:
        doc["materials"].append(base)
        index = len(doc["materials"]) - 1
    made[key] = index
    return index


def _use_extension(doc: dict, name: str) -> None:
    used = doc.setdefault("extensionsUsed", [])
    if name not in used:
        used.append(name)


def _texture_refs(value, found: set) -> None:
    """Texture indices of every textureInfo (a dict under a key ending in "Texture") in ``value``."""
    if isinstance(value, dict):
        for key, item in value.items():
            if key.endswith("Texture") and isinstance(item, dict) and isinstance(item.get("index"), int):
                found.add(item["index"])
            _texture_refs(item, found)
    elif isinstance(value, list):
        for item in value:
            _texture_refs(item, found)


def _remap_key(value, key: str, mapping: dict) -> None:
    """Replace every integer under ``key`` in ``value`` by ``mapping[it]``."""
    if isinstance(value, dict):
        for k, item in value.items():
            if k == key and isinstance(item, int):
                value[k] = mapping[item]
            else:
                _remap_key(item, key, mapping)
    elif isinstance(value, list):
        for item in value:
            _remap_key(item, key, mapping)


def _prune(doc: dict) -> list[int]:
    """Drop textures, images, samplers and accessors nothing references any more (the replaced
    base colour image, the rebuilt primitives' old vertex data); returns the buffer views still
    referenced, in order (indices in ``doc`` are already renumbered for them)."""
    used_tex: set = set()
    for where in ("materials", "extensions", "meshes", "nodes"):
        _texture_refs(doc.get(where, []), used_tex)
    keep_tex = [i for i in range(len(doc.get("textures", []))) if i in used_tex]
    doc["textures"] = [doc["textures"][i] for i in keep_tex]
    tex_map = {old: new for new, old in enumerate(keep_tex)}
    for where in ("materials", "extensions", "meshes", "nodes"):
        if where in doc:
            _remap_textures(doc[where], tex_map)
    used_img = set()
    for texture in doc["textures"]:
        for ref in [texture.get("source")] + [e.get("source") for e in (texture.get("extensions") or {}).values()
                                               if isinstance(e, dict)]:
            if isinstance(ref, int):
                used_img.add(ref)
    keep_img = [i for i in range(len(doc.get("images", []))) if i in used_img]
    img_map = {old: new for new, old in enumerate(keep_img)}
    doc["images"] = [doc["images"][i] for i in keep_img]
    _remap_key(doc["textures"], "source", img_map)
    used_samplers = sorted({t["sampler"] for t in doc["textures"] if isinstance(t.get("sampler"), int)})
    sampler_map = {old: new for new, old in enumerate(used_samplers)}
    doc["samplers"] = [doc["samplers"][i] for i in used_samplers]
    _remap_key(doc["textures"], "sampler", sampler_map)
    for key in ("textures", "images", "samplers"):
        if key in doc and not doc[key]:
            del doc[key]
    if all(any(e.startswith(s) for s in _PRUNE_SAFE) for e in doc.get("extensionsUsed", [])):
        _prune_accessors(doc)
    used_views = set()
    _collect_key({k: v for k, v in doc.items() if k != "bufferViews"}, "bufferView", used_views)
    keep = [i for i in range(len(doc["bufferViews"])) if i in used_views]
    view_map = {old: new for new, old in enumerate(keep)}
    for key, value in doc.items():
        if key != "bufferViews":
            _remap_key(value, "bufferView", view_map)
    return keep


def _remap_textures(value, mapping: dict) -> None:
    if isinstance(value, dict):
        for key, item in value.items():
            if key.endswith("Texture") and isinstance(item, dict) and isinstance(item.get("index"), int):
                item["index"] = mapping[item["index"]]
            _remap_textures(item, mapping)
    elif isinstance(value, list):
        for item in value:
            _remap_textures(item, mapping)


def _collect_key(value, key: str, found: set) -> None:
    if isinstance(value, dict):
        for k, item in value.items():
            if k == key and isinstance(item, int):
                found.add(item)
            else:
                _collect_key(item, key, found)
    elif isinstance(value, list):
        for item in value:
            _collect_key(item, key, found)


def _prune_accessors(doc: dict) -> None:
    """Drop accessors no primitive, morph target, animation or skin references."""
    used = set()
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            used.update(v for v in prim.get("attributes", {}).values())
            if "indices" in prim:
                used.add(prim["indices"])
            for target in prim.get("targets", []):
                used.update(target.values())
    for animation in doc.get("animations", []):
        for sampler in animation.get("samplers", []):
            used.update((sampler["input"], sampler["output"]))
    for skin in doc.get("skins", []):
        if "inverseBindMatrices" in skin:
            used.add(skin["inverseBindMatrices"])
    keep = [i for i in range(len(doc.get("accessors", []))) if i in used]
    mapping = {old: new for new, old in enumerate(keep)}
    doc["accessors"] = [doc["accessors"][i] for i in keep]
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            prim["attributes"] = {k: mapping[v] for k, v in prim["attributes"].items()}
            if "indices" in prim:
                prim["indices"] = mapping[prim["indices"]]
            prim["targets"] = [{k: mapping[v] for k, v in t.items()} for t in prim.get("targets", [])] or None
            if prim["targets"] is None:
                del prim["targets"]
    for animation in doc.get("animations", []):
        for sampler in animation.get("samplers", []):
            sampler["input"], sampler["output"] = mapping[sampler["input"]], mapping[sampler["output"]]
    for skin in doc.get("skins", []):
        if "inverseBindMatrices" in skin:
            skin["inverseBindMatrices"] = mapping[skin["inverseBindMatrices"]]


def _glb(doc: dict, data: bytes, keep: list[int]) -> bytes:
    """A GLB container of ``doc`` whose buffer 0 holds the buffer views ``keep`` (indices into
    ``doc["bufferViews"]``, byte offsets into ``data``), repacked in that order."""
    chunk = bytearray()
    views = []
    for i in keep:
        view = doc["bufferViews"][i]
        start = view["byteOffset"]
        blob = data[start:start + view["byteLength"]]
        chunk += bytes(-len(chunk) % 4)
        views.append({**view, "buffer": 0, "byteOffset": len(chunk)})
        chunk += blob
    chunk += bytes(-len(chunk) % 4)
    doc["bufferViews"] = views
    if not views:
        del doc["bufferViews"]
    doc["buffers"] = [{"byteLength": len(chunk)}] if chunk else []
    if not doc["buffers"]:
        del doc["buffers"]
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    body = len(text).to_bytes(4, "little") + b"JSON" + text
    if chunk:
        body += len(chunk).to_bytes(4, "little") + b"BIN\0" + bytes(chunk)
    return b"glTF" + (2).to_bytes(4, "little") + (12 + len(body)).to_bytes(4, "little") + body
