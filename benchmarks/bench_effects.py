"""Cost per substep (ms) of the rain simulation for several effect sets and particle counts.

A film of water (4 particle layers on a floor, so a quarter of it in contact) under rain; after
warm-up substeps, times ``--repeats`` blocks of ``--steps`` substeps with the device
synchronised and reports the fastest block (process time on the CPU, wall time on a GPU).  Prints a markdown
table and writes it to benchmarks/results/effects.md.

    python benchmarks/bench_effects.py [--device cpu|cuda] [--sizes 8000 64000] [--steps 10] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import warp as wp

from stainbake.grid import GridSpec
from stainbake.sim import SimSettings, parse_effects
from stainbake.sim.analytic import plane, sdf_grid
from stainbake.sim.solver import Solver

SETS = {
    "rain only": {},
    "+adhesion": {"adhesion": {}},
    "+insoluble_dirt": {"adhesion": {}, "insoluble_dirt": {}},
    "+soluble_dirt": {"adhesion": {}, "soluble_dirt": {}},
    "all": {"adhesion": {}, "adhesion_map": {}, "insoluble_dirt": {}, "soluble_dirt": {},
            "evaporation": {"rate": 0.05}, "wind": {"velocity": [0.5, 0.0, 0.0]}},
}
L0 = 0.016
LAYERS = 4


def film_scene(n: int):
    """Floor plane with a square film of n particles (LAYERS deep); wall and surface grids."""
    side = int(np.ceil(np.sqrt(n / LAYERS)))
    half = 0.5 * side * L0 + 0.1
    voxel = max(L0, 2 * half / 160)
    shape = (int(np.ceil(2 * half / voxel)) + 1,) * 2 + (int(np.ceil(0.3 / voxel)) + 1,)
    spec = GridSpec(origin=(-half, -half, -0.05), voxel_size=voxel, shape=shape)
    wall = sdf_grid(plane((0, 0, 0), (0, 0, 1)), spec)
    ax = (np.arange(side) - side / 2 + 0.5) * L0
    az = (np.arange(LAYERS) + 0.5) * L0
    x = np.array(np.meshgrid(ax, ax, az, indexing="ij")).reshape(3, -1).T[:n]
    return wall, spec, x


def bench(device: str, n: int, effects: dict, steps: int, repeats: int) -> tuple[float, float]:
    wall, spec, x = film_scene(n)
    settings = SimSettings(particle_spacing=L0, max_particles=n + n // 8, duration=1.0,
                           max_lifetime=100.0, hash_grid_dim=128 if n <= 100_000 else 256)
    table = {"rain": {"rate": 5.0}, **effects}
    solver = Solver(wall, spec, settings, parse_effects(table, "effects"), 0, device,
                    {"kw_multiplier": np.ones(spec.shape, np.float32)})
    solver.place(x)
    for _ in range(3):
        solver.step()
    wp.synchronize_device(device)
    # Warp's CPU backend runs kernels serially in this thread: its process time is the compute
    # time even when other jobs share the cores; on a GPU, wall time.
    clock = time.process_time if wp.get_device(device).is_cpu else time.perf_counter
    best = float("inf")
    for _ in range(repeats):                   # the best block: robust on a shared machine
        start = clock()
        for _ in range(steps):
            solver.step()
        wp.synchronize_device(device)
        best = min(best, (clock() - start) / steps * 1e3)
    ms = best
    solver.sample_diagnostics()
    return ms, solver.neighbour_samples[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", type=int, nargs="+", default=[8000, 64000])
    parser.add_argument("--steps", type=int, default=10, help="substeps per timed block")
    parser.add_argument("--repeats", type=int, default=3, help="timed blocks; the fastest is reported")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "effects.md"))
    args = parser.parse_args()
    wp.init()
    rows = []
    for name, effects in SETS.items():
        cells = []
        for n in args.sizes:
            ms, nbr = bench(args.device, n, effects, args.steps, args.repeats)
            cells.append((ms, nbr, ms * 1e6 / n))
            print(f"{name:16s} n={n:7d} {ms:9.2f} ms/substep  {ms * 1e6 / n:8.1f} ns/particle  "
                  f"neighbours {nbr:.1f}", flush=True)
        rows.append((name, cells))
    device_name = wp.get_device(args.device).name
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [f"# Cost per substep, {device_name} ({platform.machine()}), warp {wp.__version__}",
             "",
             f"Host load average {load:.1f} on {os.cpu_count()} cores at the end of the run; "
             + ("CPU: process time of the (serial) Warp CPU backend, robust to other jobs."
                if wp.get_device(args.device).is_cpu else "GPU: wall time with the device synchronised."),
             "",
             f"Film of {LAYERS} particle layers on a floor (l0 = {L0} m, h = 2 l0), light rain; "
             f"fastest of {args.repeats} blocks of {args.steps} substeps after 3 warm-up substeps "
             "(kernels compiled before).",
             "",
             "| effects | " + " | ".join(f"{n} particles: ms (ns/particle)" for n in args.sizes)
             + " | mean neighbours |",
             "|---|" + "---|" * len(args.sizes) + "---|"]
    for name, cells in rows:
        lines.append(f"| {name} | " + " | ".join(f"{ms:.2f} ({ns:.0f})" for ms, _, ns in cells)
                     + f" | {cells[-1][1]:.1f} |")
    table = "\n".join(lines) + "\n"
    print()
    print(table)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table)


if __name__ == "__main__":
    main()
