"""What the two dirt effects share: Dorsey-style exchange between surface cells and particles.

A dirt kind has a deposit U_k per surface cell and a load u_i per particle (kg, float64).  A
particle in contact with cell k exchanges du/dt = k_up U_k - k_down' u_i, with the deposit rate
slowed by speed, k_down' = k_down v_s / (v_s + |v|), integrated exactly over dt in three passes
so that many particles drawing on one cell never take more than it holds: pass 1 (`request`,
hook ``contact``) asks, pass 2 (`apply`, hook ``exchange``) scales positive requests by
min(1, U'_k / demand_k), pass 3 (`settle`) writes the cells.  A particle that ends deposits its
load at its contact cell, or the load is booked as lost.  Ledger per kind:
deposit + loads + lost = initial + rain-borne.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from stainbake.kernels import sph
from stainbake.kernels.field import WallField, sample_wall

BOOK_RAIN = wp.constant(0)     # slots of Dirt.book (kg, float64)
BOOK_LOST = wp.constant(1)


@wp.struct
class Dirt:
    """Device state of one dirt kind."""

    carried: wp.array(dtype=wp.float64)     # per particle u_i, kg
    request: wp.array(dtype=wp.float64)     # per particle transfer this step (cell -> particle), kg
    deposit: wp.array(dtype=wp.float64)     # per cell U_k, kg
    demand: wp.array(dtype=wp.float64)      # per cell, sum of positive requests, kg
    book: wp.array(dtype=wp.float64)        # [rain-borne, lost], kg
    k_up: float                             # pick-up / dissolution rate, 1/s
    k_down: float                           # deposit rate at rest, 1/s
    settle_speed: float                     # m/s
    rain_concentration: float               # kg dirt per kg water at emission


#: device bytes: per particle carried + request f64; per cell deposit + demand f64
PARTICLE_BYTES = 16
CELL_BYTES = 16


@wp.func
def exchange_amount(cell_amount: wp.float64, carried: wp.float64, k_up: wp.float64,
                    k_down: wp.float64, dt: wp.float64) -> wp.float64:
    """Exact transfer cell -> particle over dt of du/dt = k_up U - k_down u, dU/dt = -du/dt.

    Returns (k_up U - k_down u) / (k_up + k_down) * (1 - exp(-(k_up + k_down) dt)) (kg); it never
    overshoots the equilibrium, so neither side goes negative.
    """
    k = k_up + k_down
    if k <= wp.float64(0.0):
        return wp.float64(0.0)
    return (k_up * cell_amount - k_down * carried) / k * (wp.float64(1.0) - wp.exp(-k * dt))


@wp.func
def drawable(deposit: wp.float64) -> wp.float64:
    """What a cell may give away in one step (kg): its deposit less 1e-12 of it.  The margin absorbs
    the rounding of the atomic subtractions of many drawing particles (k of them err by <= k ulps),
    so a drained cell ends at >= 0, never at -1e-17; the residue stays in the cell (ledger exact)."""
    return deposit - deposit * wp.float64(1.0e-12)


@wp.func
def start_clean(s: Dirt, i: int):
    """A new particle carries none of this kind."""
    s.carried[i] = wp.float64(0.0)


@wp.func
def start_dissolved(s: Dirt, i: int, water: wp.float64):
    """A new particle carries rain_concentration x its water, booked as rain-borne."""
    load = wp.float64(float(water) * s.rain_concentration)
    s.carried[i] = load
    wp.atomic_add(s.book, BOOK_RAIN, load)


@wp.func
def request(s: Dirt, i: int, c: int, speed: float, dt: float):
    """Pass 1 for particle i in contact with cell c: the exact transfer with the deposit rate
    slowed by speed, never more than the particle carries back; positive (cell -> particle)
    requests are summed into the cell's demand."""
    k_settle = s.k_down * s.settle_speed / (s.settle_speed + speed)
    amount = exchange_amount(s.deposit[c], s.carried[i], wp.float64(s.k_up), wp.float64(k_settle),
                             wp.float64(dt))
    amount = wp.max(amount, -s.carried[i])
    s.request[i] = amount
    if amount > wp.float64(0.0):
        wp.atomic_add(s.demand, c, amount)


@wp.func
def apply(s: Dirt, i: int, c: int):
    """Pass 2: scale a positive request by min(1, U'_c / demand_c), U' = drawable(U), and update
    the particle's load (cells are only read here)."""
    amount = s.request[i]
    if amount > wp.float64(0.0):
        demand = s.demand[c]
        limit = drawable(s.deposit[c])
        if demand > limit:
            amount = amount * (limit / demand)
    s.request[i] = amount
    s.carried[i] = s.carried[i] + amount


@wp.func
def settle(s: Dirt, i: int, c: int):
    """Pass 3: the cell gives (or takes) what the particle took (or left); demand reset."""
    if c >= 0:
        wp.atomic_add(s.deposit, c, -s.request[i])
        s.demand[c] = wp.float64(0.0)


@wp.func
def die(s: Dirt, i: int, c: int):
    """The particle's load stays at its contact cell, or is booked as lost."""
    if c >= 0:
        wp.atomic_add(s.deposit, c, s.carried[i])
    else:
        wp.atomic_add(s.book, BOOK_LOST, s.carried[i])
    s.carried[i] = wp.float64(0.0)


@wp.kernel(enable_backward=False)
def surface_exposure(field: WallField, s: sph.Surface, rain_dir: wp.vec3, reach: float,
                     lower: wp.vec3, upper: wp.vec3, shell: wp.array(dtype=float),
                     up: wp.array(dtype=float), sheltered: wp.array(dtype=float)):
    """Per surface cell: shell weight max(0, 1 - |d|/voxel), upward component of the normal and
    whether a ray from the surface point against the rain direction hits the object (sheltered)."""
    c = wp.tid()
    k = c % s.nz
    j = (c // s.nz) % s.ny
    i = c // (s.nz * s.ny)
    voxel = 1.0 / s.inv_voxel
    centre = s.origin + voxel * wp.vec3(float(i), float(j), float(k))
    w = sample_wall(field, centre)
    d = w[0]
    n = wp.vec3(w[1], w[2], w[3])
    shell[c] = wp.max(0.0, 1.0 - wp.abs(d) / voxel)
    up[c] = wp.max(n[2], 0.0)
    sheltered[c] = 0.0
    if shell[c] <= 0.0 or wp.length(n) < 0.5:
        return
    p = centre - d * n + 2.0 * voxel * n
    t = float(0.0)
    while t < reach:
        q = p - t * rain_dir
        if (q[0] < lower[0] or q[1] < lower[1] or q[2] < lower[2]
                or q[0] > upper[0] or q[1] > upper[1] or q[2] > upper[2]):
            return                                   # left the wall grid: open sky
        wq = sample_wall(field, q)
        if wq[0] < 0.25 * voxel:
            sheltered[c] = 1.0
            return
        t += wp.max(wq[0], 0.5 * voxel)


def exposure(sim) -> dict[str, np.ndarray]:
    """Per surface cell (flat, float64): ``shell`` weight, ``up`` (upward normal component) and
    ``sheltered`` (1 where a ray against the rain hits the object); computed once per run."""
    if "exposure" not in sim.cache:
        model = sim.model
        shell, up, sheltered = (sim.zeros(name, model.ncell, float)
                                for name in ("exposure_shell", "exposure_up", "exposure_sheltered"))
        rain_dir = sim.rain_velocity / np.linalg.norm(sim.rain_velocity)
        reach = float(np.linalg.norm(model.wall.spec.upper - model.wall.spec.lower))
        sim.launch(surface_exposure, model.ncell,
                   [model.field, model.surf, wp.vec3(*rain_dir), reach,
                    wp.vec3(*model.wall.spec.lower), wp.vec3(*model.wall.spec.upper),
                    shell, up, sheltered])
        sim.cache["exposure"] = {"shell": shell.numpy().astype(np.float64),
                                 "up": up.numpy().astype(np.float64),
                                 "sheltered": sheltered.numpy().astype(np.float64)}
    return sim.cache["exposure"]


def allocate(sim, kind: str, initial: np.ndarray, k_up: float, k_down: float, settle_speed: float,
             rain_concentration: float = 0.0) -> Dirt:
    """A :class:`Dirt` state with ``initial`` kg per surface cell (flat, float64); arrays are
    named ``<kind>_carried`` etc. in ``sim.arrays``."""
    initial = np.asarray(initial, dtype=np.float64)
    s = Dirt()
    s.carried = sim.zeros(f"{kind}_carried", sim.n, wp.float64)
    s.request = sim.zeros(f"{kind}_request", sim.n, wp.float64)
    s.deposit = sim.alloc(f"{kind}_deposit", initial, dtype=wp.float64)
    s.demand = sim.zeros(f"{kind}_demand", sim.model.ncell, wp.float64)
    s.book = sim.zeros(f"{kind}_book", 2, wp.float64)
    s.k_up, s.k_down, s.settle_speed = k_up, k_down, settle_speed
    s.rain_concentration = rain_concentration
    sim.initial[kind] = float(initial.sum())
    sim.initial_fields[kind] = initial
    sim.deposits[kind] = s
    return s


def ledger(s: Dirt, sim, kind: str, live: np.ndarray) -> dict:
    """Ledger terms of one dirt kind (kg)."""
    book = s.book.numpy()
    return {"initial": sim.initial[kind], "rain_borne": float(book[BOOK_RAIN]),
            "surface": float(s.deposit.numpy().sum()),
            "particles": float(s.carried.numpy()[live].sum()), "lost": float(book[BOOK_LOST])}


def fields(s: Dirt, sim, kind: str) -> dict[str, np.ndarray]:
    """``<kind>`` (the deposit at the end) and ``<kind>_initial``, kg per cell, grid-shaped f32."""
    shape = tuple(sim.model.surface.shape)
    return {kind: s.deposit.numpy().reshape(shape).astype(np.float32),
            f"{kind}_initial": sim.initial_fields[kind].reshape(shape).astype(np.float32)}


def initial_reference(initial: np.ndarray | None, surface: np.ndarray) -> float | None:
    """The 95th percentile of a positive initial deposit on the surface, or None."""
    if initial is None or not (initial > 0).any():
        return None
    return float(np.percentile(initial[surface & (initial > 0)], 95))
