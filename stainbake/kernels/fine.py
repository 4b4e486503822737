"""Warp functions of the fine stain store (:mod:`stainbake.fine`): a sparse set of surface
entries at texel resolution, keyed by (fine cell, normal layer).

Layout.  Fine cell (i, j, k) of edge ``cell`` m has its centre at ``origin + cell (i, j, k)``;
cells are grouped in blocks of BLOCK^3; an entry is (cell, layer) with layer l in 0..5 the
axis directions +x, -x, +y, -y, +z, -z.  Entries are sorted by (block, cell in block, layer);
``block_start[b] .. block_start[b + 1]`` are block b's entries and ``local[e]`` is entry e's key
inside its block, ``(cell in block) * 6 + layer``, so a lookup is one directory read and a
binary search over a block's few entries.

Mapping.  A surface point x with unit normal n belongs to its nearest fine cell and to layer
l with weight ``layer_weight(n, l)`` = max(0, +-n_axis)^2 (the six weights sum to 1; those
below 1 % are dropped and the rest renormalised; opposite normals share no layer, so the two
faces of a thin sheet stay apart).  Amounts are splatted to
the nearest cell with those weights; a read is the trilinear, area-weighted ratio
sum w_tri w_l S / sum w_tri w_l A over the 8 corners and the point's layers.  A point that may
lie off the surface by up to half a cell (the drops' footprints) is splatted to its column, the
cells half a cell along its normal either side, in proportion to their entries' areas.
"""

from __future__ import annotations

import warp as wp

from stainbake.kernels.field import trilinear_weight

BLOCK = wp.constant(8)
LAYERS = wp.constant(6)


@wp.struct
class FineGrid:
    origin: wp.vec3                      # centre of fine cell 0, m
    inv_cell: float                      # 1 / cell edge, 1/m
    nx: int                              # cells per axis
    ny: int
    nz: int
    bx: int                              # blocks per axis
    by: int
    bz: int
    block_start: wp.array(dtype=int)     # (blocks + 1,) first entry of each block
    local: wp.array(dtype=int)           # (K,) key inside the block: cell_in_block * 6 + layer
    area: wp.array(dtype=float)          # (K,) surface area of the entry, m^2 (layer-weighted)


MIN_WEIGHT = wp.constant(0.01)


@wp.func
def layer_weight(n: wp.vec3, layer: int) -> float:
    """Weight of layer ``layer`` (0..5: +x, -x, +y, -y, +z, -z) for unit normal n, before
    normalisation: max(0, +-n_axis)^2, 0 below MIN_WEIGHT (those layers get no entry)."""
    c = n[layer // 2]
    if layer % 2 == 1:
        c = -c
    w = wp.max(c, 0.0) * wp.max(c, 0.0)
    return wp.where(w < MIN_WEIGHT, 0.0, w)


@wp.func
def entry_of(g: FineGrid, i: int, j: int, k: int, layer: int) -> int:
    """Entry index of (cell (i, j, k), layer), -1 when the store has none."""
    if i < 0 or j < 0 or k < 0 or i >= g.nx or j >= g.ny or k >= g.nz:
        return -1
    b = ((i // BLOCK) * g.by + (j // BLOCK)) * g.bz + (k // BLOCK)
    key = (((i % BLOCK) * BLOCK + (j % BLOCK)) * BLOCK + (k % BLOCK)) * LAYERS + layer
    lo = g.block_start[b]
    hi = g.block_start[b + 1]
    while lo < hi:
        mid = (lo + hi) // 2
        v = g.local[mid]
        if v == key:
            return mid
        if v < key:
            lo = mid + 1
        else:
            hi = mid
    return -1


@wp.func
def nearest_cell(g: FineGrid, x: wp.vec3) -> wp.vec3i:
    q = (x - g.origin) * g.inv_cell
    return wp.vec3i(int(wp.floor(q[0] + 0.5)), int(wp.floor(q[1] + 0.5)), int(wp.floor(q[2] + 0.5)))


@wp.func
def entry_near(g: FineGrid, c: wp.vec3i, layer: int) -> int:
    """The entry of (cell c, layer), else of the first of its 26 neighbours that has one (a
    sliver of surface no mesh sample fell in), else -1."""
    e = entry_of(g, c[0], c[1], c[2], layer)
    if e >= 0:
        return e
    for o in range(27):
        if o != 13:
            e = entry_of(g, c[0] + o // 9 - 1, c[1] + (o // 3) % 3 - 1, c[2] + o % 3 - 1, layer)
            if e >= 0:
                return e
    return -1


@wp.func
def splat(g: FineGrid, values: wp.array(dtype=float), x: wp.vec3, n: wp.vec3, amount: float) -> int:
    """Add ``amount`` at surface point x (normal n) to ``values`` (K,), split over its layers at
    its nearest cell (:func:`entry_near`); returns how many layers found no entry (0 when all
    landed: nothing is lost but what falls off the store)."""
    c = nearest_cell(g, x)
    total = float(0.0)
    for layer in range(6):
        total += layer_weight(n, layer)
    missed = int(0)
    for layer in range(6):
        w = layer_weight(n, layer)
        if w > 0.0:
            e = entry_near(g, c, layer)
            if e >= 0:
                wp.atomic_add(values, e, amount * w / total)
            else:
                missed += 1
    return missed


#: A point may lie off the surface by up to half a cell (a drop's footprint point in its face's
#: plane, away from a curved or faceted surface) and round to the cell beside the one the surface
#: crosses; its *column* is the cells nearest x - n cell / 2, x and x + n cell / 2, which holds the
#: surface's entries there however the surface is split between two cells along its normal.
COLUMN = wp.constant(3)


@wp.func
def column_entry(g: FineGrid, x: wp.vec3, n: wp.vec3, layer: int, k: int) -> int:
    """The entry of ``layer`` in cell k (0..COLUMN-1) of the column at x along n (unit); -1 where
    that cell has none or repeats an earlier cell of the column."""
    h = 0.5 / g.inv_cell
    low = nearest_cell(g, x - h * n)
    mid = nearest_cell(g, x)
    c = low
    if k == 1:
        c = mid
        if c[0] == low[0] and c[1] == low[1] and c[2] == low[2]:
            return -1
    elif k == 2:
        c = nearest_cell(g, x + h * n)
        if (c[0] == low[0] and c[1] == low[1] and c[2] == low[2]) or (c[0] == mid[0] and c[1] == mid[1] and c[2] == mid[2]):
            return -1
    return entry_of(g, c[0], c[1], c[2], layer)


@wp.func
def column_area(g: FineGrid, x: wp.vec3, n: wp.vec3, layer: int) -> float:
    """The summed area (m^2) of the column's entries of ``layer`` (0 where it has none)."""
    total = float(0.0)
    for k in range(COLUMN):
        e = column_entry(g, x, n, layer, k)
        if e >= 0:
            total += g.area[e]
    return total


@wp.func
def splat_column(g: FineGrid, values: wp.array(dtype=float), x: wp.vec3, n: wp.vec3, amount: float) -> int:
    """:func:`splat` for a point up to half a cell off the surface: each layer's share goes to the
    entries of the point's column in proportion to their areas (the same amount per area in the
    cells the surface is split between), else to :func:`entry_near`; returns how many layers
    found no entry."""
    total = float(0.0)
    for layer in range(6):
        total += layer_weight(n, layer)
    missed = int(0)
    for layer in range(6):
        wl = layer_weight(n, layer)
        if wl > 0.0:
            share = amount * wl / total
            a = column_area(g, x, n, layer)
            if a > 0.0:
                for k in range(COLUMN):
                    e = column_entry(g, x, n, layer, k)
                    if e >= 0:
                        wp.atomic_add(values, e, share * g.area[e] / a)
            else:
                e = entry_near(g, nearest_cell(g, x), layer)
                if e >= 0:
                    wp.atomic_add(values, e, share)
                else:
                    missed += 1
    return missed


@wp.func
def read(g: FineGrid, values: wp.array(dtype=float), x: wp.vec3, n: wp.vec3) -> float:
    """Amount per area (values' unit / m^2) at surface point x with normal n: the trilinear,
    layer- and area-weighted ratio of the 8 corners' entries; 0 where none holds surface."""
    return read_or(g, values, x, n, 0.0)


@wp.func
def read_or(g: FineGrid, values: wp.array(dtype=float), x: wp.vec3, n: wp.vec3, default: float) -> float:
    """:func:`read`, with ``default`` where no corner entry holds surface."""
    q = (x - g.origin) * g.inv_cell
    i0 = int(wp.floor(q[0]))
    j0 = int(wp.floor(q[1]))
    k0 = int(wp.floor(q[2]))
    fx = q[0] - float(i0)
    fy = q[1] - float(j0)
    fz = q[2] - float(k0)
    num = float(0.0)
    den = float(0.0)
    for corner in range(8):
        dx = corner & 1
        dy = (corner >> 1) & 1
        dz = (corner >> 2) & 1
        w = trilinear_weight(fx, fy, fz, corner)
        if w > 0.0:
            for layer in range(6):
                wl = layer_weight(n, layer)
                if wl > 0.0:
                    e = entry_of(g, i0 + dx, j0 + dy, k0 + dz, layer)
                    if e >= 0:
                        num += w * wl * values[e]
                        den += w * wl * g.area[e]
    if den > 0.0:
        return num / den
    return default


@wp.kernel(enable_backward=False)
def splat_points(g: FineGrid, values: wp.array(dtype=float), points: wp.array(dtype=wp.vec3),
                 normals: wp.array(dtype=wp.vec3), amounts: wp.array(dtype=float),
                 missed: wp.array(dtype=int)):
    i = wp.tid()
    m = splat(g, values, points[i], normals[i], amounts[i])
    if m > 0:
        wp.atomic_add(missed, 0, m)


@wp.kernel(enable_backward=False)
def read_points(g: FineGrid, values: wp.array(dtype=float), points: wp.array(dtype=wp.vec3),
                normals: wp.array(dtype=wp.vec3), out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = read(g, values, points[i], normals[i])
