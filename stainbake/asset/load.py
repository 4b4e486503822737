"""Read a model file (OBJ+MTL, PLY, STL, glTF, GLB) into a validated :class:`~stainbake.mesh.Model`.

Every part (mesh instance of the file's scene) keeps its local vertices, its node's world
transform, its UVs and its base colour (texture + factor).  ``Model.to_sim`` maps model world
coordinates into the simulation frame (:mod:`stainbake.grid`: z up, centred, largest extent
``object_size`` m).  Bad files raise a one-line :class:`~stainbake.errors.InputError`; anything
the user may want to know but that does not stop the bake goes to ``Model.warnings``.
"""

from __future__ import annotations

import logging
import re
import warnings as pywarnings
from pathlib import Path

import numpy as np

from stainbake.asset.color import srgb_to_linear
from stainbake.errors import InputError
from stainbake.mesh import Model, Part

#: File extensions load_model reads (lower case, with the dot).
SUPPORTED = (".obj", ".ply", ".stl", ".gltf", ".glb")

#: Model extents (model units) outside this range are normalised but reported.
EXTENT_WARN = (1e-6, 1e6)

UV_MODES = ("keep", "auto")

#: Base colour (linear RGBA) of parts whose file gives no material: a light neutral grey.
DEFAULT_BASE_COLOR = (0.8, 0.8, 0.8, 1.0)

#: trimesh's stand-in texture for "UVs but no material" (a 2x2 image of this RGBA).
_TRIMESH_PLACEHOLDER = (100, 100, 100, 255)


def load_model(path, *, up: str = "y", object_size: float = 1.0, base_texture=None,
               uv_mode: str = "keep", allow_outside_refs: bool = False) -> Model:
    """Load ``path`` and normalise it into the simulation frame.

    up: the model's up axis, "y" (glTF/OBJ convention) or "z"; it becomes +z in the sim frame.
    object_size: largest extent of the model in the sim frame, m.
    base_texture: optional PNG/JPG path, the base colour of an OBJ/PLY with UVs but no material.
    uv_mode: "keep" keeps the file's UVs; "auto" drops them so :func:`unwrap_model` re-unwraps
    every part (the base texture is then looked up through ``Part.base_uv``).
    allow_outside_refs: honour references to files outside the model's folder (asset/refs.py).
    Returns a :class:`Model` whose ``warnings`` lists non-fatal findings.
    """
    path = Path(path)
    if up not in ("y", "z"):
        raise InputError(f"up axis {up!r} is not supported; use 'y' or 'z'")
    if uv_mode not in UV_MODES:
        raise InputError(f"uv_mode {uv_mode!r} is not supported; use one of {', '.join(UV_MODES)}")
    if not (object_size > 0 and np.isfinite(object_size)):
        raise InputError(f"object_size must be a positive number of metres, got {object_size!r}")
    if not path.exists():
        raise InputError(f"model file not found: {path}; check the path")
    if path.is_dir():
        raise InputError(f"{path} is a folder, not a model file; give the path of a model file")
    ext = path.suffix.lower()
    if ext not in SUPPORTED:
        raise InputError(f"unsupported model format {ext or '(no extension)'!r} for {path.name}; "
                         f"use one of {', '.join(SUPPORTED)}")
    if path.stat().st_size == 0:
        raise InputError(f"model file {path.name} is empty (0 bytes); export the model again")

    notes: list[str] = []
    _check_referenced_textures(path, notes, allow_outside_refs)
    scene = _read_scene(path, allow_outside_refs)
    gltf = None
    try:
        if ext in (".gltf", ".glb"):
            from stainbake.asset.gltf import read_source

            gltf = read_source(path, allow_outside_refs)
            parts = _parts_from_gltf(gltf, path, notes)
        else:
            parts = _parts_from_scene(scene, path, notes, allow_outside_refs)
    except InputError:
        raise
    except Exception as exc:  # a scene trimesh read but whose contents make no sense
        raise InputError(f"cannot use the contents of {path.name} ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0][:120] if str(exc) else ''}); the file is corrupt, export it again") from None
    texture = _read_texture(base_texture) if base_texture is not None else None
    if texture is not None:
        _apply_base_texture(parts, texture, Path(base_texture).name, notes)
    if uv_mode == "auto":
        for part in parts:
            if part.uv is not None:
                part.base_uv = part.uv
                part.uv = None
    to_sim, scale = _sim_transform(parts, up, object_size, path, notes)
    _check_geometry(parts, path)
    return Model(parts=parts, to_sim=to_sim, scale=scale, up=up, source=str(path), warnings=notes, gltf=gltf)


# --- reading -------------------------------------------------------------------------------------

def _read_scene(path: Path, allow_outside_refs: bool = False):
    """trimesh Scene of the file, every reader failure turned into an InputError."""
    import trimesh

    from stainbake.asset.refs import trimesh_resolver

    ext = path.suffix.lower()
    if ext == ".obj":
        _check_obj_indices(path)
    elif ext == ".stl":
        _check_stl_size(path)
    logger = logging.getLogger("trimesh")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        with pywarnings.catch_warnings():
            pywarnings.simplefilter("ignore")
            scene = trimesh.load(str(path), force="scene", process=False,
                                 resolver=trimesh_resolver(path, allow_outside_refs))
    except InputError:
        raise
    except Exception as exc:  # trimesh raises many types (ValueError, KeyError, struct.error...)
        reason = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
        raise InputError(f"cannot read {path.name} as {path.suffix.lower()[1:].upper()}: {reason}; "
                         "the file is corrupt or truncated, export it again") from None
    finally:
        logger.setLevel(level)
    if ext == ".ply":
        _check_ply_counts(path, scene)
    return scene


def _check_stl_size(path: Path) -> None:
    """A binary STL's size is fixed by its triangle count: catch truncated files."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(84)
    if len(head) < 84:
        if head.lstrip().lower().startswith(b"solid"):
            return                                  # a (tiny) ASCII STL
        raise InputError(f"{path.name} is too short to be an STL ({size} bytes); the file is truncated, export it again")
    count = int.from_bytes(head[80:84], "little")
    if 84 + 50 * count == size or head.lstrip().lower().startswith(b"solid"):
        return
    raise InputError(f"{path.name}: binary STL declares {count} triangles ({84 + 50 * count} bytes) but has "
                     f"{size} bytes; the file is truncated or corrupt, export it again")


def _check_ply_counts(path: Path, scene) -> None:
    """Fewer vertices/faces than the PLY header declares means the file was cut short."""
    declared = {}
    with open(path, "rb") as f:
        for _ in range(200):
            line = f.readline(4096)
            if not line or line.strip() == b"end_header":
                break
            words = line.split()
            if len(words) == 3 and words[0] == b"element" and words[2].isdigit():
                declared[words[1].decode(errors="replace")] = int(words[2])
    vertices = sum(len(g.vertices) for g in scene.geometry.values() if hasattr(g, "vertices"))
    faces = sum(len(g.faces) for g in scene.geometry.values() if hasattr(g, "faces"))
    if vertices < declared.get("vertex", 0) or faces < declared.get("face", 0):
        raise InputError(f"{path.name}: header declares {declared.get('vertex', 0)} vertices and "
                         f"{declared.get('face', 0)} faces but only {vertices} and {faces} could be read; "
                         "the file is truncated, export it again")


def _check_referenced_textures(path: Path, notes: list[str], allow_outside: bool = False) -> None:
    """Base colour textures must be usable and decode: OBJ map_Kd files, glTF image URIs and
    images embedded in glTF buffers (GLB BIN chunk, data: URIs, .bin files).  The files are found
    by :mod:`stainbake.asset.refs`, as trimesh will load them.

    trimesh drops a missing or undecodable texture silently, which would bake a grey model; a
    missing MTL file only loses flat colours, so it is a warning.
    """
    from stainbake.asset import refs

    found = refs.find_refs(path, allow_outside)
    for ref in found:
        if ref.note and ref.kind != "map":
            notes.append(f"{path.name}: {ref.note}")
        if ref.kind == "mtllib" and ref.problem == "missing":
            notes.append(f"{path.name}: material library {ref.text} not found; using default colours")
        elif ref.kind in ("texture", "image"):
            blob = refs.read_ref(path, ref)          # a one-line error when refused or missing
            try:
                _decode_image(blob)
            except Exception as exc:
                raise InputError(f"{path.name}: texture {Path(ref.text).name} cannot be read "
                                 f"({type(exc).__name__}); re-save it as PNG or JPG") from None
        elif ref.problem and ref.kind != "map":      # an MTL or buffer outside, a buffer missing
            refs.read_ref(path, ref)
    if path.suffix.lower() not in (".gltf", ".glb"):
        return
    try:
        data = path.read_bytes()
        doc = refs.gltf_json(data, path.suffix.lower())
    except (OSError, ValueError, RecursionError):
        return                                 # a damaged file is reported by the reader
    binary = b""
    if path.suffix.lower() == ".glb":
        rest = data[20 + int.from_bytes(data[12:16], "little"):]
        if len(rest) >= 8 and rest[4:8] == b"BIN\0":
            binary = rest[8:8 + int.from_bytes(rest[0:4], "little")]
    images = doc.get("images", [])
    for i, image in enumerate(images if isinstance(images, list) else []):
        if not isinstance(image, dict) or image.get("uri") or "bufferView" not in image:
            continue
        try:
            blob = _buffer_view_bytes(doc, image["bufferView"], binary, path, allow_outside)
        except InputError:
            raise
        except (KeyError, TypeError, IndexError, ValueError):
            raise InputError(f"{path.name}: embedded texture {i} points at a missing buffer view; "
                             "re-export the model") from None
        try:
            _decode_image(blob)
        except Exception as exc:
            raise InputError(f"{path.name}: embedded texture {i} cannot be decoded ({type(exc).__name__}); "
                             "re-export the model") from None


def _decode_image(blob: bytes) -> None:
    import io

    from PIL import Image

    with Image.open(io.BytesIO(blob)) as im:
        im.load()


def _buffer_view_bytes(doc: dict, view_index: int, binary: bytes, model: Path,
                       allow_outside: bool = False) -> bytes:
    """The bytes of a glTF bufferView (GLB BIN chunk, data: URI or .bin file)."""
    from stainbake.asset import refs

    view = doc["bufferViews"][view_index]
    buffer = doc["buffers"][view["buffer"]]
    uri = buffer.get("uri")
    if uri is None:
        data = binary
    else:
        data = refs.read_ref(model, refs.locate(model, uri, "buffer", allow_outside=allow_outside))
    start = int(view.get("byteOffset", 0))
    return data[start:start + int(view["byteLength"])]


def _check_obj_indices(path: Path) -> None:
    """Reject OBJ faces whose vertex indices point past the vertex list (trimesh may not)."""
    count, worst = 0, 0
    try:
        with open(path, "rb") as f:
            for raw in f:
                line = raw.strip()
                if line.startswith(b"v "):
                    count += 1
                elif line.startswith(b"f "):
                    for token in line.split()[1:]:
                        head = token.split(b"/")[0]
                        try:
                            i = int(head)
                        except ValueError:
                            continue
                        idx = i if i > 0 else count + 1 + i   # negative = relative to the end
                        if idx < 1 or idx > count:
                            worst = i
                            raise InputError(
                                f"{path.name}: face index {worst} is out of range (only {count} "
                                "vertices defined before it); the file is corrupt, export it again")
    except OSError as exc:
        raise InputError(f"cannot read {path.name}: {exc.strerror}; check the file permissions") from None


def _parts_from_scene(scene, path: Path, notes: list[str], allow_outside: bool = False) -> list[Part]:
    """One Part per mesh instance of the scene graph, validated."""
    import trimesh

    parts: list[Part] = []
    skipped_points = 0
    names_seen: dict[str, int] = {}
    images: dict = {}
    objects = _obj_objects(path) if path.suffix.lower() == ".obj" else {}
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh):
            skipped_points += 1
            continue
        # Mesh names are what the artist named (trimesh invents node names for unnamed nodes);
        # trimesh splits an OBJ by material, so a material used by one object takes its name.
        material = getattr(getattr(geom.visual, "material", None), "name", None)
        name = objects.get(material) or str(geom_name)
        if name in names_seen:
            names_seen[name] += 1
            name = f"{name}.{names_seen[name]}"
        else:
            names_seen[name] = 0
        part = _part_from_mesh(geom, name, np.asarray(transform, dtype=np.float64), path, notes, images,
                               allow_outside)
        if part is not None:
            parts.append(part)
    if not parts:
        if skipped_points:
            raise InputError(f"{path.name} holds only points or lines (a point cloud?), no triangles; "
                             "give a triangle mesh (reconstruct a surface first)")
        raise InputError(f"{path.name} contains no triangles (empty or unreadable mesh); "
                         "export the model again with its faces")
    if skipped_points:
        notes.append(f"{path.name}: ignored {skipped_points} point/line geometries (no triangles)")
    return parts


def _parts_from_gltf(src, path: Path, notes: list[str]) -> list[Part]:
    """One Part per triangle primitive of every mesh instance of the glTF's default scene, read
    from the file's own accessors so each part knows its (node, mesh, primitive) and every
    vertex its source vertex (export rewrites the file in place: :mod:`stainbake.asset.gltf`)."""
    from stainbake.asset.gltf import accessor, instances, triangles

    doc = src.doc
    parts: list[Part] = []
    names_seen: dict[str, int] = {}
    images: dict = {}
    skipped = 0
    for node_index, mesh_index, world in instances(doc):
        node, mesh = doc["nodes"][node_index], doc["meshes"][mesh_index]
        for p, prim in enumerate(mesh.get("primitives", [])):
            attributes = prim.get("attributes", {})
            if "POSITION" not in attributes:
                skipped += 1
                continue
            vertices = accessor(src, attributes["POSITION"])
            faces = triangles(src, prim, len(vertices))
            if faces is None:
                skipped += 1
                continue
            name = str(node.get("name") or mesh.get("name") or f"node{node_index}") + (f"_{p}" if p else "")
            if name in names_seen:
                names_seen[name] += 1
                name = f"{name}.{names_seen[name]}"
            else:
                names_seen[name] = 0
            _check_part(path, name, vertices, faces, world)
            if faces.size == 0:
                notes.append(f"{path.name}: part {name!r} has no faces and was ignored")
                continue
            material = doc["materials"][prim["material"]] if "material" in prim else {}
            pbr = material.get("pbrMetallicRoughness", {})
            uv = base_uv = None
            if "TEXCOORD_0" in attributes:
                raw = accessor(src, attributes["TEXCOORD_0"])
                if np.all(np.isfinite(raw)):
                    uv = np.c_[raw[:, 0], 1.0 - raw[:, 1]].astype(np.float32)
                    base_uv = _gltf_base_uv(src, attributes, pbr.get("baseColorTexture"), raw, path, name, notes)
                else:
                    notes.append(f"{path.name}: part {name!r} has NaN UVs; they were dropped and will be re-unwrapped")
            normals = None
            if "NORMAL" in attributes:
                normals = repair_normals(accessor(src, attributes["NORMAL"]), vertices, faces, name, path, notes)
            colors = None
            if "COLOR_0" in attributes:
                raw = accessor(src, attributes["COLOR_0"])
                colors = np.c_[raw, np.ones(len(raw))][:, :4].astype(np.float32) if raw.shape[1] == 3 else raw.astype(np.float32)
            factor = tuple(float(v) for v in pbr.get("baseColorFactor", (1.0, 1.0, 1.0, 1.0)))
            base = _gltf_image(src, pbr.get("baseColorTexture"), images, "RGBA", path, name)
            if base is not None and np.ptp(np.asarray(base).reshape(-1, 4), axis=0).max() == 0:
                c = np.asarray(base).reshape(-1, 4)[0] / 255.0          # a flat swatch is a factor
                factor = tuple(float(v) for v in np.asarray(factor) * np.r_[srgb_to_linear(c[:3]), c[3]])
                base = None
            parts.append(Part(
                name=name, vertices=vertices, faces=faces, transform=world, uv=uv, base_color=base,
                base_color_factor=factor, material_name=str(material.get("name", "") or ""),
                normals=normals, base_uv=base_uv if uv is not None else None, colors=colors,
                roughness_factor=float(pbr.get("roughnessFactor", 1.0)),
                metallic_factor=float(pbr.get("metallicFactor", 1.0)),
                roughness_texture=_gltf_image(src, pbr.get("metallicRoughnessTexture"), images, "RGB", path, name),
                source=(node_index, mesh_index, p), source_index=np.arange(len(vertices), dtype=np.int64)))
    if not parts:
        if skipped:
            raise InputError(f"{path.name} holds only points or lines (a point cloud?), no triangles; "
                             "give a triangle mesh (reconstruct a surface first)")
        raise InputError(f"{path.name} contains no triangles (empty or unreadable mesh); "
                         "export the model again with its faces")
    if skipped:
        notes.append(f"{path.name}: ignored {skipped} point/line geometries (no triangles)")
    return parts


def _gltf_image(src, info: dict | None, images: dict, mode: str, path: Path, name: str):
    """The PIL image (converted to ``mode``) a glTF textureInfo points at, or None."""
    import io

    from PIL import Image

    if not info or "index" not in info:
        return None
    texture = src.doc["textures"][info["index"]]
    if "source" not in texture:
        return None
    key = (texture["source"], mode)
    if key not in images:
        try:
            with Image.open(io.BytesIO(src.image_bytes(texture["source"]))) as im:
                images[key] = im.convert(mode)
                images[key].load()
        except Exception as exc:
            raise InputError(f"{path.name}: the texture of part {name!r} cannot be decoded ({type(exc).__name__}); "
                             "re-save it as PNG or JPG") from None
    return images[key]


def _check_part(path: Path, name: str, vertices: np.ndarray, faces: np.ndarray, transform: np.ndarray) -> None:
    """One-line InputErrors for malformed, out-of-range or non-finite part data."""
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"{path.name}: part {name!r} has malformed vertex or face data (vertices {vertices.shape}, "
                         f"faces {faces.shape}); the file is corrupt, export it again")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError(f"{path.name}: part {name!r} has face indices out of range "
                         f"(max {int(faces.max())}, {len(vertices)} vertices); the file is corrupt, export it again")
    if not np.all(np.isfinite(vertices)):
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise InputError(f"{path.name}: part {name!r} has {bad} vertices with NaN or infinite "
                         "coordinates; fix or remove them in your modelling tool")
    if not np.all(np.isfinite(transform)):
        raise InputError(f"{path.name}: node {name!r} has a NaN or infinite transform; fix the node in your modelling tool")


def _gltf_base_uv(src, attributes: dict, info: dict | None, raw_uv: np.ndarray, path: Path, name: str,
                  notes: list[str]) -> np.ndarray | None:
    """(N, 2) float32 UVs (v up) that look the base colour texture up when they are not the
    primitive's TEXCOORD_0 (``raw_uv``, glTF convention): the set the textureInfo names
    (``texCoord``) through its KHR_texture_transform, or None when that is TEXCOORD_0 itself."""
    from stainbake.asset.gltf import accessor, texture_transform

    if not info:
        return None
    n = int(info.get("texCoord", 0) or 0)
    lookup = raw_uv
    if n:
        key = f"TEXCOORD_{n}"
        other = accessor(src, attributes[key]) if key in attributes else None
        if other is None or len(other) != len(raw_uv) or not np.all(np.isfinite(other)):
            notes.append(f"{path.name}: part {name!r}: its base colour reads {key}, which is "
                         f"{'missing' if other is None else 'unusable'}; looked up through TEXCOORD_0")
        else:
            lookup = other
    moved = texture_transform(info, lookup[:, :2])
    if np.allclose(moved, raw_uv[:, :2]):        # TEXCOORD_0 itself (an identity transform is none)
        return None
    return np.c_[moved[:, 0], 1.0 - moved[:, 1]].astype(np.float32)


def _obj_objects(path: Path) -> dict[str, str]:
    """{material: the one OBJ object (``o``, else ``g``) using it} for materials used by exactly
    one object."""
    users: dict[str, set] = {}
    current, material = "", None
    try:
        with open(path, "rb") as f:
            for raw in f:
                words = raw.split(None, 1)
                if not words:
                    continue
                head = words[0]
                if head in (b"o", b"g") and len(words) > 1:
                    current = words[1].strip().decode(errors="replace")
                elif head == b"usemtl" and len(words) > 1:
                    material = words[1].strip().decode(errors="replace")
                elif head == b"f" and current and material is not None:
                    users.setdefault(material, set()).add(current)
    except OSError:
        return {}
    return {m: next(iter(names)) for m, names in users.items() if len(names) == 1}


def _part_from_mesh(mesh, name: str, transform: np.ndarray, path: Path, notes: list[str],
                    images: dict, allow_outside: bool = False) -> Part | None:
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    if faces.size == 0 or len(vertices) == 0:
        notes.append(f"{path.name}: part {name!r} has no faces and was ignored")
        return None
    faces = faces.astype(np.int64)
    _check_part(path, name, vertices, faces, transform)

    uv = None
    visual = mesh.visual
    raw_uv = getattr(visual, "uv", None) if getattr(visual, "kind", None) == "texture" else None
    if raw_uv is not None and len(raw_uv) == len(vertices):
        raw_uv = np.asarray(raw_uv, dtype=np.float64)
        if np.all(np.isfinite(raw_uv)):
            uv = raw_uv.astype(np.float32)
        else:
            notes.append(f"{path.name}: part {name!r} has NaN UVs; they were dropped and will be re-unwrapped")

    normals = _file_normals(mesh, faces, vertices, name, path, notes)
    base_color, factor, material_name = _material(mesh, path, name, notes, images)
    colors = None
    if getattr(visual, "kind", None) == "vertex":
        raw = np.asarray(visual.vertex_colors, dtype=np.float32)
        if raw.shape == (len(vertices), 4):
            colors = raw / 255.0

    if uv is None and normals is None:
        # unshared (e.g. STL) vertices are welded; a file with normals keeps its vertices (and
        # their normals: hard edges stay hard), unwrap welds them for xatlas itself
        welded, faces_welded, merged = weld_positions(vertices, faces)
        if merged:
            if colors is not None:   # each welded vertex takes the mean colour of its copies
                colors = _mean_per_target(colors, faces, faces_welded, len(welded))
        vertices, faces = welded, faces_welded
    maps, alpha_mode = {}, "OPAQUE"
    if path.suffix.lower() == ".obj":
        tiles = {}
        if uv is not None:
            maps = _obj_maps(mesh, path, name, notes, images, allow_outside)
            tiles = _udim_textures(path, material_name, images, allow_outside)
        if tiles:         # the tile set replaces the one tile trimesh read (or its folded colour)
            maps.update(tiles)
            base_color, factor = tiles[min(tiles)], (1.0, 1.0, 1.0, 1.0)
        # a tile set takes d, Pr and Pm but not their maps (which would need tile sets of their own)
        textured = uv is not None and not tiles
        base_color, factor, alpha_mode = _obj_alpha(mesh, path, name, base_color, factor, notes, images,
                                                    allow_outside, textured=textured)
        pbr = _obj_pbr(mesh, path, name, notes, images, allow_outside, textured=textured)
    else:
        pbr = (None, None, None)
    return Part(name=name, vertices=vertices, faces=faces, transform=transform, uv=uv,
                base_color=base_color, base_color_factor=factor, material_name=material_name,
                normals=normals, colors=colors, maps=maps, alpha_mode=alpha_mode,
                roughness_factor=pbr[0], metallic_factor=pbr[1], roughness_texture=pbr[2])


#: A UDIM tile set's file name: ``wall.1001.png``, ``wall_1001.png`` or ``wall.<UDIM>.png``.
_UDIM_NAME = re.compile(r"(\.|_)(1001|<UDIM>)\.")


def udim_tile_refs(model: Path, texture, allow_outside: bool = False) -> dict:
    """{tile: usable Ref} of the tile set a map_Kd :class:`~stainbake.asset.refs.Ref` names
    (``wall.1001.png`` with ``wall.1002.png`` ... beside it, found through asset/refs.py),
    or {} when it names no tile set."""
    from stainbake.asset import refs

    if texture is None or texture.problem or texture.path is None or not _UDIM_NAME.search(texture.path.name):
        return {}
    out = {}
    for tile in range(1001, 1100):
        name = _UDIM_NAME.sub(rf"\g<1>{tile}.", texture.path.name, count=1)
        ref = refs.locate(model, name, "texture", base=texture.path.parent, allow_outside=allow_outside)
        if not ref.problem and not ref.note:
            out[tile] = ref
    return out if len(out) >= 2 else {}


def _map_kd_ref(path: Path, material: str, allow_outside: bool):
    """The Ref of ``material``'s map_Kd in the OBJ's MTL libraries, or None."""
    from stainbake.asset import refs

    found = None
    for library in re.findall(rb"^\s*mtllib\s+(.+?)\s*$", path.read_bytes(), re.M):
        mtl = refs.locate(path, library.decode(errors="replace"), "mtllib", allow_outside=allow_outside)
        if mtl.problem:
            continue
        current = None
        for line in mtl.path.read_text(errors="replace").splitlines():
            words = line.split(None, 1)
            if len(words) == 2 and words[0] == "newmtl":
                current = words[1].strip()
            elif len(words) == 2 and words[0].lower() == "map_kd" and current == material:
                name = refs.mtl_map_file(words[1])
                if name:
                    found = refs.locate(path, name, "texture", base=mtl.path.parent, allow_outside=allow_outside)
    return found


def _udim_textures(path: Path, material: str, images: dict, allow_outside: bool = False) -> dict:
    """{"base.<tile>": RGBA PIL image} when the material's map_Kd names a UDIM tile set, else {}."""
    import io

    from PIL import Image

    from stainbake.asset import refs

    out = {}
    for tile, ref in udim_tile_refs(path, _map_kd_ref(path, material, allow_outside), allow_outside).items():
        key = (ref.path, "RGBA")
        if key not in images:
            try:
                with Image.open(io.BytesIO(refs.read_ref(path, ref))) as im:
                    images[key] = im.convert("RGBA")
                    images[key].load()
            except (OSError, ValueError):
                raise InputError(f"{path.name}: UDIM tile {ref.path.name} cannot be read; "
                                 "re-save it as PNG or JPG") from None
        out[f"base.{tile}"] = images[key]
    return out


#: MTL statements of the maps an OBJ material may carry besides map_Kd, and the glTF slot each
#: becomes (map_Bump/bump/norm as a tangent-space normal map, as Blender reads it).
OBJ_MAPS = {"norm": "normal", "map_bump": "normal", "bump": "normal", "map_ke": "emissive"}


def _obj_statements(mesh) -> dict:
    """The raw MTL statements of a trimesh OBJ part's material (``material.kwargs``: lower-case
    keywords, values as trimesh split them), or {}."""
    return getattr(getattr(mesh.visual, "material", None), "kwargs", None) or {}


def _obj_map_image(path: Path, name: str, words, what: str, mode: str, notes: list[str], images: dict,
                   allow_outside: bool):
    """The PIL image (``mode``) an MTL map statement names, found through asset/refs.py and
    decoded once per file and mode (``images``), or None with a note (the bake goes on
    without it)."""
    import io

    from PIL import Image

    from stainbake.asset import refs

    text = refs.mtl_map_file(" ".join(words) if isinstance(words, (list, tuple)) else str(words))
    ref = refs.locate(path, text, "map", allow_outside=allow_outside) if text else None
    if ref is None or ref.problem:
        notes.append(f"{path.name}: part {name!r}: its {what} map {Path(text).name} cannot be used "
                     f"({ref.problem if ref else 'no file name'}); baked without it")
        return None
    if (ref.path, mode) not in images:
        try:
            with Image.open(io.BytesIO(refs.read_ref(path, ref))) as im:
                images[(ref.path, mode)] = im.convert(mode)
                images[(ref.path, mode)].load()
        except (OSError, ValueError, InputError) as exc:
            notes.append(f"{path.name}: part {name!r}: its {what} map {ref.path.name} cannot be read "
                         f"({type(exc).__name__}); baked without it")
            images[(ref.path, mode)] = None
    return images[(ref.path, mode)]


def _obj_maps(mesh, path: Path, name: str, notes: list[str], images: dict, allow_outside: bool = False) -> dict:
    """{"normal" | "emissive": PIL RGB image} named by the part's MTL material; one that cannot
    be used is a note, and the bake goes on without it."""
    statements = _obj_statements(mesh)
    out = {}
    for key, slot in OBJ_MAPS.items():
        words = statements.get(key)
        if not words or slot in out:
            continue
        image = _obj_map_image(path, name, words, slot, "RGB", notes, images, allow_outside)
        if image is not None:
            out[slot] = image
    return out


#: Share of a map_d's texels that may be partly transparent (alpha in 0.05-0.95: antialiased
#: edges) for the material to be a cut-out (glTF alphaMode MASK, cutoff 0.5); more, and it is
#: blended (BLEND).  A glTF must say which; an MTL does not.
CUTOUT_PARTIAL_SHARE = 0.1


def _obj_alpha(mesh, path: Path, name: str, base_color, factor: tuple, notes: list[str], images: dict,
               allow_outside: bool = False, textured: bool = True) -> tuple:
    """(base colour image, linear RGBA factor, glTF alphaMode) of an OBJ part with its MTL
    transparency applied: ``d`` (or ``Tr`` = 1 - d) is the factor's alpha; ``map_d`` is the
    texture's alpha (the image's own alpha where it has one that varies, as exporters that name
    the RGBA map_Kd again write it, else its luminance, the MTL default), resized to the base
    colour's image or, without one, on a white image (the factor keeps the colour).  Mode:
    "OPAQUE" when the MTL states neither (a map_Kd's own alpha is then unused, as in Blender),
    "BLEND" for d < 1 or a map_d with soft alpha, "MASK" for a cut-out map_d.  ``textured``:
    the part has UVs (a map_d needs them; without, only d applies)."""
    from PIL import Image

    statements = _obj_statements(mesh)
    d, tr = _mtl_number(statements, "d"), _mtl_number(statements, "tr")
    d = d if d is not None else 1.0 - tr if tr is not None else 1.0
    words = statements.get("map_d") if textured else None
    mask = _obj_map_image(path, name, words, "alpha (map_d)", "RGBA", notes, images, allow_outside) if words else None
    if mask is None:
        if d >= 1.0:
            return base_color, factor, "OPAQUE"
        return base_color, (*factor[:3], factor[3] * d), "BLEND"
    rgba = np.asarray(mask)
    alpha = rgba[..., 3] if np.ptp(rgba[..., 3]) > 0 else np.asarray(mask.convert("L"))
    if base_color is None:
        base = np.full(alpha.shape + (4,), 255, np.uint8)
    else:
        base = np.array(base_color.convert("RGBA"))
        if alpha.shape != base.shape[:2]:
            alpha = np.asarray(Image.fromarray(alpha, "L").resize(base_color.size, Image.BILINEAR))
    base[..., 3] = alpha
    partial = float(np.mean((alpha > 0.05 * 255) & (alpha < 0.95 * 255)))
    mode = "MASK" if d >= 1.0 and partial <= CUTOUT_PARTIAL_SHARE else "BLEND"
    return Image.fromarray(base, "RGBA"), (*factor[:3], factor[3] * d), mode


def _mtl_number(statements: dict, key: str) -> float | None:
    """The number an MTL statement ``key`` gives (its last word), or None when absent or not a
    number in [0, 1]."""
    words = statements.get(key)
    try:
        value = float((words if isinstance(words, (list, tuple)) else [words])[-1]) if words else None
    except (TypeError, ValueError):
        return None
    return value if value is not None and 0.0 <= value <= 1.0 else None


def _obj_pbr(mesh, path: Path, name: str, notes: list[str], images: dict, allow_outside: bool = False,
             textured: bool = True) -> tuple:
    """(roughness factor, metallic factor, metallic-roughness image) of an OBJ part from the MTL's
    PBR statements (``Pr``, ``Pm``, ``map_Pr``, ``map_Pm``, as Blender writes them), in the glTF
    layout :class:`~stainbake.mesh.Part` uses: a map's luminance goes to G (roughness) or B
    (metallic) of one image (the other channel 255; map_Pm resized to map_Pr's size) and its
    factor is 1 (a map replaces the number, as Blender reads it).  (None, None, None) when the
    MTL has none of them (the look's roughness_clean applies)."""
    from PIL import Image

    statements = _obj_statements(mesh)
    rough, metal = _mtl_number(statements, "pr"), _mtl_number(statements, "pm")
    maps = {}
    for key, channel in (("map_pr", 1), ("map_pm", 2)):
        words = statements.get(key) if textured else None
        image = _obj_map_image(path, name, words, key.replace("map_p", "map_P"), "L", notes, images,
                               allow_outside) if words else None
        if image is not None:
            maps[channel] = image
    if rough is None and metal is None and not maps:
        return None, None, None
    texture = None
    if maps:
        size = (maps.get(1) or maps[2]).size
        rgb = np.full((size[1], size[0], 3), 255, np.uint8)
        for channel, image in maps.items():
            rgb[..., channel] = np.asarray(image if image.size == size else image.resize(size, Image.BILINEAR))
        texture = Image.fromarray(rgb, "RGB")
        rough = 1.0 if 1 in maps else rough
        metal = 1.0 if 2 in maps else metal
    return rough, metal, texture


def _mean_per_target(values: np.ndarray, faces_from: np.ndarray, faces_to: np.ndarray, count: int) -> np.ndarray:
    """Per-vertex ``values`` carried from one indexing of the same triangles to another: each
    target vertex gets the mean of the source vertices that map onto it."""
    src, dst = faces_from.reshape(-1), faces_to.reshape(-1)
    total = np.zeros((count, values.shape[1]), dtype=np.float64)
    np.add.at(total, dst, values[src])
    hits = np.bincount(dst, minlength=count).astype(np.float64)
    return (total / np.maximum(hits, 1.0)[:, None]).astype(np.float32)


def _file_normals(mesh, faces: np.ndarray, vertices: np.ndarray, name: str, path: Path,
                  notes: list[str]) -> np.ndarray | None:
    """Vertex normals stored in the file (not computed by trimesh), repaired, or None."""
    cached = getattr(getattr(mesh, "_cache", None), "cache", {})
    normals = cached.get("vertex_normals") if isinstance(cached, dict) else None
    if normals is None:
        return None
    return repair_normals(np.asarray(normals, dtype=np.float64), vertices, faces, name, path, notes)


def repair_normals(normals: np.ndarray, vertices: np.ndarray, faces: np.ndarray, name: str, path: Path,
                   notes: list[str]) -> np.ndarray | None:
    """(N, 3) unit normals: the file's, with the few that are zero-length or not finite replaced
    by the area-weighted normal of their faces (a note says how many).  None when the array
    does not fit the vertices or more than half of it is bad (then normals are recomputed)."""
    if normals.shape != (len(vertices), 3):
        return None
    length = np.linalg.norm(np.nan_to_num(normals, nan=0.0, posinf=0.0, neginf=0.0), axis=1)
    bad = ~np.all(np.isfinite(normals), axis=1) | ~(length >= 1e-6)
    if bad.mean() > 0.5:
        notes.append(f"{path.name}: part {name!r}: most of its normals are zero or invalid; they were recomputed")
        return None
    out = np.where(bad[:, None], 0.0, normals) / np.where(bad, 1.0, length)[:, None]
    if bad.any():
        corners = vertices[faces]
        face_n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        smooth = np.zeros_like(out)
        np.add.at(smooth, faces.reshape(-1), np.repeat(face_n, 3, axis=0))
        norm = np.linalg.norm(smooth, axis=1)
        fix = bad & (norm > 1e-30)
        out[fix] = smooth[fix] / norm[fix, None]
        out[bad & ~fix] = (0.0, 0.0, 1.0)        # a vertex no face uses
        notes.append(f"{path.name}: part {name!r}: repaired {int(bad.sum())} zero-length or invalid "
                     f"normal(s) of {len(out)} from their faces")
    return out


def weld_positions(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Weld vertices at the same position (STL and unindexed files), so unwrap sees connectivity."""
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
    quantum = extent * 1e-9 if extent > 0 else 1.0
    keys = np.round(vertices / quantum).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    if len(first) == len(vertices):
        return vertices, faces, False
    return vertices[first], inverse.reshape(-1)[faces], True


def _material(mesh, path: Path, name: str, notes: list[str], images: dict):
    """(base colour PIL image or None, linear RGBA factor, material name) of a trimesh mesh.

    images: source image id -> (source, converted RGBA image), so parts sharing a texture share
    one decoded image.
    """
    from trimesh.visual.material import PBRMaterial, SimpleMaterial

    visual = mesh.visual
    kind = getattr(visual, "kind", None)
    if kind in ("vertex", "face"):
        colors = np.asarray(visual.face_colors if kind == "face" else visual.vertex_colors, dtype=np.float64)
        mean = np.median(colors, axis=0) / 255.0
        if np.ptp(colors[:, :3], axis=0).max() > 8:
            notes.append(f"{path.name}: part {name!r} has per-{kind} colours; using their median as its base colour")
        return None, (*srgb_to_linear(mean[:3]).tolist(), float(mean[3])), ""
    material = getattr(visual, "material", None)
    if material is None or _is_placeholder(material):
        return None, DEFAULT_BASE_COLOR, ""
    material_name = str(getattr(material, "name", "") or "")
    image, factor = None, np.ones(4)
    if isinstance(material, PBRMaterial):
        image = material.baseColorTexture
        if material.baseColorFactor is not None:
            f = np.asarray(material.baseColorFactor, dtype=np.float64)
            factor = f / 255.0 if f.dtype.kind in "ui" or f.max() > 1.0 else f
    elif isinstance(material, SimpleMaterial):
        image = material.image
        if image is None and material.diffuse is not None:
            d = np.asarray(material.diffuse, dtype=np.float64) / 255.0
            factor = np.r_[srgb_to_linear(d[:3]), d[3] if len(d) > 3 else 1.0]
    if image is not None:
        try:
            if id(image) not in images:
                images[id(image)] = (image, image.convert("RGBA"))
                images[id(image)][1].load()
            image = images[id(image)][1]
        except Exception as exc:
            raise InputError(f"{path.name}: the texture of part {name!r} cannot be decoded ({type(exc).__name__}); "
                             "re-save it as PNG or JPG") from None
        pixels = np.asarray(image)
        if np.ptp(pixels.reshape(-1, 4), axis=0).max() == 0:
            # A single-colour image (trimesh's placeholder for "no texture", or a flat swatch) is
            # just a factor: fold it in so no part carries a dummy texture.
            c = pixels.reshape(-1, 4)[0] / 255.0
            factor = factor * np.r_[srgb_to_linear(c[:3]), c[3]]
            image = None
    return image, tuple(float(v) for v in factor[:4]), material_name


def _is_placeholder(material) -> bool:
    """True for trimesh's default material (a grey 2x2 image it invents when a file has none)."""
    from trimesh.visual.material import SimpleMaterial

    image = getattr(material, "image", None)
    if type(material) is not SimpleMaterial or image is None or image.size != (2, 2):
        return False
    pixels = np.asarray(image.convert("RGBA")).reshape(-1, 4)
    return bool(np.all(pixels == np.asarray(_TRIMESH_PLACEHOLDER)))


def _read_texture(texture_path) -> object:
    """Open a PNG/JPG base colour texture as an RGBA PIL image."""
    from PIL import Image

    texture_path = Path(texture_path)
    if not texture_path.exists():
        raise InputError(f"base texture not found: {texture_path}; check the path")
    try:
        with Image.open(texture_path) as im:
            image = im.convert("RGBA")
            image.load()
    except Exception as exc:
        raise InputError(f"cannot read texture {texture_path.name} ({type(exc).__name__}); "
                         "give a valid PNG or JPG file") from None
    return image


def _apply_base_texture(parts: list[Part], texture, texture_name: str, notes: list[str]) -> None:
    with_uv = [p for p in parts if p.uv is not None]
    if not with_uv:
        raise InputError(f"base texture {texture_name} given but the model has no UVs to map it; "
                         "export the model with UVs or drop the base texture")
    for part in with_uv:
        part.base_color = texture
        part.base_color_factor = (1.0, 1.0, 1.0, 1.0)
    if len(with_uv) < len(parts):
        notes.append(f"base texture {texture_name} applied to {len(with_uv)} of {len(parts)} parts (the others have no UVs)")


# --- the simulation frame --------------------------------------------------------------------------

def up_rotation(up: str) -> np.ndarray:
    """(4, 4) rotation taking the model's ``up`` axis to +z (right-handed, proper rotation)."""
    r = np.eye(4)
    if up == "y":   # rotate +90 degrees about x: y -> z, z -> -y
        r[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    return r


#: Largest coordinate a glTF (float32) file can store, with headroom for the transforms.
FLOAT32_LIMIT = 1e37


def _check_geometry(parts: list[Part], path: Path) -> None:
    """Coordinates that would overflow float32 (the glb would hold infinities) and meshes whose
    every face has zero area (nothing for the rain to land on) are InputErrors."""
    for part in parts:
        with np.errstate(all="ignore"):
            biggest = max(float(np.abs(part.vertices).max()), float(np.abs(part.world_vertices()).max()))
        if not biggest < FLOAT32_LIMIT:
            raise InputError(f"{path.name}: part {part.name!r} has coordinates up to {biggest:.3g}, beyond "
                             "what 32-bit floats (glTF) hold; scale the model down in your modelling tool")
    area = 0.0
    for part in parts:
        v = part.vertices[part.faces]
        area += float(np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum())
    if not area > 0.0:
        raise InputError(f"{path.name}: every face has zero area (degenerate triangles only); "
                         "export the model again with real faces")


def _sim_transform(parts: list[Part], up: str, object_size: float, path: Path,
                   notes: list[str]) -> tuple[np.ndarray, float]:
    rotation = up_rotation(up)
    points = np.concatenate([p.world_vertices() for p in parts])
    if not np.all(np.isfinite(points)):
        raise InputError(f"{path.name}: node transforms send vertices to NaN/infinity; fix the node transforms")
    rotated = points @ rotation[:3, :3].T
    lo, hi = rotated.min(axis=0), rotated.max(axis=0)
    extent = float((hi - lo).max())
    if not extent > 0.0:
        raise InputError(f"{path.name}: all vertices are at one point (zero extent); "
                         "the model is degenerate, export it again")
    if extent < EXTENT_WARN[0] or extent > EXTENT_WARN[1]:
        notes.append(f"{path.name}: largest extent is {extent:.3g} model units (unusual); "
                     f"normalised to {object_size:g} m, check the export units")
    scale = object_size / extent
    centre = 0.5 * (lo + hi)
    translate = np.eye(4)
    translate[:3, 3] = -centre
    to_sim = np.diag([scale, scale, scale, 1.0]) @ translate @ rotation
    _note_open_parts(parts, path, notes)
    return to_sim, scale


def _note_open_parts(parts: list[Part], path: Path, notes: list[str]) -> None:
    import trimesh

    open_parts = []
    for part in parts:
        welded, faces, _ = weld_positions(part.vertices, part.faces)
        if not trimesh.Trimesh(welded, faces, process=False).is_watertight:
            open_parts.append(part.name)
    if open_parts:
        shown = ", ".join(open_parts[:3]) + (" ..." if len(open_parts) > 3 else "")
        notes.append(f"{path.name}: {len(open_parts)} part(s) are open meshes (not watertight: {shown}); "
                     "accepted, stains near holes may be less reliable")
