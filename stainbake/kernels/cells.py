"""The neighbour search's cell grid: the particles sorted by cell every substep, each cell's run.

Cells are cubes of side ``cell`` (>= h, so a particle's neighbours lie in the 3 x 3 x 3 cells
around its own) from ``origin``, hashed into ``dim``^3 keys by wrapping each index (cells
``dim`` apart share a key; the distance test sorts them out).  :func:`cell_keys` keys every slot
(free slots get ``free_key`` = dim^3 and sort last), a radix sort orders the sorted positions
(``order[k]``: the slot at sorted position k) and :func:`cell_bounds` records each occupied
cell's first and one-past-last sorted position (``start`` is -1 for an empty cell).

A neighbour walk visits the 9 rows of 3 cells along z around a particle's cell
(:func:`row_span`): a row's cells have consecutive keys, so its particles are one contiguous
run of sorted positions, 9 runs in all instead of 27 cells, with no index array between the walk
and the particles: per-particle state the walk reads is packed in sorted order
(:mod:`stainbake.kernels.sph`), so each run is read front to back.  The threads of a warp that
share a cell walk the same runs in step, so their loads fall on the same addresses.  (Walking
only the part of each row the support sphere reaches, ~160 candidates instead of ~220, was
measured: no faster on the CPU or an H100, where the threads of a cell then walk different runs.)

    for seg in range(cells.segments):                  # a run-time bound: not unrolled
        span = row_span(cells, q, seg // 2, seg % 2)
        for j in range(span[0], span[1]):             # candidates' sorted positions
            ...

(Constant loops over the rows would be unrolled 18 times by Warp: measured 1.7x slower forces
on an H100, whose code then carried 18 copies of its rare fallback walk.)

At small counts (up to :data:`BLOCK_SORT_MAX_SLOTS` slots; ``Particles.use_block_sort``) one
thread block can sort instead of the radix sort's four launches (:func:`block_sort_kernel`),
meant for CUDA, where the radix sort is a quarter of an 8k substep: each slot's key and slot
packed in one int64 (:func:`cell_keys_block`), so the unstable bitonic sort of ``wp.tile_sort``
gives the radix sort's order (by key, then slot) to the bit; the same block records the cells'
runs and packs the positions, and only the cells the last build occupied are cleared (``start``
is -1 everywhere else).  BENCHMARKS.md, optimisation log 28.
"""

import warp as wp


@wp.struct
class Cells:
    """A cell grid over the particle slots (rebuilt every substep)."""

    origin: wp.vec3                   # lower corner of cell (0, 0, 0), m
    inv_cell: float                   # 1 / cell side, 1/m
    dim: int                          # cells per axis before the indices wrap
    free_key: int                     # dim^3: the key of a free slot (sorts last)
    segments: int                     # runs a walk visits: 18 (9 rows, each in up to 2 runs)
    keys: wp.array(dtype=int)         # (2 n,) each sorted position's cell key (radix scratch beyond n)
    order: wp.array(dtype=int)        # (2 n,) the slot at each sorted position (radix scratch beyond n)
    start: wp.array(dtype=int)        # (dim^3,) first sorted position of each cell, -1: empty
    end: wp.array(dtype=int)          # (dim^3,) one past its last (valid where start >= 0)
    packed: wp.array(dtype=wp.int64)  # (tile,) the block sort's (key << 32 | slot); (1,) unused


#: The largest slot count the block sort takes (a power of two): its tile of ``tile`` int64
#: keys and int8 payloads (9 B a slot) must fit one block's shared memory (227 KB on an H100).
BLOCK_SORT_MAX_SLOTS = 16384
#: Threads of the block sort's one block, at most (:func:`block_sort_threads`).
BLOCK_SORT_THREADS = 1024
#: The largest tile the block sort runs on :data:`BLOCK_SORT_THREADS` threads; a larger one takes
#: half as many per doubling.  An H100 refused the 8192-slot tile on 1024 threads (CUDA error
#: 701, too many resources: read as registers, which grow with the slots each thread holds).
BLOCK_SORT_FULL_TILE = 4096
#: Bytes of shared memory the block sort takes a tile slot.
BLOCK_SORT_SHARED_BYTES = 9
PACKED_LAST = wp.constant(wp.int64(0x7FFFFFFFFFFFFFFF))    # pads the tile beyond n: sorts last
SLOT_BITS = wp.constant(wp.int64(32))
SLOT_MASK = wp.constant(wp.int64(0xFFFFFFFF))


def block_sort_tile(n: int, max_shared_bytes: int) -> int:
    """The block sort's tile for ``n`` slots (the next power of two, at least 32), or 0 where it
    is over :data:`BLOCK_SORT_MAX_SLOTS` or its tile would not fit ``max_shared_bytes``."""
    tile = max(32, 1 << max(0, int(n) - 1).bit_length())
    if tile > BLOCK_SORT_MAX_SLOTS or tile * BLOCK_SORT_SHARED_BYTES > max_shared_bytes:
        return 0
    return tile


def block_sort_threads(tile: int) -> int:
    """Threads of the block sort's one block for a ``tile``-slot tile: :data:`BLOCK_SORT_THREADS`,
    halved for each doubling past :data:`BLOCK_SORT_FULL_TILE`."""
    return BLOCK_SORT_THREADS * min(BLOCK_SORT_FULL_TILE, tile) // tile


@wp.func
def wrap(i: int, dim: int) -> int:
    """i mod dim in [0, dim)."""
    r = i % dim
    if r < 0:
        r += dim
    return r


@wp.func
def cell_key(cells: Cells, i: int, j: int, k: int) -> int:
    """Key of cell (i, j, k) (any integers: wrapped into [0, dim)^3)."""
    d = cells.dim
    return (wrap(i, d) * d + wrap(j, d)) * d + wrap(k, d)


@wp.func
def grid_point(cells: Cells, x: wp.vec3) -> wp.vec3:
    """x in cell units from the origin (cell (i, j, k) spans [i, i + 1) x ...)."""
    return (x - cells.origin) * cells.inv_cell


@wp.func
def slot_key(cells: Cells, x: wp.array(dtype=wp.vec3), alive: wp.array(dtype=int), s: int) -> int:
    """The key of slot s's cell; free_key for a free slot or a non-finite position."""
    xs = x[s]
    if alive[s] == 0 or not wp.isfinite(xs):
        return cells.free_key
    q = grid_point(cells, xs)
    return cell_key(cells, int(wp.floor(q[0])), int(wp.floor(q[1])), int(wp.floor(q[2])))


@wp.kernel(enable_backward=False)
def cell_keys(cells: Cells, x: wp.array(dtype=wp.vec3), alive: wp.array(dtype=int)):
    """keys[s] = the key of slot s's cell (free_key for a free slot or a non-finite position),
    order[s] = s: the radix sort's input."""
    s = wp.tid()
    cells.order[s] = s
    cells.keys[s] = slot_key(cells, x, alive, s)


@wp.kernel(enable_backward=False)
def cell_bounds(cells: Cells, n: int):
    """After the sort: start[key] / end[key] of each occupied cell's run of sorted positions
    (start was set to -1 everywhere before)."""
    k = wp.tid()
    key = cells.keys[k]
    if key == cells.free_key:
        return
    if k == 0 or cells.keys[k - 1] != key:
        cells.start[key] = k
    if k == n - 1 or cells.keys[k + 1] != key:
        cells.end[key] = k + 1


@wp.kernel(enable_backward=False)
def cell_keys_block(cells: Cells, x: wp.array(dtype=wp.vec3), alive: wp.array(dtype=int), n: int):
    """The block sort's input, one thread a tile slot s: packed[s] = key << 32 | s
    (:func:`slot_key`), PACKED_LAST beyond n; and start = -1 at the cell of sorted position s
    in the last build (keys still holds it), so no cell of the last build stays marked."""
    s = wp.tid()
    if s >= n:
        cells.packed[s] = PACKED_LAST
        return
    old = cells.keys[s]
    if old >= 0 and old < cells.free_key:
        cells.start[old] = -1
    cells.packed[s] = (wp.int64(slot_key(cells, x, alive, s)) << SLOT_BITS) | wp.int64(s)


_BLOCK_SORTS: dict[int, object] = {}


def block_sort_kernel(tile: int):
    """The one-block kernel that sorts ``tile`` packed keys (``packed_keys``: ``cells.packed``, a
    power of two) in shared memory and writes keys / order by sorted position, each occupied
    cell's start / end and, when ``pack`` is 1, pos4[k] = (x of the slot at k, 0) (as
    sph.pack_positions).  Launch with
    ``wp.launch_tiled(kernel, dim=[1], ..., block_dim=block_sort_threads(tile))``."""
    if tile not in _BLOCK_SORTS:
        @wp.kernel(enable_backward=False, module=f"stainbake_block_sort_{tile}")
        def sort_cells_in_block(cells: Cells, packed_keys: wp.array(dtype=wp.int64), n: int,
                                x: wp.array(dtype=wp.vec3), pack: int, pos4: wp.array(dtype=wp.vec4)):
            _block, lane = wp.tid()
            packed = wp.tile_load(packed_keys, shape=tile)      # (a struct's array cannot be tiled)
            payload = wp.tile_zeros(shape=tile, dtype=wp.int8)
            wp.tile_sort(packed, payload)
            k = lane
            while k < n:
                key = int(packed[k] >> SLOT_BITS)
                slot = int(packed[k] & SLOT_MASK)
                cells.keys[k] = key
                cells.order[k] = slot
                if key != cells.free_key:
                    if k == 0 or int(packed[k - 1] >> SLOT_BITS) != key:
                        cells.start[key] = k
                    if k == n - 1 or int(packed[k + 1] >> SLOT_BITS) != key:
                        cells.end[key] = k + 1
                if pack != 0:
                    xi = x[slot]
                    pos4[k] = wp.vec4(xi[0], xi[1], xi[2], 0.0)
                k += wp.block_dim()

        _BLOCK_SORTS[tile] = sort_cells_in_block
    return _BLOCK_SORTS[tile]


@wp.func
def row_span(cells: Cells, q: wp.vec3, row: int, part: int) -> wp.vec2i:
    """Sorted positions [first, last) of the particles in row ``row`` (0..8: x offset row // 3 - 1,
    y offset row % 3 - 1 from the cell of q, in cell units (:func:`grid_point`)) of 3 cells along
    z (q's and the two beside it); (0, 0) when they are empty.  A row whose z indices wrap (a
    domain longer than dim cells) is two runs: ``part`` 0 and 1 (part 1 is empty otherwise)."""
    ck = int(wp.floor(q[2]))
    a = int(wp.floor(q[0])) + row // 3 - 1
    b = int(wp.floor(q[1])) + row % 3 - 1
    d = cells.dim
    z0 = wrap(ck - 1, d)
    z1 = wrap(ck + 1, d)
    lo = z0
    hi = z1
    if z0 > z1:                     # wrapped: [z0, dim) then [0, z1]
        if part == 0:
            hi = d - 1
        else:
            lo = 0
    elif part == 1:
        return wp.vec2i(0, 0)
    base = (wrap(a, d) * d + wrap(b, d)) * d
    first = int(-1)
    last = int(0)
    for z in range(lo, hi + 1):
        st = cells.start[base + z]
        if st >= 0:
            if first < 0:
                first = st
            last = cells.end[base + z]
    if first < 0:
        return wp.vec2i(0, 0)
    return wp.vec2i(first, last)
