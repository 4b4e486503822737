"""The wall field the simulator reads: signed distance and unit normal, sampled trilinearly.

Convention (see :mod:`stainbake.grid`): voxel (i, j, k) centre at ``origin + voxel * (i, j, k)``;
distance positive on the fluid (outside) side, metres; normal points away from the surface.
Outside the grid a sample returns ``far`` and a zero normal, so no wall force acts there.

Storage is sparse: the grid is cut into bricks of ``BRICK``³ voxels.  ``bricks[bi, bj, bk]`` is
the brick's slot in the flat ``sdf`` / ``normal`` arrays, or ``OUTSIDE`` / ``INSIDE`` for a brick
that lies wholly beyond the narrow band (every voxel reads ``+far`` / ``-far``, normal 0).
Voxel (i, j, k) of a stored brick lives at ``slot * BRICK³ + ((i % B) * B + j % B) * B + k % B``.
"""

from __future__ import annotations

import warp as wp

BRICK = wp.constant(8)            # voxels per brick edge
BRICK_VOXELS = wp.constant(512)   # BRICK ** 3
OUTSIDE = wp.constant(-1)         # brick code: beyond the band, outside (+far)
INSIDE = wp.constant(-2)          # brick code: beyond the band, inside (-far)


@wp.struct
class WallField:
    """Sparse (bricked) SDF + normal grid on the device."""

    bricks: wp.array3d(dtype=wp.int32)       # (bx, by, bz) slot >= 0, or OUTSIDE / INSIDE
    sdf: wp.array(dtype=wp.float32)          # (slots * BRICK³,) m
    normal: wp.array(dtype=wp.vec3)          # (slots * BRICK³,) unit, or 0 beyond the band
    shape: wp.vec3i                          # voxels per axis (nx, ny, nz)
    origin: wp.vec3                          # centre of voxel 0, m
    inv_voxel: wp.float32                    # 1 / voxel size, 1/m
    far: wp.float32                          # |distance| beyond the band and outside the grid, m


@wp.func
def trilinear_weight(fx: float, fy: float, fz: float, corner: int) -> float:
    """Weight of corner ``corner`` (0..7: bits x, y, z) of a voxel at fractional offset (fx, fy, fz)."""
    dx = corner & 1
    dy = (corner >> 1) & 1
    dz = (corner >> 2) & 1
    return wp.where(dx == 1, fx, 1.0 - fx) * wp.where(dy == 1, fy, 1.0 - fy) * wp.where(dz == 1, fz, 1.0 - fz)


@wp.func
def brick_offset(i: int, j: int, k: int) -> int:
    """Index of voxel (i, j, k) inside its brick, in [0, BRICK³)."""
    return ((i % BRICK) * BRICK + (j % BRICK)) * BRICK + (k % BRICK)


@wp.func
def wall_voxel(field: WallField, i: int, j: int, k: int) -> wp.vec4:
    """(d, nx, ny, nz) stored at voxel (i, j, k); the index must lie inside the grid."""
    slot = field.bricks[i // BRICK, j // BRICK, k // BRICK]
    if slot == OUTSIDE:
        return wp.vec4(field.far, 0.0, 0.0, 0.0)
    if slot == INSIDE:
        return wp.vec4(-field.far, 0.0, 0.0, 0.0)
    v = slot * BRICK_VOXELS + brick_offset(i, j, k)
    n = field.normal[v]
    return wp.vec4(field.sdf[v], n[0], n[1], n[2])


@wp.func
def sample_wall(field: WallField, x: wp.vec3) -> wp.vec4:
    """Trilinear (distance, normal) at x: returns vec4(d, nx, ny, nz); normal renormalised.

    Outside the grid: (far, 0, 0, 0).  A normal whose interpolated length is < 0.5 (sharp
    concave corners, thin sheets seen from both sides, the edge of the band) is returned as
    zero: no wall force there.
    """
    q = (x - field.origin) * field.inv_voxel
    nx = field.shape[0]
    ny = field.shape[1]
    nz = field.shape[2]
    if q[0] < 0.0 or q[1] < 0.0 or q[2] < 0.0:
        return wp.vec4(field.far, 0.0, 0.0, 0.0)
    if q[0] > float(nx - 1) or q[1] > float(ny - 1) or q[2] > float(nz - 1):
        return wp.vec4(field.far, 0.0, 0.0, 0.0)
    i = wp.min(int(q[0]), nx - 2)
    j = wp.min(int(q[1]), ny - 2)
    k = wp.min(int(q[2]), nz - 2)
    fx = q[0] - float(i)
    fy = q[1] - float(j)
    fz = q[2] - float(k)
    acc = wp.vec4(0.0, 0.0, 0.0, 0.0)
    for c in range(8):
        dx = c & 1
        dy = (c >> 1) & 1
        dz = (c >> 2) & 1
        wx = wp.where(dx == 1, fx, 1.0 - fx)
        wy = wp.where(dy == 1, fy, 1.0 - fy)
        wz = wp.where(dz == 1, fz, 1.0 - fz)
        acc += (wx * wy * wz) * wall_voxel(field, i + dx, j + dy, k + dz)
    d = acc[0]
    n = wp.vec3(acc[1], acc[2], acc[3])
    ln = wp.length(n)
    if ln < 0.5:
        return wp.vec4(d, 0.0, 0.0, 0.0)
    n = n / ln
    return wp.vec4(d, n[0], n[1], n[2])
