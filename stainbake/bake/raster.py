"""Warp kernels of the resample stage: texels -> surface points -> stain-volume samples.

Texel space: texel (x, y) covers ``[x, x+1] x [y, y+1]`` with row y = 0 at the *top* of the image;
a UV (u, v) (OpenGL convention, v = 0 at the bottom) sits at ``(u * W, (1 - v) * H)``.  The UV
triangles of a part are a :class:`warp.Mesh` in that space at z = 0; a texel's ``ss x ss``
sub-samples cast a ray along -z to find their triangle and barycentrics (no overlap is assumed).

Barycentrics follow Warp's convention: ``p = u * p0 + v * p1 + (1 - u - v) * p2``.
Volume sampling follows :mod:`stainbake.grid` (voxel centres at ``origin + voxel * ijk``,
zero outside the grid), so :func:`stainbake.grid.trilinear` is its host reference.
"""

from __future__ import annotations

import warp as wp

from stainbake.kernels.field import trilinear_weight

from stainbake.kernels.fine import FineGrid
from stainbake.kernels.fine import read as fine_read


@wp.struct
class StreakLook:
    """Channel indices (-1: absent) and the runoff reference of the streaks' look."""

    inv_reference: float        # 1 / q_ref, s m/kg (q_ref = rain rate x 0.1 m)
    streak: int
    flow: int
    insoluble: int
    dirt: int


@wp.struct
class DepositLook:
    """A pre-deposit evaluated at the texel's normal (:class:`stainbake.effects.base.TexelDeposit`):
    channel indices (channel -1: none) and its closed form's constants."""

    channel: int
    survived: int
    settled: int
    dirt: int
    density: float              # pre-deposit on a vertical face over the look's density
    gain: float                 # x (1 + gain max(n_z, 0))


@wp.func
def apply_deposit(out: wp.array3d(dtype=wp.float32), y: int, x: int, look: DepositLook, n: wp.vec3, r: float):
    """Texel (y, x)'s amount of the pre-deposit's channel from its smooth normal n and the
    drops' ratio r (1 without them; see :func:`resample_texels`); the dirt channel follows it."""
    x0 = look.density * (1.0 + look.gain * wp.max(n[2], 0.0))
    # the drops say where the cell's survivors are; no texel keeps more than landed on it
    s = wp.clamp(out[y, x, look.survived] * wp.max(r, 0.0), 0.0, 1.0)
    d = wp.clamp(out[y, x, look.settled], 0.0, 1.0)
    a = 1.0 - wp.exp(-x0 * s) * (1.0 - d)
    old = out[y, x, look.channel]
    out[y, x, look.channel] = a
    if look.dirt >= 0:
        out[y, x, look.dirt] = wp.clamp(out[y, x, look.dirt] + a - old, 0.0, 1.0)


#: The largest ratio r a texel takes (a texel holds at most this many times its cell's deposit).
MAX_RATIO = wp.constant(20.0)


@wp.func
def apply_streaks(out: wp.array3d(dtype=wp.float32), y: int, x: int, look: StreakLook, s: float, r: float,
                  deposit_channel: int):
    """The streaks' look on texel (y, x) (see :func:`resample_texels`); r scales the insoluble
    channel here unless the texel deposit (channel ``deposit_channel``) took it."""
    out[y, x, look.streak] = s
    if look.flow >= 0:
        out[y, x, look.flow] = wp.max(out[y, x, look.flow], s)
    if look.insoluble >= 0 and look.insoluble != deposit_channel:
        # r: the dirt the drops left at this texel over its mean at the water's resolution (the
        # drops carry the dirt, effect rivulets): the texel's deposit is its cell's times r
        a = wp.clamp(out[y, x, look.insoluble], 0.0, 0.999999)
        rho = -wp.log(1.0 - a) * wp.clamp(r, 0.0, MAX_RATIO)
        a_new = 1.0 - wp.exp(-rho)
        out[y, x, look.insoluble] = a_new
        if look.dirt >= 0:
            out[y, x, look.dirt] = wp.clamp(out[y, x, look.dirt] + a_new - a, 0.0, 1.0)


@wp.func
def trilinear_channel(volume: wp.array4d(dtype=wp.float32), origin: wp.vec3, inv_voxel: float,
                      x: wp.vec3, c: int) -> float:
    """Channel ``c`` of ``volume`` (nx, ny, nz, C) at x (sim m); 0 outside the grid."""
    q = (x - origin) * inv_voxel
    nx = volume.shape[0]
    ny = volume.shape[1]
    nz = volume.shape[2]
    if q[0] < 0.0 or q[1] < 0.0 or q[2] < 0.0:
        return 0.0
    if q[0] > float(nx - 1) or q[1] > float(ny - 1) or q[2] > float(nz - 1):
        return 0.0
    i = wp.min(int(q[0]), nx - 2)
    j = wp.min(int(q[1]), ny - 2)
    k = wp.min(int(q[2]), nz - 2)
    fx = q[0] - float(i)
    fy = q[1] - float(j)
    fz = q[2] - float(k)
    value = float(0.0)
    for corner in range(8):
        dx = corner & 1
        dy = (corner >> 1) & 1
        dz = (corner >> 2) & 1
        w = trilinear_weight(fx, fy, fz, corner)
        value += w * volume[i + dx, j + dy, k + dz, c]
    return value


@wp.func
def surface_corner(volume: wp.array4d(dtype=wp.float32), reference: wp.array3d(dtype=wp.vec3),
                   origin: wp.vec3, inv_voxel: float, x: wp.vec3, n: wp.vec3, corner: int) -> wp.vec4:
    """Trilinear corner ``corner`` (0..7) of point x with normal n on a two-sided volume
    (2 nx, ny, nz, C): (i of the side n is on at that cell, j, k, trilinear weight); weight 0
    outside the grid."""
    q = (x - origin) * inv_voxel
    nx = reference.shape[0]
    ny = reference.shape[1]
    nz = reference.shape[2]
    if q[0] < 0.0 or q[1] < 0.0 or q[2] < 0.0:
        return wp.vec4(0.0, 0.0, 0.0, 0.0)
    if q[0] > float(nx - 1) or q[1] > float(ny - 1) or q[2] > float(nz - 1):
        return wp.vec4(0.0, 0.0, 0.0, 0.0)
    i = wp.min(int(q[0]), nx - 2)
    j = wp.min(int(q[1]), ny - 2)
    k = wp.min(int(q[2]), nz - 2)
    dx = corner & 1
    dy = (corner >> 1) & 1
    dz = (corner >> 2) & 1
    w = trilinear_weight(q[0] - float(i), q[1] - float(j), q[2] - float(k), corner)
    ci = i + dx
    cj = j + dy
    ck = k + dz
    side = wp.where(wp.dot(n, reference[ci, cj, ck]) < 0.0, 1, 0)
    return wp.vec4(float(ci + side * nx), float(cj), float(ck), w)


@wp.func
def add_surface_sample(volume: wp.array4d(dtype=wp.float32), area: wp.array3d(dtype=wp.float32),
                       reference: wp.array3d(dtype=wp.vec3), origin: wp.vec3, inv_voxel: float,
                       x: wp.vec3, n: wp.vec3, out: wp.array3d(dtype=wp.float32), y: int, xt: int):
    """Add the area-true two-sided read of every channel at x (normal n) to out[y, xt, :]:
    sum_corners w a v / sum_corners w a, with w the trilinear weight and a the area of the
    corner cell's slot on n's side (cells without surface on that side do not count); where no
    corner has surface, the plain trilinear value of the sides n is on (the extended values)."""
    den = float(0.0)
    for corner in range(8):
        cw = surface_corner(volume, reference, origin, inv_voxel, x, n, corner)
        if cw[3] > 0.0:
            den += cw[3] * area[int(cw[0]), int(cw[1]), int(cw[2])]
    for c in range(volume.shape[3]):
        value = float(0.0)
        for corner in range(8):
            cw = surface_corner(volume, reference, origin, inv_voxel, x, n, corner)
            if cw[3] > 0.0:
                i = int(cw[0])
                j = int(cw[1])
                k = int(cw[2])
                if den > 0.0:
                    value += cw[3] * area[i, j, k] * volume[i, j, k, c]
                else:
                    value += cw[3] * volume[i, j, k, c]
        if den > 0.0:
            value = value / den
        out[y, xt, c] += value


@wp.func
def texel_wrap(i: int, n: int) -> int:
    """Repeat addressing (the glTF default sampler)."""
    r = i % n
    return wp.where(r < 0, r + n, r)


@wp.func
def bilinear_repeat(image: wp.array2d(dtype=wp.vec4), uv: wp.vec2) -> wp.vec4:
    """Bilinear lookup of ``image`` (H, W) at an OpenGL-convention UV, repeat wrapping."""
    h = image.shape[0]
    w = image.shape[1]
    x = uv[0] * float(w) - 0.5
    y = (1.0 - uv[1]) * float(h) - 0.5
    x0 = wp.floor(x)
    y0 = wp.floor(y)
    fx = x - x0
    fy = y - y0
    ix = int(x0)
    iy = int(y0)
    a = image[texel_wrap(iy, h), texel_wrap(ix, w)]
    b = image[texel_wrap(iy, h), texel_wrap(ix + 1, w)]
    c = image[texel_wrap(iy + 1, h), texel_wrap(ix, w)]
    d = image[texel_wrap(iy + 1, h), texel_wrap(ix + 1, w)]
    return (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy


@wp.kernel
def resample_texels(
    uv_mesh: wp.uint64,                         # UV triangles in texel space (z = 0)
    faces: wp.array2d(dtype=wp.int32),          # (M, 3) vertex indices
    sim_points: wp.array(dtype=wp.vec3),        # (N,) vertices in the sim frame, m
    corner_normals: wp.array(dtype=wp.vec3),    # (3 M,) smooth unit normals at the face corners (sim frame)
    base_uv: wp.array(dtype=wp.vec2),           # (N,) UVs into base_image
    base_image: wp.array2d(dtype=wp.vec4),      # (Hb, Wb) linear RGBA base colour
    base_factor: wp.vec4,                       # linear RGBA multiplier
    volume: wp.array4d(dtype=wp.float32),       # (2 nx, ny, nz, C) two-sided stain channels
    area: wp.array3d(dtype=wp.float32),         # (2 nx, ny, nz) surface area per slot, m^2
    reference: wp.array3d(dtype=wp.vec3),       # (nx, ny, nz) normals telling the sides apart
    origin: wp.vec3,                            # centre of voxel 0, m
    inv_voxel: float,                           # 1 / voxel size, 1/m
    supersample: int,                           # sub-samples per texel per axis
    fine: FineGrid,                             # texel-scale store (stainbake.fine; empty: nx = 0)
    fine_flow: wp.array(dtype=float),           # (K,) the surface drops' runoff, kg m/s per entry
    fine_num: wp.array(dtype=float),            # (K,) the concentration's numerator and
    fine_den: wp.array(dtype=float),            # denominator amounts (r = read(num) / read(den))
    streak: StreakLook,                         # how the look reads them (streak channel -1: no store)
    deposit: DepositLook,                       # the pre-deposit read at the texel's normal (channel -1: none)
    out_base: wp.array2d(dtype=wp.vec4),        # (H, W) mean linear base colour
    out_stain: wp.array3d(dtype=wp.float32),    # (H, W, C) mean stain channels
    out_position: wp.array2d(dtype=wp.vec3),    # (H, W) mean surface point, m
    out_count: wp.array2d(dtype=wp.int32),      # (H, W) covered sub-samples (0: background)
    row0: int,                                  # first row of this launch (launches in row bands)
):
    """One thread per texel: average the covered sub-samples' base colour, stains (the area-true
    two-sided read, :func:`add_surface_sample`, with the face's normal) and position.

    With a texel deposit (:class:`DepositLook`): its channel becomes 1 - exp(-x0 s) (1 - d) at
    the texel's mean smooth normal n, x0 = density (1 + gain max(n_z, 0)), s and d the read
    survived and settled channels; the dirt channel follows it (before the streaks).

    With a fine store (effect rivulets): each sub-sample reads the drops' runoff q_f and its
    ratio r (the dirt the drops left at the texel over its mean at the water's resolution); the
    texel's streak s = mean of 1 - exp(-q_f / q_ref) is the streak channel and raises the flow
    channel to at least s; with a texel deposit of the insoluble dirt r scales its survived
    share, s -> min(s r, 1) (the drops say where a cell's survivors are; no texel keeps more
    than landed on it), else the insoluble channel a becomes the amount of rho r with rho =
    -ln(1 - a) (r = 1 where the drops carried no dirt); the dirt channel follows it.

    Texels no sub-sample of this part covers are left untouched (other parts of an atlas, or
    background for the dilation pass).
    """
    y, x = wp.tid()
    y = y + row0
    channels = volume.shape[3]
    streak_sum = float(0.0)
    ratio_sum = float(0.0)
    count = int(0)
    base_sum = wp.vec4(0.0, 0.0, 0.0, 0.0)
    position_sum = wp.vec3(0.0, 0.0, 0.0)
    normal_sum = wp.vec3(0.0, 0.0, 0.0)
    step = 1.0 / float(supersample)
    for sy in range(supersample):
        for sx in range(supersample):
            px = float(x) + (float(sx) + 0.5) * step
            py = float(y) + (float(sy) + 0.5) * step
            hit = wp.mesh_query_ray(uv_mesh, wp.vec3(px, py, 1.0), wp.vec3(0.0, 0.0, -1.0), 2.0)
            if hit.result:
                i0 = faces[hit.face, 0]
                i1 = faces[hit.face, 1]
                i2 = faces[hit.face, 2]
                b0 = hit.u
                b1 = hit.v
                b2 = 1.0 - hit.u - hit.v
                p = b0 * sim_points[i0] + b1 * sim_points[i1] + b2 * sim_points[i2]
                normal = wp.cross(sim_points[i1] - sim_points[i0], sim_points[i2] - sim_points[i0])
                t = b0 * base_uv[i0] + b1 * base_uv[i1] + b2 * base_uv[i2]
                base_sum += wp.cw_mul(bilinear_repeat(base_image, t), base_factor)
                position_sum += p
                if deposit.channel >= 0:
                    f3 = 3 * hit.face
                    normal_sum += (b0 * corner_normals[f3] + b1 * corner_normals[f3 + 1]
                                   + b2 * corner_normals[f3 + 2])
                if count == 0:
                    for c in range(channels):
                        out_stain[y, x, c] = 0.0
                add_surface_sample(volume, area, reference, origin, inv_voxel, p, normal, out_stain, y, x)
                if streak.streak >= 0:
                    unit = wp.normalize(normal)
                    q = fine_read(fine, fine_flow, p, unit)
                    streak_sum += 1.0 - wp.exp(-q * streak.inv_reference)
                    den = fine_read(fine, fine_den, p, unit)
                    ratio_sum += wp.where(den > 0.0, fine_read(fine, fine_num, p, unit) / den, 1.0)
                count += 1
    if count > 0:
        inv = 1.0 / float(count)
        out_base[y, x] = base_sum * inv
        out_position[y, x] = position_sum * inv
        for c in range(channels):
            out_stain[y, x, c] = out_stain[y, x, c] * inv
        ratio = float(1.0)
        if streak.streak >= 0:
            ratio = ratio_sum * inv
        if deposit.channel >= 0:
            apply_deposit(out_stain, y, x, deposit, wp.normalize(normal_sum), ratio)
        if streak.streak >= 0:
            apply_streaks(out_stain, y, x, streak, streak_sum * inv, ratio, deposit.channel)
        out_count[y, x] = count


@wp.kernel
def sample_volume_points(
    volume: wp.array4d(dtype=wp.float32),
    origin: wp.vec3,
    inv_voxel: float,
    points: wp.array(dtype=wp.vec3),
    out: wp.array2d(dtype=wp.float32),          # (P, C)
):
    """Trilinear stain channels at arbitrary points (used by tests against the host reference)."""
    i = wp.tid()
    for c in range(volume.shape[3]):
        out[i, c] = trilinear_channel(volume, origin, inv_voxel, points[i], c)


@wp.kernel
def sample_surface_points(
    volume: wp.array4d(dtype=wp.float32),       # (2 nx, ny, nz, C)
    area: wp.array3d(dtype=wp.float32),         # (2 nx, ny, nz)
    reference: wp.array3d(dtype=wp.vec3),       # (nx, ny, nz)
    origin: wp.vec3,
    inv_voxel: float,
    points: wp.array(dtype=wp.vec3),            # (P,) surface points, m
    normals: wp.array(dtype=wp.vec3),           # (P,) their outward normals
    out: wp.array3d(dtype=wp.float32),          # (P, 1, C), zeroed
):
    """The texels' read (:func:`add_surface_sample`) at arbitrary surface points."""
    i = wp.tid()
    add_surface_sample(volume, area, reference, origin, inv_voxel, points[i], normals[i], out, i, 0)


@wp.func
def srgb_encode(c: float) -> float:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (IEC 61966-2-1)."""
    c = wp.clamp(c, 0.0, 1.0)
    if c <= 0.0031308:
        return 12.92 * c
    return 1.055 * wp.pow(c, 1.0 / 2.4) - 0.055


@wp.func
def to_byte(v: float) -> wp.uint8:
    """[0, 1] -> 0..255, rounded to nearest."""
    return wp.uint8(int(wp.clamp(v, 0.0, 1.0) * 255.0 + 0.5))


@wp.func
def to_word(v: float) -> wp.uint16:
    """[0, 1] -> 0..65535, rounded to nearest (the 16-bit data maps)."""
    return wp.uint16(int(wp.clamp(v, 0.0, 1.0) * 65535.0 + 0.5))


@wp.func
def channel_or_zero(stain: wp.array3d(dtype=wp.float32), y: int, x: int, c: int) -> float:
    if c < 0:
        return 0.0
    return wp.clamp(stain[y, x, c], 0.0, 1.0)


@wp.struct
class Look:
    """The global LookSettings on the device (the tint layers travel as arrays)."""

    strength: float
    wet_darkening: float
    wash_lightening: float
    roughness_clean: float
    roughness_dirty: float
    roughness_wet: float


@wp.kernel
def composite_texels(
    base: wp.array2d(dtype=wp.vec4),            # (H, W) linear RGBA base colour
    stain: wp.array3d(dtype=wp.float32),        # (H, W, C) stain channels
    channel: wp.array(dtype=wp.int32),          # index in C of: dirt, wetness, flow (-1: absent)
    tint_channel: wp.array(dtype=wp.int32),     # (L,) index in C of each tint layer's amount (-1: absent)
    tint_color: wp.array(dtype=wp.vec3),        # (L,) linear RGB each layer tints toward
    tint_dirt: wp.array(dtype=wp.int32),        # (L,) 1: the layer counts as dirt
    look: Look,
    out_albedo: wp.array3d(dtype=wp.uint8),     # (H, W, 3) sRGB
    out_roughness: wp.array2d(dtype=wp.uint16), # (H, W) linear, 16-bit
    out_dirt: wp.array2d(dtype=wp.uint16),      # (H, W) linear, 16-bit: dirt, else the dirt layers' sum
    out_channels: wp.array3d(dtype=wp.uint16),  # (H, W, C) linear 16-bit copies of the channels
    row0: int,                                  # first row of this launch (launches in row bands)
):
    """The look of :func:`stainbake.bake.maps.composite` (its host reference), per texel: the
    albedo 8-bit sRGB, the data maps 16-bit linear (:mod:`stainbake.asset.images`)."""
    y, x = wp.tid()
    y = y + row0
    layers = tint_channel.shape[0]
    dirty = float(0.0)
    raw = float(0.0)
    for t in range(layers):
        if tint_dirt[t] != 0:
            amount = channel_or_zero(stain, y, x, tint_channel[t])
            raw = raw + amount
            dirty = dirty + wp.clamp(look.strength * amount, 0.0, 1.0)
    dirty = wp.min(dirty, 1.0)
    dirt = wp.min(raw, 1.0)
    if channel[0] >= 0:
        dirt = channel_or_zero(stain, y, x, channel[0])
    wet = channel_or_zero(stain, y, x, channel[1])
    flow = channel_or_zero(stain, y, x, channel[2])
    b = base[y, x]
    c = wp.vec3(wp.clamp(b[0], 0.0, 1.0), wp.clamp(b[1], 0.0, 1.0), wp.clamp(b[2], 0.0, 1.0))
    c = c + look.wash_lightening * flow * (1.0 - dirty) * (wp.vec3(1.0, 1.0, 1.0) - c)
    for t in range(layers):
        scale = float(1.0)
        if tint_dirt[t] != 0:
            scale = look.strength
        a = wp.clamp(scale * channel_or_zero(stain, y, x, tint_channel[t]), 0.0, 1.0)
        c = c + (tint_color[t] - c) * a
    c = c * (1.0 - look.wet_darkening * wet)
    rough = look.roughness_clean + (look.roughness_dirty - look.roughness_clean) * dirty
    rough = rough + (look.roughness_wet - rough) * wet
    for k in range(3):
        out_albedo[y, x, k] = to_byte(srgb_encode(c[k]))
    out_roughness[y, x] = to_word(rough)
    out_dirt[y, x] = to_word(dirt)
    for k in range(stain.shape[2]):
        out_channels[y, x, k] = to_word(stain[y, x, k])
