"""Surface drops (stainbake.drops, issue 19): analytic speeds and pinning on an incline, edge
crossings, a closed sphere, an overhang, wetted-path memory, the film and the ledger, a custom
sink, and one CUDA variant.  Expected values are stated in each test."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from stainbake.drops import (DropMesh, DropParams, DropSim, contact_width, edge_pinned_mass, edge_pinning_force,
                             hanging_mass, pinning_mass,
                             run_drops, steady_speed)
from stainbake.kernels import drops as K

wp.config.quiet = True
NO_FILM = dict(film_thickness=0.0, merge=False)     # pure mechanics: no mass loss, no memory


# --- meshes -----------------------------------------------------------------------------------

def incline(alpha_deg: float, length: float, width: float, cell: float, drop_z: float = 0.0):
    """A plane sloping down along +x at alpha_deg, u in [0, length] downhill, y in +-width/2,
    split into cell x cell squares of two triangles (normal up).  (V, 3), (F, 3)."""
    a = math.radians(alpha_deg)
    nu, ny = int(round(length / cell)), int(round(width / cell))
    u, y = np.meshgrid(np.linspace(0, length, nu + 1), np.linspace(-width / 2, width / 2, ny + 1), indexing="ij")
    v = np.stack([u * math.cos(a), y, -u * math.sin(a) + drop_z], -1).reshape(-1, 3)
    idx = np.arange((nu + 1) * (ny + 1)).reshape(nu + 1, ny + 1)
    a0, a1, b0, b1 = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    f = np.concatenate([np.stack([a0, a1, b1], -1).reshape(-1, 3), np.stack([a0, b1, b0], -1).reshape(-1, 3)])
    return v, f


def on_incline(alpha_deg: float, u: float, y: float = 0.0) -> np.ndarray:
    a = math.radians(alpha_deg)
    return np.array([u * math.cos(a), y, -u * math.sin(a)])


def downhill(alpha_deg: float) -> np.ndarray:
    a = math.radians(alpha_deg)
    return np.array([math.cos(a), 0.0, -math.sin(a)])


def convex_signed_distance(mesh: DropMesh, points: np.ndarray) -> np.ndarray:
    """Signed distance sign-exact for a convex closed mesh: max over the face planes of n . x - d
    (equal to the distance inside, <= it outside)."""
    out = np.full(len(points), -np.inf)
    for c in range(0, len(mesh.faces), 1024):
        out = np.maximum(out, (points @ mesh.normals[c:c + 1024].T - mesh.plane[c:c + 1024]).max(axis=1))
    return out


# --- the mesh tables --------------------------------------------------------------------------

def test_mesh_tables_of_a_closed_box():
    """A trimesh box: every edge has a neighbour (no boundary, consistent winding), each face's
    neighbour across an edge points back to it, and the box's 12 outer edges are convex 90 deg
    (seen from both sides: 24 half-edges), its 6 face diagonals flat (12 half-edges)."""
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    m = DropMesh(box.vertices, box.faces)
    assert m.boundary_edges == 0 and m.inconsistent_edges == 0 and m.nonmanifold_edges == 0
    f = np.arange(len(m.faces))[:, None].repeat(3, 1)
    back = m.neighbours[m.neighbours, m.neighbour_edges]
    assert (back == f).all()
    bends = np.degrees(m.bend).round(3)
    assert (bends == 90.0).sum() == 24 and (bends == 0.0).sum() == 12
    # edge normals point inward: every centroid is inside its own face
    inside = np.einsum("fkj,fj->fk", m.edge_normals, m.centroids) - m.edge_offsets
    assert (inside > 0).all()


def test_welding_joins_an_unindexed_mesh():
    """An STL-like mesh (three vertices per face) of an icosphere: welded, it is closed."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=1)
    soup = s.vertices[s.faces].reshape(-1, 3)
    m = DropMesh(soup, np.arange(len(soup)).reshape(-1, 3))
    assert m.boundary_edges == 0 and len(m.vertices) == len(s.vertices)
    assert DropMesh(soup, np.arange(len(soup)).reshape(-1, 3), weld=False).boundary_edges == 3 * len(s.faces)


# --- incline: analytic speeds and pinning -----------------------------------------------------

@pytest.fixture(scope="module")
def incline45():
    return DropMesh(*incline(45.0, 1.0, 0.2, 0.01))


def test_running_drop_reaches_the_analytic_steady_speed(incline45, device):
    """A 50 uL drop on a 45 deg plane of 4000 triangles: after 2 s (65 drag times tau ~ 0.031 s)
    its speed is v* = (g sin a - c_r gamma w / m) tau = 0.093 m/s within 2 % (w = 5.4 mm: its cap
    would be 5.8 mm wide, more than the rivulet width 2 l_c), its velocity points straight
    downhill, and it crossed many edges."""
    p = DropParams(**NO_FILM)
    m = 5.0e-5
    expected = steady_speed(p, m, 45.0)
    assert 0.085 < expected < 0.1
    r = run_drops(incline45, [on_incline(45.0, 0.05, 0.003)], m, params=p, steps=2000, device=device)
    v = r.state.velocity[0]
    assert r.state.status[0] == K.ATTACHED
    assert np.linalg.norm(v) == pytest.approx(expected, rel=0.02)
    assert np.dot(v, downhill(45.0)) / np.linalg.norm(v) > 0.9999
    assert r.counters["crossings"] >= 10 and r.counters["stuck"] == 0


def test_a_drop_below_the_pinning_size_does_not_move(incline45, device):
    """At 0.9 of the pinning mass (23 uL on 45 deg) the drop stays exactly where it was seeded, at
    zero speed; at 1.2 times it moves (so the test can tell)."""
    p = DropParams(**NO_FILM)
    m_pin = pinning_mass(p, 45.0)
    assert 1.5e-5 < m_pin < 3.0e-5
    start = on_incline(45.0, 0.05, 0.003)
    sim = DropSim(incline45, p, device)
    sim.seed([start, start + [0.0, 0.05, 0.0]], [0.9 * m_pin, 1.2 * m_pin])
    seeded = sim.state().position.copy()
    sim.run(500)
    st = sim.state()
    assert np.array_equal(st.position[0], seeded[0]) and not st.velocity[0].any()
    assert np.linalg.norm(st.position[1] - seeded[1]) > 1e-3


def test_steeper_is_faster_and_both_match_the_closed_form(device):
    """A 100 uL drop (w = 2 l_c = 5.4 mm: it runs as a rivulet): on a vertical wall it runs faster
    than on 30 deg (expected 0.483 vs 0.182 m/s, each within 2 %, after 1.5 s = 24 tau)."""
    p = DropParams(**NO_FILM)
    m = 1.0e-4
    speeds = {}
    for alpha in (30.0, 90.0):
        mesh = DropMesh(*incline(alpha, 1.0, 0.1, 0.02))
        r = run_drops(mesh, [on_incline(alpha, 0.05, 0.001)], m, params=p, steps=1500, device=device)
        speeds[alpha] = float(np.linalg.norm(r.state.velocity[0]))
        assert speeds[alpha] == pytest.approx(steady_speed(p, m, alpha), rel=0.02), alpha
    assert speeds[90.0] > 2.0 * speeds[30.0] > 0.1


def test_k_w_scales_retention_and_adhesion():
    """c_r and c_a scale with k_w / 2500; the pinning mass grows as c_r^1.5."""
    base, sticky = DropParams(), DropParams(k_w=5000.0)
    assert sticky.c_r == pytest.approx(2 * base.c_r) and sticky.c_a == pytest.approx(2 * base.c_a)
    assert pinning_mass(sticky, 90.0) == pytest.approx(2 ** 1.5 * pinning_mass(base, 90.0))
    # nominal critical volumes: ~14 uL on a wall, ~39 uL under a ceiling
    assert pinning_mass(base, 90.0) == pytest.approx(1.37e-5, rel=0.02)
    assert hanging_mass(base) == pytest.approx(3.89e-5, rel=0.02)
    w = contact_width(hanging_mass(base))
    assert hanging_mass(base) * 9.81 == pytest.approx(base.c_a * base.gamma * w, rel=1e-6)


# --- crossing many edges ----------------------------------------------------------------------

def test_crossing_many_edges_keeps_the_drop_on_the_plane(device):
    """A drop thrown sideways across a 60 deg plane of 2 mm triangles (60 000 faces) crosses
    over a hundred edges (row, column and diagonal ones); every recorded position is on the plane
    (< 1e-5 m) and the path is that on the same plane made of two triangles (< 1e-5 m apart), so
    the speed is continuous across the crossings."""
    p = DropParams(**NO_FILM)
    alpha, length, width = 60.0, 0.4, 0.3
    fine = DropMesh(*incline(alpha, length, width, 0.002))
    coarse = DropMesh(*incline(alpha, length, width, length))
    assert len(coarse.faces) == 2
    start = on_incline(alpha, 0.03, -0.1)
    v0 = np.array([0.0, 0.25, 0.0])
    paths = []
    for mesh in (fine, coarse):
        r = run_drops(mesh, [start], 6.0e-5, params=p, steps=1200, device=device, record_every=1,
                      velocities=[v0])
        assert r.state.status[0] == K.ATTACHED and r.counters["stuck"] == 0
        paths.append((r.trajectory[:, 0].astype(np.float64), r.counters["crossings"]))
    (x_fine, crossings), (x_coarse, _) = paths
    assert crossings > 100
    n = fine.normals[0]
    assert np.abs(x_fine @ n - fine.plane[0]).max() < 1e-5
    assert np.linalg.norm(x_fine - x_coarse, axis=1).max() < 1e-5
    speed = np.linalg.norm(np.diff(x_fine, axis=0), axis=1) / p.dt
    speed_coarse = np.linalg.norm(np.diff(x_coarse, axis=0), axis=1) / p.dt
    assert np.abs(speed - speed_coarse).max() < 1e-3 * speed.max()
    assert np.linalg.norm(x_fine[-1] - start) > 0.1


def test_a_drop_runs_off_an_open_boundary_and_is_lost(device):
    """A short 60 deg plane with nothing below: the drop detaches at the lower boundary edge,
    falls and leaves the bounding box; its water is booked lost."""
    mesh = DropMesh(*incline(60.0, 0.1, 0.05, 0.01))
    r = run_drops(mesh, [on_incline(60.0, 0.02, 0.001)], 6.0e-5, params=DropParams(), steps=2500, device=device)
    assert r.counters["detach_boundary"] == 1 and r.counters["lost"] == 1
    assert r.state.status[0] == K.LOST
    assert r.ledger["lost"] == pytest.approx(float(r.state.mass[0]), rel=1e-6)
    assert r.ledger["relative"] < 1e-9


# --- closed mesh: a sphere --------------------------------------------------------------------

def sphere_run(device: str, n: int = 48, steps: int = 3000):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    mesh = DropMesh(s.vertices, s.faces)
    rng = np.random.default_rng(7)
    theta = np.radians(rng.uniform(25.0, 45.0, n))
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    points = 0.1 * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    params = DropParams(evaporation=2.0e-3)
    return mesh, points, run_drops(mesh, points, 6.0e-5, params=params, steps=steps, device=device,
                                   record_every=10)


def check_sphere(mesh, points, r):
    """Drops seeded on the top half run down, never go inside, leave from the underside only,
    and the ledger closes."""
    assert mesh.boundary_edges == 0 and mesh.inconsistent_edges == 0
    x = r.trajectory.reshape(-1, 3).astype(np.float64)
    sd = convex_signed_distance(mesh, x)
    assert sd.min() >= -1e-4
    attached = r.trajectory_status.reshape(-1) == K.ATTACHED
    assert np.abs(sd[attached]).max() < 1e-5                 # attached: on the surface
    c = r.counters
    assert c["detach_underside"] >= len(points) // 2         # 60 uL > 39 uL: they cannot hang
    assert c["detach_edge"] == 0 and c["detach_boundary"] == 0 and c["stuck"] == 0
    assert c["landed"] == 0 and c["landed_back"] == 0 and c["nonfinite"] == 0   # nothing below a sphere
    left = r.faces["detached"] > 0
    # only from the underside (a merged drop, wider than 2 l_c no more, holds less per mass: it
    # may leave higher up than a 60 uL one, whose limit is n_z < -0.66)
    assert left.any() and (mesh.normals[left, 2] < 0.0).all()
    # each drop went down: its lowest attached point is well below where it started
    traj, status = r.trajectory.astype(np.float64), r.trajectory_status
    z = np.where(status == K.ATTACHED, traj[..., 2], np.inf).min(axis=0)
    kept = r.state.status != K.SPENT                         # not merged into another drop
    assert kept.sum() > len(points) // 2 and (z[kept] < points[kept, 2] - 0.05).all()
    assert r.ledger["relative"] < 1e-6
    assert r.ledger["film"] > 0 and r.ledger["evaporated"] > 0 and r.ledger["lost"] > 0
    assert c["lost"] == c["detach_underside"] - c["landed"] - (r.state.status == K.AIRBORNE).sum()
    return r


def test_drops_run_around_a_sphere_and_fall_from_its_underside(device):
    mesh, points, r = sphere_run(device)
    check_sphere(mesh, points, r)
    # the default sink saw water on the faces the drops ran over
    assert (r.faces["wet_time"] > 0).sum() > 100 and r.faces["water"].sum() > 0


@pytest.mark.cuda
def test_sphere_on_cuda(cuda_device):
    """The same run on CUDA: the same checks, and the same number of detachments as on the CPU
    within a few (float round-off and the order of merges differ)."""
    mesh, points, r = sphere_run(cuda_device)
    check_sphere(mesh, points, r)
    _, _, cpu = sphere_run("cpu")
    assert abs(r.counters["detach_underside"] - cpu.counters["detach_underside"]) <= 4


# --- overhang ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def overhang():
    """A closed slab 0.3 x 0.3 x 0.05 m (bottom at z = 0.275) over an open ground plane at z = 0:
    the mesh, the number of slab faces (they come first) and seed points on the slab's +x side
    near its top and on its underside."""
    import trimesh

    slab = trimesh.creation.box(extents=(0.3, 0.3, 0.05))
    slab.apply_translation((0.0, 0.0, 0.3))
    gv, gf = incline(0.0, 1.0, 1.0, 0.05)
    gv = gv - [0.5, 0.0, 0.0]
    mesh = DropMesh(np.concatenate([slab.vertices, gv]), np.concatenate([slab.faces, gf + len(slab.vertices)]))
    rng = np.random.default_rng(1)
    side = np.stack([np.full(12, 0.15), rng.uniform(-0.12, 0.12, 12), np.full(12, 0.32)], -1)
    under = np.stack([rng.uniform(-0.12, 0.12, 12), rng.uniform(-0.12, 0.12, 12), np.full(12, 0.275)], -1)
    return mesh, len(slab.faces), np.concatenate([side, under])


def test_drops_leave_an_overhang_and_land_on_the_ground(overhang, device):
    """60 uL drops: those on the underside fall at once, those on the side run down and are
    thrown off the 90 deg lower edge; they land on the ground below (landed > 0, all on the
    ground's faces), and with the detachment off or k_w ten times higher fewer (none) leave."""
    mesh, n_slab, points = overhang

    def run(**kw):
        return run_drops(mesh, points, 6.0e-5, params=DropParams(**kw), steps=1200, device=device)

    r = run()
    c = r.counters
    assert c["detach_underside"] >= 10 and c["detach_edge"] >= 6
    assert c["landed"] > 0 and c["landed"] == c["detach_underside"] + c["detach_edge"]
    assert c["landed_back"] == 0
    landed = r.faces["landed"]
    assert landed[n_slab:].sum() > 0 and landed[:n_slab].sum() == 0
    assert (mesh.normals[n_slab:][landed[n_slab:] > 0, 2] > 0.99).all()
    assert r.ledger["relative"] < 1e-9
    for kw in ({"detach": False}, {"k_w": 25000.0}):
        other = run(**kw)
        left = other.counters["detach_underside"] + other.counters["detach_edge"]
        assert left < c["detach_underside"] + c["detach_edge"], kw
        assert other.counters["landed"] == 0, kw


# --- wetted-path memory -----------------------------------------------------------------------

def lateral_gap(a: np.ndarray, b: np.ndarray, alpha_deg: float) -> float:
    """Mean |y_b - y_a| at equal downhill distance, over the stretch both paths cover (m)."""
    c = math.cos(math.radians(alpha_deg))
    ua, ub = np.maximum.accumulate(a[:, 0] / c), np.maximum.accumulate(b[:, 0] / c)
    grid = np.linspace(ua[0] + 0.01, min(ua[-1], ub[-1]), 200)
    return float(np.abs(np.interp(grid, ua, a[:, 1]) - np.interp(grid, ub, b[:, 1])).mean())


def test_a_second_drop_follows_the_first_ones_wet_path(device):
    """Two 60 uL drops seeded one after the other at the same point of a 45 deg plane of 3 mm
    triangles, each with its own random wander (0.1 m/s^1.5): with the memory (wetted faces hold
    drops less and pull straddling drops in) the second stays closer to the first's path than
    without it (same film, trail_pull 0, wet_retention 1), for every seed, and on average less
    than half as far (measured: ~0.6 mm against ~2.5 mm)."""
    mesh = DropMesh(*incline(45.0, 0.6, 0.3, 0.003))
    start = on_incline(45.0, 0.02, 0.0007)
    gaps = {True: [], False: []}
    for seed in range(4):
        for memory in (True, False):
            extra = {} if memory else {"trail_pull": 0.0, "wet_retention": 1.0}
            sim = DropSim(mesh, DropParams(wander=0.1, seed=seed, merge=False, **extra), device)
            sim.seed([start], 6.0e-5)
            first = sim.run(1500, record_every=5)[0][:, 0].astype(np.float64)
            sim.seed([start], 6.0e-5)
            second = sim.run(1500, record_every=5)[0][:, 1].astype(np.float64)
            assert np.linalg.norm(first[-1] - start) > 0.1
            gaps[memory].append(lateral_gap(first, second, 45.0))
    with_memory, without = np.array(gaps[True]), np.array(gaps[False])
    assert (with_memory < without).all(), (with_memory, without)
    assert with_memory.mean() < 0.5 * without.mean(), (with_memory, without)
    assert without.mean() > 1e-3            # the wander does spread paths apart


# --- film, evaporation, drying, merging: the ledger -------------------------------------------

def test_film_pick_up_drying_and_merging_keep_the_ledger(incline45, device):
    """On a plane whose lower half holds a film 20 times the residual one, a running drop gains
    water there (its mass grows); a drop that evaporates fast dries into the film (spent); two
    drops seeded at one point merge into one holding both masses.  The ledger closes to 1e-9."""
    p = DropParams(evaporation=0.0)
    sim = DropSim(incline45, p, device)
    thick = incline45.centroids[:, 0] > on_incline(45.0, 0.1)[0]
    film = np.where(thick, 20.0 * p.rho * p.film_thickness * incline45.areas, 0.0)
    sim.add_film(film)
    start = on_incline(45.0, 0.05, 0.003)
    sim.seed([start, start + [0.0, -0.05, 0.0], start + [0.0, -0.05, 0.0]], [6.0e-5, 4.0e-5, 3.0e-5])
    sim.run(2500)
    st = sim.state()
    assert st.mass[0] > 6.0e-5                                  # picked up more than it left
    assert sim.counters()["merged"] == 1 and (st.status == K.SPENT).sum() == 1
    merged = st.mass[1:].max()
    assert merged > 6.0e-5                                      # 7e-5 minus its film losses
    led = sim.ledger()
    assert led["relative"] < 1e-9 and abs(led["roundoff"]) < 1e-6 * led["seeded"]

    dry = DropSim(incline45, DropParams(evaporation=5.0, min_mass=1.0e-7), device)
    dry.seed([start], 2.0e-6)                                   # pinned (2 uL), evaporates in ~0.2 s
    dry.run(500)
    assert dry.state().status[0] == K.SPENT and dry.counters()["dried"] == 1
    led = dry.ledger()
    assert led["evaporated"] > 0.9 * 2.0e-6 and led["film"] > 0 and led["relative"] < 1e-9


# --- a custom sink ----------------------------------------------------------------------------

@wp.struct
class CountSink:
    calls: wp.array(dtype=int)          # (F,) steps a drop spent on the face
    distance: wp.array(dtype=float)     # (1,) m run in contact


@wp.func
def count_sink(x: wp.vec3, n: wp.vec3, face: int, mass: float, speed: float, width: float, dt: float,
               weight: float, state: CountSink, lane: int, lanes: int):
    wp.atomic_add(state.calls, face, 1)              # on every lane: lanes calls a drop-step
    if lane == 0:
        wp.atomic_add(state.distance, 0, speed * dt)


@wp.struct
class GatherSink:
    distance: wp.array(dtype=float)     # (2,) m run in contact; the same x the sink's weight


@wp.func
def gather_sink(x: wp.vec3, n: wp.vec3, face: int, mass: float, speed: float, width: float, dt: float,
                weight: float, state: GatherSink, lane: int, lanes: int):
    if lane == 0:
        wp.atomic_add(state.distance, 0, speed * dt)
        wp.atomic_add(state.distance, 1, speed * dt * weight)


def test_a_custom_sink_sees_every_attached_drop_every_step(incline45, device):
    """One running drop, 800 steps: the sink is called 800 times on each of its lanes and
    the distance it sums (on lane 0) is the distance the drop ran (within 1 %)."""
    state = CountSink()
    state.calls = wp.zeros(len(incline45.faces), dtype=int, device=device)
    state.distance = wp.zeros(1, dtype=float, device=device)
    sim = DropSim(incline45, DropParams(**NO_FILM), device, sink=count_sink, sink_state=state)
    start = on_incline(45.0, 0.05, 0.003)
    sim.seed([start], 5.0e-5)
    sim.run(800)
    assert state.calls.numpy().sum() == 800 * sim.footprint.lanes
    ran = np.linalg.norm(sim.state().position[0] - start)
    assert float(state.distance.numpy()[0]) == pytest.approx(ran, rel=0.01)
    assert "wet_time" not in sim.face_stats()
    assert K.make_drop_kernels(count_sink) is sim.kernels           # one module per sink


# --- concave corners --------------------------------------------------------------------------

def corner_mesh(cell: float = 0.01):
    """A vertical wall (the plane y = 0, facing -y; x in [0, 0.1] for z in [-0.3, 0.3], and x in
    [-0.1, 0.1] below z = 0) with a fin (the plane x = 0, facing +x, y in [-0.05, 0]) standing out
    of it above z = 0: their corner is a vertical concave edge (90 deg) from z = 0 to 0.3; below
    z = 0 the wall goes on alone.  An open sheet (no thickness), cell x cell squares.  (V, 3), (F, 3)."""
    vs, fs = [], []

    def grid(origin, du, dv, nu, nv, flip):
        base = sum(len(v) for v in vs)
        i, j = np.meshgrid(np.arange(nu + 1), np.arange(nv + 1), indexing="ij")
        vs.append(origin + i.reshape(-1, 1) * du + j.reshape(-1, 1) * dv)
        idx = base + np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
        a0, a1, b0, b1 = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
        t = np.concatenate([np.stack([a0, a1, b1], -1).reshape(-1, 3), np.stack([a0, b1, b0], -1).reshape(-1, 3)])
        fs.append(t[:, ::-1] if flip else t)

    n = int(round(0.1 / cell))
    grid(np.array([0.0, 0.0, -0.3]), np.array([cell, 0, 0]), np.array([0, 0, cell]), n, 6 * n, False)    # wall x > 0
    grid(np.array([-0.1, 0.0, -0.3]), np.array([cell, 0, 0]), np.array([0, 0, cell]), n, 3 * n, False)   # wall x < 0, z < 0
    grid(np.array([0.0, 0.0, 0.0]), np.array([0, -cell, 0]), np.array([0, 0, cell]), n // 2, 3 * n, True)  # fin
    v = np.concatenate(vs)
    return v, np.concatenate(fs)


def test_a_concave_corner_gathers_drops_and_leads_them_down_past_its_end(device):
    """Drops seeded on the wall 1-2 mm beside the fin's corner, 25 uL (w ~ 4.6 mm, so they reach
    over it; v* ~ 0.06 m/s on the wall): with corner capture they are on the corner line (|x| <
    1 mm) at z = 0.1 and run on down the wall below its end (x within 3 mm of the corner line,
    below z = -0.05); with capture off they run straight down where they were seeded (|x| = the
    seed's 1-2 mm)."""
    mesh = DropMesh(*corner_mesh())
    assert (np.degrees(mesh.bend) < -80).sum() > 0              # the corner is concave
    starts = np.array([[0.001 + 0.001 * k / 4, -1e-4, 0.25] for k in range(5)])
    for capture in (1.0, 0.0):
        sim = DropSim(mesh, DropParams(corner_capture=capture, merge=False, film_thickness=0.0), device)
        sim.seed(starts + [0.0, 1e-4, 0.0], 2.5e-5)
        x, status = sim.run(7000, record_every=10)
        z = x[..., 2]
        at = np.argmin(np.abs(z - 0.1), axis=0)                  # each drop's row nearest z = 0.1
        lateral = np.abs(x[at, np.arange(len(starts)), 0])
        final = sim.state()
        if capture:
            assert (lateral < 1e-3).all(), lateral
            assert (final.position[:, 2] < -0.05).all() and (np.abs(final.position[:, 0]) < 3e-3).all(), final.position
        else:
            assert np.allclose(lateral, starts[:, 0], atol=2e-4), lateral


# --- dirt carried by the drops ----------------------------------------------------------------

def test_drops_carry_dirt_down_their_path_and_the_dirt_ledger_closes(device):
    """A 45 deg plane of 2 mm triangles with 1 g/m^2 of dirt in a fine store of 2 mm cells; ten
    50 uL drops run down from its top.  Expected: their paths lose dirt (the entries under the
    start of the paths keep < 50 %), what they lay down lies downhill of where they picked it up
    (> 2 cm: the centroid of what was added or is carried against that of what was taken),
    along their paths (no entry gets > 2 % of what was laid), nothing is created or destroyed
    (initial = ground + carried + lost to 1e-9), and with no drops the ground is untouched
    (control)."""
    from stainbake.drops import make_dirt
    from stainbake.fine import FineStore

    v, f = incline(45.0, 0.4, 0.1, 0.002)
    mesh = DropMesh(v, f)
    store = FineStore.from_mesh(v, f, cell=0.002)
    initial = 1e-3 * store.area.astype(np.float64)
    centres, _ = store.entry_geometry()
    down = centres @ downhill(45.0)
    results = {}
    for drops in (10, 0):
        dirt = make_dirt(store, initial, pickup=50.0, device=device)
        sim = DropSim(mesh, DropParams(), device, dirt=dirt)
        if drops:
            sim.seed([on_incline(45.0, 0.02, y) for y in np.linspace(-0.03, 0.03, drops)], 5.0e-5)
            sim.run(3000)
        ground = dirt.ground.numpy()
        led = sim.dirt_ledger()
        assert led["relative"] < 1e-9, led
        carried = (sim.drops.load.numpy(), sim.state().position @ downhill(45.0)) if drops else None
        results[drops] = (ground, led, carried)
    ground, led, (load, load_at) = results[10]
    assert led["picked"] > 0.05 * led["initial"] and led["laid"] > 0
    start = (np.abs(down - (0.03 + 0.01)) < 0.003) & (np.abs(centres[:, 1]) < 0.035)
    ys = np.linspace(-0.03, 0.03, 10)
    on_path = start & (np.min(np.abs(centres[:, 1, None] - ys[None, :]), axis=1) < 0.001)
    assert (ground[on_path] / initial[on_path]).mean() < 0.5
    change = ground - initial
    removed, added = np.maximum(-change, 0.0), np.maximum(change, 0.0)
    taken_at = (removed * down).sum() / removed.sum()
    left_at = ((added * down).sum() + (load * load_at).sum()) / (added.sum() + load.sum())
    assert left_at > taken_at + 0.02, (taken_at, left_at)       # > 2 cm further down
    # laid along the way, never dumped where a drop stops: no entry got more than 2 % of what
    # was laid (a drop's whole load in its last footprint would be ~10 %)
    assert added.max() < 0.02 * led["laid"], (added.max(), led["laid"])
    assert np.array_equal(results[0][0], initial)                # no drops: nothing moves


def test_a_sampled_drop_washes_its_share_from_nothing_at_the_seed(device):
    """A sampled drop stands for the rain on its share, a sheet whose runoff grows down the share:
    over the first ``spread`` of its way (here 3 cm) it picks up in proportion to the way it has
    run.  One 50 uL drop down a 45 deg plane with spread 3 cm against the same drop with spread 0
    (a merged drop: full strength from the start), little pick-up (first order, so a pass takes
    ~1 % and the amounts stay linear).  Expected: the dirt taken per 7.5 mm band downhill of the
    seed, over the unspread drop's, is the band's mean of min(1, d / 3 cm): 0.125, 0.375,
    0.625, 0.875, then 1 (within 0.08); the totals beyond 3 cm agree to 3 %; and the sink sees
    the same weight: the way it ran times its weight is the way less half a spread (within 2 mm;
    all of the way unspread)."""
    from stainbake.drops import make_dirt
    from stainbake.fine import FineStore

    v, f = incline(45.0, 0.4, 0.12, 0.002)
    mesh = DropMesh(v, f)
    store = FineStore.from_mesh(v, f, cell=0.002)
    initial = 1e-3 * store.area.astype(np.float64)
    centres, _ = store.entry_geometry()
    d = centres @ downhill(45.0) - 0.02
    band = 0.0075
    taken = {}
    for spread in (0.03, 0.0):
        dirt = make_dirt(store, initial, pickup=0.5, device=device)
        sink = GatherSink()
        sink.distance = wp.zeros(2, dtype=float, device=device)
        sim = DropSim(mesh, DropParams(), device, dirt=dirt, sink=gather_sink, sink_state=sink)
        sim.seed([on_incline(45.0, 0.02)], 5.0e-5, spread=spread)
        sim.run(4000)
        assert sim.state().position[0] @ downhill(45.0) > 0.12           # it ran well past 2 spreads
        ran, gathered = sink.distance.numpy()
        assert abs(gathered - (ran - 0.5 * spread)) < 0.002, (ran, gathered, spread)
        removed = np.maximum(initial - dirt.ground.numpy(), 0.0)
        taken[spread] = np.array([removed[(d >= b * band) & (d < (b + 1) * band)].sum() for b in range(8)])
    ratio = taken[0.03] / taken[0.0]
    expected = np.minimum(1.0, (np.arange(8) + 0.5) * band / 0.03)
    assert np.all(np.abs(ratio - expected) < 0.08), (ratio.round(3), expected)
    assert abs(taken[0.03][4:].sum() / taken[0.0][4:].sum() - 1.0) < 0.03


def test_a_footprint_distance_lets_the_sink_see_the_whole_run_in_fewer_calls(incline45, device):
    """One running drop, 800 steps, its footprint done each 0.5 mm it runs (footprint_distance):
    the distance the sink sums (speed x dt of each call) is the distance the drop ran, less at
    most the last 0.5 mm not yet done (1 % slack), in no more calls than that distance / 0.5 mm
    + 1, fewer than the steps (control: with 0, one call a step, as above)."""
    d = 5.0e-4
    state = CountSink()
    state.calls = wp.zeros(len(incline45.faces), dtype=int, device=device)
    state.distance = wp.zeros(1, dtype=float, device=device)
    sim = DropSim(incline45, DropParams(footprint_distance=d, **NO_FILM), device, sink=count_sink, sink_state=state)
    start = on_incline(45.0, 0.05, 0.003)
    sim.seed([start], 5.0e-5)
    sim.run(800)
    ran = float(np.linalg.norm(sim.state().position[0] - start))
    summed = float(state.distance.numpy()[0])
    calls = state.calls.numpy().sum() // sim.footprint.lanes
    assert ran - d - 0.01 * ran <= summed <= ran * 1.01, (summed, ran)
    assert 0 < calls <= ran / d + 1 and calls < 800, (calls, ran / d)


def test_a_slow_drops_footprints_fall_on_the_gather_steps_never_further_apart(incline45, device):
    """A 30 uL drop on the 45 deg incline (steady 23 mm/s: it advances 0.18 mm in 8 steps, less
    than half the 1 mm footprint distance, so it counts as slow), 600 steps one at a time.
    Expected with footprint_gather 8: every footprint on a step that is a multiple of 8, each
    standing for at most 1 mm of run (+1 %), and the run summed as a whole (as above);
    control with footprint_gather 1 (each footprint where it falls due): most are not."""
    d = 1.0e-3

    def footprints(gather):
        state = CountSink()
        state.calls = wp.zeros(len(incline45.faces), dtype=int, device=device)
        state.distance = wp.zeros(1, dtype=float, device=device)
        sim = DropSim(incline45, DropParams(footprint_distance=d, footprint_gather=gather, **NO_FILM), device,
                      sink=count_sink, sink_state=state)
        start = on_incline(45.0, 0.05, 0.003)
        sim.seed([start], 3.0e-5)
        calls, summed, out = 0, 0.0, []
        for step in range(1, 601):
            sim.run(1)
            now = int(state.calls.numpy().sum()) // sim.footprint.lanes
            if now > calls:
                total = float(state.distance.numpy()[0])
                out.append((step, total - summed))
                calls, summed = now, total
        ran = float(np.linalg.norm(sim.state().position[0] - start))
        return out, summed, ran

    batched, summed, ran = footprints(8)
    assert len(batched) >= 5 and all(step % 8 == 0 for step, _ in batched), batched
    assert max(run for _, run in batched) <= 1.01 * d, batched
    assert ran - d - 0.01 * ran <= summed <= ran * 1.01, (summed, ran)
    each, _, _ = footprints(1)
    assert sum(step % 8 != 0 for step, _ in each) > len(each) / 2, each


def test_sharing_a_drops_footprint_among_lanes_changes_nothing_but_summation_order(device):
    """The dirt test's plane and drops run with one thread per drop and with K.GPU_LANES threads
    sharing each drop's footprint (the GPU default).  On the CPU, which runs the lanes one after
    another, the ground's dirt and the ledger agree to float summation order (1e-5 of the
    largest entry).  On a GPU a drop's lanes take their share of an entry they both cover at
    the same time (each a fraction of the same amount, not of what the other left: a second
    order difference, pickup fraction squared), measured 0.5 % of the largest entry on an H100:
    2 % allowed.  The paths agree to 0.1 mm (dirt does not steer a drop)."""
    from stainbake.drops import make_dirt
    from stainbake.fine import FineStore

    v, f = incline(45.0, 0.2, 0.06, 0.002)
    mesh = DropMesh(v, f)
    store = FineStore.from_mesh(v, f, cell=0.002)
    initial = 1e-3 * store.area.astype(np.float64)
    runs = {}
    for lanes in (1, K.GPU_LANES):
        dirt = make_dirt(store, initial, pickup=50.0, device=device)
        sim = DropSim(mesh, DropParams(), device, dirt=dirt, lanes=lanes)
        sim.seed([on_incline(45.0, 0.02, y) for y in np.linspace(-0.02, 0.02, 4)], 5.0e-5)
        sim.run(1500)
        runs[lanes] = dirt.ground.numpy(), sim.dirt_ledger(), sim.state().position
    (g1, l1, x1), (gn, ln, xn) = runs[1], runs[K.GPU_LANES]
    assert l1["picked"] > 0.01 * l1["initial"]                   # the drops did wash the plane
    tol = 2e-2 if wp.get_device(device).is_cuda else 1e-5
    assert np.abs(gn - g1).max() < tol * initial.max(), np.abs(gn - g1).max() / initial.max()
    assert ln["picked"] == pytest.approx(l1["picked"], rel=tol)
    assert np.abs(xn - x1).max() < 1e-4


def test_drops_on_a_curved_wall_wash_every_cell_under_their_footprint(device):
    """A vertical cylinder (radius 0.1 m, 96 facets, 1 cm drop faces) with 1 g/m^2 of dirt in a
    2 mm fine store; ten 50 uL drops run down it with a 1 cm footprint and a pick-up strong
    enough to take all the dirt they pass over.  A footprint point 1 cm across the drop's face
    lies up to 0.5 mm (a quarter cell) off the curved surface and may round to the cell beside
    the one the surface crosses: the exchange reads the point's column (the cells along its
    normal, :func:`stainbake.kernels.fine.column`).  Expected: no entry within 4 mm of a
    path keeps more than half its dirt (measured: none; 17 % kept all of it when each point
    took only its nearest cell); with no drops the ground is untouched (control)."""
    import trimesh

    from stainbake.drops import make_dirt
    from stainbake.fine import FineStore

    radius = 0.1
    cylinder = trimesh.creation.cylinder(radius=radius, height=0.2, sections=96)
    mesh = DropMesh(np.asarray(cylinder.vertices), np.asarray(cylinder.faces), max_edge=0.01)
    store = FineStore.from_mesh(mesh.vertices, mesh.faces, cell=0.002)
    initial = 1e-3 * store.area.astype(np.float64)
    centres, axes = store.entry_geometry()
    angles = np.radians(np.arange(0.0, 90.0, 9.0))
    starts = np.c_[radius * np.cos(angles), radius * np.sin(angles), np.full(len(angles), 0.08)]
    kept = {}
    for drops in (len(starts), 0):
        dirt = make_dirt(store, initial, pickup=1e4, device=device)
        sim = DropSim(mesh, DropParams(), device, dirt=dirt)
        if drops:
            sim.seed(starts, np.full(drops, 5e-5), spread=0.01)
            sim.run(1500)
        kept[drops] = dirt.ground.numpy() / np.maximum(initial, 1e-30)
    azimuth = np.arctan2(centres[:, 1], centres[:, 0])
    off_path = np.min(np.abs(azimuth[:, None] - angles[None, :]), axis=1) * radius
    under = (np.abs(axes[:, 2]) < 0.5) & (off_path < 0.004) & (np.abs(centres[:, 2]) < 0.06)
    assert under.sum() > 1000
    assert (kept[len(starts)][under] > 0.5).mean() == 0.0, (kept[len(starts)][under] > 0.5).mean()
    assert np.allclose(kept[0][initial > 0], 1.0)                 # no drops: nothing washed


# --- Gibbs pinning at convex edges ------------------------------------------------------------

def bent_wall(phi_deg: float, cell: float = 0.01):
    """A vertical wall (normal -y, x in +-0.05, z in [0, 0.1]) whose lower edge at z = 0 turns
    convexly by phi_deg into a second face 0.05 m long that leans back under the wall (normal
    (0, -cos phi, -sin phi): an overhang for phi > 0; phi = 90: a box's lower front edge).
    (V, 3), (F, 3), split into cell squares."""
    a = math.radians(phi_deg)
    xs = np.linspace(-0.05, 0.05, int(round(0.1 / cell)) + 1)
    up = np.linspace(0.0, 0.1, int(round(0.1 / cell)) + 1)
    down = np.linspace(0.0, 0.05, int(round(0.05 / cell)) + 1)[1:]
    # profile points (y, z) from the top of the wall down over the edge
    prof = [(0.0, z) for z in up[::-1]] + [(s * math.sin(a), -s * math.cos(a)) for s in down]
    prof = np.asarray(prof)
    v = np.array([[x, y, z] for (y, z) in prof for x in xs])
    n = len(xs)
    f = []
    for i in range(len(prof) - 1):
        for j in range(n - 1):
            p00, p01, p10, p11 = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            f += [(p00, p10, p11), (p00, p11, p01)]
    f = np.asarray(f)
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if normal[0, 1] > 0:                      # the wall's normal must point to -y
        f = f[:, ::-1]
    return v, f


@pytest.mark.parametrize("phi", [90.0, 35.0])
def test_a_convex_edge_pins_a_drop_until_its_weight_beats_gibbs(phi, device):
    """Gibbs' inequality at a convex edge (Oliver, Huh & Mason 1977): a drop's advancing line
    stays at the edge until its apparent angle exceeds theta_a + phi, so a drop on a vertical
    wall at an edge turning by phi is held there while m g <= k gamma w (cos theta_r -
    cos(min(theta_a + phi, pi))) (theta_a = 90, theta_r = 60 deg: 1.5 gamma w at 90 deg, the
    critical mass 59.7 uL; 1.07 gamma w at 35 deg, 42.7 uL; an edge no sharper than edge_angle,
    30 deg, is a facet of a curved surface and holds no more than the wall, 13.7 uL).  Expected, for drops seeded at rest
    at the edge (0.5 mm above it): at 0.9 of the critical mass it stays (attached, z < 1 mm,
    speed exactly 0); at 1.1 it goes over: at 90 deg the underside cannot hold it (its weight
    is beyond the hanging hold gamma w) and it drips (an edge detachment); at 35 deg the leaning
    face holds it (m g sin 35 < gamma w) and it runs on down it and off its open end.  A 0.9 drop run in
    from 8 cm above arrives at its steady speed (~0.2 / 0.1 m/s), whose kinetic energy exceeds
    the work left over half a contact width, and goes over too.  Control: with the pinning off
    the 0.9 drop at the edge goes over as well."""
    p = DropParams(**NO_FILM)
    m_c = edge_pinned_mass(p, phi)
    assert m_c == pytest.approx({90.0: 5.965e-5, 35.0: 4.269e-5}[phi], rel=2e-3)
    assert edge_pinned_mass(p, 30.0) == pytest.approx(edge_pinned_mass(DropParams(edge_pinning=False), 30.0))
    w = contact_width(m_c, p.rho, p.max_width)
    assert m_c * 9.81 == pytest.approx(p.c_r * p.gamma * w + edge_pinning_force(p, phi, w), rel=1e-6)
    mesh = DropMesh(*bent_wall(phi))
    start = [[-0.03, 0.0, 5e-4], [0.0, 0.0, 5e-4], [0.03, 0.0, 0.08]]
    gone = {}
    for pin in (True, False):
        sim = DropSim(mesh, DropParams(edge_pinning=pin, **NO_FILM), device)
        sim.seed(start, np.array([0.9, 1.1, 0.9]) * m_c)
        sim.run(3000)
        st, c = sim.state(), sim.counters()
        over = ~((st.status == K.ATTACHED) & (st.position[:, 2] >= -1e-3))
        if phi == 90.0:                          # over the edge: dripped
            assert c["detach_edge"] == over.sum() and c["detach_boundary"] == 0, c
        else:                                    # over the edge: ran on down the leaning face, off its end
            assert c["detach_edge"] == 0 and c["detach_boundary"] == over.sum(), c
        gone[pin] = over.tolist()
        if pin:
            assert 0.0 <= st.position[0, 2] < 1e-3 and not st.velocity[0].any() and c["pinned"] > 0, st.position[0]
    assert gone == {True: [False, True, True], False: [True, True, True]}, gone


# --- drips along a corner under an overhang ---------------------------------------------------

def overhang_sample() -> DropMesh:
    """sample_meshes/overhang.obj in the z-up frame: a 0.8 m wide wall (its face at y = 0, normal
    -y) under a slab whose underside (z = 0.6) meets it in a level corner from x = 0 to 0.8 m;
    split to 1 cm."""
    import trimesh

    from conftest import SAMPLES

    mesh = trimesh.load(SAMPLES / "overhang.obj", force="mesh")
    v = np.asarray(mesh.vertices)
    return DropMesh(np.c_[v[:, 0], -v[:, 2], v[:, 1]], np.asarray(mesh.faces), max_edge=0.01)


def test_water_in_a_corner_under_an_overhang_drips_at_the_rayleigh_taylor_spacing(device):
    """Drops of 20 uL seeded along the corner under the slab (on the wall 1 mm below it, x
    uniform over 0.05-0.75 m) hang in it; the corner line (0.8 m) is cut into cells of the drip
    spacing of a hanging film, lambda = 2 pi sqrt(2) l_c = 24.1 mm (the Rayleigh-Taylor
    wavelength; 33 cells of 24.2 mm), whose water gathers into one bead in the cell's middle;
    a bead heavier than the corner holds (~39 uL) runs down the wall.  Expected: the drops that
    ran down the wall left from the cells' middles (where they passed 5 cm below the corner:
    >= 85 % within a quarter cell, 6 mm, of one, where a uniform spread gives 50 %; from at least
    10 cells; measured 26 of 28 drops, from 28 cells: a bead settles where the pull toward the
    middle meets its retention, ~2 mm off, and leaves with what is left of its way along the
    line); control, the drips off: the water merges end to end into filaments along the line,
    which hold it (fewer than a quarter as many drops leave; measured 1)."""
    mesh = overhang_sample()
    p = DropParams()
    assert p.drip_spacing == pytest.approx(0.02407, rel=1e-3)
    rng = np.random.default_rng(3)
    x = rng.uniform(0.05, 0.75, 160)
    points = np.c_[x, np.full_like(x, -1e-4), np.full_like(x, 0.599)]
    results = {}
    for drips in (True, False):
        sim = DropSim(mesh, DropParams(overhang_drips=drips), device)
        if drips:
            assert sim.drip_cells == 33
        sim.seed(points, 2.0e-5)
        xs, status = sim.run(3000, record_every=20)
        # where each drop that ran down the wall was when it passed 5 cm below the corner
        below = (xs[..., 2] < 0.55) & (status == K.ATTACHED)
        left = below.any(axis=0)
        x_left = xs[np.argmax(below, axis=0), np.arange(len(points)), 0][left]
        cell = 0.8 / 33
        off = np.abs((x_left / cell) % 1.0 - 0.5) * cell
        results[drips] = (int(left.sum()), float((off < 0.25 * cell).mean()) if left.any() else 0.0,
                          len(np.unique(np.floor(x_left / cell))))
        assert sim.ledger()["relative"] < 1e-6
    on, control = results[True], results[False]
    assert on[0] >= 10 and on[1] >= 0.85 and on[2] >= 10, results
    assert control[0] < 0.25 * on[0], results


@wp.kernel(enable_backward=False)
def _take_dirt(dirt: K.Dirt, e: int, want: wp.float64, taken: wp.array(dtype=wp.float64)):
    taken[0] = K.take_dirt(dirt, e, want)


def test_a_take_never_returns_a_negative_amount_nor_adds_dirt(device):
    """take_dirt on an entry holding 2 kg: a want of 0.5 takes 0.5; a want of 5 takes the 2 there;
    a negative want (what a drop reads off an entry another lane holds below 0 for a moment)
    takes nothing and leaves the entry as it was (it used to add the amount: dirt the drop's
    pick-up, summed only when positive, never booked: the ledger's 2e-7 on a GPU)."""
    from stainbake.drops import make_dirt
    from stainbake.fine import FineStore

    plate = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0]]), np.array([[0, 1, 2]])
    store = FineStore.from_mesh(*plate, cell=0.002)
    taken = wp.zeros(1, dtype=wp.float64, device=device)
    for want, expected_take, expected_left in ((0.5, 0.5, 1.5), (5.0, 2.0, 0.0), (-0.25, 0.0, 2.0)):
        dirt = make_dirt(store, np.full(store.entries, 2.0), pickup=1.0, device=device)
        wp.launch(_take_dirt, dim=1, device=device, inputs=[dirt, 0, want, taken])
        assert taken.numpy()[0] == expected_take
        assert dirt.ground.numpy()[0] == expected_left


def test_a_drop_caught_in_a_notch_rests_instead_of_running_in_place():
    """3,000 30 uL drops on the Stanford bunny's upper faces (as in `bench drops`, the faces split
    to two contact widths as the effect does), 4,000 steps, then 250 more: some drops use up
    max_crossings every step, ping-ponging between the faces of a notch (a corner turn, then a
    pin) and ending each step where they began.  Expected: every attached drop that went less than
    0.1 mm in those 250 steps moves slower than 1 cm/s (they kept 0.13-0.18 m/s for ever, drew
    and washed in place and held the rivulets' settle to its lifetime)."""
    from benchmarks import bench_drops as B

    if not B.BUNNY.exists():
        pytest.skip("needs ../shared/assets (the Stanford bunny)")
    v, f, _ = B.load_mesh(B.BUNNY)
    params = DropParams(footprint_distance=0.001)
    mass = 30e-9 * params.rho
    mesh = DropMesh(v, f, max_edge=2.0 * float(contact_width(mass, params.rho)))
    faces, points, _ = B.seed_points(mesh, 3000, np.random.default_rng(0))
    sim = DropSim(mesh, params, "cpu")
    sim.seed(points, np.full(len(points), mass))
    sim.run(4000)
    before, stuck = sim.state().position, sim.counters()["stuck"]
    sim.run(250)
    st = sim.state()
    assert sim.counters()["stuck"] - stuck >= 250            # the notches are there: every step
    going_nowhere = (st.status == 0) & (np.linalg.norm(st.position - before, axis=1) < 1e-4)
    assert going_nowhere.sum() > 0
    assert np.linalg.norm(st.velocity[going_nowhere], axis=1).max() < 0.01


def _notched_l_prism(tilt_x: float, tilt_y: float):
    """An L-shaped prism (floor 0.1 x 0.1 x 0.005 m with a wall 0.01 thick and 0.05 high along its
    x = 0 side), tilted by ``tilt_x`` then ``tilt_y`` degrees: the corner between the floor's top
    and the wall runs down to the prism's end face, where it ends at the floor's convex end edge (a
    notch).  (vertices, faces outward, the rotation (4, 4))."""
    import trimesh

    section = [(0.0, 0.0), (0.1, 0.0), (0.1, 0.005), (0.01, 0.005), (0.01, 0.05), (0.0, 0.05)]
    v = np.array([(x, 0.0, z) for x, z in section] + [(x, 0.1, z) for x, z in section])
    f = [t for i in range(6) for t in ((i, (i + 1) % 6, 6 + (i + 1) % 6), (i, 6 + (i + 1) % 6, 6 + i))]
    f += [t for k in range(1, 5) for t in ((0, k + 1, k), (6, 6 + k, 7 + k))]
    prism = trimesh.Trimesh(v, np.array(f), process=True)
    prism.fix_normals()
    R = (trimesh.transformations.rotation_matrix(math.radians(tilt_x), (1, 0, 0))
         @ trimesh.transformations.rotation_matrix(math.radians(tilt_y), (0, 1, 0)))
    return (np.c_[prism.vertices, np.ones(len(prism.vertices))] @ R.T)[:, :3], np.asarray(prism.faces), R


def test_a_drop_run_into_a_notch_rests_there():
    """Eight 30 uL drops on the floor of a tilted L prism, next to its wall: they run into the
    floor/wall corner and down it to where it ends at the floor's end edge (a notch), merging.
    There the drop's way ping-pongs between the faces (a corner turn, then a crossing back, 8
    crossings a step: max_crossings used up, the step ends where it began).  Expected: after 3,000
    steps the drop left there goes nowhere in 250 more and has speed 0 (it kept 0.69 m/s for ever
    before: run in place, drawing and washing), within 5 mm of the notch."""
    v, f, R = _notched_l_prism(30.0, -30.0)
    params = DropParams()
    mass = 30e-9 * params.rho
    mesh = DropMesh(v, f, max_edge=2.0 * float(contact_width(mass, params.rho)))
    starts = np.array([[0.013, y, 0.005, 1.0] for y in np.linspace(0.06, 0.095, 8)]) @ R.T
    sim = DropSim(mesh, params, "cpu")
    sim.seed(starts[:, :3], np.full(8, mass))
    sim.run(3000)
    before, stuck = sim.state().position, sim.counters()["stuck"]
    sim.run(250)
    st = sim.state()
    assert sim.counters()["stuck"] - stuck == 250             # the notch holds one drop, every step
    here = np.flatnonzero(st.status == 0)
    assert len(here) == 1 and np.linalg.norm(st.position[here] - before[here]) < 1e-6
    assert np.linalg.norm(st.velocity[here]) == 0.0
    notch = (R @ np.array([0.01, 0.0, 0.005, 1.0]))[:3]
    assert np.linalg.norm(st.position[here[0]] - notch) < 0.005


def test_spatial_order_walks_a_morton_curve_so_neighbours_in_order_are_near():
    """Expected: the 8 corners of a cube come in Z-order (x fastest, then y, then z); for 20,000
    random points the permutation is complete and consecutive points lie > 10x closer than in
    the random order drawn (measured 18x: the mean step is about the points' own spacing)."""
    from stainbake.drops import spatial_order

    corners = np.array([(x, y, z) for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)[::-1]
    np.testing.assert_array_equal(corners[spatial_order(corners)],
                                  [(x, y, z) for z in (0, 1) for y in (0, 1) for x in (0, 1)])
    rng = np.random.default_rng(5)
    points = rng.random((20_000, 3)) * [1.0, 0.5, 0.2] + 3.0
    order = spatial_order(points)
    assert np.array_equal(np.sort(order), np.arange(len(points)))
    step = lambda p: np.linalg.norm(np.diff(p, axis=0), axis=1).mean()
    assert step(points[order]) * 10 < step(points), (step(points[order]), step(points))
    assert len(spatial_order(np.zeros((0, 3)))) == 0 and list(spatial_order(np.ones((3, 3)))) == [0, 1, 2]
