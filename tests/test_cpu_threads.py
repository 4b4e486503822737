"""One CPU bake on all cores: the neighbour passes split over threads give the same run, to the bit."""

import numpy as np
import pytest

from stainbake.effects import parse_effects
from stainbake.sim import SimSettings
from stainbake.sim.analytic import ledge_scene
from stainbake.sim.solver import Solver
from stainbake.sim.threads import THREADS_ENV, SplitLauncher, cpu_threads

def EFFECTS():
    return parse_effects({"rain": {"rate": 80.0, "direction": [0.5, 0.0, -1.0], "azimuths": 4},
                          "adhesion": {}, "evaporation": {"rate": 2.0}}, "effects")


SETTINGS = SimSettings(particle_spacing=0.02, max_particles=12288, duration=0.25, spinup_max=0.25)


def _run(monkeypatch, threads: int):
    monkeypatch.setenv(THREADS_ENV, str(threads))
    wall, spec = ledge_scene(0.05)
    solver = Solver(wall, spec, SETTINGS, EFFECTS(), 5, "cpu")
    solver.run(SETTINGS.duration)
    return solver


def test_threads_split_the_slots_and_change_nothing(monkeypatch):
    """Expected: 3 threads split the 12288 slots into 3 ranges and the run (positions, velocities,
    counters, time steps, surface statistics) is identical to the one-thread run; control: a
    different rain seed differs (so the comparison can fail)."""
    one = _run(monkeypatch, 1)
    three = _run(monkeypatch, 3)
    assert one.split.threads == 1 and three.split.threads == 3
    assert three.split.parts(three.n) == 3
    a, b = one.live_state(), three.live_state()
    assert len(a["x"]) > 300
    assert np.array_equal(a["id"], b["id"]) and np.array_equal(a["x"], b["x"]) and np.array_equal(a["v"], b["v"])
    assert np.array_equal(one.particles.counters.numpy(), three.particles.counters.numpy())
    assert one.dts == three.dts and one.steps == three.steps
    assert float(one.particles.penetration.numpy()[0]) == float(three.particles.penetration.numpy()[0])
    ra, rb = one.result(), three.result()
    assert all(np.array_equal(ra.fields[k], rb.fields[k]) for k in ra.fields)
    wall, spec = ledge_scene(0.05)
    other = Solver(wall, spec, SETTINGS, EFFECTS(), 6, "cpu")
    other.run(SETTINGS.duration)
    assert not np.array_equal(other.result().fields["wetness"], ra.fields["wetness"])


def test_cpu_threads_reads_the_environment(monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "2")
    assert cpu_threads() == 2
    monkeypatch.setenv(THREADS_ENV, " 3 ")
    assert cpu_threads() == 3
    monkeypatch.delenv(THREADS_ENV)
    assert cpu_threads() >= 1


def test_parts_take_every_slot_once_and_share_the_live_ones():
    """The block-dealt parts cover 0..n-1 exactly once (checked by running a kernel that counts
    each slot), and slots live only at the front (as a bake's, free slots sorted last) are
    shared: 3 parts of 65536 slots with 20000 live get 6144-7712 each (blocks of 2048 slots
    dealt in turn; contiguous thirds would give 20000, 0, 0)."""
    import warp as wp

    from stainbake.kernels.sph import slot_of_thread

    @wp.kernel
    def mark(part: int, parts: int, seen: wp.array(dtype=int), owner: wp.array(dtype=int)):
        slot = slot_of_thread(wp.tid(), part, parts)
        if slot >= seen.shape[0]:
            return
        seen[slot] = seen[slot] + 1
        owner[slot] = part

    launcher = SplitLauncher("cpu", 3, [], [])
    # the draft preset's 8000 slots take more than one thread (2048 slots a part at least)
    for n, expected in [(1, 1), (4095, 1), (4096, 2), (8000, 3), (10000, 3), (65536, 3), (65537, 3)]:
        parts = launcher.parts(n)
        assert parts == expected, n
        seen, owner = wp.zeros(n, dtype=int, device="cpu"), wp.zeros(n, dtype=int, device="cpu")
        for part, dim in enumerate(launcher.dims(n, parts)):
            wp.launch(mark, dim=dim, inputs=[part, parts, seen, owner], device="cpu")
        assert (seen.numpy() == 1).all(), n
        if n == 65536:
            live = np.bincount(owner.numpy()[:20000], minlength=3)
            assert live.min() >= 6144 and live.max() <= 7712, live


@pytest.mark.parametrize("value", ["abc", "0", "-2", "2.5"])
def test_a_bad_thread_count_is_one_clear_error_before_any_output(value, tmp_path, monkeypatch):
    """STAINBAKE_CPU_THREADS must be a whole number >= 1: anything else is a one-line error naming
    the variable and the fix, exit 2, no traceback, no output folder (it used to fall back to one
    thread silently)."""
    import subprocess
    import sys

    from conftest import ROOT, SAMPLES
    from stainbake.errors import ConfigError

    monkeypatch.setenv(THREADS_ENV, value)
    with pytest.raises(ConfigError, match=THREADS_ENV):
        cpu_threads()
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "stainbake.cli", str(SAMPLES / "facade.obj"), "-o", str(out)],
                          cwd=ROOT, capture_output=True, text=True, env={**__import__("os").environ, THREADS_ENV: value})
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and THREADS_ENV in proc.stderr and "unset it" in proc.stderr
    assert not out.exists()


def test_grid_blurs_in_threads_change_nothing(monkeypatch):
    """The stain volume's and the exposure's field blurs run in threads (threads.map_in_threads):
    expected the same arrays to the bit as one thread, on random two-sided fields."""
    from stainbake.exposure import smooth_statistics
    from stainbake.grid import GridSpec
    from stainbake.stain import build_stain_volume

    rng = np.random.default_rng(3)
    spec = GridSpec(origin=(0.0, 0.0, 0.0), voxel_size=0.02, shape=(18, 16, 14))
    distance = rng.uniform(-0.03, 0.03, tuple(spec.shape)).astype(np.float32)
    fields = {name: rng.random((2,) + tuple(spec.shape)).astype(np.float32)
              for name in ("area", "wetness", "wet_time", "flow_x", "flow_y", "flow_z", "drip")}
    mask = rng.random((2,) + tuple(spec.shape)) > 0.7
    results = {}
    for threads in (1, 2):
        monkeypatch.setenv(THREADS_ENV, str(threads))
        volume = build_stain_volume(fields, spec, distance, 0.9)
        smooth = smooth_statistics({k: v.astype(np.float64) for k, v in fields.items()}, mask, 0.9,
                                   names=tuple(fields))
        results[threads] = (volume.channels, smooth)
    for name, values in results[1][0].items():
        assert np.array_equal(values, results[2][0][name]), name
    for name, values in results[1][1].items():
        assert np.array_equal(values, results[2][1][name]), name


@pytest.mark.parametrize("shape, dtype", [((2, 23, 17, 11), np.float32), ((19, 7, 13), np.float64),
                                          ((2, 3, 40, 2), np.float32)])
def test_gaussian_blur_in_slabs_is_scipys_to_the_bit(shape, dtype):
    """threads.gaussian_blur splits each 1D pass of the Gaussian into slabs run in threads:
    expected identical arrays to scipy.ndimage.gaussian_filter over the last three axes (zero
    outside; a two-sided field's sides not mixed), whatever the thread count, including more
    threads than a slab axis has cells."""
    from scipy.ndimage import gaussian_filter

    from stainbake.sim.threads import gaussian_blur

    rng = np.random.default_rng(5)
    values = (rng.random(shape) * (rng.random(shape) < 0.3)).astype(dtype)
    for sigma in (0.0, 0.6, 1.7, 4.0):
        expected = gaussian_filter(values, (0.0,) * (len(shape) - 3) + (sigma,) * 3, mode="constant")
        for threads in (1, 2, 3, 5):
            got = gaussian_blur(values, sigma, threads=threads)
            assert got.dtype == values.dtype and np.array_equal(got, expected), (sigma, threads)
    assert gaussian_blur(values, 1.0) is not values
