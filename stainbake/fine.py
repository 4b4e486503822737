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


#: The R2 sequence's steps (Roberts 2018): a low-discrepancy sequence on the unit square.
R2 = (0.7548776662466927, 0.5698402909980532)


def _runs(keys: np.ndarray, amounts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted ``keys`` (M,) reduced to their unique values and the summed ``amounts`` of each."""
    if len(keys) == 0:
        return keys, amounts
    heads = np.r_[0, np.flatnonzero(np.diff(keys)) + 1]
    return keys[heads], np.add.reduceat(amounts, heads)


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique keys and summed amounts over chunks' (keys, amounts), each sorted unique
    (a stable sort of the concatenated runs, then their runs reduced)."""
    if not parts:
        return np.zeros(0, np.int64), np.zeros(0)
    keys = np.concatenate([k for k, _ in parts])
    amounts = np.concatenate([a for _, a in parts])
    order = np.argsort(keys, kind="stable")
    return _runs(keys[order], amounts[order])


def _sample_entries(store: "FineStore", tri: np.ndarray, per_face: np.ndarray, shift: np.ndarray,
                    layers: np.ndarray, weights: np.ndarray, face_amount: np.ndarray,
                    device: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """The store's entries from each chunk of about CHUNK samples (sorted unique keys, summed
    amounts): face f has ``per_face[f]`` samples (R2 sequence from ``shift[f]``), at its
    layers / weights (F, 3) (:func:`face_layers`), ``face_amount[f]`` m^2 each."""
    import warp as wp

    from stainbake.kernels.fine import run_heads, run_sums, sample_keys

    # each face's layers with a weight first, so a sample's keys are slots[f] consecutive slots
    order = np.argsort(weights <= 0, axis=1, kind="stable")
    layers = np.take_along_axis(layers, order, axis=1)
    weights = np.take_along_axis(weights, order, axis=1)
    slots = (weights > 0).sum(axis=1)
    first = np.r_[0, np.cumsum(per_face)]                        # (F + 1,) first sample of each face
    slot_first = np.r_[0, np.cumsum(per_face * slots)]          # (F + 1,) its first key slot
    total = int(first[-1])
    if total == 0:
        return []
    _, by, bz = store.blocks
    key_bits = int(np.prod(store.blocks) * BLOCK ** 3 * LAYERS).bit_length()
    sentinel = (1 << key_bits) - 1                              # above every key: sorts last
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

    def entries_of(lo: int, hi: int, buffers: dict) -> tuple[np.ndarray, np.ndarray]:
        """The sorted unique keys and summed amounts of samples lo..hi (buffers: reused arrays)."""
        s0, s1 = slot_of(lo), slot_of(hi)
        count = s1 - s0
        if count == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        if buffers.get("size", 0) < count:                      # the sort needs twice the pairs
            buffers.update(size=count, keys=wp.empty(2 * count, dtype=wp.int64, device=device),
                           amounts=wp.empty(2 * count, dtype=wp.float64, device=device),
                           heads=wp.empty(count, dtype=int, device=device),
                           index=wp.empty(count, dtype=int, device=device),
                           out_keys=wp.empty(count, dtype=wp.int64, device=device),
                           out_amounts=wp.empty(count, dtype=wp.float64, device=device))
        keys, amounts, heads, index = (buffers[n] for n in ("keys", "amounts", "heads", "index"))
        wp.launch(sample_keys, dim=hi - lo, device=device, inputs=[*args, lo, s0, sentinel, keys, amounts])
        wp.utils.radix_sort_pairs(keys, amounts, count, end_bit=key_bits)
        wp.launch(run_heads, dim=count, device=device, inputs=[keys, sentinel, heads])
        wp.utils.array_scan(heads[:count], index[:count], inclusive=False)
        wp.launch(run_sums, dim=count, device=device,
                  inputs=[keys, amounts, heads, index, count, buffers["out_keys"], buffers["out_amounts"]])
        unique = int(index[count - 1:count].numpy()[0] + heads[count - 1:count].numpy()[0])
        return buffers["out_keys"].numpy()[:unique].copy(), buffers["out_amounts"].numpy()[:unique].copy()

    chunks = [(lo, min(lo + CHUNK, total)) for lo in range(0, total, CHUNK)]
    if not wp.get_device(device).is_cpu:
        buffers = {}
        return [entries_of(lo, hi, buffers) for lo, hi in chunks]
    # Warp runs a CPU launch on one core and frees the GIL: chunks go to BUILD_THREADS threads
    import threading

    from stainbake.sim.threads import map_in_threads

    local = threading.local()

    def task(chunk):
        if not hasattr(local, "buffers"):
            local.buffers = {}
        return entries_of(*chunk, local.buffers)

    return map_in_threads(task, chunks, most=BUILD_THREADS)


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
        made and sorted on ``device`` (:func:`stainbake.kernels.fine.sample_keys`), CHUNK samples
        at a time, each chunk reduced to its entries on the host, then the chunks merged."""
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
        parts = _sample_entries(store, tri, per_face, shift, *face_layers(normals),
                                area / np.maximum(per_face, 1), device)
        unique, amounts = _merge(parts)
        store.area = amounts.astype(np.float32)
        per_block = BLOCK ** 3 * LAYERS
        block = unique // per_block
        store.local = (unique % per_block).astype(np.int32)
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
