"""Kernels that build the sparse wall field from ``wp.Mesh`` es (see :mod:`stainbake.sdf`).

The wall is the union of a *solid* mesh, signed by ``solid_sign`` (``SIGN_WINDING``: generalised
winding number, robust for open, non-manifold and self-intersecting meshes; ``SIGN_PSEUDONORMAL``:
angle-weighted pseudo-normal, needs a watertight mesh) and slabs around a *sheet* mesh (unsigned
distance minus ``half_thickness``).  Either mesh may be absent (id 0).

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
FACE_INTERIOR = wp.constant(1.0e-6)  # barycentric margin: closest points nearer an edge count as on it


@wp.func
def surface_distance(mesh: wp.uint64, x: wp.vec3, reach: float, sign_mode: int, half_thickness: float,
                     accuracy: float, threshold: float, on_surface: float) -> wp.vec4:
    """Signed distance (m) from x to the mesh and the unit outward normal, as vec4(d, n).

    Only surface points closer than ``reach`` (m) count; with none, returns (NOT_FOUND, 0, 0, 0).
    The normal is the direction from the closest point p to x, turned to point to the outside:
    the face normal when p lies inside a face, (x - p) / |x - p| when p is on an edge or a vertex
    (a barycentric coordinate below ``FACE_INTERIOR``), the face normal as it is when x is within
    ``on_surface`` (m) of the surface.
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
    n = wp.mesh_eval_face_normal(mesh, face)
    if dist <= on_surface:
        if sign_mode != SIGN_UNSIGNED:
            sign = float(1.0)
    elif u > FACE_INTERIOR and v > FACE_INTERIOR and 1.0 - u - v > FACE_INTERIOR:
        # closest point inside the face: its normal is the exact direction (delta / dist would
        # carry the float32 noise of the closest point's position along the face)
        n = wp.where(wp.dot(n, delta) < 0.0, -n, n)
    else:
        n = delta / dist
    if sign_mode == SIGN_UNSIGNED:
        return wp.vec4(dist - half_thickness, n[0], n[1], n[2])
    return wp.vec4(sign * dist, sign * n[0], sign * n[1], sign * n[2])


@wp.func
def wall_distance(solid: wp.uint64, solid_sign: int, sheet: wp.uint64, half_thickness: float, x: wp.vec3,
                  reach: float, far: float, accuracy: float, threshold: float, on_surface: float) -> wp.vec4:
    """The wall: union of the ``solid`` mesh (signed by ``solid_sign``) and slabs of half-thickness
    ``half_thickness`` (m) around the ``sheet`` mesh (a mesh id 0 is absent).  Returns vec4(d, n)
    for a surface within ``reach`` (m); (NOT_FOUND, 0) if none; (-far, 0) where a sheet is near but
    x lies deep (beyond the band) inside the solid."""
    best = wp.vec4(NOT_FOUND, 0.0, 0.0, 0.0)
    if solid != wp.uint64(0):
        best = surface_distance(solid, x, reach, solid_sign, 0.0, accuracy, threshold, on_surface)
    if sheet != wp.uint64(0):
        s = surface_distance(sheet, x, reach + half_thickness, SIGN_UNSIGNED, half_thickness, accuracy,
                             threshold, on_surface)
        if s[0] != NOT_FOUND and s[0] < best[0]:
            if best[0] == NOT_FOUND and solid != wp.uint64(0):
                # the solid is beyond the band: only its sign matters, min(±far, d_sheet)
                inner = surface_distance(solid, x, 1.0e10, solid_sign, 0.0, accuracy, threshold, on_surface)
                if inner[0] < 0.0:
                    return wp.vec4(-far, 0.0, 0.0, 0.0)
            best = s
    return best


@wp.kernel
def classify_bricks(solid: wp.uint64, solid_sign: int, sheet: wp.uint64, half_thickness: float,
                    origin: wp.vec3, voxel: float, counts: wp.vec3i, reach: float, accuracy: float,
                    threshold: float, near: wp.array(dtype=wp.int32), far_sign: wp.array(dtype=wp.int32)):
    """Per brick (flat index over ``counts`` bricks): near = 1 if a wall surface (sheets: their slab)
    is within ``reach`` (m) of the brick centre, else far_sign = ±1, the solid's sign at the
    centre (+1 outside; sheets alone: +1)."""
    b = wp.tid()
    bi = b // (counts[1] * counts[2])
    bj = (b // counts[2]) % counts[1]
    bk = b % counts[2]
    half = 0.5 * float(BRICK - 1)
    centre = origin + voxel * wp.vec3(float(bi * BRICK) + half, float(bj * BRICK) + half, float(bk * BRICK) + half)
    near[b] = 0
    far_sign[b] = 1
    if solid != wp.uint64(0):
        if wp.mesh_query_point_no_sign(solid, centre, reach).result:
            near[b] = 1
    if sheet != wp.uint64(0):
        if wp.mesh_query_point_no_sign(sheet, centre, reach + half_thickness).result:
            near[b] = 1
    if near[b] == 0 and solid != wp.uint64(0):
        s = surface_distance(solid, centre, 1.0e10, solid_sign, 0.0, accuracy, threshold, 0.0)
        if s[0] < 0.0:
            far_sign[b] = -1


@wp.kernel
def band_distances(solid: wp.uint64, solid_sign: int, sheet: wp.uint64, half_thickness: float,
                   slot_brick: wp.array(dtype=wp.vec3i), first: int, origin: wp.vec3, voxel: float,
                   far: float, accuracy: float, threshold: float, sdf: wp.array(dtype=wp.float32),
                   normal: wp.array(dtype=wp.vec3), state: wp.array(dtype=wp.int32)):
    """Exact distance and normal at every voxel of the stored bricks whose wall distance is within
    the band (``far``, m); the others get state 0 (sign unknown; +1 when there is no solid), d 0,
    normal 0.  Launched over voxels ``first ..`` of the flat brick storage."""
    t = first + wp.tid()
    b = slot_brick[t // BRICK_VOXELS]
    local = t % BRICK_VOXELS
    i = b[0] * BRICK + local // (BRICK * BRICK)
    j = b[1] * BRICK + (local // BRICK) % BRICK
    k = b[2] * BRICK + local % BRICK
    x = origin + voxel * wp.vec3(float(i), float(j), float(k))
    s = wall_distance(solid, solid_sign, sheet, half_thickness, x, far, far, accuracy, threshold, 1.0e-4 * voxel)
    sdf[t] = 0.0
    normal[t] = wp.vec3(0.0, 0.0, 0.0)
    if s[0] == NOT_FOUND:
        state[t] = wp.where(solid == wp.uint64(0), 1, 0)
    elif s[0] <= -far:
        state[t] = -1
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
def dense_distances(solid: wp.uint64, solid_sign: int, sheet: wp.uint64, half_thickness: float,
                    origin: wp.vec3, voxel: float, shape: wp.vec3i, accuracy: float, threshold: float,
                    sdf: wp.array(dtype=wp.float32), normal: wp.array(dtype=wp.vec3)):
    """Brute-force reference: the exact wall distance and normal at every voxel of a dense grid
    (flat, C order), each voxel queried against the whole mesh (no band)."""
    t = wp.tid()
    i = t // (shape[1] * shape[2])
    j = (t // shape[2]) % shape[1]
    k = t % shape[2]
    x = origin + voxel * wp.vec3(float(i), float(j), float(k))
    s = wall_distance(solid, solid_sign, sheet, half_thickness, x, 1.0e10, 1.0e10, accuracy, threshold,
                      1.0e-4 * voxel)
    sdf[t] = s[0]
    normal[t] = wp.vec3(s[1], s[2], s[3])


@wp.kernel
def voxel_distances(solid: wp.uint64, solid_sign: int, sheet: wp.uint64, half_thickness: float,
                    voxels: wp.array(dtype=wp.vec3i), origin: wp.vec3, voxel: float, accuracy: float,
                    threshold: float, sdf: wp.array(dtype=wp.float32), normal: wp.array(dtype=wp.vec3)):
    """Brute-force reference at a list of voxels (i, j, k): exact wall distance (m) and normal,
    each queried against the whole mesh (voxel centres formed as in ``band_distances``)."""
    t = wp.tid()
    ijk = voxels[t]
    x = origin + voxel * wp.vec3(float(ijk[0]), float(ijk[1]), float(ijk[2]))
    s = wall_distance(solid, solid_sign, sheet, half_thickness, x, 1.0e10, 1.0e10, accuracy, threshold,
                      1.0e-4 * voxel)
    sdf[t] = s[0]
    normal[t] = wp.vec3(s[1], s[2], s[3])
