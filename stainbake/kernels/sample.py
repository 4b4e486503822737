"""Point sampling of the wall field (used by the accumulate stage to find surface cells)."""

from __future__ import annotations

import warp as wp

from stainbake.kernels.field import WallField, sample_wall


@wp.kernel
def sample_wall_points(field: WallField, points: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec4)):
    """out[i] = (d, nx, ny, nz) of the wall field at points[i] (m, unit normal)."""
    i = wp.tid()
    out[i] = sample_wall(field, points[i])


@wp.kernel
def closest_faces(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), max_dist: float,
                  face: wp.array(dtype=wp.int32), bary: wp.array(dtype=wp.vec2)):
    """Closest triangle of ``mesh`` to each point within ``max_dist`` (m): face index (-1 if none)
    and the barycentric (u, v) of the closest point (weights of the face's 1st and 2nd vertex)."""
    i = wp.tid()
    q = wp.mesh_query_point_no_sign(mesh, points[i], max_dist)
    if q.result:
        face[i] = q.face
        bary[i] = wp.vec2(q.u, q.v)
    else:
        face[i] = -1
        bary[i] = wp.vec2(0.0, 0.0)
