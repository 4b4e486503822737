"""One CPU bake on all cores: the neighbour passes split into parts run at once.

Warp's CPU backend runs a launch on one core, but a launch releases Python's GIL, so launches
from several threads run in parallel.  The passes split here (density, forces: 90 % of a
substep) write only their own particle's outputs; what they share are the run's counters (sums),
the substep's maxima (speed, acceleration) and the deepest penetration (a maximum), which Warp's
CPU atomics update without locking.  So each part but the first gets its own copy of those
three arrays, added or maxed into the run's after the launch: the results are the same to the
bit as one launch (each particle's sums are taken in the same order).  A part is every
``parts``-th block of ``sph.SPLIT_BLOCK`` slots (``sph.slot_of_thread``), so the parts share the live particles
evenly wherever they sit (a bake's slots are mostly free, sorted last).  CUDA launches are not split.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

from stainbake.errors import ConfigError
from stainbake.kernels.sph import SPLIT_BLOCK as BLOCK

#: Environment variable that caps the threads of one CPU bake (a batch gives each worker its share).
THREADS_ENV = "STAINBAKE_CPU_THREADS"
#: Fewer slots than this per part are not worth a thread.  (At 4096 the draft preset's 8000 slots
#: ran on one thread; at 2048 they take two: the 8k substep on 2 cores 0.63x, BENCHMARKS.md log 29.)
MIN_SLOTS_PER_THREAD = 2048
#: Grid fields blurred at once (:func:`map_in_threads`): each holds a few field-sized
#: temporaries, so more would cost memory for little (budget.STAIN_HOST_BYTES counts them).
BLUR_THREADS = 2


def cpu_threads() -> int:
    """Threads for one CPU bake: ``$STAINBAKE_CPU_THREADS`` if set (a whole number >= 1), else
    the cores this process may use.  Raises ConfigError for any other value."""
    value = os.environ.get(THREADS_ENV, "").strip()
    if value:
        try:
            threads = int(value)
        except ValueError:
            threads = 0
        if threads < 1:
            raise ConfigError(f"{THREADS_ENV}={value!r} is not a number of threads; set it to a whole "
                              "number of 1 or more, or unset it to use every core")
        return threads
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:                              # not on Linux
        return max(1, os.cpu_count() or 1)


class SplitLauncher:
    """Launches a neighbour pass (its third and fourth arguments ``part``, ``parts``) in
    ``threads`` parts at once, each with private copies of the shared arrays (``shared_sums``:
    added, ``shared_maxima``: maxed), merged into the originals after every launch."""

    def __init__(self, device, threads: int, shared_sums: list[wp.array], shared_maxima: list[wp.array]):
        self.device, self.threads = device, max(1, int(threads))
        self.sums, self.maxima = list(shared_sums), list(shared_maxima)
        self.copies = [{id(a): wp.zeros_like(a) for a in self.sums + self.maxima}
                       for _ in range(self.threads - 1)]
        self.pool = ThreadPoolExecutor(self.threads - 1) if self.threads > 1 else None
        self.loaded: set[str] = set()

    def parts(self, n: int) -> int:
        """How many parts ``n`` slots are split into."""
        return max(1, min(self.threads, n // MIN_SLOTS_PER_THREAD))

    def dims(self, n: int, parts: int) -> list[int]:
        """Threads of each part's launch: its blocks of BLOCK slots (the last may run past n:
        those threads return)."""
        if parts == 1:
            return [n]
        blocks = -(-n // BLOCK)
        return [-(-(blocks - part) // parts) * BLOCK for part in range(parts)]

    def launch(self, kernel, n: int, inputs: list) -> None:
        """``kernel`` over slots 0..n-1; ``inputs`` without (part, parts), inserted third."""
        parts = self.parts(n)
        if self.pool is None or parts == 1 or kernel.key not in self.loaded:
            wp.launch(kernel, dim=n, inputs=inputs[:2] + [0, 1] + inputs[2:], device=self.device)
            self.loaded.add(kernel.key)        # the first launch loads the module, alone
            return
        dims = self.dims(n, parts)

        def run(part: int) -> None:
            args = inputs if part == 0 else [self.copies[part - 1].get(id(a), a) for a in inputs]
            wp.launch(kernel, dim=dims[part], inputs=args[:2] + [part, parts] + args[2:], device=self.device)

        futures = [self.pool.submit(run, part) for part in range(1, parts)]
        run(0)
        for f in futures:
            f.result()
        self.merge(parts - 1)

    def merge(self, used: int) -> None:
        """Add (sums) or max (maxima) the first ``used`` copies into the shared arrays; zero them."""
        for copies in self.copies[:used]:
            for shared, combine in [(a, np.add) for a in self.sums] + [(a, np.maximum) for a in self.maxima]:
                mine = copies[id(shared)]
                out = shared.numpy()                     # CPU arrays: views, no copy
                combine(out, mine.numpy(), out=out)
                mine.zero_()


def map_in_threads(fn, items: list, most: int = BLUR_THREADS) -> list:
    """[fn(item) for item in items], run in up to ``most`` threads (and no more than
    :func:`cpu_threads`): for numpy and scipy.ndimage work, which releases the GIL.  Same
    results as the loop: each item is computed alone."""
    threads = max(1, min(most, cpu_threads(), len(items)))
    if threads == 1:
        return [fn(item) for item in items]
    with ThreadPoolExecutor(threads) as pool:
        return list(pool.map(fn, items))


def gaussian_blur(values: np.ndarray, sigma_cells: float, threads: int | None = None) -> np.ndarray:
    """``scipy.ndimage.gaussian_filter`` of ``values`` over its last three axes (sigma in cells,
    zero outside the grid; leading axes, e.g. a field's two sides, are not blurred), to the bit,
    in up to ``threads`` threads (default :func:`cpu_threads`): each 1D pass is split into slabs
    across another axis, so its lines are filtered at once with no copies (scipy.ndimage
    releases the GIL).  Returns a new array of ``values``' dtype."""
    from scipy.ndimage import gaussian_filter1d

    out = np.array(values, copy=True)
    if sigma_cells <= 1e-15:
        return out
    threads = max(1, cpu_threads() if threads is None else int(threads))
    spatial = list(range(out.ndim - 3, out.ndim))

    def filter_slab(view, axis):
        gaussian_filter1d(view, sigma_cells, axis=axis, output=view, mode="constant")

    with ThreadPoolExecutor(threads) as pool:
        for axis in spatial:
            across = max((a for a in range(out.ndim) if a != axis), key=lambda a: out.shape[a])
            bounds = np.linspace(0, out.shape[across], min(threads, out.shape[across]) + 1).astype(int)
            slabs = [out[(slice(None),) * across + (slice(a, b),)] for a, b in zip(bounds[:-1], bounds[1:])]
            list(pool.map(filter_slab, slabs, [axis] * len(slabs)))
    return out
