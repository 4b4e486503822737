"""Write the baked model as a binary glTF (GLB): parts, names and node transforms as loaded, one
PBR material per texture set, in the model's own coordinates (not the simulation frame).

Maps are encoded to PNG once (:func:`encode_pngs`, in parallel threads: Pillow's encoder releases
the GIL) and the same bytes go into the GLB and the ``.png`` files.
"""

from __future__ import annotations

import io
import json
import os
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from stainbake.errors import BakeError
from stainbake.mesh import Model, Part

#: The maps the GLB embeds, per texture set.
GLB_MAPS = ("albedo", "metallic_roughness")

#: Pillow PNG options (both lossless).  The data maps are smooth fields that zlib's run-length
#: strategy packs about as small as the default level 6 (-1 to +11 % on the bunny) in a third of
#: the time; the albedo can carry the model's own photographic texture, which run-length packs
#: badly (+40 %): level 4, ~8 % larger than level 6 and about twice as fast.
PNG_COLOUR = {"compress_level": 4}
PNG_DATA = {"compress_type": zlib.Z_RLE}


def encode_png(image, name: str) -> bytes:
    """PNG bytes of the PIL ``image`` of map ``name`` (RGB or L; lossless)."""
    buf = io.BytesIO()
    image.save(buf, format="PNG", **(PNG_COLOUR if name == "albedo" else PNG_DATA))
    return buf.getvalue()


def encode_pngs(maps, names=GLB_MAPS) -> dict[tuple[int, str], bytes]:
    """``{(texture set, map name): PNG bytes}`` of the ``names`` each texture set of ``maps``
    has, each encoded once, in parallel threads."""
    jobs = [(k, name) for k, images in enumerate(maps.images)
            for name in dict.fromkeys(names) if name in images]

    def encode(job):
        image = maps.images[job[0]][job[1]]
        return encode_png(_rgb(image) if job[1] in GLB_MAPS else image, job[1])

    if not jobs:
        return {}
    with ThreadPoolExecutor(min(len(jobs), os.cpu_count() or 1)) as pool:
        return dict(zip(jobs, pool.map(encode, jobs)))


def build_glb(model: Model, maps, pngs: dict[tuple[int, str], bytes] | None = None) -> bytes:
    """GLB bytes of ``model`` textured with ``maps`` (:class:`stainbake.bake.BakedMaps`).

    Each part becomes a node (its world transform, its name) with one mesh primitive carrying
    positions, vertex normals and the bake UVs; its material is PBR with baseColorTexture = the
    baked albedo, metallicRoughnessTexture = the baked roughness (G channel), metallic 0.
    Parts sharing a texture set (atlas) share one material.  pngs: the maps' PNG bytes from
    :func:`encode_pngs`, when the caller has them already (encoded here otherwise).
    """
    import trimesh
    from PIL import Image
    from trimesh.visual.material import PBRMaterial
    from trimesh.visual.texture import TextureVisuals

    if len(maps.part_image) != len(model.parts):
        raise BakeError(f"baked maps cover {len(maps.part_image)} parts but the model has {len(model.parts)}; "
                        "clear the cache and rerun the resample stage")
    pngs = encode_pngs(maps) if pngs is None else pngs
    # trimesh writes a unique 1x1 stand-in per texture; _splice_images swaps in the real PNGs
    stand_ins: dict[tuple[int, int, int], bytes] = {}

    def stand_in(k: int, name: str):
        colour = (k % 256, k // 256 % 256, GLB_MAPS.index(name))
        stand_ins[colour] = pngs[(k, name)]
        return Image.new("RGB", (1, 1), colour)

    materials = []
    for k in range(len(maps.images)):
        materials.append(PBRMaterial(
            name=f"stainbake_{k}",
            baseColorTexture=stand_in(k, "albedo"),          # PIL images: trimesh drops numpy arrays
            metallicRoughnessTexture=stand_in(k, "metallic_roughness"),
            baseColorFactor=[1.0, 1.0, 1.0, 1.0],
            metallicFactor=0.0,
            roughnessFactor=1.0,
            doubleSided=False,
        ))
    scene = trimesh.Scene()
    for i, part in enumerate(model.parts):
        if part.uv is None:
            raise BakeError(f"part {part.name!r} has no UVs; run the unwrap stage before export")
        material = materials[maps.part_image[i]]
        mesh = trimesh.Trimesh(vertices=np.asarray(part.vertices, dtype=np.float64),
                               faces=np.asarray(part.faces, dtype=np.int64),
                               vertex_normals=_normals(part), process=False, validate=False)
        mesh.visual = TextureVisuals(uv=np.asarray(part.uv, dtype=np.float64), material=material)
        scene.add_geometry(mesh, node_name=part.name, geom_name=part.name,
                           transform=np.asarray(part.transform, dtype=np.float64))
    try:
        data = scene.export(file_type="glb", include_normals=True)
    except Exception as exc:
        raise BakeError(f"writing the glTF failed: {exc}; report this with the input model") from None
    return _splice_images(data, stand_ins)


def _splice_images(glb: bytes, replacements: dict[tuple[int, int, int], bytes]) -> bytes:
    """The GLB with each 1x1 stand-in image replaced by ``replacements[its colour]``.

    The binary chunk is laid out again: every buffer view's bytes in order, 4-byte aligned (so
    accessor alignment holds), with the image views swapped.
    """
    from PIL import Image

    json_length = int.from_bytes(glb[12:16], "little")
    doc = json.loads(glb[20:20 + json_length])
    binary_length = int.from_bytes(glb[20 + json_length:24 + json_length], "little")
    binary = glb[28 + json_length:28 + json_length + binary_length]
    swap = {}
    for image in doc.get("images", []):
        view = doc["bufferViews"][image["bufferView"]]
        start = view.get("byteOffset", 0)
        pixel = Image.open(io.BytesIO(binary[start:start + view["byteLength"]])).convert("RGB").getpixel((0, 0))
        swap[image["bufferView"]] = replacements[pixel]
    chunk = bytearray()
    for index, view in enumerate(doc["bufferViews"]):
        start = view.get("byteOffset", 0)
        data = swap.get(index, binary[start:start + view["byteLength"]])
        chunk += bytes(-len(chunk) % 4)
        view["byteOffset"], view["byteLength"] = len(chunk), len(data)
        chunk += data
    chunk += bytes(-len(chunk) % 4)
    doc["buffers"][0]["byteLength"] = len(chunk)
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(chunk)
    return b"".join([b"glTF", (2).to_bytes(4, "little"), total.to_bytes(4, "little"),
                     len(text).to_bytes(4, "little"), b"JSON", text,
                     len(chunk).to_bytes(4, "little"), b"BIN\0", bytes(chunk)])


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
