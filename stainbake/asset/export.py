"""Write the baked model as a binary glTF (GLB): parts, names and node transforms as loaded, one
PBR material per texture set, in the model's own coordinates (not the simulation frame).
"""

from __future__ import annotations

import numpy as np

from stainbake.errors import BakeError
from stainbake.mesh import Model, Part


def build_glb(model: Model, maps) -> bytes:
    """GLB bytes of ``model`` textured with ``maps`` (:class:`stainbake.bake.BakedMaps`).

    Each part becomes a node (its world transform, its name) with one mesh primitive carrying
    positions, vertex normals and the bake UVs; its material is PBR with baseColorTexture = the
    baked albedo, metallicRoughnessTexture = the baked roughness (G channel), metallic 0.
    Parts sharing a texture set (atlas) share one material.
    """
    import trimesh
    from trimesh.visual.material import PBRMaterial
    from trimesh.visual.texture import TextureVisuals

    if len(maps.part_image) != len(model.parts):
        raise BakeError(f"baked maps cover {len(maps.part_image)} parts but the model has {len(model.parts)}; "
                        "clear the cache and rerun the resample stage")
    materials = []
    for k, images in enumerate(maps.images):
        materials.append(PBRMaterial(
            name=f"stainbake_{k}",
            baseColorTexture=_rgb(images["albedo"]),         # PIL images: trimesh drops numpy arrays
            metallicRoughnessTexture=_rgb(images["metallic_roughness"]),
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
        return scene.export(file_type="glb", include_normals=True)
    except Exception as exc:
        raise BakeError(f"writing the glTF failed: {exc}; report this with the input model") from None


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
