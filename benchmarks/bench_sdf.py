"""Benchmark of the SDF/normal field: the Stanford bunny at several resolutions.

Methods: ``sparse`` (stainbake.sdf.compute_sdf), ``brute`` (one unbounded Warp winding-number query
per voxel of the dense grid), and peers run from another Python (``--peer-python``, a venv holding
pysdf and/or open3d; never project dependencies): ``pysdf`` and ``open3d`` (signed distance,
nsamples=3, plus closest points for normals).  Every method runs in its own process so that its
peak memory (max RSS above the process's RSS after loading the mesh) is its own.

Errors are measured against the brute-force Warp query (winding number, accuracy 2) in the band,
|d| < band * voxel, in voxels; normals in degrees.  The reference is evaluated on every voxel of
the bricks the sparse field stores (they hold the whole band) and on a random sample of other
voxels (for the sign beyond the band), so it is exact also where the full brute-force grid is not
timed.

    python benchmarks/bench_sdf.py --res 128 256 [--res-brute 128 256] [--peers pysdf:256 open3d:128]
        [--peer-python /tmp/peervenv/bin/python] [--devices cpu cuda:0] [--out benchmarks/results/sdf.md]

Also callable as ``run(argv)`` (``stainbake bench sdf``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BUNNY = Path("/work/shared/assets/stanford-bunny/stanford-bunny.obj")
REPO = Path(__file__).resolve().parent.parent
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def rss_mb() -> float:
    """Current resident set size of this process, MB (Linux)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MB (Linux: ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6


def cpu_seconds() -> float:
    """User + system CPU time of this process so far, all threads (s)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def load_bunny(path: Path = BUNNY) -> tuple[np.ndarray, np.ndarray]:
    """The bunny in the simulation frame: z up, centred, largest extent 1 m.  (V, 3), (F, 3)."""
    import trimesh

    mesh = trimesh.load(path, force="mesh", process=False)
    v = np.asarray(mesh.vertices, np.float64) @ Y_UP_TO_Z_UP.T
    v -= (v.min(axis=0) + v.max(axis=0)) / 2
    v /= (v.max(axis=0) - v.min(axis=0)).max()
    return v, np.asarray(mesh.faces, np.int64)


# --- workers (each in its own process) ---------------------------------------------------------

def _centres(job: dict) -> np.ndarray:
    """All voxel centres of the job's grid, (N, 3) float32, C order."""
    axes = [job["origin"][a] + job["voxel"] * np.arange(job["shape"][a]) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.float32)


def _worker_stainbake(job: dict, method: str) -> dict:
    import warp as wp

    from stainbake.sdf import VoxelizeSettings, brute_force_sdf, compute_sdf, grid_for

    wp.config.quiet = True
    data = np.load(job["mesh"])
    v, f = data["vertices"], data["faces"]
    device = job["device"]
    settings = VoxelizeSettings(resolution=job["resolution"], band=job["band"], pad=job["pad"])
    compute_sdf(v, f, VoxelizeSettings(resolution=16), device)        # compile the kernels
    brute_force_sdf(v, f, VoxelizeSettings(resolution=16), device)
    wp.synchronize()
    base = rss_mb()
    if device != "cpu":
        wp.synchronize()
    t0, c0 = time.perf_counter(), cpu_seconds()
    if method == "sparse":
        best = None
        for _ in range(1 if device == "cpu" else 2):          # on a GPU: the faster of two runs
            phases: dict[str, float] = {}
            t0, c0 = time.perf_counter(), cpu_seconds()

            def note(fraction, text=None, t0=t0, phases=phases):
                phases.setdefault(str(text), round(time.perf_counter() - t0, 4))

            grid = compute_sdf(v, f, settings, device, progress=note)
            wp.synchronize()
            run = (time.perf_counter() - t0, cpu_seconds() - c0, phases)
            best = run if best is None or run[0] < best[0] else best
        seconds, cpu, phases = best
        np.savez(job["result"], **grid.to_arrays())
        info = {"bricks": grid.brick_count, "of": int(grid.table.size), "stored_mb": grid.nbytes / 1e6,
                "phases_s": phases}
    else:
        spec, sdf, normal = brute_force_sdf(v, f, settings, device, spec=grid_for(v, settings))
        wp.synchronize()
        seconds, cpu = time.perf_counter() - t0, cpu_seconds() - c0
        info = {}
    out = {"seconds": seconds, "cpu_seconds": cpu, "peak_mb": peak_rss_mb() - base, **info}
    if device != "cpu":
        out["gpu_peak_mb"] = wp.get_mempool_used_mem_high(device) / 1e6
    return out


def _worker_reference(job: dict) -> dict:
    """Brute-force values on the stored voxels of the sparse result and on a random sample."""
    import warp as wp

    from stainbake.kernels.sdf import voxel_distances
    from stainbake.sdf import SdfGrid, VoxelizeSettings
    from stainbake.sdf.build import wall_meshes

    wp.config.quiet = True
    data = np.load(job["mesh"])
    v, f = data["vertices"], data["faces"]
    grid = SdfGrid.from_arrays(dict(np.load(job["sparse"])))
    spec = grid.spec
    settings = VoxelizeSettings(resolution=job["resolution"], band=job["band"], pad=job["pad"])
    sdf, normal = grid.dense()
    stored = np.flatnonzero(np.repeat(np.repeat(np.repeat(grid.table >= 0, 8, 0), 8, 1), 8, 2)
                            [:spec.shape[0], :spec.shape[1], :spec.shape[2]].reshape(-1))
    rng = np.random.default_rng(0)
    sample = rng.choice(sdf.size, size=min(sdf.size, 200_000), replace=False)
    index = np.unique(np.concatenate([stored, sample]))
    ijk = np.stack(np.unravel_index(index, spec.shape), axis=-1).astype(np.int32)
    device = job["device"]
    with wp.ScopedDevice(device):
        walls = wall_meshes(v, f.astype(np.int32), settings, spec.voxel_size, device)
        d = wp.zeros(len(ijk), dtype=wp.float32)
        n = wp.zeros(len(ijk), dtype=wp.vec3)
        wp.launch(voxel_distances, dim=len(ijk),
                  inputs=[*walls.args(), wp.array(ijk, dtype=wp.vec3i), wp.vec3(*spec.origin), spec.voxel_size,
                          walls.accuracy, walls.threshold],
                  outputs=[d, n])
        ref_d, ref_n = d.numpy(), n.numpy()
    np.savez(job["result"], index=index, sdf=ref_d, normal=ref_n)
    return {}


def _worker_peer(job: dict, method: str) -> dict:
    """pysdf / open3d on every voxel centre (run with the peer Python, needs only numpy + peer)."""
    data = np.load(job["mesh"])
    v, f = data["vertices"], data["faces"]
    points = _centres(job)
    normal = None
    if method == "pysdf":
        from pysdf import SDF

        base = rss_mb()
        t0, c0 = time.perf_counter(), cpu_seconds()
        sdf_fn = SDF(v.astype(np.float32), f.astype(np.uint32))
        sdf = -sdf_fn(points)                                       # pysdf: positive inside
        seconds, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    elif method == "open3d":
        import open3d as o3d

        base = rss_mb()
        t0, c0 = time.perf_counter(), cpu_seconds()
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
        query = o3d.core.Tensor(points)
        sdf = scene.compute_signed_distance(query, nsamples=3).numpy()
        closest = scene.compute_closest_points(query)["points"].numpy()
        delta = (points - closest) * np.sign(sdf)[:, None]
        normal = delta / np.maximum(np.linalg.norm(delta, axis=1, keepdims=True), 1e-12)
        seconds, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    else:
        raise ValueError(method)
    out = {"seconds": seconds, "cpu_seconds": cpu, "peak_mb": peak_rss_mb() - base}
    idx = np.load(job["index"])["index"]
    save = {"sdf": sdf.reshape(-1)[idx].astype(np.float32)}
    if normal is not None:
        save["normal"] = normal[idx].astype(np.float32)
    np.savez(job["result"], **save)
    return out


def _worker_main(argv: list[str]) -> None:
    job = json.loads(Path(argv[1]).read_text())
    method = job["method"]
    if method == "compile":
        import warp as wp

        from stainbake.kernels import sdf as kernels

        wp.load_module(kernels, device=job["device"])
        out = {}
    elif method in ("sparse", "brute"):
        out = _worker_stainbake(job, method)
    elif method == "reference":
        out = _worker_reference(job)
    else:
        out = _worker_peer(job, method)
    Path(job["report"]).write_text(json.dumps(out))


# --- orchestration -----------------------------------------------------------------------------

def _spawn(python: str, job: dict, workdir: Path, timeout: float) -> dict | None:
    """Run one worker; its report dict, or None (with the reason printed) if it failed."""
    job_path = workdir / f"job_{job['method']}_{job['resolution']}_{job['device'].replace(':', '')}.json"
    job["report"] = str(job_path.with_suffix(".out.json"))
    job_path.write_text(json.dumps(job))
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    try:
        proc = subprocess.run([python, str(Path(__file__).resolve()), "--worker", str(job_path)],
                              env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        print(f"  {job['method']} {job['resolution']}³: over {timeout:.0f} s, skipped", file=sys.stderr)
        return None
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        print(f"  {job['method']} {job['resolution']}³ failed: {' | '.join(tail)}", file=sys.stderr)
        return None
    return json.loads(Path(job["report"]).read_text())


def _errors(values: np.ndarray, normals: np.ndarray | None, ref: dict, far: float, voxel: float) -> dict:
    """Band errors (voxels, degrees) and sign mismatches beyond the band against the reference."""
    band = np.abs(ref["sdf"]) < far
    err = np.abs(values[band] - ref["sdf"][band]) / voxel
    out = {"max_err": float(err.max()), "mean_err": float(err.mean()), "band_voxels": int(band.sum())}
    beyond = ~band
    out["sign_beyond"] = int((np.sign(values[beyond]) != np.sign(ref["sdf"][beyond])).sum())
    out["checked_beyond"] = int(beyond.sum())
    if normals is not None:
        cos = np.clip(np.einsum("ij,ij->i", normals[band], ref["normal"][band]), -1.0, 1.0)
        out["normal_deg"] = float(np.degrees(np.arccos(cos)).max())
    return out


def run(argv: list[str] | None = None) -> str:
    """Run the benchmark; print and write a markdown table; return it."""
    p = argparse.ArgumentParser(prog="stainbake bench sdf", description=__doc__.splitlines()[0])
    p.add_argument("--res", type=int, nargs="+", default=[128, 256], help="resolutions (voxels, longest axis)")
    p.add_argument("--res-brute", type=int, nargs="*", default=None,
                   help="resolutions at which to time the full brute-force grid (default: those <= 256 on CPU)")
    p.add_argument("--peers", nargs="*", default=["pysdf:256", "open3d:128"],
                   help="peer libraries to run, NAME[:MAX_RESOLUTION] (open3d with normals is slow: 9 min at 256³)")
    p.add_argument("--peer-python", default="/tmp/peervenv/bin/python", help="Python with the peer libraries")
    p.add_argument("--devices", nargs="+", default=None, help="warp devices (default: cpu, and cuda:0 if present)")
    p.add_argument("--band", type=float, default=4.0, help="band half-width, voxels")
    p.add_argument("--pad", type=float, default=0.05, help="padding, m")
    p.add_argument("--mesh", default=str(BUNNY), help="mesh file (default: the Stanford bunny)")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per worker")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "sdf.md"), help="markdown output")
    args = p.parse_args(argv)

    import warp as wp

    from stainbake.sdf import VoxelizeSettings, grid_for

    wp.config.quiet = True
    devices = args.devices or (["cpu"] + (["cuda:0"] if wp.is_cuda_available() else []))
    if args.peers and not Path(args.peer_python).exists():
        print(f"no peer Python at {args.peer_python}: peers skipped (see --peer-python)", file=sys.stderr)
        args.peers = []
    v, f = load_bunny(Path(args.mesh))
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_sdf_") as tmp:
        work = Path(tmp)
        mesh_path = work / "mesh.npz"
        np.savez(mesh_path, vertices=v, faces=f)
        for device in devices:      # compile (or load) the kernels once, outside the measured workers
            _spawn(sys.executable, {"mesh": str(mesh_path), "resolution": 16, "band": args.band, "pad": args.pad,
                                    "method": "compile", "device": device}, work, args.timeout)
        for res in args.res:
            spec = grid_for(v, VoxelizeSettings(resolution=res, band=args.band, pad=args.pad))
            far = args.band * spec.voxel_size
            base_job = {"mesh": str(mesh_path), "resolution": res, "band": args.band, "pad": args.pad,
                        "origin": list(spec.origin), "voxel": spec.voxel_size, "shape": list(spec.shape)}
            ref = None
            for device in devices:
                print(f"{res}³ {device}: sparse", file=sys.stderr)
                sparse_path = work / f"sparse_{res}_{device.replace(':', '')}.npz"
                sparse = _spawn(sys.executable, {**base_job, "method": "sparse", "device": device,
                                                 "result": str(sparse_path)}, work, args.timeout)
                if sparse is None:
                    continue
                if ref is None:
                    print(f"{res}³: reference", file=sys.stderr)
                    ref_path = work / f"ref_{res}.npz"
                    if _spawn(sys.executable, {**base_job, "method": "reference", "device": device,
                                               "sparse": str(sparse_path), "result": str(ref_path)},
                              work, args.timeout) is not None:
                        ref = dict(np.load(ref_path))
                from stainbake.sdf import SdfGrid

                grid = SdfGrid.from_arrays(dict(np.load(sparse_path)))
                row = {"method": "stainbake sparse", "device": device, "res": res, "shape": spec.shape, **sparse}
                if ref is not None:
                    d, n = grid.dense()
                    row.update(_errors(d.reshape(-1)[ref["index"]], n.reshape(-1, 3)[ref["index"]], ref,
                                       far, spec.voxel_size))
                    row["dense_mb"] = (d.nbytes + n.nbytes) / 1e6
                rows.append(row)
                brute_res = args.res_brute if args.res_brute is not None else ([r for r in args.res if r <= 256]
                                                                               if device == "cpu" else args.res)
                if res in brute_res:
                    print(f"{res}³ {device}: brute force", file=sys.stderr)
                    brute = _spawn(sys.executable, {**base_job, "method": "brute", "device": device},
                                   work, args.timeout)
                    if brute is not None:
                        rows.append({"method": "warp brute force (winding)", "device": device, "res": res,
                                     "shape": spec.shape, **brute, "max_err": 0.0, "mean_err": 0.0})
            peers = [name for name, _, top in (p.partition(":") for p in args.peers) if not top or res <= int(top)]
            if ref is None or not peers:
                continue
            index_path = work / f"index_{res}.npz"
            np.savez(index_path, index=ref["index"])
            for peer in peers:
                print(f"{res}³: {peer}", file=sys.stderr)
                peer_path = work / f"{peer}_{res}.npz"
                out = _spawn(args.peer_python, {**base_job, "method": peer, "device": "cpu",
                                                "index": str(index_path), "result": str(peer_path)},
                             work, args.timeout)
                if out is None:
                    continue
                got = dict(np.load(peer_path))
                rows.append({"method": peer, "device": "cpu (2 threads)", "res": res, "shape": spec.shape, **out,
                             **_errors(got["sdf"], got.get("normal"), ref, far, spec.voxel_size)})
    table = _markdown(rows, v, f, args)
    print(table)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(table)
    return table


def _markdown(rows: list[dict], v: np.ndarray, f: np.ndarray, args) -> str:
    import platform

    import warp as wp

    def num(x, fmt):
        return "-" if x is None else format(x, fmt)

    lines = [
        "# SDF benchmark: Stanford bunny",
        "",
        f"Mesh {Path(args.mesh).name}: {len(v)} vertices, {len(f)} faces (open: holes), normalised to 1 m, z up; "
        f"pad {args.pad} m, band {args.band} voxels. warp {wp.__version__}, {platform.machine()}, "
        f"{os.cpu_count()} CPU cores (warp CPU kernels run on one).",
        "Errors against the brute-force Warp winding-number query, in the band |d| < band * voxel: distance in "
        "voxels, normal in degrees; 'sign beyond': voxels beyond the band whose sign differs (of those checked). "
        "Peak MB: max RSS above the process's RSS after loading (GPU: Warp mempool high-water mark). "
        "CPU s: user + system time of all the method's threads (less sensitive than wall time to other "
        f"load on the machine; load average at the start: {os.getloadavg()[0]:.1f}).",
        "",
        "| method | device | N | grid | wall s | CPU s | peak MB | stored MB (dense MB) | band max err "
        "| band mean err | normal max deg | sign beyond |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        stored = "-"
        if "stored_mb" in r:
            stored = f"{r['stored_mb']:.0f} ({r['dense_mb']:.0f})" if "dense_mb" in r else f"{r['stored_mb']:.0f}"
        peak = num(r.get("peak_mb"), ".0f")
        if "gpu_peak_mb" in r:
            peak += f" (GPU {r['gpu_peak_mb']:.0f})"
        sign = f"{r['sign_beyond']} / {r['checked_beyond']}" if "sign_beyond" in r else "-"
        lines.append(f"| {r['method']} | {r['device']} | {r['res']} | {'x'.join(map(str, r['shape']))} | "
                     f"{r['seconds']:.2f} | {num(r.get('cpu_seconds'), '.2f')} | {peak} | {stored} | {num(r.get('max_err'), '.2e')} | "
                     f"{num(r.get('mean_err'), '.2e')} | {num(r.get('normal_deg'), '.2f')} | {sign} |")
    timed = [r for r in rows if r.get("phases_s")]
    if timed:
        lines += ["", "Sparse build: seconds from the start at which each phase began (progress notes):", ""]
        for r in timed:
            steps = ", ".join(f"{name} {t:.3f}" for name, t in r["phases_s"].items())
            lines.append(f"- {r['device']} {r['res']}³ (total {r['seconds']:.3f} s): {steps}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--worker":
        _worker_main(sys.argv[1:])
    else:
        run(sys.argv[1:])
