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
def layer_total(n: wp.vec3) -> float:
    """The sum of unit normal n's six :func:`layer_weight` (what they are normalised by)."""
    total = float(0.0)
    for layer in range(6):
        total += layer_weight(n, layer)
    return total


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
    total = layer_total(n)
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
COLUMN = wp.constant(3)                 # cells in a column


@wp.func
def same_cell(a: wp.vec3i, b: wp.vec3i) -> bool:
    return a[0] == b[0] and a[1] == b[1] and a[2] == b[2]


@wp.func
def column(g: FineGrid, x: wp.vec3, n: wp.vec3, layer: int):
    """The entries of ``layer`` in the column at x along n (unit): (wp.vec3i of the entries of
    the cells nearest x - n cell / 2, x, x + n cell / 2, -1 where a cell has none or repeats an
    earlier one; their summed area, m^2, 0 where the column has none)."""
    h = 0.5 / g.inv_cell
    low = nearest_cell(g, x - h * n)
    mid = nearest_cell(g, x)
    high = nearest_cell(g, x + h * n)
    e0 = entry_of(g, low[0], low[1], low[2], layer)
    e1 = int(-1)
    if not same_cell(mid, low):
        e1 = entry_of(g, mid[0], mid[1], mid[2], layer)
    e2 = int(-1)
    if not same_cell(high, low) and not same_cell(high, mid):
        e2 = entry_of(g, high[0], high[1], high[2], layer)
    area = float(0.0)
    if e0 >= 0:
        area += g.area[e0]
    if e1 >= 0:
        area += g.area[e1]
    if e2 >= 0:
        area += g.area[e2]
    return wp.vec3i(e0, e1, e2), area


@wp.func
def column_or_near(g: FineGrid, x: wp.vec3, n: wp.vec3, layer: int):
    """The surface's entries of ``layer`` at a point up to half a cell off it: its :func:`column`
    (entries, summed area m^2), or where the column holds none the entry of :func:`entry_near`
    alone (area 0 if there is none either)."""
    entries, a = column(g, x, n, layer)
    if a <= 0.0:
        e = entry_near(g, nearest_cell(g, x), layer)
        entries = wp.vec3i(e, -1, -1)
        if e >= 0:
            a = g.area[e]
    return entries, a


@wp.func
def splat_column(g: FineGrid, first: wp.array(dtype=float), second: wp.array(dtype=float), x: wp.vec3,
                 n: wp.vec3, amount_first: float, amount_second: float) -> int:
    """:func:`splat` of two amounts into two channels for a point up to half a cell off the
    surface (one column lookup for both): each layer's share goes to the entries of
    :func:`column_or_near` in proportion to their areas (the same amount per area in the cells
    the surface is split between); returns how many layers found no entry."""
    total = layer_total(n)
    missed = int(0)
    for layer in range(6):
        wl = layer_weight(n, layer)
        if wl > 0.0:
            entries, a = column_or_near(g, x, n, layer)
            if a > 0.0:
                for k in range(COLUMN):
                    e = entries[k]
                    if e >= 0:
                        wp.atomic_add(first, e, amount_first * wl / total * g.area[e] / a)
                        wp.atomic_add(second, e, amount_second * wl / total * g.area[e] / a)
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


# --- building the store's entries (stainbake.fine.FineStore.from_mesh) --------------------------

#: The R2 sequence's steps (Roberts 2018): a low-discrepancy sequence on the unit square (a face's
#: samples from their face's random shift cover it evenly: a cell's area to ~1/n, not 1/sqrt(n)).
R2 = (0.7548776662466927, 0.5698402909980532)
R2_1 = wp.constant(wp.float64(R2[0]))
R2_2 = wp.constant(wp.float64(R2[1]))


@wp.func
def face_of_sample(first: wp.array(dtype=wp.int64), faces: int, s: wp.int64) -> int:
    """The face whose samples hold sample s: the last f with first[f] <= s (faces with no
    samples share their successor's first and are passed over)."""
    lo = int(0)
    hi = faces
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if first[mid] <= s:
            lo = mid
        else:
            hi = mid
    return lo


@wp.kernel(enable_backward=False)
def sample_keys(tri: wp.array2d(dtype=wp.vec3d), first: wp.array(dtype=wp.int64),
                slot_first: wp.array(dtype=wp.int64), slots: wp.array(dtype=int),
                shift: wp.array(dtype=wp.vec2d), layers: wp.array2d(dtype=int),
                weights: wp.array2d(dtype=wp.float64), face_amount: wp.array(dtype=wp.float64),
                origin: wp.vec3d, cell: wp.float64, shape: wp.vec3i, by: int, bz: int,
                sample0: wp.int64, slot0: wp.int64, sentinel: wp.int64,
                keys: wp.array(dtype=wp.int64), amounts: wp.array(dtype=wp.float64)):
    """(chunk samples,): sample ``sample0 + tid`` of the mesh's stratified samples (face f's
    k-th: the R2 sequence from the face's ``shift``, uniform by area on triangle ``tri[f]``
    (F, 3) m) to the keys (block * BLOCK^3 * LAYERS + cell in block * LAYERS + layer) of its
    nearest cell at its face's ``slots[f]`` layers (``layers``, ``weights`` (F, 3), those with
    weight > 0 first), with amounts face_amount[f] (m^2 a sample) x weight; written at
    ``slot_first[f] + k slots[f] - slot0``; a sample outside the lattice writes ``sentinel``
    keys and 0.  In float64, the operations of the plain numpy method (tests/test_fine_store.py)."""
    i = wp.tid()
    s = sample0 + wp.int64(i)
    f = face_of_sample(first, first.shape[0] - 1, s)
    k = s - first[f]
    kf = wp.float64(k)
    a = shift[f][0] + kf * R2_1
    b = shift[f][1] + kf * R2_2
    r1 = a - wp.floor(a)
    r2 = b - wp.floor(b)
    root = wp.sqrt(r1)
    w0 = wp.float64(1.0) - root
    w1 = root * (wp.float64(1.0) - r2)
    w2 = root * r2
    p = w0 * tri[f, 0] + w1 * tri[f, 1] + w2 * tri[f, 2]
    ijk = wp.vec3i()
    inside = True
    for axis in range(3):
        c = int(wp.floor((p[axis] - origin[axis]) / cell + wp.float64(0.5)))
        ijk[axis] = c
        if c < 0 or c >= shape[axis]:
            inside = False
    out = slot_first[f] + k * wp.int64(slots[f]) - slot0
    block = wp.int64(((ijk[0] // BLOCK) * by + (ijk[1] // BLOCK)) * bz + (ijk[2] // BLOCK))
    local = (((ijk[0] % BLOCK) * BLOCK + (ijk[1] % BLOCK)) * BLOCK + (ijk[2] % BLOCK)) * LAYERS
    for slot in range(slots[f]):
        j = out + wp.int64(slot)
        if inside:
            keys[j] = block * wp.int64(BLOCK * BLOCK * BLOCK * LAYERS) + wp.int64(local + layers[f, slot])
            amounts[j] = face_amount[f] * weights[f, slot]
        else:
            keys[j] = sentinel
            amounts[j] = wp.float64(0.0)


@wp.kernel(enable_backward=False)
def run_heads(keys: wp.array(dtype=wp.int64), sentinel: wp.int64, heads: wp.array(dtype=int)):
    """(count,): 1 where a run of equal sorted keys starts (the sentinel's run excluded), else 0."""
    i = wp.tid()
    k = keys[i]
    heads[i] = wp.where(k != sentinel and (i == 0 or keys[i - 1] != k), 1, 0)


@wp.kernel(enable_backward=False)
def run_sums(keys: wp.array(dtype=wp.int64), amounts: wp.array(dtype=wp.float64), heads: wp.array(dtype=int),
             index: wp.array(dtype=int), count: int, out_keys: wp.array(dtype=wp.int64),
             out_amounts: wp.array(dtype=wp.float64)):
    """(count,): each run of equal sorted keys (``heads``, its place ``index`` = the exclusive
    scan of heads) to one key and the sum of its amounts, added in order (as numpy's reduceat)."""
    i = wp.tid()
    if heads[i] == 0:
        return
    k = keys[i]
    total = amounts[i]
    j = i + 1
    while j < count:
        if keys[j] != k:
            break
        total += amounts[j]
        j += 1
    out_keys[index[i]] = k
    out_amounts[index[i]] = total


@wp.func
def entry_centre(origin: wp.vec3d, cell: wp.float64, by: int, bz: int, block: int, local: int) -> wp.vec3d:
    """The centre (m, float64) of the cell of an entry of block ``block`` with key ``local``
    (as stainbake.fine.FineStore.entry_cells: origin + cell (block corner + cell in block))."""
    c = local // LAYERS
    i = (block // (by * bz)) * BLOCK + c // (BLOCK * BLOCK)
    j = ((block // bz) % by) * BLOCK + (c // BLOCK) % BLOCK
    k = (block % bz) * BLOCK + c % BLOCK
    return wp.vec3d(origin[0] + cell * wp.float64(i), origin[1] + cell * wp.float64(j),
                    origin[2] + cell * wp.float64(k))
