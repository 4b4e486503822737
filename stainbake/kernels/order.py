"""Particle order: sort the particle slots by grid cell, and keep the stack of free slots.

Neighbour loops read the state of every particle in the 27 cells around one particle.  When the
slots are in emission order those reads are scattered over the whole arrays; sorted by cell (in
Morton order, so nearby cells are nearby in memory too) they fall in a few cache lines.  At the
start of each chunk of substeps :func:`cell_keys` gives every slot its key, a radix sort orders
them (free slots last), and :func:`gather` permutes each per-particle array.

Free slots live on a stack: :func:`free_stack_from_sorted` rebuilds it after a sort (lowest free
slot on top), rain emission pops from it and particle deaths push onto it, so no substep scans
all slots to find free ones.
"""

from typing import Any

import warp as wp

#: Key of a free slot: after every cell key (30-bit Morton codes), so free slots sort last.
FREE_KEY = wp.constant(0x7FFFFFFF)
MORTON_AXIS = wp.constant(1023)      # 10 bits per axis


@wp.func
def spread_bits(v: int) -> int:
    """Bits b9..b0 of v moved to positions 3 b (a 30-bit Morton code's share of one axis)."""
    x = v & 0x3FF
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    x = (x | (x << 2)) & 0x09249249
    return x


@wp.func
def morton_key(i: int, j: int, k: int) -> int:
    return (spread_bits(i) << 2) | (spread_bits(j) << 1) | spread_bits(k)


@wp.func
def parked_position(park: wp.vec3, spacing: float, i: int) -> wp.vec3:
    """A free slot's position: its own cell of a lattice (``spacing`` m) starting at ``park``,
    far outside the domain."""
    return park + spacing * wp.vec3(float(i % 64), float((i // 64) % 64), float(i // 4096))


@wp.kernel(enable_backward=False)
def cell_keys(lower: wp.vec3, inv_cell: float, park: wp.vec3, park_spacing: float,
              x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), alive: wp.array(dtype=int),
              keys: wp.array(dtype=int), perm: wp.array(dtype=int)):
    """Sort key of each slot: the Morton code of its cell (size 1 / inv_cell m, from the domain's
    lower corner, clamped to 1024 per axis), FREE_KEY for a free slot.  A live particle whose
    state is not finite is quarantined here (status 2, parked) so no NaN reaches the hash grid;
    the substep's `finish` books what it carried as lost and frees the slot."""
    i = wp.tid()
    perm[i] = i
    status = alive[i]
    if status == 0:
        keys[i] = FREE_KEY
        return
    if status == 1 and not (wp.isfinite(x[i]) and wp.isfinite(v[i])):
        alive[i] = 2
        x[i] = parked_position(park, park_spacing, i)
        v[i] = wp.vec3(0.0, 0.0, 0.0)
    q = (x[i] - lower) * inv_cell
    ci = wp.clamp(int(wp.floor(q[0])), 0, MORTON_AXIS)
    cj = wp.clamp(int(wp.floor(q[1])), 0, MORTON_AXIS)
    ck = wp.clamp(int(wp.floor(q[2])), 0, MORTON_AXIS)
    keys[i] = morton_key(ci, cj, ck)


@wp.kernel(enable_backward=False)
def free_stack_from_sorted(keys: wp.array(dtype=int), n: int, stack: wp.array(dtype=int),
                           top: wp.array(dtype=int)):
    """After the sort (occupied slots 0..L-1, free slots L..n-1): stack[n-1-k] = k for each free
    slot k, so the stack's top (stack[top-1]) is slot L; top = n - L."""
    k = wp.tid()
    free = keys[k] == FREE_KEY
    if free:
        stack[n - 1 - k] = k
        if k == 0:
            top[0] = n
    elif k == n - 1 or keys[k + 1] == FREE_KEY:
        top[0] = n - 1 - k


@wp.kernel(enable_backward=False)
def gather(perm: wp.array(dtype=int), src: wp.array(dtype=Any), dst: wp.array(dtype=Any)):
    """dst[k] = src[perm[k]] (any element type)."""
    k = wp.tid()
    dst[k] = src[perm[k]]


@wp.func
def pop_free_slot(stack: wp.array(dtype=int), top: wp.array(dtype=int)) -> int:
    """Take a free slot from the stack, or -1 when it is empty.  Safe for many threads at once:
    each decrement that finds the stack empty is undone, so at most ``top`` pops succeed and no
    two get the same entry."""
    old = wp.atomic_sub(top, 0, 1)
    if old <= 0:
        wp.atomic_add(top, 0, 1)
        return -1
    return stack[old - 1]


@wp.func
def push_free_slot(stack: wp.array(dtype=int), top: wp.array(dtype=int), i: int):
    """Give slot i back (never in the same kernel as a pop)."""
    slot = wp.atomic_add(top, 0, 1)
    stack[slot] = i
