"""Dirt over a real exposure: what the rain's steady water paths do to the surface over hours.

The SPH run gives the steady water statistics of one averaging window on the stain grid's
surface cells (:class:`stainbake.sim.SimResult`): how often each cell is wet, how much water
sits on it, where it runs (the flow vector), where it drips and lands, where it is lost.  Dirt
is slow: it moves over hundreds of rain events.  :class:`SurfaceWater` turns the statistics into
rates on a graph of surface cells, and :func:`expose` integrates a dirt kind over the exposure:

* a cell's grime U_k (kg) is picked up by its water at ``k_pick * phi_k * U_k`` (phi_k: the
  mean fraction of its surface under water, :func:`coverage`);
* the water's load (concentration c_k, kg dirt per kg water) is in steady state on the time
  scale of dirt (seconds against hours): it flows along the water's paths (flow routed to the
  neighbouring surface cells along the flow vector, drips to where they land), settles where
  the water is slow (``k_dep v_s / (v_s + u_k)`` of the water present, u_k its mean speed) and
  stays where the water is lost (evaporation, drying: deposition along the path, no dumps);
  what runs off the object or drips into the void is lost;
* so c solves one sparse linear system, (diag(out) - T^T) c = sources, factorised once.

Time: an exposure of ``rain_mm`` millimetres of rain is ``rain_mm / rate`` seconds of the
simulation's (compressed) rain; the water's paths at the simulated rate stand for the real
rain's.  Invariant: initial + rain-borne = deposit + lost, to round-off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import splu

from stainbake.grid import SIDES, GridSpec, as_sided, side_of, sided_shape
from stainbake.mesh import face_geometry, points_on_faces

#: Offsets of the 26 neighbours of a cell, (26, 3) int, and their unit directions.
OFFSETS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                    if (i, j, k) != (0, 0, 0)])
DIRECTIONS = OFFSETS / np.linalg.norm(OFFSETS, axis=1, keepdims=True)
#: Flow is routed to neighbours within ~60 degrees of its direction, weighted by cos^2.
ROUTING_COS = 0.5


def surface_area(vertices: np.ndarray, faces: np.ndarray, spec: GridSpec, reference: np.ndarray | None = None,
                 samples_per_cell: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Surface area (m^2) and area-weighted mean upward normal component max(n_z, 0) per cell
    and side of ``spec``, each (2, nx, ny, nz) float64, from stratified area-weighted samples of
    the mesh (vertices (V, 3) m, faces (F, 3), outward by winding) binned into the cell that
    holds them and the side their face's normal is on against the cell's ``reference`` normal
    ((nx, ny, nz, 3), the wall normal at the centre; None: all on side 0).  The same mapping as
    a particle's contact slot: the cell holding its closest surface point, the side of its wall
    normal (:func:`stainbake.kernels.sph.stat_slot`)."""
    tri, area, normals = face_geometry(vertices, faces)
    total = float(area.sum())
    shape = tuple(spec.shape)
    sided = sided_shape(spec)
    if total <= 0:
        return np.zeros(sided), np.zeros(sided)
    normal_z = normals[:, 2]
    count = int(np.clip(samples_per_cell * total / spec.voxel_size ** 2, 1e4, 2e7))
    rng = np.random.default_rng(seed)
    # stratified: each face gets floor(share) samples plus one with the remaining probability
    share = area / total * count
    per_face = np.floor(share).astype(np.int64) + (rng.random(len(area)) < share % 1.0)
    face = np.repeat(np.arange(len(area)), per_face)
    r1, r2 = rng.random(len(face)), rng.random(len(face))
    points = points_on_faces(tri, face, r1, r2)
    weight = area[face] / np.maximum(per_face[face], 1)          # m^2 each sample stands for
    ijk = np.floor((points - spec.origin) / spec.voxel_size + 0.5).astype(np.int64)
    inside = np.all((ijk >= 0) & (ijk < np.asarray(shape)), axis=1)
    flat = np.ravel_multi_index(ijk[inside].T, shape)
    n = int(np.prod(shape))
    if reference is not None:
        flat = flat + n * side_of(normals[face[inside]], np.asarray(reference).reshape(-1, 3)[flat])
    cell_area = np.bincount(flat, weights=weight[inside], minlength=SIDES * n)
    up = np.bincount(flat, weights=(weight * np.maximum(normal_z[face], 0.0))[inside], minlength=SIDES * n)
    up = np.where(cell_area > 0, up / np.maximum(cell_area, 1e-300), 0.0)
    return cell_area.reshape(sided), up.reshape(sided)


#: Water statistics averaged over the surface at the water's resolution (drip events are not).
SMOOTHED = ("wetness", "flow", "flow_x", "flow_y", "flow_z", "wet_time", "arrival", "water_loss")


def smooth_statistics(fields: dict[str, np.ndarray], mask: np.ndarray, sigma_cells: float,
                      names: tuple[str, ...] = SMOOTHED) -> dict:
    """``fields`` with ``names`` (default :data:`SMOOTHED`) blurred over ``mask`` (normalised
    convolution, sigma in cells; sums over the mask are kept up to the blur's edge losses); others
    unchanged.  Two-sided fields (2, nx, ny, nz) are blurred within each side: the sides never mix."""
    from stainbake.sim.threads import gaussian_blur, map_in_threads

    if sigma_cells <= 0:
        return dict(fields)
    m = mask.astype(np.float64)
    weight = gaussian_blur(m, sigma_cells)

    def blurred(name):
        values = np.asarray(fields[name], np.float64) * m
        return np.where(mask, gaussian_blur(values, sigma_cells) / np.maximum(weight, 1e-12), 0.0)

    todo = [name for name in names if name in fields]
    return {**fields, **dict(zip(todo, map_in_threads(blurred, todo)))}   # scipy frees the GIL


def particle_film(particle_mass: float) -> float:
    """rho_water l0 (kg/m^2): the water per area of one layer of particles of ``particle_mass``
    kg (= rho_water l0^3)."""
    from stainbake.sim.tables import RHO_WATER

    return float(RHO_WATER ** (2.0 / 3.0) * max(float(particle_mass), 0.0) ** (1.0 / 3.0))


def coverage(wetness: np.ndarray, area: np.ndarray, window: float, film: float) -> np.ndarray:
    """The mean fraction of a slot's surface under water, in [0, 1]: its water per area over
    one particle layer, wetness / (window area film), film = rho_water l0 (kg/m^2: a particle of
    mass rho_water l0^3 covers l0^2).  Per area, so it does not depend on how much of a cell the
    surface cuts (the time *some* water touches a cell does: a corner the surface barely crosses
    is touched rarely, a cell it crosses through the middle often, and that drew rings).
    wetness: kg s per slot; area: m^2 per slot (both blurred the same way); 0 where area is 0."""
    wetness, area = np.asarray(wetness, np.float64), np.asarray(area, np.float64)
    per_area = np.where(area > 0, wetness / np.maximum(window * area * film, 1e-300), 0.0)
    return np.clip(per_area, 0.0, 1.0)


@dataclass
class SurfaceWater:
    """The steady water of the averaging window on the K surface slots (side, cell) that hold
    surface or water (``cells``: flat indices into the two-sided grid (2, nx, ny, nz); the cell
    is ``cells % ncell``), as rates per simulated second.

    area (K,) m^2; up (K,) mean max(n_z, 0); wet (K,) the mean fraction of the surface under
    water (:func:`coverage`); water (K,) kg
    present on average; speed (K,) m/s mean speed of that water; loss (K,) kg/s water lost in
    contact; arrival (K,) kg/s water arriving from the air; transfer: (K, K) sparse, kg/s of
    water from cell i (row) to cell j (column) along the flow and by drips; runoff (K,) kg/s
    leaving the object (running off an edge, dripping into the void).
    """

    spec: GridSpec
    cells: np.ndarray
    area: np.ndarray
    up: np.ndarray
    wet: np.ndarray
    water: np.ndarray
    speed: np.ndarray
    loss: np.ndarray
    arrival: np.ndarray
    transfer: sparse.csr_matrix
    runoff: np.ndarray

    @staticmethod
    def from_statistics(fields: dict[str, np.ndarray], drips: dict[str, np.ndarray], spec: GridSpec,
                        window: float, area: np.ndarray, up: np.ndarray, film: float,
                        resolution: float = 0.0, reference: np.ndarray | None = None) -> "SurfaceWater":
        """Rates from the window's statistics (``SimResult.fields``/``drips``, ``window`` s) and
        the cells' surface ``area`` and ``up`` (two-sided grid-shaped (2, nx, ny, nz),
        :func:`surface_area`).  The graph's nodes are (side, cell) slots; water runs to the
        neighbouring cells' slot on the same face: the same side where the two cells' reference
        normals ((nx, ny, nz, 3), None: one side) agree, the other where they oppose.

        film: rho_water l0 (kg/m^2), the water per area of one particle layer (:func:`coverage`).
        resolution: the water's own resolution (m, a fraction of the particle spacing): the
        statistics are averaged over the surface with a Gaussian of this sigma, since a cell
        smaller than a particle sees a particle's passage as noise, not as a path."""
        window = max(float(window), 1e-12)
        shape = sided_shape(spec)
        fields = {k: as_sided(v, spec) for k, v in fields.items()}
        area, up = as_sided(area, spec), as_sided(up, spec)
        mask = (area > 0) | (np.asarray(fields.get("wetness", np.zeros(shape))) > 0)
        fields = smooth_statistics(dict(fields, area=area), mask, resolution / spec.voxel_size,
                                   SMOOTHED + ("area",))
        smooth_area = fields.pop("area")
        flat = {k: np.asarray(v, np.float64).reshape(-1) for k, v in fields.items()}
        wet = coverage(flat.get("wetness", np.zeros(smooth_area.size)), smooth_area.reshape(-1), window, film)
        zeros = np.zeros(int(np.prod(shape)))
        wetness = flat.get("wetness", zeros)
        keep = mask.reshape(-1)
        cells = np.flatnonzero(keep)
        index = np.full(len(keep), -1, np.int64)
        index[cells] = np.arange(len(cells))
        water = wetness[cells] / window
        speed = np.where(wetness[cells] > 0, flat.get("flow", zeros)[cells] / np.maximum(wetness[cells], 1e-300), 0.0)
        vec = np.stack([flat.get(f"flow_{a}", zeros)[cells] for a in "xyz"], axis=1) / window   # kg m/s
        flux = np.linalg.norm(vec, axis=1) / spec.voxel_size                 # kg/s through one cell
        rows, cols, rates = [], [], []
        runoff = np.zeros(len(cells))
        sijk = np.stack(np.unravel_index(cells, shape), axis=1)
        side, ijk = sijk[:, 0], sijk[:, 1:]
        ref = (np.asarray(reference, np.float64).reshape(-1, 3) if reference is not None
               else np.zeros((int(np.prod(spec.shape)), 3)))
        own_ref = ref[cells % int(np.prod(spec.shape))]
        direction = np.where(flux[:, None] > 0, vec / np.maximum(np.linalg.norm(vec, axis=1, keepdims=True), 1e-300), 0.0)
        weights = np.zeros((len(cells), len(OFFSETS)))
        targets = np.full((len(cells), len(OFFSETS)), -1, np.int64)
        for o, (offset, unit) in enumerate(zip(OFFSETS, DIRECTIONS)):
            n = ijk + offset
            ok = np.all((n >= 0) & (n < np.asarray(spec.shape)), axis=1)
            target = np.full(len(cells), -1, np.int64)
            neighbour = np.ravel_multi_index(n[ok].T, spec.shape)
            flip = np.einsum("ij,ij->i", own_ref[ok], ref[neighbour]) < 0.0
            target_side = np.where(flip, 1 - side[ok], side[ok])
            target[ok] = index[neighbour + target_side * int(np.prod(spec.shape))]
            cos = direction @ unit
            weights[:, o] = np.where((target >= 0) & (cos > ROUTING_COS), cos ** 2, 0.0)
            targets[:, o] = target
        total = weights.sum(axis=1)
        routed = total > 0
        runoff[~routed] += flux[~routed]
        share = np.where(routed[:, None], weights / np.maximum(total, 1e-300)[:, None], 0.0) * flux[:, None]
        k, o = np.nonzero(share)
        rows.append(k), cols.append(targets[k, o]), rates.append(share[k, o])
        drip = flat.get("drip", zeros)[cells] / window
        if drips and len(drips.get("mass", ())):
            src, dst = index[np.asarray(drips["from"])], index[np.asarray(drips["to"])]
            ok = (src >= 0) & (dst >= 0)
            mass = np.asarray(drips["mass"], np.float64)[ok] / window
            rows.append(src[ok]), cols.append(dst[ok]), rates.append(mass)
            landed = np.bincount(src[ok], weights=mass, minlength=len(cells))
            runoff += np.maximum(drip - landed, 0.0)
        else:
            runoff += drip
        transfer = sparse.csr_matrix((np.concatenate(rates), (np.concatenate(rows), np.concatenate(cols))),
                                     shape=(len(cells), len(cells)))
        return SurfaceWater(spec=spec, cells=cells, area=area.reshape(-1)[cells], up=up.reshape(-1)[cells],
                            wet=wet[cells], water=water,
                            speed=speed, loss=flat.get("water_loss", zeros)[cells] / window,
                            arrival=flat.get("arrival", zeros)[cells] / window, transfer=transfer,
                            runoff=runoff)

    def to_grid(self, values: np.ndarray) -> np.ndarray:
        """(K,) values on the slots -> two-sided grid-shaped (2, nx, ny, nz) float32 (0 elsewhere)."""
        shape = sided_shape(self.spec)
        out = np.zeros(int(np.prod(shape)), np.float64)
        out[self.cells] = values
        return out.reshape(shape).astype(np.float32)


@dataclass(frozen=True)
class DirtRates:
    """How one dirt kind moves (SI): pick-up rate of a wet surface's deposit (1/s of the
    simulation's rain), settling rate of the water's load at rest (1/s) and the speed v_s that
    halves it, and the load of arriving rain (kg dirt per kg water)."""

    pickup: float
    settle: float
    settle_speed: float
    rain_concentration: float = 0.0


def expose(water: SurfaceWater, initial: np.ndarray, rates: DirtRates, seconds: float,
           epochs: int | None = None, dry: np.ndarray | None = None) -> dict:
    """Integrate one dirt kind over ``seconds`` of the simulation's rain from ``initial`` kg per
    cell (K,), with ``dry`` (K,) kg landing on the cells from the air at an even rate over the
    exposure (dry deposition, effect ``dust``; None: none).  Returns {"deposit" (K,) kg,
    "reference" (K,) kg: what each cell would hold with no rain (initial + dry),
    "survived" (K,) kg of that never picked up (so deposit - survived is what the water brought
    and left), "lost", "rain_borne", "dry_deposited", "picked_up", "settled" (kg), "epochs"};
    deposit + lost = initial + rain_borne + dry_deposited to round-off.  With no rain
    (``seconds`` 0) the dry deposit simply lands: deposit = reference."""
    u = np.asarray(initial, np.float64).copy()
    K = len(u)
    dry = np.zeros(K) if dry is None else np.asarray(dry, np.float64)
    reference = u + dry
    if seconds <= 0 or K == 0:
        return {"deposit": reference.copy(), "reference": reference, "survived": reference.copy(), "lost": 0.0,
                "rain_borne": 0.0, "dry_deposited": float(dry.sum()), "picked_up": 0.0, "settled": 0.0,
                "epochs": 0}
    settle = rates.settle * rates.settle_speed / (rates.settle_speed + water.speed) * water.water   # kg/s
    stay = settle + water.loss                                                # dirt stays: settles, dries
    out = np.asarray(water.transfer.sum(axis=1)).reshape(-1) + water.runoff + stay
    floor = 1e-12 * max(float(out.max()) if K else 0.0, 1e-30)
    deficit = np.maximum(floor - out, 0.0)          # a cell whose water never moves: its load stays
    stay, out = stay + deficit, out + deficit
    system = (sparse.diags(out) - water.transfer.T).tocsc()
    solve = splu(system).solve if K else (lambda b: b)
    pick = rates.pickup * water.wet                                           # 1/s
    rain = rates.rain_concentration * water.arrival                           # kg/s of dirt arriving
    if epochs is None:
        epochs = int(np.clip(np.ceil(4 * float(pick.max(initial=0.0)) * seconds), 16, 512))
    dt = seconds / max(epochs, 1)
    landing = dry / max(epochs, 1)                  # kg per epoch from the air
    survived = u.copy()
    lost = rain_borne = picked = settled = 0.0
    for _ in range(epochs):
        u = u + landing
        taken = u * (dt * pick) / (1.0 + dt * pick)           # implicit in the local pick-up
        survived = (survived + landing) / (1.0 + dt * pick)    # the same steps, never-picked grime
        conc = solve(taken / dt + rain)                        # kg dirt per kg of water leaving a cell
        landed = dt * conc * stay
        gone = dt * conc * water.runoff
        u = u - taken + landed
        picked += float(taken.sum())
        settled += float(landed.sum())
        lost += float(gone.sum())
        rain_borne += float(dt * rain.sum())
    return {"deposit": np.maximum(u, 0.0), "reference": reference, "survived": survived, "lost": lost,
            "rain_borne": rain_borne, "dry_deposited": float(dry.sum()), "picked_up": picked,
            "settled": settled, "epochs": epochs}
