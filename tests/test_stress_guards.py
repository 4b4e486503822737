"""Stress suite, guards: each guard of docs/stability.md exists and fires when it should.

- a per-step finiteness check quarantines a particle whose state turned NaN (counted, respawned,
  nothing else touched);
- wall-table look-ups are clamped to [0, h] (a particle inside the wall reads the d = 0 value);
- adaptive time stepping: the dt history and the limiting bound are summarised in diagnostics;
- warnings: a guard that fired is reported in ``diagnostics["warnings"]`` (copied into bake.json);
- a sign-robust SDF for open meshes (winding number) and a slab for sheets thinner than a voxel.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from conftest import TINY, asset
from stainbake.grid import GridSpec
from stainbake.kernels import sph
from stainbake.sim import SimSettings, parse_effects
from stainbake.sim.analytic import plane, sdf_grid
from stainbake.sim.solver import Solver
import stainbake.sim.solver as solver_module
from stress_meshes import check_invariants, run_checked, thin_plate, wall_distance

HERE = Path(__file__).resolve().parent
L0 = 0.03


def floor_solver(effects=("adhesion", "insoluble_dirt"), rain_rate=0.0, device="cpu", **settings):
    """A 0.6 m box with a floor at z = -0.2 (voxel 0.025 m); no rain unless ``rain_rate``."""
    spec = GridSpec.around(np.array([-0.3] * 3), np.array([0.3] * 3), 25, 0.0)
    wall = sdf_grid(plane((0, 0, -0.2), (0, 0, 1)), spec)
    table = {name: {} for name in effects}
    table["rain"] = {"rate": rain_rate}
    sim = SimSettings(particle_spacing=L0, max_particles=settings.pop("max_particles", 500), **settings)
    return Solver(wall, spec, sim, parse_effects(table, "effects"), 0, device)


def resting_block(solver, n=4):
    """An n^3 lattice block of particles resting on the floor."""
    g = np.arange(n) * L0
    x = np.array([(a - 0.05, b - 0.05, -0.2 + 0.5 * L0 + c) for a in g for b in g for c in g])
    solver.place(x)
    return x


# --- NaN quarantine --------------------------------------------------------------------------

NAN_SCRIPT = r"""
import json, sys
import numpy as np
sys.path.insert(0, {here!r})
from test_stress_guards import floor_solver, resting_block
from stress_meshes import check_invariants
solver = floor_solver(device={device!r})
resting_block(solver)
for _ in range(5):
    solver.step()
before = solver.live_state()
victim = int(before["index"][10])
victim_id = int(before["id"][10])
array = solver.particles.{field}
host = array.numpy()
host[victim] = np.nan
array.assign(host)
solver.step()
after = solver.live_state()
out = {{"live_before": len(before["x"]), "live_after": len(after["x"]),
        "victim_alive": bool(victim_id in set(after["id"].tolist())),
        "diagnostics": {{k: v for k, v in solver.diagnostics().items() if isinstance(v, (int, float, list))}}}}
try:
    for _ in range(5):
        solver.step()
    check_invariants(solver, expect_nan=1)
    out["invariants"] = "ok"
except AssertionError as exc:
    out["invariants"] = str(exc)
print("RESULT " + json.dumps(out))
"""


def run_nan_injection(field: str, device: str = "cpu") -> dict:
    """Inject NaN into ``solver.<field>[0]`` of one particle of a resting block, in a subprocess
    (a crash must fail the test, not kill the test session)."""
    script = NAN_SCRIPT.format(here=str(HERE), field=field, device=device)
    proc = subprocess.run([sys.executable, "-c", script],
                          capture_output=True, text=True, timeout=300, cwd=HERE)
    assert proc.returncode == 0, f"solver process died (rc {proc.returncode}): {proc.stderr[-2000:]}"
    line = next(l for l in proc.stdout.splitlines() if l.startswith("RESULT "))
    return json.loads(line[len("RESULT "):])


def check_quarantine(out: dict) -> None:
    assert out["diagnostics"]["nan_respawned"] == 1, out
    assert not out["victim_alive"], out
    assert out["live_after"] == out["live_before"] - 1, "only the bad particle may go"
    assert out["invariants"] == "ok", out
    assert any("nan" in w.lower() for w in out["diagnostics"].get("warnings", [])), out


@pytest.mark.parametrize("field", ["v", "x"])
def test_nan_particle_is_quarantined(field):
    check_quarantine(run_nan_injection(field))


def test_nan_particle_is_quarantined_on_cuda(cuda_device):
    check_quarantine(run_nan_injection("v", cuda_device))


# --- clamped look-ups ------------------------------------------------------------------------

@wp.kernel
def _lookup(table: wp.array(dtype=float), inv_step: float, d: wp.array(dtype=float), out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = sph.table_lookup(table, inv_step, d[i])


def test_table_lookup_is_clamped_to_the_table():
    """d < 0 reads the d = 0 entry, d > h the last entry, never outside the array."""
    values = np.linspace(5.0, 1.0, 17).astype(np.float32)          # table on d in [0, h], h = 0.16
    step = 0.01
    d = np.array([-1e9, -0.5, -1e-6, 0.0, 0.005, 0.16, 0.2, 1e9, np.inf, -np.inf], np.float32)
    out = wp.zeros(len(d), dtype=float, device="cpu")
    wp.launch(_lookup, dim=len(d), inputs=[wp.array(values, dtype=float, device="cpu"), 1.0 / step,
                                           wp.array(d, dtype=float, device="cpu"), out], device="cpu")
    got = out.numpy()
    expected = np.interp(np.clip(d, 0.0, 0.16), np.arange(17) * step, values)
    np.testing.assert_allclose(got, expected, rtol=1e-6)


def test_particle_inside_the_wall_is_clamped_and_projected():
    solver = floor_solver()
    inside = np.array([[0.0, 0.0, -0.2 - 0.3 * L0], [0.1, 0.1, -0.2 - 0.45 * L0]])
    solver.place(inside)
    solver.step()
    diag = solver.diagnostics()
    assert diag["clamped_lookups"] == 2
    assert diag["penetration_max_m"] > 0.0
    state = check_invariants(solver)
    assert state["live"] == 2
    d = wall_distance(solver, solver.live_state()["x"].astype(np.float64))
    np.testing.assert_allclose(d, 0.5 * L0, atol=0.01 * L0)        # projected to d_min = l0 / 2


# --- adaptive time stepping ------------------------------------------------------------------

def test_dt_statistics_match_the_history():
    solver = floor_solver(rain_rate=60.0)
    run_checked(solver, 60)
    diag = solver.diagnostics()
    dts = np.asarray(solver.dts)
    assert len(dts) == diag["steps"] == 60
    assert diag["dt_min_s"] == pytest.approx(dts.min()) and diag["dt_max_s"] == pytest.approx(dts.max())
    assert diag["dt_median_s"] == pytest.approx(np.median(dts))
    assert dts.max() <= solver.settings.dt_max


def test_dt_history_names_the_limiting_bound():
    solver = floor_solver(rain_rate=60.0, effects=("adhesion",))
    run_checked(solver, 60)
    limited = solver.diagnostics()["dt_limited_by"]
    assert isinstance(limited, dict) and sum(limited.values()) == 60
    assert set(limited) <= set(solver.dt_bounds(1.0, 1.0))


def test_run_ends_at_its_duration_while_chunks_overrun():
    """A run launches whole chunks; the device clock idles once it reaches the end, so the run
    stops at the first substep past its duration, and single steps continue after it."""
    solver = floor_solver(rain_rate=60.0)
    solver.run(0.0123)
    dts = np.asarray(solver.dts)
    assert len(dts) == solver.steps and solver.steps % solver_module.CHUNK_STEPS != 0
    assert solver.time - dts[-1] < 0.0123 - 1e-12 <= solver.time
    assert solver.time == pytest.approx(dts.sum(), rel=1e-12)
    dt = solver.step()
    assert dt > 0 and solver.steps == len(dts) + 1
    check_invariants(solver)


# --- warnings --------------------------------------------------------------------------------

def test_guards_that_fired_are_warned_about():
    """A particle budget too small for the rain, and a particle placed inside the wall."""
    solver = floor_solver(rain_rate=500.0, max_particles=20)
    solver.place(np.array([[0.0, 0.0, -0.2 - 0.3 * L0]]))
    run_checked(solver, 40)
    diag = solver.diagnostics()
    assert diag["particles_not_emitted_budget"] > 0 and diag["clamped_lookups"] > 0
    text = " ".join(diag["warnings"]).lower()
    assert "budget" in text or "max_particles" in text, diag["warnings"]
    assert "inside" in text or "clamp" in text, diag["warnings"]


def test_quiet_run_has_no_warnings():
    """Warnings must mean something: a plain run with a big enough budget warns about nothing."""
    solver = floor_solver(rain_rate=20.0, max_particles=3000)
    run_checked(solver, 40)
    assert solver.diagnostics().get("warnings", []) == []


def test_bake_json_reports_the_budget_warning(tmp_path):
    from stainbake.cli import main
    from stress_meshes import ledge_overhang

    model = tmp_path / "ledge.obj"
    ledge_overhang().export(model)
    out = tmp_path / "out"
    code = main([str(model), "-o", str(out), "--cache-dir", str(tmp_path / "cache"), *TINY, "--up", "z",
                 "--set", "simulate.max_particles=30"])
    assert code == 0
    report = json.loads((out / "bake.json").read_text())
    assert report["simulation"]["particles_not_emitted_budget"] > 0
    assert any("max_particles" in w or "budget" in w for w in report["warnings"]), report["warnings"]


# --- sign-robust SDF for open meshes, thin sheets --------------------------------------------

def _winding_numbers(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number (sum of signed solid angles / 4 pi, Van Oosterom-Strackee)."""
    out = np.zeros(len(points))
    for start in range(0, len(points), 64):
        p = points[start:start + 64, None, None, :]
        a, b, c = (vertices[faces[:, i]][None, :, :] - p[:, :, 0] for i in range(3))
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        div = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", b, c) * la
               + np.einsum("pfi,pfi->pf", c, a) * lb)
        out[start:start + 64] = 2.0 * np.arctan2(det, div).sum(axis=1) / (4.0 * np.pi)
    return out


def test_open_scan_is_signed_by_winding_number():
    """The hole-riddled bunny scan: the SDF sign agrees with a brute-force winding number at random
    points away from the surface (|d| > 1.5 voxels), inside points included."""
    from stainbake.asset.load import load_model
    from stainbake.sdf import VoxelizeSettings, compute_sdf

    model = load_model(asset("bunny-scan-res2-messy/bun_zipper_res2.ply"))
    vertices, faces, _ = model.sim_mesh()
    grid = compute_sdf(vertices, faces, VoxelizeSettings(resolution=48, band=5.0), "cpu")
    rng = np.random.default_rng(5)
    lo, hi = vertices.min(0), vertices.max(0)
    points = rng.uniform(lo, hi, size=(1500, 3))
    from stainbake.grid import trilinear

    d = trilinear(grid.sdf, grid.spec, points, outside=grid.far)
    keep = np.abs(d) > 1.5 * grid.spec.voxel_size
    points, d = points[keep][:400], d[keep][:400]
    w = _winding_numbers(np.asarray(vertices, float), np.asarray(faces), points)
    inside = w > 0.5
    assert inside.sum() > 30 and (~inside).sum() > 30, "the sample must hold both sides"
    agree = (d < 0) == inside
    assert agree.mean() >= 0.99, f"{(~agree).sum()} of {len(agree)} points signed wrongly"


def test_plate_thinner_than_a_voxel_is_a_slab():
    """A 4 mm plate in a 23 mm voxel grid: solid at its mid-plane, fluid a voxel either side."""
    from stainbake.sdf import VoxelizeSettings, compute_sdf

    mesh = thin_plate(thickness=0.004, tilt_deg=0.0)
    grid = compute_sdf(np.asarray(mesh.vertices), np.asarray(mesh.faces), VoxelizeSettings(resolution=48, band=5.0), "cpu")
    voxel = grid.spec.voxel_size
    assert voxel > 5 * 0.004
    from stainbake.grid import trilinear

    xy = np.random.default_rng(2).uniform([-0.4, -0.2], [0.4, 0.2], size=(200, 2))
    mid = np.c_[xy, np.zeros(len(xy))]
    d_mid = trilinear(grid.sdf, grid.spec, mid)
    d_up = trilinear(grid.sdf, grid.spec, mid + [0, 0, 1.5 * voxel])
    d_down = trilinear(grid.sdf, grid.spec, mid - [0, 0, 1.5 * voxel])
    assert (d_mid <= 0.0).all(), d_mid.max()
    assert (d_up > 0.5 * voxel).all() and (d_down > 0.5 * voxel).all()


def test_failed_graph_capture_falls_back_to_eager_launches(monkeypatch):
    """A Warp or driver that cannot capture a chunk: the run goes on with eager launches, gives
    the same result as an eager run, and says why in its diagnostics."""
    def no_capture(*args, **kwargs):
        raise RuntimeError("capture not supported here")

    eager = floor_solver(rain_rate=60.0)
    eager.run(0.08)
    solver = floor_solver(rain_rate=60.0)
    solver.use_graphs = True                       # as on CUDA
    monkeypatch.setattr(wp, "ScopedCapture", no_capture)
    solver.run(0.08)                               # several chunks: the second one is captured
    note = solver.diagnostics()["graphs"]["note"]
    assert "capture failed" in note and "capture not supported here" in note
    assert not solver.use_graphs and solver.graph_replays == 0
    assert solver.steps == eager.steps and solver.time == eager.time
    np.testing.assert_array_equal(solver.live_state()["x"], eager.live_state()["x"])
