"""Hard meshes for the stress suite, and the invariants every stress case must hold.

Mesh generators return ``trimesh.Trimesh`` objects in a **z-up** frame (bake them with
``--up z``); :func:`write_obj_with_uv` writes a mesh with a fixed UV layout so that scaled and
offset copies bake onto the same texel grid.

:func:`check_invariants` is the one place where "stable" is defined (docs/stability.md): it
reads a :class:`stainbake.sim.solver.Solver`'s state and raises ``AssertionError`` naming the
first invariant that fails; :func:`check_bake` does the same for a finished bake (report + maps).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import trimesh

from stainbake.grid import trilinear
from stainbake.sim import tables as tbl
from stainbake.sim.model import GRAVITY

# --- hard meshes ---------------------------------------------------------------------------


def _box(extents, centre) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(centre)
    return box


def thin_plate(thickness: float = 0.004, tilt_deg: float = 15.0) -> trimesh.Trimesh:
    """A closed 1.0 x 0.6 m plate ``thickness`` m thick (well below a voxel), tilted about y so rain
    runs off one edge."""
    plate = trimesh.creation.box(extents=(1.0, 0.6, thickness))
    plate.apply_transform(trimesh.transformations.rotation_matrix(math.radians(tilt_deg), (0, 1, 0)))
    return plate


def knife_edge(apex_deg: float = 4.0, height: float = 0.8, length: float = 0.6) -> trimesh.Trimesh:
    """A triangular prism along y whose upward edge has an ``apex_deg`` opening angle (a blade)."""
    half = height * math.tan(math.radians(apex_deg) / 2.0)
    profile = np.array([[-half, 0.0], [half, 0.0], [0.0, height]])       # (x, z), counter-clockwise
    y0, y1 = -length / 2, length / 2
    v = np.array([[x, y0, z] for x, z in profile] + [[x, y1, z] for x, z in profile])
    f = np.array([[0, 2, 1], [3, 4, 5],                 # ends
                  [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [2, 0, 3], [2, 3, 5]])
    mesh = trimesh.Trimesh(v, f, process=False)
    mesh.fix_normals()
    return mesh


def deep_bowl(radius: float = 0.5, depth: float = 0.9, wall: float = 0.06,
              sections: int = 48) -> trimesh.Trimesh:
    """A watertight cup: a revolved profile with a flat bottom ``wall`` thick and an inner cavity
    ``depth - wall`` deep (deep relative to its width: water pools, dirt collects at the bottom)."""
    r_in = radius - wall
    profile = np.array([[0.0, 0.0], [radius, 0.0], [radius, depth], [r_in, depth],
                        [r_in, wall], [0.0, wall]])                      # (r, z), closed by the axis
    mesh = trimesh.creation.revolve(profile, sections=sections)
    mesh.merge_vertices()
    mesh.fix_normals()
    return mesh


def ledge_overhang() -> trimesh.Trimesh:
    """A pillar with a ledge (upward face) and a deep overhang (downward face) - z up."""
    pillar = _box((0.4, 0.4, 1.0), (0, 0, 0.5))
    ledge = _box((0.3, 0.4, 0.05), (0.35, 0, 0.45))          # sticks out +x: a shelf
    roof = _box((0.9, 0.9, 0.06), (0, 0, 0.8))               # a wide roof slab: overhang all round
    return trimesh.util.concatenate([pillar, ledge, roof])


def box_in_corner() -> trimesh.Trimesh:
    """A floor slab and a back wall meeting at a sharp inside corner, a box pushed into that corner
    (three concave 90-degree edges and a concave vertex).  Overlapping closed parts, not booleaned."""
    floor = _box((1.0, 1.0, 0.1), (0, 0, 0.05))
    back = _box((0.1, 1.0, 0.8), (-0.45, 0, 0.5))
    side = _box((1.0, 0.1, 0.8), (0, -0.45, 0.5))
    cube = _box((0.25, 0.25, 0.25), (-0.275, -0.275, 0.225))
    return trimesh.util.concatenate([floor, back, side, cube])


def messy_duplicates(seed: int = 3) -> trimesh.Trimesh:
    """An icosphere on a plinth plus 40 duplicated faces, 20 duplicates with reversed winding,
    30 zero-area triangles with a repeated index, 20 zero-area triangles with collinear vertices
    and 5 unreferenced vertices."""
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    sphere.apply_translation((0, 0, 0.55))
    plinth = _box((0.6, 0.6, 0.25), (0, 0, 0.125))
    base = trimesh.util.concatenate([sphere, plinth])
    v = np.asarray(base.vertices, float)
    f = np.asarray(base.faces, np.int64)
    dup = f[rng.choice(len(f), 40, replace=False)]                      # exact duplicates
    flipped = f[rng.choice(len(f), 20, replace=False)][:, ::-1]         # duplicates, opposite winding
    repeated = np.stack([f[:30, 0], f[:30, 0], f[:30, 1]], axis=1)      # two equal indices
    a, b = v[f[30:50, 0]], v[f[30:50, 1]]
    mid = np.arange(len(v), len(v) + 20)
    v = np.vstack([v, 0.5 * (a + b), v.mean(0) + 0.01 * rng.standard_normal((5, 3))])  # + unreferenced
    collinear = np.stack([f[30:50, 0], mid, f[30:50, 1]], axis=1)        # zero area, on an edge
    faces = np.vstack([f, dup, flipped, repeated, collinear])
    return trimesh.Trimesh(v, faces, process=False)


def inverted(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The same surface with every face's winding reversed (normals pointing inwards)."""
    return trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)[:, ::-1].copy(), process=False)


def write_obj_with_uv(mesh: trimesh.Trimesh, path: Path, uv_source: trimesh.Trimesh | None = None,
                      scale: float = 1.0, offset=(0.0, 0.0, 0.0)) -> Path:
    """Write ``mesh`` (vertices x ``scale`` + ``offset``) as an OBJ with per-vertex UVs.

    The UV layout comes from one xatlas unwrap of the unscaled mesh (cached on ``uv_source``'s
    metadata), so every scaled or offset copy has exactly the same charts.  Coordinates are
    written with 17 significant digits: the file does not lose precision at 1e5 offsets.
    """
    import xatlas

    src = uv_source if uv_source is not None else mesh
    if "stress_uv" not in src.metadata:
        vmap, faces, uv = xatlas.parametrize(np.asarray(src.vertices, np.float32),
                                             np.asarray(src.faces, np.uint32))
        src.metadata["stress_uv"] = (vmap, faces, uv)
    vmap, faces, uv = src.metadata["stress_uv"]
    vertices = np.asarray(mesh.vertices, np.float64)[vmap] * scale + np.asarray(offset, np.float64)
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in vertices]
    lines += [f"vt {u:.9g} {w:.9g}" for u, w in uv]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces + 1]
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


# --- invariants ----------------------------------------------------------------------------

#: Allowed penetration after projection, in particle spacings (docs/stability.md).
PENETRATION_TOL = 0.01
#: Upper density bound as a multiple of the rest density.
DENSITY_MAX = 1.5
#: Ledger closure (relative).
LEDGER_TOL = 1e-9


def adhesion_well_speed(solver) -> float:
    """Speed (m/s) a particle gains falling into the adhesion well from d = h to d = 0:
    sqrt(2 k_w / rho_w * integral_0^h Z_w(d) dd), times the largest k_w map multiplier."""
    if "adhesion" not in solver.effects:
        return 0.0
    k_w = solver.effects["adhesion"].k_w
    if "adhesion_map" in solver.effects:
        k_w *= max(1.0, float(solver.arrays["kw_multiplier"].numpy().max()))
    t = solver.model.table_host
    depth = k_w / tbl.RHO_WATER * float(np.trapezoid(t.adhesion, t.d))
    return math.sqrt(2.0 * depth)


def speed_bound(solver) -> float:
    """Largest speed (m/s) a particle may reach: min(speed cap, emission speed + free fall over the
    domain height + adhesion well speed + wind speed).  The sum of speeds (not of energies) leaves
    room for the pressure kick of an impact."""
    lower, upper = solver.wall.spec.lower, solver.wall.spec.upper
    fall = math.sqrt(2.0 * GRAVITY * float(upper[2] - lower[2]))
    wind = float(np.linalg.norm(solver.effects["wind"].velocity)) if "wind" in solver.effects else 0.0
    emission = float(np.linalg.norm(solver.rain_velocities, axis=1).max())
    physical = emission + fall + adhesion_well_speed(solver) + wind
    return min(solver.settings.speed_cap, physical)


def wall_distance(solver, x: np.ndarray) -> np.ndarray:
    """Host trilinear SDF (m) of the solver's wall at points x (P, 3); +far outside the grid."""
    return trilinear(solver.wall.sdf, solver.wall.spec, x, outside=solver.wall.far)


def check_invariants(solver, *, expect_nan: int = 0, speed: float | None = None,
                     density_max: float = DENSITY_MAX) -> dict:
    """Assert every stability invariant on the solver's current state; return the measured values.

    - all live particle values (x, v, rho, p, water, carried dirt) and all surface fields finite;
    - no live particle inside the solid: wall distance d >= -0.01 l0 at every live position
      (host trilinear of the same SDF, an independent read of the field);
    - |v| <= :func:`speed_bound` (or ``speed``), plus float32 rounding;
    - m W(0) <= rho <= ``density_max`` rho0 (self contribution is the floor);
    - every ledger closes to 1e-9 relative; every amount (particle water, carried dirt, deposits,
      wetness, flow) >= 0;
    - the NaN-respawn counter equals ``expect_nan``.
    """
    s = solver.live_state()
    out = {"live": int(len(s["x"]))}
    for name in ("x", "v", "rho", "pressure"):
        assert np.isfinite(s[name]).all(), f"non-finite {name} on {int((~np.isfinite(s[name])).sum())} entries"
    live = s["index"]
    amounts = {"water": solver.particles.water.numpy()[live],
               "wetness": solver.model.surf.wetness.numpy(), "flow": solver.model.surf.flow.numpy()}
    for key, struct in solver.deposits.items():
        amounts[f"{key}_deposit"] = struct.deposit.numpy()
        amounts[f"{key}_carried"] = struct.carried.numpy()[live]
    for name, values in amounts.items():
        assert np.isfinite(values).all(), f"non-finite {name}"
        assert (values >= 0.0).all(), f"negative {name}: min {values.min():.3g}"
    if len(s["x"]):
        d = wall_distance(solver, s["x"].astype(np.float64))
        out["d_min_over_l0"] = float(d.min() / solver.l0)
        worst = int(d.argmin())
        assert d.min() >= -PENETRATION_TOL * solver.l0, (
            f"particle inside the solid: d = {d.min():.4g} m = {d.min() / solver.l0:.3f} l0 at "
            f"x = {s['x'][worst]}")
        v = np.linalg.norm(s["v"], axis=1)
        bound = speed if speed is not None else speed_bound(solver)
        out["speed_max"], out["speed_bound"] = float(v.max()), bound
        assert v.max() <= bound * (1 + 1e-5) + 1e-6, f"speed {v.max():.4g} m/s above the bound {bound:.4g} m/s"
        rho_self = solver.mass * float(tbl.poly6(np.zeros(1), solver.h)[0])
        out["rho_min_over_rho0"] = float(s["rho"].min() / solver.model.rho0)
        out["rho_max_over_rho0"] = float(s["rho"].max() / solver.model.rho0)
        assert s["rho"].min() >= rho_self * (1 - 1e-5), f"density {s['rho'].min():.4g} below m W(0) = {rho_self:.4g}"
        assert s["rho"].max() <= density_max * solver.model.rho0, (
            f"density {s['rho'].max():.4g} above {density_max} rho0 = {density_max * solver.model.rho0:.4g}")
    for name, ledger in solver.ledgers().items():
        assert ledger["relative_error"] < LEDGER_TOL, f"{name} ledger open: {ledger}"
        out[f"ledger_{name}"] = ledger["relative_error"]
    diag = solver.diagnostics()
    assert diag["nan_respawned"] == expect_nan, f"nan_respawned = {diag['nan_respawned']}, expected {expect_nan}"
    return out


def by_id(state: dict) -> dict:
    """A :meth:`Solver.live_state` with its particles in order of their ids (slots are re-sorted
    by cell every chunk, so compare states of two steps this way)."""
    order = np.argsort(state["id"], kind="stable")
    return {key: value[order] for key, value in state.items()}


def run_checked(solver, steps: int, every: int = 10, **kwargs) -> dict:
    """Step ``steps`` times, :func:`check_invariants` every ``every`` steps and at the end;
    returns the worst measured values (max speed/density/penetration over the checks)."""
    worst: dict = {}
    for k in range(1, steps + 1):
        solver.step()
        if k % every == 0 or k == steps:
            got = check_invariants(solver, **kwargs)
            for key, value in got.items():
                if key.startswith(("d_min", "rho_min")):
                    worst[key] = min(worst.get(key, value), value)
                else:
                    worst[key] = max(worst.get(key, value), value)
    return worst


def check_bake(report: dict, out_dir: Path, stem: str, volume=None, sim=None) -> None:
    """Invariants of a finished bake: every ledger closed and its terms >= 0, no NaN respawns, some
    rain emitted, every map PNG decodable with values in [0, 1]; the stain volume (if given)
    finite and in [0, 1]; the simulator's fields (if given) finite and >= 0."""
    from PIL import Image

    for name, ledger in report["ledgers"].items():
        assert ledger["relative_error"] < LEDGER_TOL, f"{name} ledger open: {ledger}"
        for key in ("surface", "particles", "lost", "initial", "rain_borne"):
            assert ledger[key] >= 0.0, f"{name} ledger {key} negative: {ledger}"
    sim_report = report["simulation"]
    assert sim_report["nan_respawned"] == 0, sim_report
    assert sim_report["particles_emitted"] > 0, "no rain was emitted"
    for png in sorted(Path(out_dir).glob(f"{stem}_*.png")):
        with Image.open(png) as im:
            raw = np.asarray(im)                     # the data maps 16-bit, the albedo 8-bit
        pixels = raw.astype(np.float64) / (65535.0 if raw.dtype == np.uint16 else 255.0)
        assert pixels.size and np.isfinite(pixels).all() and 0.0 <= pixels.min() and pixels.max() <= 1.0, png
    if volume is not None:
        for name, channel in volume.channels.items():
            assert np.isfinite(channel).all(), f"stain channel {name} not finite"
            assert channel.min() >= 0.0 and channel.max() <= 1.0, f"stain channel {name} outside [0, 1]"
    if sim is not None:
        for name, field in sim.fields.items():
            signed = name in ("flow_x", "flow_y", "flow_z")          # displacement components
            assert np.isfinite(field).all() and (signed or field.min() >= 0.0), f"sim field {name}: min {field.min()}"
