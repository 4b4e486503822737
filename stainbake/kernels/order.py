"""Particle order: sort the particle slots by grid cell, and keep the stack of free slots.

Neighbour loops read the state of every particle in the cells around one particle.  When the
slots are in emission order those reads are scattered over the whole arrays; sorted by cell
they fall in a few cache lines.  At the start of each chunk of substeps :func:`quarantine`
parks any particle whose state is not finite, the substep's cell grid
(:mod:`stainbake.kernels.cells`) sorts the slots by cell (free slots last) and :func:`gather`
permutes each per-particle array into that order, so the grid's sorted positions and the slots
agree until the particles move on.

Free slots live on a stack: :func:`free_stack_from_sorted` rebuilds it after a sort (lowest free
slot on top), rain emission pops from it and particle deaths push onto it, so no substep scans
all slots to find free ones.
"""

from typing import Any

import warp as wp


@wp.func
def parked_position(park: wp.vec3, spacing: float, i: int) -> wp.vec3:
    """A free slot's position: its own cell of a lattice (``spacing`` m) starting at ``park``,
    far outside the domain."""
    return park + spacing * wp.vec3(float(i % 64), float((i // 64) % 64), float(i // 4096))


@wp.kernel(enable_backward=False)
def quarantine(park: wp.vec3, park_spacing: float, x: wp.array(dtype=wp.vec3),
               v: wp.array(dtype=wp.vec3), alive: wp.array(dtype=int)):
    """A live particle whose state is not finite gets status 2 and is parked, so no NaN reaches
    the cell grid; the substep's `finish` books what it carried as lost and frees the slot."""
    i = wp.tid()
    if alive[i] == 1 and not (wp.isfinite(x[i]) and wp.isfinite(v[i])):
        alive[i] = 2
        x[i] = parked_position(park, park_spacing, i)
        v[i] = wp.vec3(0.0, 0.0, 0.0)


@wp.kernel(enable_backward=False)
def free_stack_from_sorted(keys: wp.array(dtype=int), free_key: int, n: int, stack: wp.array(dtype=int),
                           top: wp.array(dtype=int)):
    """After the sort (occupied slots 0..L-1, free slots L..n-1, keyed ``free_key``):
    stack[n-1-k] = k for each free slot k, so the stack's top (stack[top-1]) is slot L;
    top = n - L."""
    k = wp.tid()
    free = keys[k] == free_key
    if free:
        stack[n - 1 - k] = k
        if k == 0:
            top[0] = n
    elif k == n - 1 or keys[k + 1] == free_key:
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
