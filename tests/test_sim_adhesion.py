"""Adhesion: drops under an inclined overhang and water along a ceiling, as k_w varies."""

import numpy as np

from stainbake.grid import GridSpec
from stainbake.sim import SimSettings, parse_effects
from stainbake.sim.analytic import plane, sdf_grid
from stainbake.sim.solver import Solver

L0 = 0.02
SETTINGS = SimSettings(particle_spacing=L0, max_particles=32, duration=0.4)


def _run(normal, x0, v0, k_w, duration):
    """Track particles near a plane through the origin with outward ``normal``: per particle the
    time in contact (d < r_c) and the displacement, both until it first leaves the adhesion range
    (d > h: it dripped)."""
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    spec = GridSpec(origin=(-0.45, -0.15, -0.45), voxel_size=0.01, shape=(91, 31, 61))
    effects = {"rain": {"rate": 0.0}}
    if k_w > 0:
        effects["adhesion"] = {"k_w": k_w}
    solver = Solver(sdf_grid(plane((0, 0, 0), normal), spec), spec, SETTINGS,
                    parse_effects(effects, "effects"), 0, "cpu")
    solver.place(x0, v0)
    start = solver.live_state()
    ids = np.sort(start["id"])                       # slots are re-sorted: follow ids
    x_start = start["x"][np.argsort(start["id"])]
    n = len(x0)
    contact = np.zeros(n)
    moved = np.zeros((n, 3))
    attached = np.ones(n, bool)
    while solver.time < duration:
        dt = solver.step()
        st = solver.live_state()                     # a drop that fell out of the box is gone
        alive = np.isin(ids, st["id"])
        x = x_start + moved
        x[alive] = st["x"][np.argsort(st["id"])][np.isin(np.sort(st["id"]), ids)]
        d = x @ normal
        attached &= alive & (d < solver.h)
        contact += dt * ((d < SETTINGS.contact_factor * L0) & attached)
        moved = np.where(attached[:, None], x - x_start, moved)
    return contact.mean(), moved, attached


def _layer(normal, tangent, count=3):
    """count x count particles at d = l0/2 on the plane, spacing l0."""
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    side = np.cross(normal, tangent)
    grid = [(i - 1) * L0 * np.asarray(tangent) + (j - 1) * L0 * side
            for i in range(count) for j in range(count)]
    return np.array(grid) + 0.5 * L0 * normal


K_W = [0.0, 600.0, 1500.0, 5000.0]


def test_drop_under_inclined_overhang_clings_longer_and_slides_further_with_k_w():
    tilt = np.radians(30.0)
    normal = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])      # solid above, facing down-slope
    downslope = -np.array([np.cos(tilt), 0.0, np.sin(tilt)])  # gravity's direction in the plane
    x0 = _layer(normal, downslope)
    times, slides = [], []
    for k_w in K_W:
        contact, moved, _ = _run(normal, x0, None, k_w, 0.4)
        times.append(contact)
        slides.append(float((moved @ downslope).mean()))
    assert all(b >= a * (1 - 1e-5) for a, b in zip(times, times[1:])), times
    assert all(b >= a - 1e-4 for a, b in zip(slides, slides[1:])), slides
    assert times[-1] > 4 * times[0] and slides[-1] > 4 * max(slides[0], 1e-3)
    # weak adhesion (k_w Z_w < rho g cos(tilt)) lets the drop fall off, strong holds it
    assert times[0] < 0.15 and times[-1] > 0.35


def test_water_under_a_ceiling_travels_further_before_dripping_with_high_k_w():
    normal = np.array([0.0, 0.0, -1.0])                          # ceiling at z = 0
    x0 = _layer(normal, np.array([1.0, 0.0, 0.0]))
    v0 = np.tile([0.8, 0.0, 0.0], (len(x0), 1))
    travel = {}
    for k_w in (500.0, 5000.0):
        _, moved, attached = _run(normal, x0, v0, k_w, 0.4)
        travel[k_w] = float(moved[:, 0].mean())
        if k_w == 500.0:
            assert not attached.any()                             # it dripped
        else:
            assert attached.all()                                 # still clinging at the end
    assert travel[5000.0] > 1.5 * travel[500.0]
    assert travel[5000.0] > 0.05


def test_drop_on_an_inclined_plane_slides_less_and_touches_more_with_k_w():
    """A 27-particle drop on top of a 30-degree slope: adhesion pulls its upper layers onto the
    wall (a flatter drop, more of it in contact and in the wall's drag), so it slides less."""
    tilt = np.radians(30.0)
    normal = np.array([-np.sin(tilt), 0.0, np.cos(tilt)])
    upslope = np.array([np.cos(tilt), 0.0, np.sin(tilt)])     # gravity slides the drop along -upslope
    along = np.cross([0.0, 1.0, 0.0], normal)
    offsets = np.array([(i - 1, j - 1, k) for k in range(3) for i in range(3) for j in range(3)], float)
    x0 = (offsets[:, :1] * along + offsets[:, 1:2] * np.array([0.0, 1.0, 0.0])
          + (0.5 + offsets[:, 2:3]) * normal) * L0
    spec = GridSpec(origin=(-0.45, -0.15, -0.45), voxel_size=0.01, shape=(91, 31, 81))
    wall = sdf_grid(plane((0, 0, 0), normal), spec)
    slid, touching = [], []
    for k_w in (0.0, 1500.0, 5000.0, 15000.0):
        effects = {"rain": {"rate": 0.0}, **({"adhesion": {"k_w": k_w}} if k_w else {})}
        solver = Solver(wall, spec, SETTINGS, parse_effects(effects, "effects"), 0, "cpu")
        solver.place(x0)
        contact = 0.0
        while solver.time < 0.4:
            dt = solver.step()
            contact += dt * np.mean(solver.live_state()["x"] @ normal < SETTINGS.contact_factor * L0)
        x = solver.live_state()["x"]
        assert len(x) == len(x0)
        slid.append(float(np.mean((x - x0) @ -upslope)))
        touching.append(contact / solver.time)
    assert slid[0] > 0.1                                         # it does slide
    assert all(b < a for a, b in zip(slid, slid[1:])), slid
    assert all(b > a for a, b in zip(touching, touching[1:])), touching
    assert slid[0] - slid[-1] > 0.1 * slid[0]
