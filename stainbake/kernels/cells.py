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

On CUDA (``Particles.use_count_sort``; grids of at most :data:`COUNT_SORT_MAX_CELLS` cells,
``solver.counting_sort_on``) a counting sort takes the radix sort's place: a count per cell,
one scan and two scatters build the same grid to the bit (:func:`count_cells`,
:func:`scatter_by_cell`, :func:`place_by_cell`) in fewer launches than the radix sort's passes
over the keys' bits, each of which is latency-bound at small counts (a quarter of an 8k
substep).  Measured faster on an H100 from 8k to 1.1 M slots.  BENCHMARKS.md, logs 28 and 30.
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
    keys: wp.array(dtype=int)         # (2 n,) each sorted position's cell key; beyond n the radix
                                      # sort's scratch, or the counting sort's key of each slot
    order: wp.array(dtype=int)        # (2 n,) the slot at each sorted position; beyond n the radix
                                      # sort's scratch, or the counting sort's unordered runs
    start: wp.array(dtype=int)        # (dim^3,) first sorted position of each cell, -1: empty
    end: wp.array(dtype=int)          # (dim^3,) one past its last (valid where start >= 0)
    counts: wp.array(dtype=int)       # (F + n,) the counting sort's: a count per key, then a
                                      # free flag per slot (F = free_key + 1); (1,) unused
    offsets: wp.array(dtype=int)      # (F + n,) their exclusive scan; (1,) unused
    rank: wp.array(dtype=int)         # (n,) each live slot's place in its cell's run; (1,) unused


#: On CUDA, the counting sort (:func:`count_cells`) replaces the radix sort on grids of at most
#: this many cells (its scan reads and writes every cell each build, the radix path only clears
#: them): 128^3, a bake's default ``hash_grid_dim`` and the largest grid timed (BENCHMARKS.md, log 30).
COUNT_SORT_MAX_CELLS = 128 ** 3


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


@wp.func
def free_flag(cells: Cells, s: int) -> int:
    """Index of slot s's free flag in the counting sort's counts / offsets (after the dim^3 + 1
    cell counts)."""
    return cells.free_key + 1 + s


@wp.kernel(enable_backward=False)
def count_cells(cells: Cells, x: wp.array(dtype=wp.vec3), alive: wp.array(dtype=int), n: int):
    """The counting sort's first pass, one thread a slot s: keys[n + s] = its key
    (:func:`slot_key`); a live slot adds 1 to counts[key] and keeps the count it found in
    rank[s] (its place in the cell's run, in no set order), a free one sets counts[F + s] = 1
    (F = free_key + 1; counts[:F] is all 0 on entry, counts[free_key] stays 0); and start = -1
    at the cell of sorted position s in the last build (keys[:n] still holds it), so no cell of
    the last build stays marked."""
    s = wp.tid()
    old = cells.keys[s]
    if old >= 0 and old < cells.free_key:
        cells.start[old] = -1
    key = slot_key(cells, x, alive, s)
    cells.keys[n + s] = key
    if key == cells.free_key:
        cells.counts[free_flag(cells, s)] = 1
    else:
        cells.counts[free_flag(cells, s)] = 0
        cells.rank[s] = wp.atomic_add(cells.counts, key, 1)


@wp.kernel(enable_backward=False)
def scatter_by_cell(cells: Cells, n: int):
    """After the exclusive scan of counts into offsets (offsets[key]: the cell's first sorted
    position): order[n + offsets[key] + rank[s]] = s for each live slot s, each cell's slots in
    its run in the order the counts were taken."""
    s = wp.tid()
    key = cells.keys[n + s]
    if key != cells.free_key:
        cells.order[n + cells.offsets[key] + cells.rank[s]] = s


@wp.kernel(enable_backward=False)
def place_by_cell(cells: Cells, n: int, x: wp.array(dtype=wp.vec3), pack: int,
                  pos4: wp.array(dtype=wp.vec4)):
    """The counting sort's last pass, one thread a slot s: its sorted position k (a live slot:
    its cell's first position + the cell's slots below s, counted in the scattered run, so the
    radix sort's stable order, by key, then slot; a free slot: offsets[F + s], the live count
    plus the free slots below s), keys[k] and order[k]; the first of a cell writes its
    start / end and every one clears counts[key] for the next build; ``pack`` 1: pos4[k] = (x of
    s, 0) (as sph.pack_positions)."""
    s = wp.tid()
    key = cells.keys[n + s]
    k = int(0)
    if key == cells.free_key:
        k = cells.offsets[free_flag(cells, s)]
    else:
        first = cells.offsets[key]
        last = cells.offsets[key + 1]          # key + 1 <= free_key, whose offset is the live count
        below = int(0)
        for j in range(first, last):
            if cells.order[n + j] < s:
                below += 1
        k = first + below
        if below == 0:
            cells.start[key] = first
            cells.end[key] = last
        cells.counts[key] = 0
    cells.keys[k] = key
    cells.order[k] = s
    if pack != 0:
        xs = x[s]
        pos4[k] = wp.vec4(xs[0], xs[1], xs[2], 0.0)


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
