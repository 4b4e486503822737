"""Generate the sample meshes stainbake ships (small, watertight OBJ, y-up, metres).

    python sample_meshes/make_samples.py        # rewrites sample_meshes/*.obj

* ``building.obj``: a block with a plinth, recessed windows with sills, a door, a balcony with a
  parapet, a cornice and an overhanging roof slab: dirt collects on the ledges and streaks below.
* ``pillar.obj``: a column on a base with a capital ledge and a ball on top (a surface of revolution).
* ``box_on_plinth.obj``: the simple test piece, a box on a wider plinth under an overhanging cap.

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


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, title: str) -> None:
    """OBJ, y-up: design (x, y, z) z-up is written as (x, z, -y)."""
    y_up = np.c_[vertices[:, 0], vertices[:, 2], -vertices[:, 1]]
    lines = [f"# {title}",
             "# y-up, metres, watertight; generated by sample_meshes/make_samples.py (do not edit)",
             f"o {path.stem}"]
    lines += [f"v {x:.5g} {y:.5g} {z:.5g}" for x, y, z in y_up]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


SAMPLES = {
    "building": (building, "stainbake sample: building block with sills, balcony, cornice, overhanging roof"),
    "pillar": (pillar, "stainbake sample: pillar with a capital ledge and a ball on top"),
    "box_on_plinth": (box_on_plinth, "stainbake sample: box on a plinth under an overhanging cap"),
}


def main(out_dir: Path = HERE) -> None:
    """Write every sample into ``out_dir`` (default: this folder)."""
    import trimesh

    for name, (make, title) in SAMPLES.items():
        vertices, faces = make()
        mesh = trimesh.Trimesh(vertices, faces, process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, name
        path = Path(out_dir) / f"{name}.obj"
        write_obj(path, vertices, faces, title)
        print(f"{path.name}: {len(vertices)} vertices, {len(faces)} faces, {path.stat().st_size / 1024:.0f} KB")


if __name__ == "__main__":
    main()
