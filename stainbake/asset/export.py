"""Write the baked model as a binary glTF (GLB): a glTF source as it came with its stained
materials rewritten (:mod:`stainbake.asset.gltf`), other formats as one node per object with the
file's names and transforms, in the model's own coordinates (not the simulation frame).

Maps are encoded to PNG once (:func:`encode_pngs`, in parallel threads: Pillow's encoder releases
the GIL) and the same bytes go into the GLB and the ``.png`` files.
"""

from __future__ import annotations

import dataclasses
import io
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from stainbake.errors import BakeError
from stainbake.mesh import Model, Part

#: The maps the GLB embeds, per texture set.
GLB_MAPS = ("albedo", "metallic_roughness")

#: Pillow PNG options (both lossless).  The albedo can carry the model's own photographic
#: texture, which zlib's run-length strategy packs badly (+40 %): level 4, ~8 % larger than the
#: default level 6 and about twice as fast.  The data maps are 16-bit grey: run-length packed
#: them as small as level 6 while they were 8-bit, but their low bytes are no runs (building
#: sample, smooth fields at 1024 px, 2026-12-18: dirt 282 KiB run-length, 217 level 4, 212 level
#: 6; roughness 215 / 136 / 124), so they take level 4 too (30-50 ms a 1024 px map).
PNG_COLOUR = {"compress_level": 4}
PNG_DATA = {"compress_level": 4}


def encode_png(image, name: str) -> bytes:
    """PNG bytes of the PIL ``image`` of map ``name`` (lossless; an RGB(A) image 8-bit, an I;16
    data map a 16-bit greyscale PNG)."""
    buf = io.BytesIO()
    image.save(buf, format="PNG", **(PNG_COLOUR if name == "albedo" else PNG_DATA))
    return buf.getvalue()


def encode_pngs(sets, names=GLB_MAPS) -> dict[tuple[int, str], bytes]:
    """``{(texture set, map name): PNG bytes}`` of the ``names`` each texture set has
    (:class:`stainbake.asset.materials.OutputSet`, or anything with ``images``), each encoded
    once, in parallel threads."""
    sets = getattr(sets, "images", sets)
    jobs = [(k, name) for k, s in enumerate(sets) for name in dict.fromkeys(names)
            if name in getattr(s, "images", s)]

    def encode(job):
        image = getattr(sets[job[0]], "images", sets[job[0]])[job[1]]
        return encode_png(_rgb(image) if job[1] in GLB_MAPS else image, job[1])

    if not jobs:
        return {}
    with ThreadPoolExecutor(min(len(jobs), os.cpu_count() or 1)) as pool:
        return dict(zip(jobs, pool.map(encode, jobs)))


def build_glb(model: Model, sets: list, part_set: list[int],
              pngs: dict[tuple[int, str], bytes] | None = None) -> bytes:
    """GLB bytes of ``model`` textured with the output texture sets ``sets``
    (:func:`stainbake.asset.materials.output_sets`); part i uses ``sets[part_set[i]]``.

    A glTF source is written back as it was (:func:`stainbake.asset.gltf.write_glb`): nodes,
    names, transforms, instancing, animations and every material setting kept, the stained
    primitives' base colour and metallic-roughness pointing at the baked maps.  Other formats
    become one node per object (its name and transform), one primitive per part with positions,
    normals, the file's UVs as TEXCOORD_0 (the bake layout as TEXCOORD_1 where it is new) and a
    double-sided material named as in the file.  pngs: the maps' PNG bytes from :func:`encode_pngs`.
    """
    from stainbake.asset.gltf import TextureSet, write_glb

    if len(part_set) != len(model.parts):
        raise BakeError(f"baked maps cover {len(part_set)} parts but the model has {len(model.parts)}; "
                        "clear the cache and rerun the resample stage")
    for part in model.parts:
        if part.uv is None:
            raise BakeError(f"part {part.name!r} has no UVs; run the unwrap stage before export")
    pngs = encode_pngs(sets) if pngs is None else pngs
    textures = [TextureSet(images={name: pngs[(k, name)] for name in GLB_MAPS}, tile=s.tile, name=s.name,
                           alpha=s.images["albedo"].mode == "RGBA") for k, s in enumerate(sets)]
    source, parts = (model.gltf, model.parts) if model.gltf is not None else _synthesise(model)
    try:
        return write_glb(source, parts, part_set, textures)
    except (KeyError, IndexError, ValueError, TypeError) as exc:
        raise BakeError(f"writing the glTF failed ({type(exc).__name__}: {exc}); report this with the input model") from None


def _obj_map_slots(doc: dict, out, maps: dict) -> dict:
    """glTF material entries (normalTexture, emissiveTexture) for an OBJ part's extra maps,
    their images embedded as PNG; they read TEXCOORD_0, the file's UVs."""
    slots = {}
    for slot, image in sorted((k, v) for k, v in maps.items() if not k.startswith("base.")):
        buf = io.BytesIO()
        image.save(buf, format="PNG", **PNG_COLOUR)
        doc.setdefault("images", []).append({"bufferView": out.view(buf.getvalue()), "mimeType": "image/png"})
        doc.setdefault("samplers", [{}])
        doc.setdefault("textures", []).append({"sampler": 0, "source": len(doc["images"]) - 1})
        slots[f"{slot}Texture"] = {"index": len(doc["textures"]) - 1}
        if slot == "emissive":
            slots["emissiveFactor"] = [1.0, 1.0, 1.0]
    return slots


def _synthesise(model: Model):
    """A glTF source for a model read from OBJ, PLY or STL, and its parts pointing into it: one
    node per object (UDIM tiles of one object are primitives of one mesh), one material per
    material name."""
    from stainbake.asset.gltf import GltfSource, _Bin

    doc = {"asset": {"version": "2.0", "generator": "stainbake"}, "scene": 0, "scenes": [{"nodes": []}],
           "nodes": [], "meshes": [], "materials": [], "accessors": [], "bufferViews": []}
    out = _Bin(doc)
    objects: dict[str, int] = {}
    materials: dict[str, int] = {}
    parts = []
    for part in model.parts:
        name = part.name[:-len(f".{part.udim}")] if part.udim and part.name.endswith(f".{part.udim}") else part.name
        if name not in objects:
            objects[name] = len(doc["nodes"])
            doc["nodes"].append({"name": name, "mesh": len(doc["meshes"]),
                                 "matrix": [float(v) for v in np.asarray(part.transform, dtype=np.float64).T.reshape(-1)]})
            doc["scenes"][0]["nodes"].append(objects[name])
            doc["meshes"].append({"name": name, "primitives": []})
        node = objects[name]
        label = part.material_name or "stainbake"
        if label not in materials:
            materials[label] = len(doc["materials"])
            alpha = {} if part.alpha_mode == "OPAQUE" else {"alphaMode": part.alpha_mode}
            # OBJ, PLY and STL say nothing of sides and DCC tools draw both (Blender imports them
            # without backface culling and exports such a material doubleSided): an open sheet
            # or a cut-out card must not vanish from behind in a glTF viewer
            doc["materials"].append({"name": label, "doubleSided": True, **alpha,
                                     **_obj_map_slots(doc, out, part.maps)})
        file_uv = part.base_uv if part.base_uv is not None else part.uv
        attributes = {"POSITION": out.accessor(np.asarray(part.vertices, dtype=np.float32)),
                      "NORMAL": out.accessor(_normals(part).astype(np.float32)),
                      "TEXCOORD_0": out.accessor(np.c_[file_uv[:, 0], 1.0 - file_uv[:, 1]].astype(np.float32))}
        faces = np.asarray(part.faces, dtype=np.int64).reshape(-1)
        indices = out.accessor(faces.astype(np.uint16 if len(part.vertices) < 65535 else np.uint32), kind="indices")
        mesh = doc["meshes"][doc["nodes"][node]["mesh"]]
        mesh["primitives"].append({"attributes": attributes, "indices": indices, "material": materials[label]})
        parts.append(dataclasses.replace(part, source=(node, doc["nodes"][node]["mesh"], len(mesh["primitives"]) - 1),
                                         source_index=np.arange(len(part.vertices), dtype=np.int64)))
    doc["buffers"] = [{"byteLength": len(out.data)}]
    return GltfSource(doc=doc, buffers=[bytes(out.data)]), parts


def _rgb(image):
    return image if image.mode in ("RGB", "RGBA") else image.convert("RGB")


def _normals(part: Part) -> np.ndarray:
    """Unit vertex normals: the part's own, else area-weighted smooth normals of its faces."""
    if part.normals is not None and len(part.normals) == len(part.vertices):
        return np.asarray(part.normals, dtype=np.float64)
    corners = part.vertices[part.faces]
    face_n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = np.zeros((len(part.vertices), 3))
    np.add.at(normals, part.faces.reshape(-1), np.repeat(face_n, 3, axis=0))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    fallback = np.tile([0.0, 0.0, 1.0], (len(normals), 1))   # unreferenced or degenerate vertices
    return np.where(length > 1e-30, normals / np.maximum(length, 1e-30), fallback)
