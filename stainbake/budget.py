"""Memory budget: estimate a preset's peak memory before anything is allocated, refuse what cannot fit.

:func:`estimate_memory` adds up the big allocations each stage makes, per setting that drives
them (bytes per voxel / particle / cell / texel are listed below, from the arrays the stages
allocate).  It is an upper bound on purpose: every stage's working set is counted as if all were
alive at once (the pipeline keeps earlier artifacts in memory).  :func:`check_memory` compares the
estimate with what the machine has free — RAM from ``/proc/meminfo`` ``MemAvailable`` (else
``os.sysconf``), GPU memory from Warp for ``cuda`` devices — and raises a one-line
:class:`~stainbake.errors.ConfigError` naming the setting to lower.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from stainbake import fine as _fine
from stainbake import stain as _stain
from stainbake.errors import ConfigError

GB = 1e9

#: Interpreter, Warp, trimesh, scipy, xatlas and the kernel modules (bytes, host).
BASE_BYTES = 0.6 * GB

#: SDF bricks: 8^3 voxels; per stored voxel: distance f32 + normal 3 f32 + sign state and its
#: double buffer 2 i32 on the device, and the same distance + normal copied to the host (bytes).
BRICK_VOXELS = 8 ** 3
SDF_BYTES_PER_VOXEL = 4 + 12 + 8 + (4 + 12)
#: Near-surface bricks assumed: a shell of (band + brick diagonal) thickness around a surface
#: this many times the area of the grid's bounding cube (bunnies, trucks and buildings stay below).
SURFACE_AREA_FACTOR = 2.0

#: Per particle, the SPH core: x, v and their next values (4 vec3), wall sample and the packed
#: neighbour state (3 vec4), water f64, age/rho/pressure f32, alive/emission/cell/free-stack
#: i32, the cell grid's keys and order (2 x 2 i32, twice for the radix sort), f64 scratch and
#: the neighbour list with its count (48 + 1 i32).  Effects add ``Effect.particle_bytes``.
PARTICLE_BYTES = 4 * 12 + 3 * 16 + 8 + 3 * 4 + 4 * 4 + 4 * 4 + 8 + 49 * 4
#: Per particle on the row-lane path (CUDA, at most solver.ROW_LANES_MAX_SLOTS slots): 9 rows of
#: a W sum, a count, a found count (3 x 4), three pair sums (3 x 12) and a list of 16 (16 x 4).
ROW_LANE_BYTES = 9 * (3 * 4 + 3 * 12 + 16 * 4)
#: On the counting sort's path (CUDA, grids of at most cells.COUNT_SORT_MAX_CELLS): per particle a
#: free flag and its scan, and its rank in its cell (3 x i32); per hash cell a count and its
#: scan (2 x i32).
COUNT_SORT_PARTICLE_BYTES = 3 * 4
COUNT_SORT_CELL_BYTES = 2 * 4

#: Per stain cell (two-sided: :data:`stainbake.grid.SIDES` slots a cell): on the device, the six
#: water statistics f32, the flow vector vec3 and the wet-step marker i32 for both sides, and
#: the cell's reference normal vec3 (effects add ``Effect.cell_bytes``); on the host, what lives
#: together at the peak (the accumulate stage): its fields and blurred fields (~12 x 2 f32
#: each), the stain channels (6 x 2 f32), the wall samples at the centres (point vec3 + vec4,
#: reference vec3, distance f32), scipy's blur temporaries (f64 x 2, for each of the fields
#: blurred at once, threads.BLUR_THREADS; each field's blur is split into slabs in place) and
#: 3 x 8 bytes more (the distance transforms of both sides, 2 x (3 i32 + f64), run after the
#: blurs' temporaries are freed).
#: Measured: 355 bytes a cell at the peak on the CPU (3 M cells, one field blurred at a time).
STAIN_DEVICE_BYTES = 2 * (6 * 4 + 12 + 4) + 12
#: Per stain cell, the accumulate stage's blur on a GPU (stainbake.stain.BLUR_BATCH fields at once,
#: each two-sided f32 and its ping-pong copy, the mask and its blur): counted beside the above.
BLUR_DEVICE_BYTES = 2 * (2 * _stain.BLUR_BATCH * 4 + 2 * 4)
STAIN_HOST_BYTES = 2 * (2 * 12 * 4) + 2 * 6 * 4 + 44 + 2 * 8 * 2 * 2 + 3 * 8

#: Per texel of one texture set: device accumulators (base vec4, stain channels 5 f32, position
#: vec3, count i32); host: float64 composites of every map (~12 channels), the images (8-bit
#: albedo, 16-bit data maps) and PNG encoding (~24 bytes).
TEXEL_DEVICE_BYTES = 16 + 5 * 4 + 12 + 4
TEXEL_HOST_BYTES = 12 * 8 + 24


@dataclass(frozen=True)
class Part:
    """One term of the estimate: the setting that drives it and the bytes it needs."""

    setting: str          # e.g. "accumulate.resolution=96"
    host_bytes: float
    device_bytes: float   # on the simulation device (the same RAM when that is the CPU)

    def total(self) -> float:
        return self.host_bytes + self.device_bytes


def sdf_bricks(resolution: int, band: float) -> int:
    """Conservative number of stored SDF bricks for a grid of ``resolution`` voxels per axis."""
    per_axis = math.ceil(resolution / 8)
    total = per_axis ** 3
    shell_bricks = (2 * band + 8 * math.sqrt(3)) / 8          # shell thickness, in bricks
    near = SURFACE_AREA_FACTOR * 6 * per_axis ** 2 * shell_bricks
    return int(min(total, math.ceil(near)))


def estimate_memory(preset, effects: dict | None = None, device: str | None = None) -> list[Part]:
    """Peak-memory terms of a :class:`~stainbake.config.Preset` (bytes), largest first, for the
    enabled ``effects`` ({name: Params}; None: every registered effect, an upper bound) on
    ``device`` (the accumulate blur's buffers exist on a CUDA device only; None: counted)."""
    from stainbake.effects import REGISTRY
    from stainbake.sim.solver import ROW_LANES_MAX_SLOTS, counting_sort_on

    vox, sim, acc, bake = preset.voxelize, preset.simulate, preset.accumulate, preset.bake
    active = [e for name, e in REGISTRY.items() if effects is None or name in effects]
    particle_bytes = PARTICLE_BYTES + sum(e.particle_bytes for e in active)
    cell_bytes = STAIN_DEVICE_BYTES + sum(e.cell_bytes for e in active)
    bricks = sdf_bricks(vox.resolution, vox.band)
    table = math.ceil(vox.resolution / 8) ** 3 * 3 * 4      # table + near/far flags, i32
    sdf_voxels = bricks * BRICK_VOXELS
    cells = acc.resolution ** 3
    texels = bake.texture_size ** 2
    on_cuda = device is None or str(device).startswith("cuda")
    hash_keys = sim.hash_grid_dim ** 3
    hash_cells = hash_keys * 8                               # cell grid's start/end i32
    parts = [
        Part(f"voxelize.resolution={vox.resolution}", sdf_voxels * 16 + table,
             sdf_voxels * (SDF_BYTES_PER_VOXEL - 16) + table),
        Part(f"simulate.max_particles={sim.max_particles}", 0.0,
             sim.max_particles * particle_bytes + hash_cells
             + (sim.max_particles * ROW_LANE_BYTES if on_cuda and sim.max_particles <= ROW_LANES_MAX_SLOTS else 0)
             + (sim.max_particles * COUNT_SORT_PARTICLE_BYTES + hash_keys * COUNT_SORT_CELL_BYTES
                if on_cuda and counting_sort_on(sim.hash_grid_dim) else 0)),
        Part(f"accumulate.resolution={acc.resolution}", cells * STAIN_HOST_BYTES,
             cells * (cell_bytes + (BLUR_DEVICE_BYTES if on_cuda else 0))),
        Part(f"bake.texture_size={bake.texture_size}", texels * TEXEL_HOST_BYTES, texels * TEXEL_DEVICE_BYTES),
    ]
    if effects is not None and "rivulets" in effects:
        parts.append(fine_store_part(bake.texture_size))
    return sorted(parts, key=lambda p: -p.total())


#: Fine stain store (effect rivulets): entries per texel^2 of surface (normal layers ~1.5 a cell),
#: bytes an entry on the host (key, area, two channels, the build's per-chunk keys and amounts
#: f64/i64) and on the device (key, area, the sink's two channels), and the build's chunks of
#: mesh samples (stainbake.fine.CHUNK samples of BUILD_BYTES each, one on a GPU, BUILD_THREADS
#: at once on the CPU: counted on both).
FINE_LAYERS_PER_CELL = 1.5
FINE_HOST_BYTES = 4 + 4 + 2 * 4 + 16 + 8
FINE_DEVICE_BYTES = 4 + 4 + 2 * 4
FINE_BUILD_BYTES = _fine.BUILD_THREADS * _fine.CHUNK * _fine.BUILD_BYTES
FINE_BUILD_DEVICE_BYTES = _fine.CHUNK * _fine.BUILD_BYTES


def fine_store_part(texture_size: int) -> Part:
    """The fine store of a model whose surface is SURFACE_AREA_FACTOR x its bounding cube's,
    at one texel of ``texture_size`` a cell, plus its block directory."""
    entries = SURFACE_AREA_FACTOR * 6 * texture_size ** 2 * FINE_LAYERS_PER_CELL
    directory = math.ceil(texture_size / 8) ** 3 * 4
    return Part(f"effects.rivulets at bake.texture_size={texture_size}",
                entries * FINE_HOST_BYTES + directory + FINE_BUILD_BYTES, entries * FINE_DEVICE_BYTES + directory + FINE_BUILD_DEVICE_BYTES)


def available_ram() -> float:
    """Bytes of RAM available to a new allocation: MemAvailable, else free pages x page size."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return math.inf      # unknown: do not refuse


def available_device_memory(device: str) -> float:
    """Free bytes on a CUDA device (Warp); ``inf`` for the CPU (its arrays count against RAM)."""
    if not str(device).startswith("cuda"):
        return math.inf
    import warp as wp

    free = wp.get_device(device).free_memory
    return float(free) if free else math.inf


def _gb(value: float) -> str:
    return f"{value / GB:.0f} GB" if value >= 10 * GB else f"{value / GB:.1f} GB"


def check_memory(job, ram: float | None = None, device_memory: float | None = None) -> None:
    """Raise ConfigError when ``job``'s preset would not fit this machine (``ram`` and
    ``device_memory`` in bytes override what is measured)."""
    parts = estimate_memory(job.preset, job.scene.effects, job.device)
    on_gpu = str(job.device).startswith("cuda")
    ram = available_ram() if ram is None else ram
    host = BASE_BYTES + sum(p.host_bytes + (0.0 if on_gpu else p.device_bytes) for p in parts)
    if host > ram:
        worst = max(parts, key=lambda p: p.host_bytes + (0.0 if on_gpu else p.device_bytes))
        _refuse(host, worst, worst.host_bytes + (0.0 if on_gpu else worst.device_bytes), ram, "this machine")
    if on_gpu:
        device_memory = available_device_memory(job.device) if device_memory is None else device_memory
        needed = sum(p.device_bytes for p in parts)
        if needed > device_memory:
            worst = max(parts, key=lambda p: p.device_bytes)
            _refuse(needed, worst, worst.device_bytes, device_memory, f"GPU {job.device}")


def _refuse(total: float, worst: Part, worst_bytes: float, have: float, where: str) -> None:
    name = worst.setting.split("=")[0]
    raise ConfigError(f"preset needs ~{_gb(total)} ({worst.setting} needs {_gb(worst_bytes)}) but {where} "
                      f"has {_gb(have)} available; lower {name} (or use --preset draft)")
