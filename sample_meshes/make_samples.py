"""Generate the sample meshes stainbake ships (small, watertight OBJ, y-up, metres).

    python sample_meshes/make_samples.py        # rewrites sample_meshes/*.obj

* ``building.obj``: a block with a plinth, recessed windows with sills, a door, a balcony with a
  parapet, a cornice and an overhanging roof slab: dirt collects on the ledges and streaks below.
* ``pillar.obj``: a column on a base with a capital ledge and a ball on top (a surface of revolution).
* ``box_on_plinth.obj``: the simple test piece, a box on a wider plinth under an overhanging cap.

Pattern cases of ``stainbake bench patterns`` (docs/patterns.md; :data:`CASES` gives the regions
the metrics read, in the design frame):

* ``facade.obj``: a 1 m wall with three rows of two thin window sills and a cornice at the top.
* ``overhang.obj``: a 0.3 m slab overhang on a 1 m wall.
* ``plate.obj``: a vertical plate with a small protruding block (a door mirror).
* ``bracket.obj`` + ``bracket.mtl``: a stone wall (material ``stone``) with an iron bracket
  (material ``metal``), a part of its own: the rust scene's source.
* ``car.obj``: a smooth car-like body with a door mirror whose underside leads its water back
  to the door, and the side glass set in behind a belt ledge (the fine streaks' case: streaks
  run down the door below the mirror, ``--scene streaks``).  Not a cell union: a swept
  superellipse, graded finer around the mirror.

Box-shaped models are unions of cells of a rectilinear grid (breakpoints per axis) and their
surface is the set of cell faces between filled and empty cells, so every edge is shared by
exactly two triangles (the designs avoid cells that touch only along an edge).  Designed z-up,
written y-up (x, z, -y).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

Box = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]   # (x, y, z) ranges, m


def cell_union(solid: list[Box], hollow: list[Box] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Surface of (union of ``solid`` boxes) minus ``hollow`` boxes, on the grid of all their
    breakpoints.  Returns vertices (V, 3) and outward-facing triangles (F, 3), z-up."""
    boxes = list(solid) + list(hollow)
    axes = [np.unique(np.concatenate([[b[a][0], b[a][1]] for b in boxes])) for a in range(3)]
    centres = [0.5 * (ax[1:] + ax[:-1]) for ax in axes]
    cx, cy, cz = np.meshgrid(*centres, indexing="ij")

    def inside(box: Box) -> np.ndarray:
        (x0, x1), (y0, y1), (z0, z1) = box
        return (cx > x0) & (cx < x1) & (cy > y0) & (cy < y1) & (cz > z0) & (cz < z1)

    filled = np.zeros(cx.shape, dtype=bool)
    for box in solid:
        filled |= inside(box)
    for box in hollow:
        filled &= ~inside(box)
    padded = np.pad(filled, 1)
    node = {}
    vertices, faces = [], []

    def vid(i: int, j: int, k: int) -> int:
        key = (i, j, k)
        if key not in node:
            node[key] = len(vertices)
            vertices.append((axes[0][i], axes[1][j], axes[2][k]))
        return node[key]

    for axis in range(3):
        step = [0, 0, 0]
        step[axis] = 1
        a, b = (axis + 1) % 3, (axis + 2) % 3
        # pairs of neighbouring cells along ``axis``, the padding included: cell p-1 and cell p
        inner = [slice(1, -1)] * 3
        lower, upper = list(inner), list(inner)
        lower[axis], upper[axis] = slice(None, -1), slice(1, None)
        here, ahead = padded[tuple(lower)], padded[tuple(upper)]
        for sign, cells in ((+1, np.argwhere(here & ~ahead)), (-1, np.argwhere(~here & ahead))):
            for cell in cells:
                base = cell.copy()       # grid node of the face plane: index p along ``axis``
                corners = []
                for da, db in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    c = base.copy()
                    c[a] += da
                    c[b] += db
                    corners.append(vid(*c))
                q = corners if sign > 0 else corners[::-1]
                faces.append((q[0], q[1], q[2]))
                faces.append((q[0], q[2], q[3]))
    return np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def building() -> tuple[np.ndarray, np.ndarray]:
    """A 6 m x 4 m, 7.3 m high block with ledges and overhangs on its front (-y) face."""
    solid: list[Box] = [
        ((0.0, 6.0), (0.0, 4.0), (0.0, 7.0)),            # walls
        ((-0.2, 6.2), (-0.2, 4.2), (0.0, 0.5)),          # plinth
        ((-0.3, 6.3), (-0.3, 4.3), (6.5, 6.8)),          # cornice band
        ((-0.6, 6.6), (-0.6, 4.6), (7.0, 7.3)),          # overhanging roof slab
        ((2.2, 3.8), (-1.0, 0.0), (4.6, 4.8)),           # balcony slab
        ((2.2, 3.8), (-1.0, -0.9), (4.8, 5.4)),          # balcony parapet
    ]
    hollow: list[Box] = [((2.6, 3.4), (-0.01, 0.2), (0.5, 2.4))]   # door recess
    for x0 in (0.8, 4.2):                                # two storeys of windows, left and right
        for z0 in (1.2, 4.2):
            hollow.append(((x0, x0 + 1.0), (-0.01, 0.15), (z0, z0 + 1.4)))    # window recess
            solid.append(((x0 - 0.1, x0 + 1.1), (-0.25, 0.0), (z0 - 0.1, z0)))  # sill under it
    hollow.append(((2.6, 3.4), (-0.01, 0.15), (5.2, 6.0)))  # small window above the balcony
    return cell_union(solid, hollow)


def box_on_plinth() -> tuple[np.ndarray, np.ndarray]:
    """A 0.8 m box on a 1.2 m plinth under a 1.0 m cap (0.1 m overhang): the simple test piece."""
    return cell_union([
        ((-0.6, 0.6), (-0.6, 0.6), (0.0, 0.2)),
        ((-0.4, 0.4), (-0.4, 0.4), (0.2, 1.0)),
        ((-0.5, 0.5), (-0.5, 0.5), (1.0, 1.1)),
    ])


def pillar(sections: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A 3.1 m column: base, shaft, capital ledge, neck and a ball (surface of revolution)."""
    import trimesh

    centre, radius, neck = 2.78, 0.3, 0.2
    start = np.arccos(-np.sqrt(radius**2 - neck**2) / radius)       # polar angle where the ball meets the neck
    ball = [(radius * np.sin(a), centre + radius * np.cos(a)) for a in np.linspace(start, 0.0, 12)]
    ball[0] = (neck, ball[0][1])
    ball[-1] = (0.0, centre + radius)
    shaft = [(0.3, z) for z in np.linspace(0.36, 2.2, 9)]              # rings every 0.23 m
    profile = ([(0.0, 0.0), (0.5, 0.0), (0.5, 0.3), (0.36, 0.3)] + shaft
               + [(0.45, 2.25), (0.45, 2.4), (neck, 2.4)] + ball)
    mesh = trimesh.creation.revolve(np.asarray(profile), sections=sections)
    mesh.merge_vertices()
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


# Pattern cases.  Design frame (z up, front face at y = 0 looking along -y), metres.
FACADE_SILLS = [(x0, x0 + 0.25, z) for z in (0.25, 0.5, 0.75) for x0 in (0.15, 0.6)]   # x0, x1, top z
SILL_DEPTH, SILL_THICKNESS = 0.07, 0.04
OVERHANG_SLAB = ((0.0, 0.8), (-0.3, 0.0), (0.6, 0.65))
PLATE_BLOCK = ((0.4, 0.6), (-0.1, 0.0), (0.55, 0.67))
BRACKET_METAL = [((0.3, 0.7), (-0.04, 0.0), (0.6, 0.63)),        # the ledge of the bracket
                 ((0.45, 0.55), (-0.015, 0.0), (0.45, 0.6))]     # its plate on the wall below


def facade() -> tuple[np.ndarray, np.ndarray]:
    """A 1 m x 1 m wall, 0.2 m thick, with three rows of two sills (0.25 m wide, 0.07 m deep,
    0.04 m thick) and a cornice (0.08 m deep) at the top."""
    solid: list[Box] = [((0.0, 1.0), (0.0, 0.2), (0.0, 1.0)),
                        ((-0.04, 1.04), (-0.08, 0.2), (0.93, 1.0))]            # cornice
    solid += [((x0, x1), (-SILL_DEPTH, 0.0), (z - SILL_THICKNESS, z)) for x0, x1, z in FACADE_SILLS]
    return cell_union(solid)


def overhang() -> tuple[np.ndarray, np.ndarray]:
    """A 0.8 m wide, 1 m high wall with a 0.05 m slab overhanging 0.3 m at 0.6-0.65 m."""
    return cell_union([((0.0, 0.8), (0.0, 0.15), (0.0, 1.0)), OVERHANG_SLAB])


def plate() -> tuple[np.ndarray, np.ndarray]:
    """A 1 m x 1 m vertical plate, 0.04 m thick, with a 0.2 x 0.1 x 0.12 m block on its front."""
    return cell_union([((0.0, 1.0), (0.0, 0.04), (0.0, 1.0)), PLATE_BLOCK])


def bracket() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Parts (material name, vertices, faces): a 1 m stone wall and an iron bracket on its front
    (a 0.4 m ledge 0.04 m deep over a plate on the wall), each closed on its own; they touch."""
    return [("stone", *cell_union([((0.0, 1.0), (0.0, 0.15), (0.0, 1.0))])),
            ("metal", *cell_union(BRACKET_METAL))]


#: Material colours (sRGB diffuse) of the multi-part samples.
MATERIALS = {"stone": (0.62, 0.6, 0.56), "metal": (0.32, 0.32, 0.34)}


#: The car's door mirror in the design frame: centre (x, z) of its base on the body's -y side
#: and the base's half-sizes along x and z (m).
CAR_MIRROR = dict(x=0.15, z=0.02, sx=0.055, sz=0.035)
#: The car's belt line: height z of the ledge's outer edge, how far the side glass above it is
#: set in and how much lower the ledge meets the glass (m): it falls in by 10 deg, so the glass's
#: runoff stays in the corner against the glass and drains along it to the ends (a real belt
#: seal takes the glass's water into the door), where a level ledge spills it over its edge.
CAR_BELT = dict(z=0.075, inset=0.02, fall=0.0035)


def _graded(lo: float, hi: float, fine_lo: float, fine_hi: float, fine: float, coarse: float) -> np.ndarray:
    """Points from lo to hi spaced ``fine`` inside [fine_lo, fine_hi] and about ``coarse`` outside
    (each stretch split evenly)."""
    parts = []
    for a, b, step in ((lo, fine_lo, coarse), (fine_lo, fine_hi, fine), (fine_hi, hi, coarse)):
        if b > a:
            parts.append(np.linspace(a, b, max(int(np.ceil((b - a) / step)), 1) + 1)[:-1])
    return np.concatenate(parts + [[hi]])


def housing_profile(v: np.ndarray, height: float, under: float = 50.0, top: float = 8.0,
                    radius: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """The mirror housing's cross-section, from the crease where its underside meets the door
    (v = -1) to the crease where its top does (v = 1, ``height`` m higher): an underside rising
    out at ``under`` deg, a nose rounded at ``radius`` m and a top falling out at ``top`` deg.
    Points at ``v`` (array): (out from the door, up from the lower crease), m.  v in [-1, -0.2]
    is the underside, [-0.2, 0.3] the nose (finely sampled: no facet bends by more than ~25 deg,
    so its drops are not pinned at a facet edge), [0.3, 1] the top."""
    cu, su = np.cos(np.radians(under)), np.sin(np.radians(under))
    ct, st = np.cos(np.radians(top)), np.sin(np.radians(top))
    a = height / (su + st * cu / ct)                 # the underside's length to the apex
    apex = a * np.array([cu, su])
    interior = np.radians(under + top)
    cut = radius / np.tan(interior / 2)              # the fillet's tangent points: cut from the apex
    p_under, p_top = apex - cut * np.array([cu, su]), apex - cut * np.array([ct, -st])
    centre = p_under + radius * np.array([-su, cu])
    start = np.arctan2(p_under[1] - centre[1], p_under[0] - centre[0])
    v = np.asarray(v, dtype=float)
    f_under, f_nose, f_top = (np.clip((v - lo) / (hi - lo), 0.0, 1.0) for lo, hi in ((-1, -0.2), (-0.2, 0.3), (0.3, 1)))
    angle = start + (np.pi - interior) * f_nose
    nose = centre[:, None] + radius * np.array([np.cos(angle), np.sin(angle)])
    underside = f_under[None] * p_under[:, None]
    topside = p_top[:, None] + f_top[None] * (np.array([0.0, height]) - p_top)[:, None]
    point = np.where(v < -0.2, underside, np.where(v < 0.3, nose, topside))
    return point[0], point[1]


def car() -> tuple[np.ndarray, np.ndarray]:
    """A smooth car-like body, 1 m long, 0.4 m wide and 0.36 m high (a superellipse cross-section
    |y/0.2|^4 + |z/0.18|^4 = 1 with nearly flat, vertical sides, swept along x and closed by
    rounded ends), the side glass above the belt line set in behind a ledge that falls in to it
    (``CAR_BELT``: the ledge takes the glass's runoff off the door), and a door mirror on its
    -y side (``CAR_MIRROR``): a housing rising from a crease all round its base on the door, its
    underside rising out at 50 deg to a rounded nose 4.4 cm out and its top falling out at 8 deg
    (:func:`housing_profile`), so rain on the top runs out, round the nose and back along the
    underside to the door, as the water of a real mirror does along its base; graded to 3 mm
    around it, 2 cm elsewhere."""
    m, belt = CAR_MIRROR, CAR_BELT
    half_l, b, h = 0.5, 0.2, 0.18
    keep = 1.0 - belt["inset"] / b                 # the glass's half-width over the door's
    inner = belt["z"] - belt["fall"]                # the ledge's height where it meets the glass
    # the cross-section, with the belt's step in on both sides (the ledge's two edges)
    phi = np.linspace(0.0, 2.0 * np.pi, 4001)               # the -y side (phi = pi) in one piece
    y = b * np.sign(np.cos(phi)) * np.abs(np.cos(phi)) ** 0.5
    z = h * np.sign(np.sin(phi)) * np.abs(np.sin(phi)) ** 0.5
    above = z > belt["z"]
    py, pz, last = [], [], 0
    for i in np.flatnonzero(np.diff(above.astype(int))):
        yb = y[i] + (belt["z"] - z[i]) / (z[i + 1] - z[i]) * (y[i + 1] - y[i])
        step = [yb, keep * yb] if not above[i] else [keep * yb, yb]
        py += list(np.where(above[last:i + 1], keep, 1.0) * y[last:i + 1]) + step
        pz += list(z[last:i + 1]) + ([belt["z"], inner] if not above[i] else [inner, belt["z"]])
        last = i + 1
    y = np.array(py + list(np.where(above[last:], keep, 1.0) * y[last:]))
    z = np.array(pz + list(z[last:]))
    arc = np.r_[0.0, np.cumsum(np.hypot(np.diff(y), np.diff(z)))]
    ledge = arc[(z == belt["z"]) | (z == inner)]                  # its edges: ring points
    on_side = (y < -0.9 * b) & (np.abs(z) < 0.8 * h)
    side_arc = np.interp([belt["z"] + 0.02, m["z"] - 1.6 * m["sz"]], z[on_side][::-1], arc[on_side][::-1])
    # 2 cm apart away from the mirror: no facet of the glass and roof bends by more than ~15 deg
    # (at 5 cm the glass's facets bent by up to 33 deg, over the drops' 30 deg edge angle, and
    # pinned rows of drops on a smooth body)
    s = _graded(0.0, arc[-1], min(side_arc), max(side_arc), 0.003, 0.02)[:-1]      # closed ring
    s = np.sort(np.r_[s[np.abs(s[:, None] - ledge[None, :]).min(axis=1) > 0.002], ledge])
    ring_y, ring_z = np.interp(s, arc, y), np.interp(s, arc, z)
    xs = _graded(-half_l, half_l, m["x"] - 1.6 * m["sx"], m["x"] + 1.6 * m["sx"], 0.003, 0.05)
    xs = xs[1:-1]                                                 # the tips are single points
    scale = (1.0 - np.abs(xs / half_l) ** 4) ** 0.25
    vx = np.repeat(xs, len(s))
    vy = (scale[:, None] * ring_y[None, :]).reshape(-1)
    vz = (scale[:, None] * ring_z[None, :]).reshape(-1)
    # the mirror: door points over its base (|xi|, |v| < 1) moved onto the housing's profile,
    # which falls to the door over the outer 40 % of the base's width (its sides)
    xi, v = np.abs((vx - m["x"]) / m["sx"]), (vz - m["z"]) / m["sz"]
    base = (vy < -0.95 * b) & (xi < 1.0) & (np.abs(v) < 1.0)
    side = np.where(xi < 0.6, 1.0, np.cos(0.5 * np.pi * np.clip((xi - 0.6) / 0.4, 0.0, 1.0)))
    out, up = housing_profile(v, 2.0 * m["sz"])
    vy = vy - np.where(base, side * out, 0.0)
    vz = np.where(base, vz + side * (m["z"] - m["sz"] + up - vz), vz)
    vertices = np.c_[vx, vy, vz]
    n_ring, n_x = len(s), len(xs)
    idx = np.arange(n_x * n_ring).reshape(n_x, n_ring)
    a0, a1 = idx[:-1], idx[1:]
    b0, b1 = np.roll(a0, -1, axis=1), np.roll(a1, -1, axis=1)
    faces = [np.stack([a0, b0, b1], -1).reshape(-1, 3), np.stack([a0, b1, a1], -1).reshape(-1, 3)]
    tips = len(vertices)
    vertices = np.vstack([vertices, [[-half_l, 0.0, 0.0], [half_l, 0.0, 0.0]]])
    ring0, ring1 = idx[0], idx[-1]
    faces.append(np.c_[np.full(n_ring, tips), np.roll(ring0, -1), ring0])
    faces.append(np.c_[np.full(n_ring, tips + 1), ring1, np.roll(ring1, -1)])
    faces = np.concatenate(faces)
    # outward winding: flip if the signed volume is negative
    t = vertices[faces]
    if np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() < 0:
        faces = faces[:, ::-1]
    return vertices, faces


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, title: str) -> None:
    """OBJ, y-up: design (x, y, z) z-up is written as (x, z, -y)."""
    y_up = np.c_[vertices[:, 0], vertices[:, 2], -vertices[:, 1]]
    lines = [f"# {title}",
             "# y-up, metres, watertight; generated by sample_meshes/make_samples.py (do not edit)",
             f"o {path.stem}"]
    lines += [f"v {x:.5g} {y:.5g} {z:.5g}" for x, y, z in y_up]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def write_parts_obj(path: Path, parts: list[tuple[str, np.ndarray, np.ndarray]], title: str) -> None:
    """OBJ with one object and material per part (named after its material) and the .mtl beside
    it; y-up as :func:`write_obj`."""
    mtl = path.with_suffix(".mtl")
    lines = [f"# {title}",
             "# y-up, metres, each part watertight; generated by sample_meshes/make_samples.py (do not edit)",
             f"mtllib {mtl.name}"]
    base = 1
    for name, vertices, faces in parts:
        y_up = np.c_[vertices[:, 0], vertices[:, 2], -vertices[:, 1]]
        lines += [f"o {name}", f"usemtl {name}"]
        lines += [f"v {x:.5g} {y:.5g} {z:.5g}" for x, y, z in y_up]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in faces]
        base += len(vertices)
    path.write_text("\n".join(lines) + "\n")
    names = sorted({name for name, _, _ in parts})
    mtl.write_text("".join(f"newmtl {n}\nKd {' '.join(f'{c:.3g}' for c in MATERIALS[n])}\n"
                           "Ka 0 0 0\nKs 0 0 0\nd 1\nillum 1\n\n" for n in names))


SAMPLES = {
    "building": (building, "stainbake sample: building block with sills, balcony, cornice, overhanging roof"),
    "pillar": (pillar, "stainbake sample: pillar with a capital ledge and a ball on top"),
    "box_on_plinth": (box_on_plinth, "stainbake sample: box on a plinth under an overhanging cap"),
    "facade": (facade, "stainbake pattern case: 1 m wall with three rows of sills and a cornice"),
    "overhang": (overhang, "stainbake pattern case: wall with a 0.3 m slab overhang"),
    "plate": (plate, "stainbake pattern case: vertical plate with a protruding block"),
    "bracket": (bracket, "stainbake pattern case: stone wall with an iron bracket (materials stone, metal)"),
    "car": (car, "stainbake pattern case: smooth car-like body with a door mirror"),
}


def main(out_dir: Path = HERE) -> None:
    """Write every sample into ``out_dir`` (default: this folder)."""
    import trimesh

    for name, (make, title) in SAMPLES.items():
        made = make()
        parts = made if isinstance(made, list) else [(name, *made)]
        for part, vertices, faces in parts:
            mesh = trimesh.Trimesh(vertices, faces, process=False)
            assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, (name, part)
        path = Path(out_dir) / f"{name}.obj"
        if isinstance(made, list):
            write_parts_obj(path, parts, title)
        else:
            write_obj(path, *made, title)
        nv, nf = sum(len(v) for _, v, _ in parts), sum(len(f) for _, _, f in parts)
        print(f"{path.name}: {nv} vertices, {nf} faces, {path.stat().st_size / 1024:.0f} KB")


if __name__ == "__main__":
    main()
