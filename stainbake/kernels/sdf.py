"""Kernels that build the sparse wall field from a ``wp.Mesh`` (see :mod:`stainbake.sdf`).

Sign modes (``sign_mode``): ``SIGN_WINDING`` generalised winding number (robust for open,
non-manifold and self-intersecting meshes), ``SIGN_PSEUDONORMAL`` angle-weighted pseudo-normal
(fast, needs a watertight mesh), ``SIGN_UNSIGNED`` every surface is a sheet of thickness
``2 * half_thickness``: d = |x - p| - half_thickness.

Voxel state during the build (``state``, one int32 per stored voxel): ±2 exact distance in the
band, ±1 sign known (beyond the band), 0 not yet known.
"""

from __future__ import annotations

import warp as wp

from stainbake.kernels.field import BRICK, BRICK_VOXELS, INSIDE, OUTSIDE, brick_offset

SIGN_WINDING = wp.constant(0)
SIGN_PSEUDONORMAL = wp.constant(1)
SIGN_UNSIGNED = wp.constant(2)

NOT_FOUND = wp.constant(1.0e30)   # distance returned by surface_distance when nothing is in reach


@wp.func
def surface_distance(mesh: wp.uint64, x: wp.vec3, reach: float, sign_mode: int, half_thickness: float,
                     accuracy: float, threshold: float, on_surface: float) -> wp.vec4:
    """Signed distance (m) from x to the mesh and the unit outward normal, as vec4(d, n).

    Only surface points closer than ``reach`` (m) count; with none, returns (NOT_FOUND, 0, 0, 0).
    The normal is (x - p) / |x - p| turned to point to the outside (p: closest point), or the
    face normal when x is within ``on_surface`` (m) of the surface, where the direction to p is
    float32 noise.
    """
    found = bool(False)
    sign = float(1.0)
    face = int(0)
    u = float(0.0)
    v = float(0.0)
    if sign_mode == SIGN_WINDING:
        q = wp.mesh_query_point_sign_winding_number(mesh, x, reach, accuracy, threshold)
        found = q.result
        sign = q.sign
        face = q.face
        u = q.u
        v = q.v
    elif sign_mode == SIGN_PSEUDONORMAL:
        q = wp.mesh_query_point_sign_normal(mesh, x, reach)
        found = q.result
        sign = q.sign
        face = q.face
        u = q.u
        v = q.v
    else:
        q = wp.mesh_query_point_no_sign(mesh, x, reach)
        found = q.result
        face = q.face
        u = q.u
        v = q.v
    if not found:
        return wp.vec4(NOT_FOUND, 0.0, 0.0, 0.0)
    delta = x - wp.mesh_eval_position(mesh, face, u, v)
    dist = wp.length(delta)
    n = wp.vec3(0.0, 0.0, 0.0)
    if dist > on_surface:
        n = delta / dist
    else:
        n = wp.mesh_eval_face_normal(mesh, face)
        if sign_mode != SIGN_UNSIGNED:
            sign = float(1.0)
    if sign_mode == SIGN_UNSIGNED:
        return wp.vec4(dist - half_thickness, n[0], n[1], n[2])
    return wp.vec4(sign * dist, sign * n[0], sign * n[1], sign * n[2])


@wp.kernel
def classify_bricks(mesh: wp.uint64, origin: wp.vec3, voxel: float, counts: wp.vec3i, reach: float,
                    sign_mode: int, accuracy: float, threshold: float,
                    near: wp.array(dtype=wp.int32), far_sign: wp.array(dtype=wp.int32)):
    """Per brick (flat index over ``counts`` bricks): near = 1 if the surface is within ``reach``
    (m) of the brick centre, else far_sign = ±1, the sign at the centre (+1 outside)."""
    b = wp.tid()
    bi = b // (counts[1] * counts[2])
    bj = (b // counts[2]) % counts[1]
    bk = b % counts[2]
    half = 0.5 * float(BRICK - 1)
    centre = origin + voxel * wp.vec3(float(bi * BRICK) + half, float(bj * BRICK) + half, float(bk * BRICK) + half)
    near[b] = 0
    far_sign[b] = 1
    if wp.mesh_query_point_no_sign(mesh, centre, reach).result:
        near[b] = 1
    elif sign_mode != SIGN_UNSIGNED:
        s = surface_distance(mesh, centre, 1.0e10, sign_mode, 0.0, accuracy, threshold, 0.0)
        if s[0] < 0.0:
            far_sign[b] = -1


@wp.kernel
def band_distances(mesh: wp.uint64, slot_brick: wp.array(dtype=wp.vec3i), first: int, origin: wp.vec3,
                   voxel: float, reach: float, sign_mode: int, half_thickness: float, accuracy: float,
                   threshold: float, sdf: wp.array(dtype=wp.float32), normal: wp.array(dtype=wp.vec3),
                   state: wp.array(dtype=wp.int32)):
    """Exact distance and normal at every voxel of the stored bricks whose closest surface point is
    within ``reach`` (m); the others get state 0 (sign unknown), d 0, normal 0.  Launched over
    voxels ``first ..`` of the flat brick storage."""
    t = first + wp.tid()
    b = slot_brick[t // BRICK_VOXELS]
    local = t % BRICK_VOXELS
    i = b[0] * BRICK + local // (BRICK * BRICK)
    j = b[1] * BRICK + (local // BRICK) % BRICK
    k = b[2] * BRICK + local % BRICK
    x = origin + voxel * wp.vec3(float(i), float(j), float(k))
    s = surface_distance(mesh, x, reach, sign_mode, half_thickness, accuracy, threshold, 1.0e-4 * voxel)
    if s[0] == NOT_FOUND:
        sdf[t] = 0.0
        normal[t] = wp.vec3(0.0, 0.0, 0.0)
        state[t] = wp.where(sign_mode == SIGN_UNSIGNED, 1, 0)
    else:
        sdf[t] = s[0]
        normal[t] = wp.vec3(s[1], s[2], s[3])
        state[t] = wp.where(s[0] < 0.0, -2, 2)


@wp.func
def known_sign(bricks: wp.array3d(dtype=wp.int32), state: wp.array(dtype=wp.int32), i: int, j: int, k: int) -> int:
    """Sign (+1 outside, -1 inside) known at voxel (i, j, k), or 0 (unknown, or off the bricks)."""
    if i < 0 or j < 0 or k < 0:
        return 0
    if i >= bricks.shape[0] * BRICK or j >= bricks.shape[1] * BRICK or k >= bricks.shape[2] * BRICK:
        return 0
    slot = bricks[i // BRICK, j // BRICK, k // BRICK]
    if slot == OUTSIDE:
        return 1
    if slot == INSIDE:
        return -1
    s = state[slot * BRICK_VOXELS + brick_offset(i, j, k)]
    if s > 0:
        return 1
    if s < 0:
        return -1
    return 0


@wp.kernel
def spread_sign(bricks: wp.array3d(dtype=wp.int32), slot_brick: wp.array(dtype=wp.vec3i),
                state_in: wp.array(dtype=wp.int32), state_out: wp.array(dtype=wp.int32),
                changed: wp.array(dtype=wp.int32)):
    """One Jacobi sweep: a voxel of unknown sign takes the majority sign of its six neighbours
    (ties: outside).  Valid because such a voxel is more than a band (>= 1 voxel) from the
    surface, so the segment to each neighbour does not cross it."""
    t = wp.tid()
    s = state_in[t]
    state_out[t] = s
    if s != 0:
        return
    b = slot_brick[t // BRICK_VOXELS]
    local = t % BRICK_VOXELS
    i = b[0] * BRICK + local // (BRICK * BRICK)
    j = b[1] * BRICK + (local // BRICK) % BRICK
    k = b[2] * BRICK + local % BRICK
    votes = int(0)
    seen = int(0)
    for d in range(6):
        axis = d // 2
        step = 1 - 2 * (d % 2)
        ni = i + wp.where(axis == 0, step, 0)
        nj = j + wp.where(axis == 1, step, 0)
        nk = k + wp.where(axis == 2, step, 0)
        ks = known_sign(bricks, state_in, ni, nj, nk)
        votes += ks
        seen += wp.abs(ks)
    if seen > 0:
        state_out[t] = wp.where(votes < 0, -1, 1)
        wp.atomic_add(changed, 0, 1)


@wp.kernel
def fill_beyond_band(state: wp.array(dtype=wp.int32), far: float, sdf: wp.array(dtype=wp.float32)):
    """Voxels beyond the band (state ±1, or 0 if never reached) get ±far; their normal stays 0."""
    t = wp.tid()
    s = state[t]
    if s == 1 or s == 0:
        sdf[t] = far
    elif s == -1:
        sdf[t] = -far


@wp.kernel
def dense_distances(mesh: wp.uint64, origin: wp.vec3, voxel: float, shape: wp.vec3i, sign_mode: int,
                    half_thickness: float, accuracy: float, threshold: float,
                    sdf: wp.array(dtype=wp.float32), normal: wp.array(dtype=wp.vec3)):
    """Brute-force reference: the exact signed distance and normal at every voxel of a dense grid
    (flat, C order), each voxel queried against the whole mesh."""
    t = wp.tid()
    i = t // (shape[1] * shape[2])
    j = (t // shape[2]) % shape[1]
    k = t % shape[2]
    x = origin + voxel * wp.vec3(float(i), float(j), float(k))
    s = surface_distance(mesh, x, 1.0e10, sign_mode, half_thickness, accuracy, threshold, 1.0e-4 * voxel)
    sdf[t] = s[0]
    normal[t] = wp.vec3(s[1], s[2], s[3])


@wp.kernel
def point_distances(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), sign_mode: int, half_thickness: float,
                    accuracy: float, threshold: float, on_surface: float,
                    sdf: wp.array(dtype=wp.float32), normal: wp.array(dtype=wp.vec3)):
    """Brute-force reference at arbitrary points: exact signed distance (m) and normal, each point
    queried against the whole mesh."""
    t = wp.tid()
    s = surface_distance(mesh, points[t], 1.0e10, sign_mode, half_thickness, accuracy, threshold, on_surface)
    sdf[t] = s[0]
    normal[t] = wp.vec3(s[1], s[2], s[3])
