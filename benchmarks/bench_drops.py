"""Throughput of the surface-drop step (stainbake.drops) on a bunny-sized mesh, CPU and CUDA.

    python benchmarks/bench_drops.py [--sizes 10000 100000 1000000] [--devices cpu cuda:0]
        [--steps 100] [--cpu-max 100000] [--mesh PATH] [--out benchmarks/results/drops.md]
        [--footprint [--fine-cell 0.001] [--kernel-steps 20]]
    stainbake bench drops ...

With --footprint the drops do what they do in a bake with effect ``rivulets``: they carry
dirt (1 g/m^2 on a fine store of --fine-cell m cells) and draw with the streak sink, each drop
standing for the rain on its share of the surface (its footprint as wide as that share, as in
the bake); the step is then mostly the footprint kernels.  After the timed steps,
--kernel-steps more are run with a wp.synchronize after each launch, for each kernel's share
of a step (a second table).

The Stanford bunny (z up, 1 m; an icosphere of 1 m diameter when the asset is absent) gets N
drops of 10..80 uL on its upward-facing faces (area-weighted, random points), the default model
(film, detachment); merging only with --merge: at these densities most drops merge within a few
steps, and the rate would then count spent slots.  Per device and size: warm-up steps
(compilation, first touch), a wp.synchronize, then ``steps`` steps of 1 ms timed up to a final
wp.synchronize; the rate is drop-steps per second (all N drops each step, whatever their state), measured in the same run
for every device.  Writes a markdown table (benchmarks/results/drops.md).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
BUNNY = REPO.parent / "shared" / "assets" / "stanford-bunny" / "stanford-bunny.obj"
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def load_mesh(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """The bunny in the simulation frame (z up, centred, largest extent 1 m), or an icosphere
    of 1 m diameter (20 480 faces) when the file is absent: (V, 3), (F, 3), a name."""
    import trimesh

    if path.exists():
        mesh = trimesh.load(path, force="mesh", process=False)
        v = np.asarray(mesh.vertices, np.float64) @ Y_UP_TO_Z_UP.T
        name = path.name
    else:
        mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
        v = np.asarray(mesh.vertices, np.float64)
        name = "icosphere (bunny not found)"
    v -= (v.min(axis=0) + v.max(axis=0)) / 2
    v /= (v.max(axis=0) - v.min(axis=0)).max()
    return v, np.asarray(mesh.faces, np.int64), name


def seed_points(mesh, n: int, rng, shuffled: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n random points on upward-facing faces (n_z > 0.2), area-weighted: faces, points, masses
    (kg), in :func:`stainbake.drops.spatial_order` as the bake seeds them (``shuffled``: in the
    random order drawn)."""
    up = np.flatnonzero(mesh.normals[:, 2] > 0.2)
    weights = mesh.areas[up] / mesh.areas[up].sum()
    faces = up[rng.choice(len(up), size=n, p=weights)]
    from stainbake.mesh import points_on_faces

    points = points_on_faces(mesh.vertices[mesh.faces], faces, rng.random(n), rng.random(n))
    masses = rng.uniform(1.0e-5, 8.0e-5, n)
    if not shuffled:                # as the bake seeds them (rivulets): along a Morton curve
        from stainbake.drops import spatial_order

        order = spatial_order(points)
        faces, points, masses = faces[order], points[order], masses[order]
    return faces, points, masses


def footprint_sim(mesh, store, device: str, merge: bool):
    """A DropSim that carries dirt over ``store`` (1 g/m^2) and draws with the streak sink."""
    from stainbake.drops import DropParams, DropSim, make_dirt
    from stainbake.effects.rivulets import make_streak_sink, streak_sink

    params = DropParams(merge=merge)
    dirt = make_dirt(store, 1e-3 * store.area.astype(np.float64), pickup=50.0, device=device)
    sink = make_streak_sink(store, params, device)
    return DropSim(mesh, params, device, sink=streak_sink, sink_state=sink, dirt=dirt)


def kernel_shares(sim, steps: int) -> dict[str, float]:
    """Seconds a step of each kernel of the step (name -> s), a wp.synchronize after each launch."""
    import warp as wp

    if steps <= 0:
        return {}
    sim.run(1)                                       # records the step's launches
    per: dict[str, float] = {}
    for _ in range(steps):
        for launch in sim._launches[1]:
            t0 = time.perf_counter()
            launch.launch()
            wp.synchronize()
            per[launch.kernel.key] = per.get(launch.kernel.key, 0.0) + time.perf_counter() - t0
    return {k: v / steps for k, v in per.items()}


def measure(mesh, device: str, n: int, steps: int, warmup: int, merge: bool, store=None,
            kernel_steps: int = 0, shuffled: bool = False) -> dict:
    import warp as wp

    from stainbake.drops import DropParams, DropSim

    rng = np.random.default_rng(0)
    faces, points, masses = seed_points(mesh, n, rng, shuffled)
    if store is None:
        sim = DropSim(mesh, DropParams(merge=merge), device)
        sim.seed(points, masses, faces)
    else:                   # each drop stands for its share of the surface, as in the bake
        sim = footprint_sim(mesh, store, device, merge)
        sim.seed(points, masses, faces, spread=float(np.sqrt(mesh.areas.sum() / n)))
    sim.run(warmup)
    wp.synchronize()
    before = sim.counters()
    t0 = time.perf_counter()
    sim.run(steps)
    wp.synchronize()
    seconds = time.perf_counter() - t0
    after = sim.counters()
    st = sim.state()
    row = {"device": device, "drops": n, "order": "random" if shuffled else "Morton", "steps": steps, "seconds": seconds,
           "rate": n * steps / seconds, "attached": float((st.status == 0).mean()),
           "crossings": (after["crossings"] - before["crossings"]) / (n * steps),
           "ledger": sim.ledger()["relative"]}
    if store is not None:
        row["dirt_ledger"] = sim.dirt_ledger()["relative"]
        row["kernels"] = kernel_shares(sim, kernel_steps)
    return row


def run(argv: list[str] | None = None) -> int:
    """Run the benchmark; print and write the markdown table; 0."""
    p = argparse.ArgumentParser(prog="stainbake bench drops", description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000], help="drop counts")
    p.add_argument("--devices", nargs="+", default=None, help="warp devices (default: cpu, and cuda:0 if present)")
    p.add_argument("--steps", type=int, default=100, help="timed steps of 1 ms per size")
    p.add_argument("--warmup", type=int, default=10, help="untimed steps first (compilation)")
    p.add_argument("--cpu-max", type=int, default=100_000, help="largest size run on the CPU")
    p.add_argument("--merge", action="store_true",
                   help="merge touching drops (at 1e5+ drops on the bunny most merge within steps, so the "
                        "rate then counts spent slots; off by default: every drop stays live)")
    p.add_argument("--footprint", action="store_true",
                   help="drops carry dirt on a fine store and draw with the streak sink, as in a bake with rivulets")
    p.add_argument("--fine-cell", type=float, default=0.001, help="the fine store's cell with --footprint, m")
    p.add_argument("--kernel-steps", type=int, default=20,
                   help="steps timed kernel by kernel with --footprint (a sync after each launch)")
    p.add_argument("--orders", nargs="+", choices=("morton", "random"), default=["morton", "random"],
                   help="seed orders to time: along a Morton curve (as the bake seeds), and as drawn")
    p.add_argument("--mesh", default=str(BUNNY), help="mesh file (default: the Stanford bunny)")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "drops.md"), help="markdown output ('' for none)")
    args = p.parse_args(argv)
    if args.fine_cell <= 0:
        p.error(f"--fine-cell must be a positive length in metres (got {args.fine_cell})")
    if args.kernel_steps < 0:
        p.error(f"--kernel-steps must be 0 or more (got {args.kernel_steps})")

    import warp as wp

    from stainbake.drops import DropMesh

    wp.config.quiet = True
    wp.init()
    devices = args.devices or (["cpu"] + (["cuda:0"] if wp.is_cuda_available() else []))
    v, f, name = load_mesh(Path(args.mesh))
    mesh = DropMesh(v, f)
    store = None
    if args.footprint:
        from stainbake.fine import FineStore

        print(f"fine store at {args.fine_cell} m", file=sys.stderr)
        store = FineStore.from_mesh(v, f, cell=args.fine_cell, device=devices[-1])
    rows = []
    for device in devices:
        for n in args.sizes:
            if device == "cpu" and n > args.cpu_max:
                continue
            for order in args.orders:
                print(f"{device}: {n} drops, {order} order", file=sys.stderr)
                rows.append(measure(mesh, device, n, args.steps, args.warmup, args.merge, store, args.kernel_steps,
                                    shuffled=order == "random"))
    table = markdown(rows, mesh, name, args, store)
    print(table)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(table)
    return 0


def markdown(rows: list[dict], mesh, name: str, args, store=None) -> str:
    import warp as wp

    cpu = {(r["drops"], r["order"]): r["rate"] for r in rows if r["device"] == "cpu"}
    merging = "on" if args.merge else "off"
    footprint = (f"; with dirt and the streak sink on a fine store of {store.entries:,} entries at "
                 f"{args.fine_cell * 1000:g} mm (--footprint)" if store is not None else "; no sink, no dirt")
    lines = [
        "# Surface-drop step benchmark",
        "",
        f"Mesh {name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces ({mesh.boundary_edges} boundary "
        f"half-edges), 1 m, z up.  Drops of 10..80 uL seeded on the upward faces; default DropParams (film, "
        f"detachment), merging {merging}{footprint}; {args.warmup} warm-up steps, then {args.steps} timed steps of 1 ms between "
        f"two wp.synchronize.  warp {wp.__version__}, {platform.machine()}, {os.cpu_count()} CPU cores (Warp CPU "
        f"kernels run on one), load average {os.getloadavg()[0]:.1f} at the end.",
        "",
        "Seed order: Morton = along a Morton curve over the positions (stainbake.drops.spatial_order, as "
        "the bake seeds each wave), random = as drawn.",
        "",
        "| device | drops | order | seconds | drop-steps/s | ns / drop-step | x CPU | attached at end | "
        "crossings / drop-step | ledger residual |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        key = (r["drops"], r["order"])
        ratio = f"{r['rate'] / cpu[key]:.0f}" if r["device"] != "cpu" and key in cpu else "-"
        lines.append(f"| {r['device']} | {r['drops']:,} | {r['order']} | {r['seconds']:.3f} | {r['rate']:.3g} | "
                     f"{1e9 / r['rate']:.2f} | "
                     f"{ratio} | {r['attached']:.0%} | {r['crossings']:.3f} | {r['ledger']:.1e} |")
    timed = [r for r in rows if r.get("kernels")]
    if timed:
        names = list(dict.fromkeys(k for r in timed for k in r["kernels"]))
        lines += ["", f"Each kernel's time a step, ms ({args.kernel_steps} steps, a wp.synchronize after each "
                  f"launch); dirt ledger residual at the end:", "",
                  "| device | drops | order | " + " | ".join(names) + " | dirt ledger |",
                  "|---|---|---|" + "---|" * (len(names) + 1)]
        for r in timed:
            lines.append(f"| {r['device']} | {r['drops']:,} | {r['order']} | "
                         + " | ".join(f"{r['kernels'].get(k, 0.0) * 1e3:.3f}" for k in names)
                         + f" | {r['dirt_ledger']:.1e} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    run(sys.argv[1:])
