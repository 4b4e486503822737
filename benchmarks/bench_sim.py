"""Cost of one simulation substep with every effect on, CPU and CUDA in the same run.

    python benchmarks/bench_sim.py [--sizes 8000,64000,512000,2000000] [--devices cpu,cuda]
    stainbake bench sim ...

A block of water in a closed tank that fits it (particle spacing l0, h = 2 l0: ~30 neighbours
in the bulk; it settles and stays, so the counts hold while it is timed) is stepped with all
effects (rain, adhesion, insoluble and soluble dirt, evaporation, wind).
Each size and device: warm-up chunks (compilation, graph capture), then the median of many
synchronised chunks of ``CHUNK_STEPS`` substeps as a bake runs them (on CUDA: CUDA graphs, the
per-chunk sort by cell and the host read-back included), and the same chunks launched eagerly.
Prints ns per particle-substep and ps per neighbour visit, the ratio to CPU, and a floor: the
bytes the substep's launches must move (every per-particle array each launch takes, read or
written once) over the card's measured copy bandwidth; then Warp's own SPH example timed on each
device in the same run (the peer baseline), and on the CPU one thread against all.  Writes
benchmarks/results/sim.md.
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import warp as wp

from stainbake.grid import GridSpec
from stainbake.sim.analytic import container, sdf_grid
from stainbake.effects import default_effects
from stainbake.sim.settings import SimSettings

RESULTS = Path(__file__).resolve().parent / "results"
ALL_EFFECTS = ("adhesion", "insoluble_dirt", "soluble_dirt", "evaporation", "wind")
KERNELS = ("sort_by_cell", "advance_clock", "emit", "cell_grid", "density", "forces",
           "exchange", "finish")


def water_block(n: int, l0: float) -> tuple[np.ndarray, float, float]:
    """``n`` particle positions on a cubic lattice of spacing l0 resting on z = 0, centred on
    x = y = 0: (n, 3) m, the block's width and height (m)."""
    side_x = max(1, round((4 * n) ** (1 / 3)))           # a slab twice as wide as it is tall
    side_z = max(1, math.ceil(n / side_x ** 2))
    idx = np.arange(n)
    x = (idx % side_x + 0.5) * l0
    y = ((idx // side_x) % side_x + 0.5) * l0
    z = (idx // (side_x * side_x) + 0.6) * l0
    pos = np.stack([x, y, z], axis=1) - np.array([0.5 * side_x * l0, 0.5 * side_x * l0, 0.0])
    return pos.astype(np.float32), side_x * l0, side_z * l0


def make_solver(n: int, device: str, l0: float = 0.01, shuffled: bool = False, slots: int | None = None):
    """The block of about ``n`` particles in a closed tank that fits it (rounded inner edges,
    radius > h; lattice points too close to them left out, so a few fewer than n), in a solver
    of ``slots`` slots (default: as many as particles; a bake's are mostly free).  The water
    settles and stays: the live and neighbour counts hold while it is timed.  ``shuffled``: in
    random slot order (as rain arrives), else in lattice order (along x, then y, then z)."""
    from stainbake.sim.solver import Solver

    pos, width, height = water_block(n, l0)
    half = 0.5 * width + 0.5 * l0                     # the walls l0 beyond the outer lattice points
    tank = container((-half, -half, 0.0), (half, half, height + 6 * l0), radius=2.5 * l0)
    lo = np.array([-half, -half, 0.0]) - 3 * l0
    hi = np.array([half, half, height + 6 * l0]) + 3 * l0
    voxel = 2 * l0
    spec = GridSpec.around(lo, hi, int(math.ceil((hi - lo).max() / voxel)) + 1, 0.0)
    wall = sdf_grid(tank, spec, far=8 * l0)
    d, _ = tank(pos.astype(np.float64))
    pos = pos[d > 0.45 * l0]
    if shuffled:
        pos = pos[np.random.default_rng(0).permutation(len(pos))]
    surface = GridSpec.around(lo, hi, int(math.ceil((hi - lo).max() / (2 * voxel))) + 1, 0.0)
    effects = default_effects(*ALL_EFFECTS)
    effects["rain"] = type(effects["rain"])(rate=0.0)    # the block is the water: no new rain
    settings = SimSettings(particle_spacing=l0, max_particles=slots or len(pos), duration=1.0,
                           hash_grid_dim=min(256, max(32, int(round((hi - lo).max() / (2 * l0))))))
    solver = Solver(wall, surface, settings, effects, seed=0, device=device)
    solver.place(pos)
    return solver


def count_bytes(solver) -> int:
    """Bytes one substep's launches must move: each per-particle array argument once."""
    total = 0
    original, original_split = solver.launch, solver.launch_split

    def tally(inputs):
        nonlocal total
        for a in inputs:
            if isinstance(a, wp.array) and a.shape and a.shape[0] == solver.n:
                total += a.capacity
            elif hasattr(a, "__dict__"):       # structs carrying per-particle arrays
                for v in vars(a).values():
                    if isinstance(v, wp.array) and v.shape and v.shape[0] == solver.n:
                        total += v.capacity

    def launch(kernel, dim, inputs):
        tally(inputs)
        original(kernel, dim, inputs)

    def launch_split(kernel, inputs):
        tally(inputs)
        original_split(kernel, inputs)

    solver.launch, solver.launch_split = launch, launch_split
    solver._record_step()
    wp.synchronize_device(solver.device)
    solver.launch, solver.launch_split = original, original_split
    return total


def copy_bandwidth(device: str) -> float:
    """Measured device copy bandwidth (bytes read + written per second)."""
    n = 256 * 1024 * 1024 // 4 if device != "cpu" else 32 * 1024 * 1024 // 4
    a = wp.zeros(n, dtype=wp.float32, device=device)
    b = wp.zeros(n, dtype=wp.float32, device=device)
    wp.copy(b, a)
    wp.synchronize_device(device)
    times = []
    for _ in range(10):
        t0 = time.perf_counter()
        wp.copy(b, a)
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t0)
    return 2 * 4 * n / statistics.median(times)


@wp.kernel
def _noop(a: wp.array(dtype=float)):
    a[wp.tid()] = 0.0


def launch_overhead(device: str, launches: int, repeats: int = 50) -> float:
    """Seconds for ``launches`` trivial launches and one host read-back: the launch-bound floor
    of a substep made of that many launches."""
    a = wp.zeros(1, dtype=float, device=device)
    wp.launch(_noop, dim=1, inputs=[a], device=device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(launches):
            wp.launch(_noop, dim=1, inputs=[a], device=device)
        a.numpy()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def time_chunks(solver, device: str, repeats: int, graphs: bool) -> float:
    """Median seconds per substep over ``repeats`` chunks of CHUNK_STEPS substeps, each timed
    with the host read-back that ends it (graphs: as a bake runs them; else eager launches)."""
    from stainbake.sim.solver import CHUNK_STEPS

    solver.use_graphs = graphs and wp.get_device(device).is_cuda
    for _ in range(2):
        solver.advance(CHUNK_STEPS)           # compile, then capture
    wp.synchronize_device(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        solver.advance(CHUNK_STEPS)
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) / CHUNK_STEPS


def kernel_breakdown(solver, device: str, repeats: int = 10) -> dict[str, float]:
    """Median seconds per substep of each launch (synchronised around each one), of the
    cell grid's build (its keys, sort and bounds together) and of one sort by cell: where a
    substep's time goes."""
    original_launch, original_build = solver.launch, solver.particles.build_cells
    samples: dict[str, list[float]] = {}

    def timed(name, fn, *args):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        fn(*args)
        wp.synchronize_device(device)
        samples.setdefault(name, []).append(time.perf_counter() - t0)

    original_split = solver.launch_split
    solver.launch = lambda kernel, dim, inputs: timed(kernel.key.split("__")[-1], original_launch, kernel, dim, inputs)
    solver.launch_split = lambda kernel, inputs: timed(kernel.key.split("__")[-1], original_split, kernel, inputs)
    solver.particles.build_cells = lambda pack=False: timed("cell_grid", original_build, pack)
    try:
        for _ in range(repeats):
            solver._record_step()
    finally:
        solver.launch, solver.launch_split = original_launch, original_split
        solver.particles.build_cells = original_build
    parts = {k: statistics.median(v) * len(v) / repeats for k, v in samples.items()}
    sort = []
    for _ in range(repeats):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        solver.particles.sort_by_cell(solver.sort_particles)
        wp.synchronize_device(device)
        sort.append(time.perf_counter() - t0)
    parts["sort_by_cell"] = statistics.median(sort)
    return parts


#: Tuning variants (--variants): what each changes on a fresh solver (the block is timed in
#: lattice and in shuffled order).
VARIANTS = {
    "one thread a particle": lambda solver: solver.use_row_lanes(False),
    "9 row lanes a particle": lambda solver: solver.use_row_lanes(True),
    "slots not sorted each chunk": lambda solver: setattr(solver, "sort_particles", False),
    "cells by a counting sort": lambda solver: solver.particles.use_count_sort(True),
    "cells radix-sorted": lambda solver: solver.particles.use_count_sort(False),
}


def variant_table(sizes: list[int], device: str, repeats: int) -> list[str]:
    """ms per substep of every variant, on the block in lattice and in shuffled order."""
    lines = ["", f"Variants on {device} (ms / substep as a bake runs them; neighbours in brackets):", "",
             "| variant | order | " + " | ".join(f"{n}" for n in sizes) + " |",
             "|---|---|" + "---|" * len(sizes)]
    for name, change in VARIANTS.items():
        for shuffled in (False, True):
            cells = []
            for n in sizes:
                solver = make_solver(n, device, shuffled=shuffled)
                change(solver)
                seconds = time_chunks(solver, device, repeats, graphs=True)
                solver.sample_diagnostics()
                cells.append(f"{seconds * 1e3:.3f} ({solver.neighbour_samples[-1]:.1f})")
                print(f"{device} {name:24} {'shuffled' if shuffled else 'lattice':8} n={n}: {cells[-1]}", flush=True)
            lines.append(f"| {name} | {'shuffled' if shuffled else 'lattice'} | " + " | ".join(cells) + " |")
    return lines


def cpu_thread_table(sizes: list[int], repeats: int) -> list[str]:
    """ms per substep on the CPU with one thread and with every core (the neighbour passes split
    over threads, stainbake/sim/threads.py), measured on the same solver in one run."""
    from stainbake.sim.threads import cpu_threads

    threads = cpu_threads()
    lines = ["", f"One CPU bake on all cores ({threads} threads; ms / substep as a bake runs them; "
             "slots: the solver's particle slots, live ones sorted first as in a bake):", "",
             "| particles | slots | 1 thread | all threads | ratio |", "|---|---|---|---|---|"]
    for n, slots in [(n, n) for n in sizes] + [(sizes[-1], 4 * sizes[-1])]:
        solver = make_solver(n, "cpu", slots=slots)
        reps = max(2, min(repeats, int(1e5 // n)))
        timings: dict[int, list[float]] = {}
        for count in (1, threads, 1, threads):           # interleaved: load drifts hit both alike
            solver.split = solver.split_launcher(count)
            timings.setdefault(count, []).append(time_chunks(solver, "cpu", reps, graphs=False))
        one, every = min(timings[1]), min(timings[threads])
        lines.append(f"| {n} | {slots} | {one * 1e3:.2f} | {every * 1e3:.2f} | {every / one:.2f} |")
        print(f"cpu threads n={n} slots={slots}: 1 thread {one * 1e3:.2f} ms, {threads} threads {every * 1e3:.2f} ms, "
              f"ratio {every / one:.2f}", flush=True)
    return lines


def warp_example_row(device: str) -> dict:
    """Warp's own SPH example (``warp.examples.core.example_sph``: density, pressure and
    viscosity over a hash grid, no walls, adhesion or dirt) on ``device``, as the peer baseline:
    its substeps timed over one of its frames after a warm-up frame."""
    from scipy.spatial import cKDTree
    from warp.examples.core import example_sph

    with wp.ScopedDevice(device):
        example = example_sph.Example(stage_path=None)
        example.step()                                   # compile and warm up
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        example.step()
        wp.synchronize_device(device)
        seconds = (time.perf_counter() - t0) / example.sim_step_to_frame_ratio
        x = example.x.numpy()
    pairs = cKDTree(x).query_pairs(example.smoothing_length, output_type="ndarray")
    neighbours = 2.0 * len(pairs) / len(x)
    return {"device": device, "particles": len(x), "neighbours": neighbours, "ms": seconds * 1e3,
            "ns_per_particle": seconds * 1e9 / len(x),
            "ps_per_visit": seconds * 1e12 / max(len(x) * neighbours, 1e-30)}


def _sizes(text: str) -> list[int]:
    """A comma list of particle counts (argparse type: a bad one is a usage error, exit 2)."""
    try:
        sizes = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma list of particle counts, e.g. 8000,64000") from None
    if any(n < 1 for n in sizes):
        raise argparse.ArgumentTypeError(f"{text!r}: particle counts must be at least 1")
    return sizes


def run(argv=None) -> int:
    p = argparse.ArgumentParser(prog="stainbake bench sim", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=_sizes, default=[8000, 64000, 512000, 2000000])
    p.add_argument("--devices", default=None, help="comma list (default: cpu and cuda when present)")
    p.add_argument("--cpu-max", type=int, default=64000, help="largest size timed on the CPU")
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--out", default=str(RESULTS / "sim.md"))
    p.add_argument("--no-peer", dest="peer", action="store_false",
                   help="skip the peer baseline (Warp's own SPH example on each device)")
    p.add_argument("--variants", type=_sizes, default=[], help="sizes (comma list) at which to time the tuning "
                                                  "variants on the last device (none by default)")
    args = p.parse_args(argv)
    wp.init()
    devices = args.devices.split(",") if args.devices else (["cpu"] + (["cuda:0"] if wp.is_cuda_available() else []))
    sizes = args.sizes
    rows, cpu_ns, breakdown = [], {}, {}
    for device in devices:
        bw = copy_bandwidth(device)
        for n in sizes:
            if device == "cpu" and n > args.cpu_max:
                continue
            solver = make_solver(n, device)
            before = sum(solver.launches.values())
            nbytes = count_bytes(solver)
            launches = sum(solver.launches.values()) - before
            overhead = launch_overhead(device, launches)
            repeats = args.repeats if device != "cpu" else max(2, min(args.repeats, int(1e5 // n)))
            solver.sample_diagnostics()
            seconds = time_chunks(solver, device, repeats, graphs=True)
            solver.sample_diagnostics()
            eager = time_chunks(solver, device, repeats, graphs=False) if device != "cpu" else seconds
            parts = kernel_breakdown(solver, device, repeats=min(repeats, 10))
            breakdown[(device, n)] = parts
            # the live and neighbour counts while the graphs were timed (the mean of before and after)
            live = round(statistics.mean(solver.live_samples[-2:]))
            neighbours = statistics.mean(solver.neighbour_samples[-2:]) if solver.neighbour_samples else float("nan")
            ns = seconds * 1e9 / max(live, 1)
            if device == "cpu":
                cpu_ns[n] = ns
            floor = nbytes / bw
            rows.append({"device": device, "particles": live, "neighbours": neighbours,
                         "ms": seconds * 1e3, "eager_ms": eager * 1e3, "ns_per_particle": ns,
                         "ps_per_visit": seconds * 1e12 / max(live * neighbours, 1e-30),
                         "graphs": solver.graph_note,
                         "cpu_ratio": cpu_ns.get(n, float("nan")) / ns,
                         "floor_ms": floor * 1e3, "above_floor": seconds / floor,
                         "launches": launches, "launch_ms": overhead * 1e3,
                         "bandwidth_gbs": bw / 1e9})
            print(f"{device:7} n={live:>8} nbr={neighbours:5.1f} {seconds * 1e3:9.3f} ms "
                  f"(eager {eager * 1e3:.3f}) {ns:8.2f} ns/p  floor {floor * 1e3:.3f} ms  "
                  f"{launches} launches {overhead * 1e3:.3f} ms  [{solver.graph_note}]", flush=True)
    name = wp.get_device(devices[-1]).name if devices[-1] != "cpu" else platform.processor() or "cpu"
    lines = [f"# Simulation substep, all effects ({time.strftime('%Y-%m-%d')}, {name}, warp {wp.__version__})",
             "", "| device | particles | neighbours | ms / substep | eager ms | ns / particle-substep "
             "| ps / neighbour visit | x CPU | floor ms | x floor | copy GB/s | launches | empty launches ms |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['device']} | {r['particles']} | {r['neighbours']:.1f} | {r['ms']:.3f} | "
                     f"{r['eager_ms']:.3f} | {r['ns_per_particle']:.2f} | {r['ps_per_visit']:.0f} | "
                     f"{r['cpu_ratio']:.1f} | {r['floor_ms']:.3f} | "
                     f"{r['above_floor']:.1f} | {r['bandwidth_gbs']:.0f} | {r['launches']} | "
                     f"{r['launch_ms']:.3f} |")
    notes = sorted({f"{r['device']}: {r['graphs']}" for r in rows})
    lines += ["", "ms / substep: chunks of substeps as a bake runs them (sort by cell, CUDA graph, "
              "read-back); eager: the same chunks launched one kernel at a time. " + "; ".join(notes)]
    lines += ["", "Where a substep goes (ms, each launch synchronised on its own; sort_by_cell "
              "runs once per chunk):", "",
              "| device | particles | " + " | ".join(KERNELS) + " |", "|---|---|" + "---|" * len(KERNELS)]
    for (device, n), parts in breakdown.items():
        lines.append(f"| {device} | {n} | " + " | ".join(f"{parts.get(k, 0.0) * 1e3:.3f}" for k in KERNELS) + " |")
    if args.peer:
        lines += ["", "Peer baseline: Warp's own SPH example (`warp.examples.core.example_sph`: density, "
                  "pressure, viscosity, no walls, adhesion or dirt), its substeps timed in this run:", "",
                  "| device | particles | neighbours | ms / substep | ns / particle-substep | ps / neighbour visit |",
                  "|---|---|---|---|---|---|"]
        for device in devices:
            try:
                r = warp_example_row(device)
            except ImportError as exc:                # a Warp install without its examples
                print(f"warp example_sph {device}: skipped ({exc}); install the full warp-lang wheel", flush=True)
                lines.append(f"| {device} | skipped: {exc} | | | | |")
                continue
            print(f"warp example_sph {device}: {r['particles']} particles, {r['neighbours']:.1f} neighbours, "
                  f"{r['ms']:.3f} ms, {r['ns_per_particle']:.2f} ns/p, {r['ps_per_visit']:.0f} ps/visit", flush=True)
            lines.append(f"| {device} | {r['particles']} | {r['neighbours']:.1f} | {r['ms']:.3f} | "
                         f"{r['ns_per_particle']:.2f} | {r['ps_per_visit']:.0f} |")
    if "cpu" in devices:
        lines += cpu_thread_table([n for n in sizes if n <= args.cpu_max], args.repeats)
    if args.variants:
        lines += variant_table(args.variants, devices[-1], max(3, args.repeats // 3))
    text = "\n".join(lines) + "\n"
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(run())
