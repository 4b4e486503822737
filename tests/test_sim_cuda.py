"""The same kernels on CUDA (skipped without a GPU): specialised module, ledgers, agreement with CPU."""

import numpy as np
import pytest
import warp as wp

from stainbake.sim import EFFECTS, SimSettings, parse_effects
from stainbake.sim.analytic import ledge_scene
from stainbake.sim.solver import Solver

pytestmark = [pytest.mark.cuda,
              pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA device")]

SETTINGS = SimSettings(particle_spacing=0.03, max_particles=3000, duration=0.4)


def _run(device, names):
    wall, spec = ledge_scene(0.05)
    table = {n: {} for n in names}
    table["rain"] = {"rate": 60.0}
    solver = Solver(wall, spec, SETTINGS, parse_effects(table, "effects"), 4, device)
    solver.run(SETTINGS.duration)
    return solver


def test_rain_only_module_on_cuda_has_no_effect_code():
    solver = _run("cuda", [])
    src = solver.kernel_source()
    for marker in ("adhesion_accel", "wind_drag", "AdhesionState_", "EvaporationState_", "WindState_"):
        assert marker not in src


def test_all_effects_on_cuda_close_the_ledgers_and_agree_with_cpu():
    names = [n for n in EFFECTS if n not in ("rain", "adhesion_map")]      # dirt and moss: no-ops here
    gpu = _run("cuda", names).result()
    cpu = _run("cpu", names).result()
    gpu.check_ledgers(1e-9)
    assert gpu.diagnostics["nan_respawned"] == 0 and gpu.diagnostics["warnings"] == []
    # same rain (counter-based); trajectories differ by float round-off and atomics order,
    # so compare integrals, not cells
    assert gpu.diagnostics["particles_emitted"] == pytest.approx(cpu.diagnostics["particles_emitted"], rel=0.02)
    for name in ("wetness", "flow", "wet_time", "arrival", "water_loss"):
        assert gpu.fields[name].sum() == pytest.approx(cpu.fields[name].sum(), rel=0.15), name
    assert all(np.isfinite(v).all() for v in gpu.fields.values())


def test_graph_replay_agrees_with_eager_launches_on_cuda():
    """The bake's path (chunks captured once as CUDA graphs, replayed) and the same chunks launched
    kernel by kernel: same rain, same integrals (atomics order differs, so not bit for bit)."""
    names = [n for n in EFFECTS if n not in ("rain", "adhesion_map")]
    graphed = _run("cuda", names)
    assert graphed.graph_replays > 0 and "CUDA graphs" in graphed.graph_note, graphed.graph_note
    wall, spec = ledge_scene(0.05)
    table = {n: {} for n in names}
    table["rain"] = {"rate": 60.0}
    eager = Solver(wall, spec, SETTINGS, parse_effects(table, "effects"), 4, "cuda")
    eager.use_graphs = False
    eager.run(SETTINGS.duration)
    assert eager.graph_replays == 0
    a, b = graphed.result(), eager.result()
    a.check_ledgers(1e-9)
    assert a.diagnostics["particles_emitted"] == pytest.approx(b.diagnostics["particles_emitted"], rel=0.02)
    assert a.diagnostics["steps"] == pytest.approx(b.diagnostics["steps"], rel=0.1)
    for name in ("wetness", "flow"):
        assert a.fields[name].sum() == pytest.approx(b.fields[name].sum(), rel=0.15)
    # replays count their captured launches (a run's last chunk idles past the end)
    assert graphed.launches["forces"] >= a.diagnostics["steps"]
