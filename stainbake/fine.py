"""The fine stain store: stains at texel resolution, only where the surface is.

The stain volume's grid holds what the SPH water resolves (cells of about a particle).  What
runs finer than that (surface drops and rivulets, :mod:`stainbake.drops`) is kept here: a sparse
set of surface entries, (fine cell, normal layer), with cells as small as a texel of the bake's
texture on a model of ``world.object_size`` (1 mm at 1024 px on a 1 m model).  Layout and
mapping: :mod:`stainbake.kernels.fine`; the entries are made once from the mesh (every cell and
layer some surface sample falls in, with its surface area), so a read of a uniform amount per
area is uniform and the two faces of a thin sheet never share an entry.

Why this layout (issue 18): a dense 1024^3 grid is 4 GB a channel; sparse bricks of 8^3 with
six layers hold mostly empty voxels on a surface (a plane through a brick fills ~1/8 of it);
a hash of (cell, layer) needs atomics to build on a GPU.  Entries sorted by block, with a dense
directory of 8^3 blocks (2 M int32 at 1024 px, 16 M at 2048) and a binary search over a
block's ~100 entries, are built with a kernel and radix sorts on the bake's device (no atomics:
the same store on every device and thread count) and read with no atomics; memory is 12 bytes
an entry plus 4 a channel.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Fine cells per block edge and normal layers (see :mod:`stainbake.kernels.fine`).
BLOCK = 8
BLOCK_BITS = 3                 # BLOCK = 2 ** BLOCK_BITS: block and cell indices by shifts
LAYERS = 6
#: The +z layer (layers +x, -x, +y, -y, +z, -z).
UP_LAYER = 4
#: Layer weights below this are not given an entry (they carry < 1 % of a sample's area).
MIN_WEIGHT = 0.01


def layer_weights(normals: np.ndarray) -> np.ndarray:
    """(P, 6) weights of unit normals (P, 3) for layers +x, -x, +y, -y, +z, -z: max(0,
    +-n_axis)^2, those below MIN_WEIGHT dropped and the rest renormalised to sum 1."""
    n = np.asarray(normals, np.float64)
    w = np.stack([np.maximum(s * n[:, a], 0.0) ** 2 for a in range(3) for s in (1.0, -1.0)], axis=1)
    w = np.where(w < MIN_WEIGHT, 0.0, w)
    return w / np.maximum(w.sum(axis=1, keepdims=True), 1e-300)


def face_layers(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The layers a unit normal (F, 3) can weigh on, one per axis (+a or -a by the sign of
    n_a): layers (F, 3) int64 and their :func:`layer_weights` (F, 3) (0 where dropped)."""
    n = np.asarray(normals, np.float64)
    layers = 2 * np.arange(3)[None, :] + (n < 0)
    return layers, np.take_along_axis(layer_weights(n), layers, axis=1)


#: Mesh samples generated at once while the entries are made (bounds the build's memory:
#: BUILD_BYTES a sample's key slots, up to three a sample), and the CPU threads that make them.
CHUNK = 2_000_000
BUILD_THREADS = 2
BUILD_BYTES = 3 * 48


class _Reducer:
    """Sorts (key, amount) pairs and sums each key's run on a Warp device, in buffers reused for
    up to ``size`` pairs (the radix sort needs twice that)."""

    def __init__(self, device: str, key_bits: int, sentinel: int):
        self.device, self.key_bits, self.sentinel, self.size = device, key_bits, sentinel, 0

    def ensure(self, count: int):
        """Buffers for ``count`` pairs: (keys, amounts) to fill, the first ``count`` of each."""
        import warp as wp

        if self.size < count:
            d = self.device
            self.size = count
            self.keys = wp.empty(2 * count, dtype=wp.int64, device=d)
            self.amounts = wp.empty(2 * count, dtype=wp.float64, device=d)
            self.heads = wp.empty(count, dtype=int, device=d)
            self.index = wp.empty(count, dtype=int, device=d)
            self.out_keys = wp.empty(count, dtype=wp.int64, device=d)
            self.out_amounts = wp.empty(count, dtype=wp.float64, device=d)
        return self.keys, self.amounts

    def reduce(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """The first ``count`` pairs sorted (stable) and reduced: unique keys (sentinel dropped)
        and the sum of each one's amounts in their order (host arrays)."""
        import warp as wp

        from stainbake.kernels.fine import run_heads, run_sums

        if count == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        d = self.device
        wp.utils.radix_sort_pairs(self.keys, self.amounts, count, end_bit=self.key_bits)
        wp.launch(run_heads, dim=count, device=d, inputs=[self.keys, self.sentinel, self.heads])
        wp.utils.array_scan(self.heads[:count], self.index[:count], inclusive=False)
        wp.launch(run_sums, dim=count, device=d, inputs=[self.keys, self.amounts, self.heads, self.index, count,
                                                         self.out_keys, self.out_amounts])
        unique = int(self.index[count - 1:count].numpy()[0] + self.heads[count - 1:count].numpy()[0])
        return self.out_keys.numpy()[:unique].copy(), self.out_amounts.numpy()[:unique].copy()


def _in_threads(device: str, work: list, task, reducer_args: tuple) -> list:
    """[task(item, reducer) for item in work], a :class:`_Reducer` each thread: on the CPU in
    BUILD_THREADS threads (Warp runs a CPU launch on one core and frees the GIL), else in order."""
    import threading

    import warp as wp

    from stainbake.sim.threads import map_in_threads

    if not wp.get_device(device).is_cpu:
        reducer = _Reducer(device, *reducer_args)
        return [task(item, reducer) for item in work]
    local = threading.local()

    def run(item):
        if not hasattr(local, "reducer"):
            local.reducer = _Reducer(device, *reducer_args)
        return task(item, local.reducer)

    return map_in_threads(run, work, most=BUILD_THREADS)


def _merge(parts: list[tuple[np.ndarray, np.ndarray]], device: str, key_bits: int) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique keys and summed amounts over chunks' (keys, amounts), each sorted unique: in
    slabs of key range of about CHUNK pairs, each slab's slices of every chunk (in chunk order)
    sorted stably and reduced on ``device``; the slabs are disjoint and in order."""
    import warp as wp

    if not parts:
        return np.zeros(0, np.int64), np.zeros(0)
    total = sum(len(k) for k, _ in parts)
    sample = np.sort(np.concatenate([k[::97] for k, _ in parts]))
    slabs = max(1, -(-total // CHUNK))
    bounds = np.r_[sample[(np.arange(1, slabs) * len(sample)) // slabs], np.iinfo(np.int64).max]
    bounds = np.unique(np.r_[np.iinfo(np.int64).min, bounds])

    def slab(edges, reducer):
        spans = [np.searchsorted(k, edges) for k, _ in parts]           # each chunk's slice of the slab
        keys = np.concatenate([k[i:j] for (k, _), (i, j) in zip(parts, spans)])
        amounts = np.concatenate([a[i:j] for (_, a), (i, j) in zip(parts, spans)])
        dest_keys, dest_amounts = reducer.ensure(len(keys))
        wp.copy(dest_keys, wp.array(keys, dtype=wp.int64, device=reducer.device), count=len(keys))
        wp.copy(dest_amounts, wp.array(amounts, dtype=wp.float64, device=reducer.device), count=len(keys))
        return reducer.reduce(len(keys))

    done = _in_threads(device, list(zip(bounds[:-1], bounds[1:])), slab, (key_bits, (1 << key_bits) - 1))
    return np.concatenate([k for k, _ in done]), np.concatenate([a for _, a in done])


def _sample_entries(store: "FineStore", tri: np.ndarray, per_face: np.ndarray, shift: np.ndarray,
                    layers: np.ndarray, weights: np.ndarray, face_amount: np.ndarray,
                    device: str) -> tuple[list[tuple[np.ndarray, np.ndarray]], int]:
    """The store's entries from each chunk of about CHUNK samples (sorted unique keys, summed
    amounts) and the keys' bit width: face f has ``per_face[f]`` samples (kernels.fine.R2 from
    ``shift[f]``), at its layers / weights (F, 3) (:func:`face_layers`), ``face_amount[f]`` m^2 each."""
    import warp as wp

    from stainbake.kernels.fine import sample_keys

    # each face's layers with a weight first, so a sample's keys are slots[f] consecutive slots
    order = np.argsort(weights <= 0, axis=1, kind="stable")
    layers = np.take_along_axis(layers, order, axis=1)
    weights = np.take_along_axis(weights, order, axis=1)
    slots = (weights > 0).sum(axis=1)
    first = np.r_[0, np.cumsum(per_face)]                        # (F + 1,) first sample of each face
    slot_first = np.r_[0, np.cumsum(per_face * slots)]          # (F + 1,) its first key slot
    total = int(first[-1])
    key_bits = int(np.prod(store.blocks) * BLOCK ** 3 * LAYERS).bit_length()
    sentinel = (1 << key_bits) - 1                              # above every key: sorts last
    if total == 0:
        return [], key_bits
    _, by, bz = store.blocks
    args = [wp.array(tri, dtype=wp.vec3d, device=device), wp.array(first, dtype=wp.int64, device=device),
            wp.array(slot_first, dtype=wp.int64, device=device),
            wp.array(slots.astype(np.int32), dtype=int, device=device),
            wp.array(shift, dtype=wp.vec2d, device=device),
            wp.array(layers.astype(np.int32), dtype=int, device=device),
            wp.array(weights, dtype=wp.float64, device=device),
            wp.array(np.asarray(face_amount, np.float64), dtype=wp.float64, device=device),
            wp.vec3d(*[float(v) for v in store.origin]), float(store.cell), wp.vec3i(*store.shape), by, bz]

    def slot_of(sample: int) -> int:                            # the first key slot of a sample
        f = int(np.searchsorted(first, sample, side="right")) - 1
        return int(slot_first[f] + (sample - first[f]) * slots[f]) if f < len(per_face) else int(slot_first[-1])

    def chunk(samples, reducer):
        lo, hi = samples
        s0 = slot_of(lo)
        count = slot_of(hi) - s0
        keys, amounts = reducer.ensure(count)
        if count:
            wp.launch(sample_keys, dim=hi - lo, device=device, inputs=[*args, lo, s0, sentinel, keys, amounts])
        return reducer.reduce(count)

    chunks = [(lo, min(lo + CHUNK, total)) for lo in range(0, total, CHUNK)]
    return _in_threads(device, chunks, chunk, (key_bits, sentinel)), key_bits


@dataclass
class FineStore:
    """Sparse surface entries on the fine lattice (see the module docstring).

    origin (3,) m: centre of cell 0; cell: edge (m); shape (nx, ny, nz) cells; block_start
    (blocks + 1,) int32; local (K,) int32 key in its block; area (K,) float32 m^2; channels:
    {name: (K,) float32 amounts} (an amount per area is channel / area, read by
    :meth:`read`)."""

    origin: np.ndarray
    cell: float
    shape: tuple[int, int, int]
    block_start: np.ndarray
    local: np.ndarray
    area: np.ndarray
    channels: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def blocks(self) -> tuple[int, int, int]:
        return tuple(-(-int(s) // BLOCK) for s in self.shape)

    @property
    def entries(self) -> int:
        return int(len(self.local))

    def nbytes(self) -> int:
        return int(self.block_start.nbytes + self.local.nbytes + self.area.nbytes
                   + sum(v.nbytes for v in self.channels.values()))

    @staticmethod
    def from_mesh(vertices: np.ndarray, faces: np.ndarray, cell: float, samples_per_cell: float = 6.0,
                  seed: int = 0, device: str = "cpu") -> "FineStore":
        """The entries of a mesh (vertices (V, 3) m, faces (F, 3), outward by winding) at cells
        of edge ``cell`` m: stratified area-weighted samples (about ``samples_per_cell`` per
        cell of surface, at least one a face), each to its nearest cell and the layers of its
        face's normal, with the sample's area split by the layer weights.  The samples' keys are
        made, sorted and reduced on ``device`` (:func:`stainbake.kernels.fine.sample_keys`), CHUNK
        samples at a time, then the chunks merged there in slabs of key range."""
        from stainbake.mesh import face_geometry

        vertices = np.asarray(vertices, np.float64)
        tri, area, normals = face_geometry(vertices, faces)
        origin = vertices.min(axis=0) - cell
        shape = tuple(int(v) for v in np.ceil((vertices.max(axis=0) + cell - origin) / cell) + 1)
        rng = np.random.default_rng(seed)
        share = area / cell ** 2 * samples_per_cell
        per_face = np.maximum(np.floor(share).astype(np.int64) + (rng.random(len(area)) < share % 1.0),
                              (area > 0).astype(np.int64))
        store = FineStore(origin=origin, cell=float(cell), shape=shape, block_start=np.zeros(1, np.int32),
                          local=np.zeros(0, np.int32), area=np.zeros(0, np.float32))
        shift = rng.random((len(area), 2))              # each face's own offset of the sequence
        parts, key_bits = _sample_entries(store, tri, per_face, shift, *face_layers(normals),
                                          area / np.maximum(per_face, 1), device)
        unique, amounts = _merge(parts, device, key_bits)
        store.area = amounts.astype(np.float32)
        per_block = BLOCK ** 3 * LAYERS
        block, local = np.divmod(unique, per_block)
        store.local = local.astype(np.int32)
        nblocks = int(np.prod(store.blocks))
        counts = np.bincount(block, minlength=nblocks)
        store.block_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        return store

    def entry_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """Each entry's cell centre (K, 3) m and its layer (K,) int (0..5: +x, -x, +y, -y, +z, -z)."""
        block = np.repeat(np.arange(len(self.block_start) - 1), np.diff(self.block_start))
        _, by, bz = self.blocks
        b = np.stack([block // (by * bz), (block // bz) % by, block % bz], axis=1)
        cell, layer = np.divmod(self.local.astype(np.int64), LAYERS)
        s = BLOCK_BITS
        c = np.stack([cell >> (2 * s), (cell >> s) & (BLOCK - 1), cell & (BLOCK - 1)], axis=1)
        return self.origin + self.cell * (b * BLOCK + c), layer

    def entry_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """Each entry's cell centre (K, 3) m and its layer's axis direction (K, 3) (unit)."""
        centres, layer = self.entry_cells()
        axes = np.zeros((len(layer), 3))
        axes[np.arange(len(layer)), layer // 2] = np.where(layer % 2 == 0, 1.0, -1.0)
        return centres, axes

    def to_warp(self, device: str):
        """The store's lattice and entries as a :class:`stainbake.kernels.fine.FineGrid` on ``device``."""
        import warp as wp

        from stainbake.kernels.fine import FineGrid

        g = FineGrid()
        g.origin = wp.vec3(*[float(v) for v in self.origin])
        g.inv_cell = float(1.0 / self.cell)
        g.nx, g.ny, g.nz = (int(v) for v in self.shape)
        g.bx, g.by, g.bz = self.blocks
        g.block_start = wp.array(self.block_start.astype(np.int32), dtype=int, device=device)
        g.local = wp.array(self.local.astype(np.int32), dtype=int, device=device)
        g.area = wp.array(self.area.astype(np.float32), dtype=float, device=device)
        return g

    def splat(self, name: str, points: np.ndarray, normals: np.ndarray, amounts: np.ndarray,
              device: str = "cpu") -> int:
        """Add ``amounts`` (P,) at surface points (P, 3) with normals (P, 3) to channel ``name``
        (created at zero); returns the layer splats that found no entry."""
        import warp as wp

        from stainbake.kernels.fine import splat_points

        values = wp.array(self.channels.get(name, np.zeros(self.entries, np.float32)), dtype=float, device=device)
        missed = wp.zeros(1, dtype=int, device=device)
        wp.launch(splat_points, dim=len(points), device=device, inputs=[
            self.to_warp(device), values, wp.array(np.asarray(points, np.float32), dtype=wp.vec3, device=device),
            wp.array(np.asarray(normals, np.float32), dtype=wp.vec3, device=device),
            wp.array(np.asarray(amounts, np.float32), dtype=float, device=device), missed])
        self.channels[name] = values.numpy()
        return int(missed.numpy()[0])

    def read(self, name: str, points: np.ndarray, normals: np.ndarray, device: str = "cpu") -> np.ndarray:
        """Channel ``name`` per area at surface points (P, 3) with normals (P, 3): (P,) float32."""
        import warp as wp

        from stainbake.kernels.fine import read_points

        out = wp.zeros(len(points), dtype=float, device=device)
        wp.launch(read_points, dim=len(points), device=device, inputs=[
            self.to_warp(device), wp.array(self.channels[name].astype(np.float32), dtype=float, device=device),
            wp.array(np.asarray(points, np.float32), dtype=wp.vec3, device=device),
            wp.array(np.asarray(normals, np.float32), dtype=wp.vec3, device=device), out])
        return out.numpy()

    def to_arrays(self, prefix: str = "fine.") -> dict[str, np.ndarray]:
        """The store as flat arrays for a stage artifact (see :meth:`from_arrays`)."""
        out = {f"{prefix}origin": np.asarray(self.origin, np.float64), f"{prefix}cell": np.asarray([self.cell]),
               f"{prefix}shape": np.asarray(self.shape, np.int64), f"{prefix}block_start": self.block_start,
               f"{prefix}local": self.local, f"{prefix}area": self.area}
        out.update({f"{prefix}ch.{k}": v for k, v in self.channels.items()})
        return out

    @staticmethod
    def from_arrays(arrays: dict, prefix: str = "fine.") -> "FineStore | None":
        if f"{prefix}local" not in arrays:
            return None
        channels = {k[len(prefix) + 3:]: v for k, v in arrays.items() if k.startswith(f"{prefix}ch.")}
        return FineStore(origin=np.asarray(arrays[f"{prefix}origin"], np.float64),
                         cell=float(np.asarray(arrays[f"{prefix}cell"])[0]),
                         shape=tuple(int(v) for v in arrays[f"{prefix}shape"]),
                         block_start=arrays[f"{prefix}block_start"], local=arrays[f"{prefix}local"],
                         area=arrays[f"{prefix}area"], channels=channels)


def empty_grid(device: str):
    """A :class:`stainbake.kernels.fine.FineGrid` with no cells (every lookup misses)."""
    import warp as wp

    from stainbake.kernels.fine import FineGrid

    g = FineGrid()
    g.origin = wp.vec3(0.0, 0.0, 0.0)
    g.inv_cell = 1.0
    g.nx = g.ny = g.nz = 0
    g.bx = g.by = g.bz = 0
    g.block_start = wp.zeros(1, dtype=int, device=device)
    g.local = wp.zeros(1, dtype=int, device=device)
    g.area = wp.zeros(1, dtype=float, device=device)
    return g
