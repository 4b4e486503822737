"""SPH rain kernels: Müller 2003 kernels, Harada-style wall tables, the particle life cycle.

Pure Warp code for the SPH core.  :func:`make_kernels` builds the per-substep kernels for one
set of effects: each effect contributes ``wp.func`` hooks (see
:data:`stainbake.effects.base.HOOKS`) that are called at fixed points of these kernels through
``wp.static``, so an effect that is not enabled leaves nothing in the generated module.  The
effects' device state travels in one combined struct ``fx`` (a field per effect).  Units: SI
(m, s, kg); amounts of water are float64 kg so the ledgers close to round-off.

Particle status (``alive``): 0 free slot, 1 live, 2 non-finite (respawned, all it carried lost).
Every per-step kernel reads dt from the device :class:`~stainbake.kernels.clock.Clock` and does
nothing while it idles (dt = 0), so the substep loop needs no host values.
"""

import functools

import warp as wp

from stainbake.kernels.cells import Cells, grid_point, row_span
from stainbake.kernels.clock import COUNT_EMIT, COUNT_FIRST, COUNT_STEPS, TIME_NOW, Clock
from stainbake.kernels.field import WallField, sample_wall
from stainbake.kernels.order import parked_position as parked_position_at
from stainbake.kernels.order import pop_free_slot, push_free_slot

RHO_WATER = wp.constant(1000.0)   # kg/m^3: particle mass m = RHO_WATER l0^3 (tables.RHO_WATER)


# --- structs ----------------------------------------------------------------------------------

@wp.struct
class Fluid:
    """Constants of the SPH fluid."""

    mass: float              # particle mass m, kg
    h: float                 # kernel support, m
    poly6_coef: float        # 315 / (64 pi h^9), 1/m^9
    spiky_coef: float        # 45 / (pi h^6), 1/m^6 (also the viscosity Laplacian's)
    rho0: float              # calibrated rest density, kg/m^3
    tait_b: float            # Tait stiffness B = rho0 c^2 / 7, Pa
    mu: float                # dynamic viscosity, Pa s
    alpha_c_h: float         # Monaghan artificial viscosity alpha * c * h, m^2/s
    gravity: wp.vec3         # m/s^2
    d_min: float             # projection distance from the wall, m
    contact: float           # contact distance r_c, m
    restitution: float       # normal restitution on projection
    speed_cap: float         # m/s
    lower: wp.vec3           # domain box (the wall grid), m
    upper: wp.vec3
    park: wp.vec3            # where free slots are parked, far from the domain, m
    max_lifetime: float      # s


@wp.struct
class Tables:
    """Wall weight tables sampled on d in [0, h] (see stainbake.sim.tables)."""

    density: wp.array(dtype=float)      # kg/m^3
    pressure: wp.array(dtype=float)     # 1/m
    viscosity: wp.array(dtype=float)    # 1/m^2
    adhesion: wp.array(dtype=float)     # dimensionless
    inv_step: float                     # 1/m


@wp.struct
class Surface:
    """Surface cells (flattened (nx, ny, nz) C order) and the water statistics every run keeps
    on them (zeroed when the averaging window starts; the exposure stage reads them).

    The statistics are two-sided: slot ``c`` holds the water on the side of cell c whose normal
    agrees with the cell's reference normal (the wall normal at its centre), slot ``c + ncell``
    the water on the opposite face (the underside of a sill thinner than a cell); see
    :func:`stat_slot`.  Effects' hooks see the plain cell c."""

    origin: wp.vec3
    inv_voxel: float
    nx: int
    ny: int
    nz: int
    ncell: int                          # nx * ny * nz
    reference: wp.array(dtype=wp.vec3)  # (ncell,) wall normal at each cell centre (0: none)
    wetness: wp.array(dtype=float)      # water mass x contact time, kg s
    flow: wp.array(dtype=float)         # water mass x distance moved in contact, kg m
    flow_vec: wp.array(dtype=wp.vec3)   # water mass x displacement in contact, kg m (vector)
    wet_time: wp.array(dtype=float)     # time some water touched the cell, s
    wet_step: wp.array(dtype=int)       # last substep that counted wet_time (marker)
    arrival: wp.array(dtype=float)      # water arriving from the air (rain, splashes), kg
    drip: wp.array(dtype=float)         # water that left contact here and fell (drips), kg
    water_loss: wp.array(dtype=float)   # water lost in contact here (evaporation, drying), kg
    links: wp.array(dtype=wp.vec3i)     # drip events (from cell, to cell, slot of link_mass)
    link_mass: wp.array(dtype=float)    # water of each drip event, kg
    link_count: wp.array(dtype=int)     # [events written, events dropped (buffer full)]


@wp.struct
class Rain:
    """Emitter: the faces where rain enters the domain, each ``origin + [0,1] u + [0,1] v`` with
    the velocity of the rain that enters through it (per wind direction: the top rectangle over
    the footprint and the upwind side faces), picked with the cumulative flux fractions
    ``face_cdf``; counter-based positions."""

    face_origin: wp.array(dtype=wp.vec3)     # (faces,) a corner of each face, m
    face_u: wp.array(dtype=wp.vec3)          # (faces,) first edge, m
    face_v: wp.array(dtype=wp.vec3)          # (faces,) second edge, m
    face_velocity: wp.array(dtype=wp.vec3)   # (faces,) emission velocity, m/s
    face_cdf: wp.array(dtype=float)          # (faces,) cumulative flux fraction, last = 1
    face_count: int
    seed: int
    drop_particles: int
    offsets: wp.array(dtype=wp.vec3)    # cluster offsets of a drop's particles, m
    drops_per_second: wp.float64        # 1/s
    water: float                        # water per particle at emission, kg


# Slots of the float64 water ``book`` array (the host sums the rest from the arrays); effects
# keep ledgers of their own.
BOOK_WATER_RAIN = wp.constant(0)
BOOK_WATER_SURFACE = wp.constant(1)
BOOK_WATER_LOST = wp.constant(2)
#: Water in contact x time (kg s, the spin-up's measure): CONTACT_STRIPES slots from this one,
#: particle i adding to slot BOOK_WATER_CONTACT + i % CONTACT_STRIPES, so that the ~10^5 particles
#: in contact at 1 M do not all add to one address each substep; its value is their sum.
BOOK_WATER_CONTACT = wp.constant(3)
CONTACT_STRIPES = wp.constant(128)
BOOK_SIZE = BOOK_WATER_CONTACT + CONTACT_STRIPES

# Integer counters (diagnostics)
COUNT_NAN = wp.constant(0)
COUNT_SPEED_CAPPED = wp.constant(1)
COUNT_CLAMPED = wp.constant(2)
COUNT_NOT_EMITTED = wp.constant(3)
COUNT_EMITTED = wp.constant(4)
COUNT_DIED = wp.constant(5)
COUNT_BLOCKED = wp.constant(6)
COUNT_SIZE = 7

# Float stats of one step: max speed, max acceleration
STAT_SPEED = wp.constant(0)
STAT_ACCEL = wp.constant(1)
STAT_SIZE = 2


# --- kernel functions -------------------------------------------------------------------------

@wp.func
def poly6(r2: float, h: float, coef: float) -> float:
    """W_poly6 as a function of r^2 (1/m^3); coef = 315 / (64 pi h^9)."""
    q = h * h - r2
    if q <= 0.0:
        return 0.0
    return coef * q * q * q


@wp.func
def spiky_grad(r_vec: wp.vec3, r: float, h: float, coef: float) -> wp.vec3:
    """grad W_spiky = -45/(pi h^6) (h - r)^2 r_vec / r (1/m^4); zero for r < 1e-6 h or r >= h;
    coef = 45 / (pi h^6)."""
    if r >= h or r < 1.0e-6 * h:
        return wp.vec3(0.0, 0.0, 0.0)
    q = h - r
    return (-coef * q * q / r) * r_vec


@wp.func
def visc_lap(r: float, h: float, coef: float) -> float:
    """Laplacian of the viscosity kernel, 45/(pi h^6) (h - r) (1/m^5); coef = 45 / (pi h^6)."""
    if r >= h:
        return 0.0
    return coef * (h - r)


#: Neighbours a particle's list holds (``density`` writes it, ``forces`` reads it: the cells
#: are walked once a substep, not twice).  A bulk particle has ~30 (h = 2 l0); one with more
#: than this walks the cells again in ``forces`` (same neighbours, same order).  The list is
#: (NEIGHBOUR_SLOTS, n) by sorted position, so the threads of a warp read and write it
#: together in whole cache lines.
NEIGHBOUR_SLOTS = wp.constant(48)

#: Rows of cells a neighbour walk visits (:mod:`stainbake.kernels.cells`), and the neighbours
#: one row's list holds on the row-lane path (:class:`RowSums`; a row with more walks itself).
ROWS = wp.constant(9)
ROW_SLOTS = wp.constant(16)


@wp.struct
class RowSums:
    """The row-lane path for small particle counts: 9 threads a particle, one per row of cells,
    do the neighbour walks (`density_rows`, `forces_rows`), and `density` and `forces` add the
    rows' sums in row order instead of walking.  At 8k particles one thread a particle leaves
    most of a GPU idle behind its ~200 candidates walked one after another.  All (9, n) by
    sorted position; ``on`` 0: unused (1 x 1 placeholders)."""

    on: int
    density: wp.array2d(dtype=float)      # sum of W_poly6 over the row's neighbours (self too), 1/m^3
    count: wp.array2d(dtype=int)          # the row's neighbours j != i
    lists: wp.array2d(dtype=int)          # (9 ROW_SLOTS, n): row r's in rows r ROW_SLOTS...
    f_p: wp.array2d(dtype=wp.vec3)        # add_pair's sums over the row (pressure,
    f_v: wp.array2d(dtype=wp.vec3)        # viscosity,
    f_av: wp.array2d(dtype=wp.vec3)       # artificial viscosity)
    found: wp.array2d(dtype=int)          # neighbours within h found by forces_rows


@wp.func
def add_pair(fluid: Fluid, xi: wp.vec3, vi: wp.vec3, pi_over_rho2: float, rho_i: float, h2: float,
             pj: wp.vec4, vj: wp.vec4, f_p: wp.vec3, f_v: wp.vec3, f_av: wp.vec3, found: int):
    """``forces``' sums for particle i with neighbour j added when j is within h: (pressure,
    viscosity, artificial viscosity) terms before the common factors, and the count of
    neighbours found.  pj = (x_j, p_j / rho_j^2), vj = (v_j, rho_j)."""
    r_vec = xi - wp.vec3(pj[0], pj[1], pj[2])
    r2 = wp.length_sq(r_vec)
    if r2 >= h2:
        return f_p, f_v, f_av, found
    r = wp.sqrt(r2)
    rj = vj[3]
    grad = spiky_grad(r_vec, r, fluid.h, fluid.spiky_coef)
    v_ij = vi - wp.vec3(vj[0], vj[1], vj[2])
    av = wp.vec3(0.0, 0.0, 0.0)
    approach = wp.dot(v_ij, r_vec)
    if approach < 0.0:
        # Monaghan: Pi_ij = -alpha c h (v_ij . r_ij) / ((r^2 + 0.01 h^2) rho_ij);
        # f_av -= Pi_ij grad (m and rho_i applied by the caller)
        av = (fluid.alpha_c_h * approach / ((r2 + 0.01 * h2) * 0.5 * (rho_i + rj))) * grad
    return (f_p + -(pi_over_rho2 + pj[3]) * grad, f_v + -(visc_lap(r, fluid.h, fluid.spiky_coef) / rj) * v_ij,
            f_av + av, found + 1)


@wp.func
def table_lookup(table: wp.array(dtype=float), inv_step: float, d: float) -> float:
    """Linear interpolation of a wall table at d (m), d clamped to [0, h]: never extrapolates."""
    last = table.shape[0] - 1
    f = wp.clamp(d * inv_step, 0.0, float(last))
    i = wp.min(int(f), last - 1)
    t = f - float(i)
    return table[i] * (1.0 - t) + table[i + 1] * t


#: Slots per block of a split launch (:func:`slot_of_thread`): 8 KiB of float32 per array, so
#: two parts never write the same cache line and each walks long runs of neighbouring slots
#: (measured on 2 cores at 64k: 0.63x of one thread with blocks of 256, 0.59x with 2048).
SPLIT_BLOCK = wp.constant(2048)


@wp.func
def slot_of_thread(tid: int, part: int, parts: int) -> int:
    """The slot thread ``tid`` of launch ``part`` of ``parts`` takes: the slots in blocks of
    SPLIT_BLOCK, dealt to the parts in turn (block b to part b % parts), so each part gets about
    as many live particles wherever they sit among the slots; parts = 1: slot = tid."""
    block = tid // SPLIT_BLOCK
    return (block * parts + part) * SPLIT_BLOCK + tid - block * SPLIT_BLOCK


@wp.func
def tait_pressure(rho: float, rho0: float, b: float) -> float:
    """p = B ((rho/rho0)^7 - 1), clamped >= 0 (Pa)."""
    return wp.max(b * (wp.pow(rho / rho0, 7.0) - 1.0), 0.0)


@wp.func
def surface_cell(s: Surface, p: wp.vec3) -> int:
    """Flat index of the surface cell containing p (voxel-centre convention); -1 outside."""
    q = (p - s.origin) * s.inv_voxel
    i = int(wp.floor(q[0] + 0.5))
    j = int(wp.floor(q[1] + 0.5))
    k = int(wp.floor(q[2] + 0.5))
    if i < 0 or j < 0 or k < 0 or i >= s.nx or j >= s.ny or k >= s.nz:
        return -1
    return (i * s.ny + j) * s.nz + k


@wp.func
def stat_slot(s: Surface, c: int, n: wp.vec3) -> int:
    """The statistics slot of a contact in cell c (-1: none) whose wall normal is n: c on the
    reference side, c + ncell on the opposite one."""
    if c < 0:
        return -1
    if wp.dot(n, s.reference[c]) < 0.0:
        return c + s.ncell
    return c


@wp.func
def slot_cell(s: Surface, slot: int) -> int:
    """The cell of a statistics slot (-1 stays -1)."""
    if slot < 0:
        return -1
    return slot % s.ncell


#: A particle that leaves contact and touches again more than this many cells away dripped.
DRIP_CELLS = wp.constant(2)


@wp.func
def cell_distance(s: Surface, slot_a: int, slot_b: int) -> int:
    """Chebyshev distance between the cells of two statistics slots (cells)."""
    a = slot_cell(s, slot_a)
    b = slot_cell(s, slot_b)
    ak = a % s.nz
    aj = (a // s.nz) % s.ny
    ai = a // (s.nz * s.ny)
    bk = b % s.nz
    bj = (b // s.nz) % s.ny
    bi = b // (s.nz * s.ny)
    return wp.max(wp.abs(ai - bi), wp.max(wp.abs(aj - bj), wp.abs(ak - bk)))


@wp.func
def record_contact(s: Surface, i: int, c: int, w: float, dx: wp.vec3, dt: float, step: int,
                   last_cell: wp.array(dtype=int)):
    """Statistics of particle i (water w kg, moved dx m this substep) now at statistics slot c
    (-1: airborne; :func:`stat_slot`).  last_cell[i]: its slot last substep, or -(k + 2)
    airborne since leaving slot k, or -1 never in contact.  A landing more than DRIP_CELLS from where it left is a
    drip from there (recorded as an event); a shorter flight is a bounce (nothing recorded)."""
    prev = last_cell[i]
    if c >= 0:
        wp.atomic_add(s.flow_vec, c, w * dx)
        if wp.atomic_max(s.wet_step, c, step) < step:
            wp.atomic_add(s.wet_time, c, dt)
        if prev == -1:
            wp.atomic_add(s.arrival, c, w)
        elif prev <= -2:
            origin = -(prev + 2)
            if cell_distance(s, origin, c) > DRIP_CELLS:
                wp.atomic_add(s.drip, origin, w)
                slot = wp.atomic_add(s.link_count, 0, 1)
                if slot < s.link_mass.shape[0]:
                    s.links[slot] = wp.vec3i(origin, c, slot)
                    s.link_mass[slot] = w
                else:
                    wp.atomic_add(s.link_count, 1, 1)
        last_cell[i] = c
    elif prev >= 0:
        last_cell[i] = -(prev + 2)


@wp.func
def parked_position(fluid: Fluid, i: int) -> wp.vec3:
    """A free slot's position: its own hash cell far outside the domain."""
    return parked_position_at(fluid.park, 2.0 * fluid.h, i)


@wp.func
def in_domain(fluid: Fluid, x: wp.vec3) -> bool:
    return (x[0] >= fluid.lower[0] and x[1] >= fluid.lower[1] and x[2] >= fluid.lower[2]
            and x[0] <= fluid.upper[0] and x[1] <= fluid.upper[1] and x[2] <= fluid.upper[2])


# --- kernels that do not depend on the effect set ---------------------------------------------

@wp.kernel(enable_backward=False)
def pack_positions(cells: Cells, x: wp.array(dtype=wp.vec3), pos4: wp.array(dtype=wp.vec4)):
    """pos4[k] = (x of the slot at sorted position k, 0): the positions in cell order, one
    16-byte load each for the neighbour walks (`density` fills in the w component)."""
    k = wp.tid()
    xi = x[cells.order[k]]
    pos4[k] = wp.vec4(xi[0], xi[1], xi[2], 0.0)


@wp.kernel(enable_backward=False)
def park_all(fluid: Fluid, x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3),
             alive: wp.array(dtype=int)):
    """Initial state: every slot free and parked."""
    i = wp.tid()
    x[i] = parked_position(fluid, i)
    v[i] = wp.vec3(0.0, 0.0, 0.0)
    alive[i] = 0


@wp.kernel(enable_backward=False)
def count_neighbours(cells: Cells, pos4: wp.array(dtype=wp.vec4), alive: wp.array(dtype=int),
                     h: float, out: wp.array(dtype=int)):
    """Neighbours within h (self excluded) of each live particle, by slot; -1 for free slots
    (cells and pos4 as `density` sees them)."""
    k = wp.tid()
    i = cells.order[k]
    if alive[i] != 1:
        out[i] = -1
        return
    p = pos4[k]
    xi = wp.vec3(p[0], p[1], p[2])
    q = grid_point(cells, xi)
    count = int(0)
    for seg in range(cells.segments):
        span = row_span(cells, q, seg // 2, seg % 2)
        for kj in range(span[0], span[1]):
            pj = pos4[kj]
            if kj != k and wp.length_sq(wp.vec3(pj[0], pj[1], pj[2]) - xi) < h * h:
                count += 1
    out[i] = count


@wp.func
def density_run(pos4: wp.array(dtype=wp.vec4), xi: wp.vec3, h: float, coef: float, first: int, last: int,
                k: int, lists: wp.array2d(dtype=int), offset: int, capacity: int, r_sum: float, listed: int):
    """`density`'s walk over one run of sorted positions [first, last): r_sum += W_poly6 of each
    candidate within h (self included; coef as poly6's), and each neighbour j != k listed in
    lists[offset + m, k] while m < capacity (the count goes on).  Returns (r_sum, listed)."""
    total = float(r_sum)
    count = int(listed)
    for kj in range(first, last):
        pj = pos4[kj]
        r2 = wp.length_sq(wp.vec3(pj[0], pj[1], pj[2]) - xi)
        if r2 < h * h:
            total += poly6(r2, h, coef)
            if kj != k:
                if count < capacity:
                    lists[offset + count, k] = kj
                count += 1
    return total, count


@wp.func
def pairs_in_run(fluid: Fluid, xi: wp.vec3, vi: wp.vec3, pi_over_rho2: float, rho_i: float, first: int,
                 last: int, k: int, pos4: wp.array(dtype=wp.vec4), vel4: wp.array(dtype=wp.vec4),
                 f_p: wp.vec3, f_v: wp.vec3, f_av: wp.vec3, found: int):
    """:func:`add_pair` over the sorted positions [first, last) but k's own (a walked run)."""
    a = wp.vec3(f_p)
    b = wp.vec3(f_v)
    c = wp.vec3(f_av)
    count = int(found)
    for j in range(first, last):
        if j != k:
            a, b, c, count = add_pair(fluid, xi, vi, pi_over_rho2, rho_i, fluid.h * fluid.h, pos4[j], vel4[j],
                                      a, b, c, count)
    return a, b, c, count


@wp.func
def pairs_in_list(fluid: Fluid, xi: wp.vec3, vi: wp.vec3, pi_over_rho2: float, rho_i: float,
                  lists: wp.array2d(dtype=int), offset: int, listed: int, k: int,
                  pos4: wp.array(dtype=wp.vec4), vel4: wp.array(dtype=wp.vec4),
                  f_p: wp.vec3, f_v: wp.vec3, f_av: wp.vec3, found: int):
    """:func:`add_pair` over the ``listed`` neighbours in lists[offset + m, k]."""
    a = wp.vec3(f_p)
    b = wp.vec3(f_v)
    c = wp.vec3(f_av)
    count = int(found)
    for m in range(listed):
        j = lists[offset + m, k]
        a, b, c, count = add_pair(fluid, xi, vi, pi_over_rho2, rho_i, fluid.h * fluid.h, pos4[j], vel4[j],
                                  a, b, c, count)
    return a, b, c, count


@wp.kernel(enable_backward=False)
def density_rows(cells: Cells, fluid: Fluid, x: wp.array(dtype=wp.vec3), alive: wp.array(dtype=int),
                 pos4: wp.array(dtype=wp.vec4), rows: RowSums):
    """Row ``row`` of particle k's walk (launched (ROWS, n)): its W_poly6 sum (self included)
    and its neighbours' sorted positions, as `density` walks them."""
    row, k = wp.tid()
    i = cells.order[k]
    if alive[i] != 1:
        return
    xi = x[i]
    h = fluid.h
    q = grid_point(cells, xi)
    r_sum = float(0.0)
    listed = int(0)
    for zpart in range(2):
        span = row_span(cells, q, row, zpart)
        r_sum, listed = density_run(pos4, xi, h, fluid.poly6_coef, span[0], span[1], k, rows.lists,
                                    row * ROW_SLOTS, ROW_SLOTS, r_sum, listed)
    rows.density[row, k] = r_sum
    rows.count[row, k] = listed


@wp.kernel(enable_backward=False)
def forces_rows(cells: Cells, fluid: Fluid, x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3),
                alive: wp.array(dtype=int), rho: wp.array(dtype=float), pressure: wp.array(dtype=float),
                pos4: wp.array(dtype=wp.vec4), vel4: wp.array(dtype=wp.vec4), rows: RowSums):
    """`forces`' pair sums over row ``row`` of particle k's neighbours (launched (ROWS, n)):
    over the row's list, or the row walked again when it holds more than ROW_SLOTS."""
    row, k = wp.tid()
    i = cells.order[k]
    if alive[i] != 1:
        return
    xi = x[i]
    vi = v[i]
    rho_i = rho[i]
    pi_over_rho2 = pressure[i] / (rho_i * rho_i)
    f_p = wp.vec3(0.0, 0.0, 0.0)
    f_v = wp.vec3(0.0, 0.0, 0.0)
    f_av = wp.vec3(0.0, 0.0, 0.0)
    found = int(0)
    listed = rows.count[row, k]
    if listed <= ROW_SLOTS:
        f_p, f_v, f_av, found = pairs_in_list(fluid, xi, vi, pi_over_rho2, rho_i, rows.lists, row * ROW_SLOTS,
                                              listed, k, pos4, vel4, f_p, f_v, f_av, found)
    else:
        q = grid_point(cells, xi)
        for zpart in range(2):
            span = row_span(cells, q, row, zpart)
            f_p, f_v, f_av, found = pairs_in_run(fluid, xi, vi, pi_over_rho2, rho_i, span[0], span[1], k,
                                                 pos4, vel4, f_p, f_v, f_av, found)
    rows.f_p[row, k] = f_p
    rows.f_v[row, k] = f_v
    rows.f_av[row, k] = f_av
    rows.found[row, k] = found


# --- kernels composed with the effects' hooks -------------------------------------------------

def make_kernels(module: str, Fx, hooks: dict):
    """The per-substep kernels of one effect set, compiled into the Warp module ``module``.

    Fx: the combined effect struct type (one field per effect with device state);
    hooks: {hook name: tuple of wp.func} in registry order (names in
    :data:`stainbake.effects.base.HOOKS`; missing names: no hooks).  Returns {"emit",
    "density", "forces", "exchange" (None when no effect has an exchange hook), "finish"}.
    """
    EMIT = tuple(hooks.get("emit", ()))
    WALL_ACCEL = tuple(hooks.get("wall_accel", ()))
    ACCEL = tuple(hooks.get("accel", ()))
    CONTACT = tuple(hooks.get("contact", ()))
    EXCHANGE = tuple(hooks.get("exchange", ()))
    SETTLE = tuple(hooks.get("settle", ()))
    LOSE_WATER = tuple(hooks.get("lose_water", ()))
    DIES = tuple(hooks.get("dies", ()))
    DIE = tuple(hooks.get("die", ()))
    kernel = functools.partial(wp.kernel, enable_backward=False, module=module)

    @kernel
    def emit(fluid: Fluid, rain: Rain, clock: Clock,
             free_stack: wp.array(dtype=int), free_top: wp.array(dtype=int),
             x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), alive: wp.array(dtype=int),
             age: wp.array(dtype=float), water: wp.array(dtype=wp.float64),
             emission: wp.array(dtype=int), book: wp.array(dtype=wp.float64),
             counters: wp.array(dtype=int), last_cell: wp.array(dtype=int),
             falling: wp.array(dtype=int), fx: Fx):
        """The clock's emissions of this substep (launched on its capacity; threads past the
        count return): emission number first + tid takes a free slot; drop (number //
        drop_particles) enters the domain at time drop / R through one of the emitter's faces
        (chosen in proportion to the rain's flux through it), at a point drawn by a counter-based
        generator keyed by (seed, drop index); it is moved along its velocity to where it is at
        the clock's new time.  No free slot: counted as not emitted."""
        tid = wp.tid()
        if tid >= clock.count[COUNT_EMIT]:
            return
        i = pop_free_slot(free_stack, free_top)
        if i < 0:
            wp.atomic_add(counters, COUNT_NOT_EMITTED, 1)
            return
        n = clock.count[COUNT_FIRST] + tid
        drop = n // rain.drop_particles
        member = n - drop * rain.drop_particles
        state = wp.rand_init(rain.seed, drop)
        pick = wp.randf(state)
        a = wp.randf(state)
        b = wp.randf(state)
        face = int(0)
        for f in range(rain.face_count - 1):
            if pick > rain.face_cdf[f]:
                face = f + 1
        start = rain.face_origin[face] + a * rain.face_u[face] + b * rain.face_v[face]
        t_drop = wp.float64(drop) / rain.drops_per_second
        flight = float(wp.max(clock.time[TIME_NOW] - t_drop, wp.float64(0.0)))
        velocity = rain.face_velocity[face]
        x[i] = start + rain.offsets[member] + flight * velocity
        v[i] = velocity
        alive[i] = 1
        emission[i] = n
        last_cell[i] = -1
        falling[i] = 1
        age[i] = flight
        w = wp.float64(rain.water)
        water[i] = w
        wp.atomic_add(book, BOOK_WATER_RAIN, w)
        wp.atomic_add(counters, COUNT_EMITTED, 1)
        for k in range(wp.static(len(EMIT))):
            wp.static(EMIT[k])(i, w, fx)

    @kernel
    def density(cells: Cells, fluid: Fluid, part: int, parts: int, tables: Tables, field: WallField,
                x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), alive: wp.array(dtype=int),
                rho: wp.array(dtype=float), pressure: wp.array(dtype=float),
                wall: wp.array(dtype=wp.vec4), counters: wp.array(dtype=int),
                pos4: wp.array(dtype=wp.vec4), vel4: wp.array(dtype=wp.vec4),
                neighbours: wp.array2d(dtype=int), neighbour_count: wp.array(dtype=int), rows: RowSums):
        """rho_i = sum_j m W_poly6 (self included) + Z_rho(d_i); Tait pressure clamped >= 0.
        With ``rows.on`` the walk was done by `density_rows`: its rows' sums are added in
        row order instead (the same neighbours; the count is theirs).
        Thread k takes the particle at sorted position k (slot ``cells.order[k]``) and walks
        the cells around it (:func:`~stainbake.kernels.cells.row_span`); lists the neighbours
        j != i within h by sorted position in walk order, (NEIGHBOUR_SLOTS, n) column k, and
        their number (which may exceed the slots: ``forces`` then walks the cells itself).
        Neighbour positions come from pos4 = (x, .) in sorted order (`pack_positions`); packs
        what `forces` reads of each neighbour into two 16-byte loads: pos4 = (x, p / rho^2),
        vel4 = (v, rho).  (A neighbour may read pos4[k] while it is rewritten: its x part does
        not change.)  Launch ``part`` of ``parts`` (:func:`slot_of_thread`; the CPU runs the
        parts at once, :mod:`stainbake.sim.threads`)."""
        k = slot_of_thread(wp.tid(), part, parts)
        if k >= x.shape[0]:
            return
        i = cells.order[k]
        if alive[i] != 1:
            vel4[k] = wp.vec4(0.0, 0.0, 0.0, 0.0)
            return
        xi = x[i]
        h = fluid.h
        r_sum = float(0.0)
        listed = int(0)
        if rows.on != 0:
            for r in range(ROWS):
                r_sum += rows.density[r, k]
                listed += rows.count[r, k]
        else:
            q = grid_point(cells, xi)
            for seg in range(cells.segments):          # a run-time bound: the body is not unrolled
                span = row_span(cells, q, seg // 2, seg % 2)
                r_sum, listed = density_run(pos4, xi, h, fluid.poly6_coef, span[0], span[1], k, neighbours,
                                            0, NEIGHBOUR_SLOTS, r_sum, listed)
        neighbour_count[k] = listed
        value = fluid.mass * r_sum
        ws = sample_wall(field, xi)
        d = ws[0]
        if d < h and wp.length_sq(wp.vec3(ws[1], ws[2], ws[3])) > 0.0:
            if d < 0.0:
                wp.atomic_add(counters, COUNT_CLAMPED, 1)
            value += table_lookup(tables.density, tables.inv_step, d)
        rho[i] = value
        p = tait_pressure(value, fluid.rho0, fluid.tait_b)
        pressure[i] = p
        wall[i] = ws
        pos4[k] = wp.vec4(xi[0], xi[1], xi[2], p / (value * value))
        vi = v[i]
        vel4[k] = wp.vec4(vi[0], vi[1], vi[2], value)

    @kernel
    def forces(cells: Cells, fluid: Fluid, part: int, parts: int, tables: Tables, field: WallField,
               surf: Surface,
               clock: Clock, x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3),
               alive: wp.array(dtype=int), rho: wp.array(dtype=float),
               pressure: wp.array(dtype=float), wall: wp.array(dtype=wp.vec4),
               pos4: wp.array(dtype=wp.vec4), vel4: wp.array(dtype=wp.vec4),
               x_out: wp.array(dtype=wp.vec3), v_out: wp.array(dtype=wp.vec3),
               cell: wp.array(dtype=int), stats: wp.array(dtype=float),
               penetration: wp.array(dtype=float), counters: wp.array(dtype=int),
               falling: wp.array(dtype=int), neighbours: wp.array2d(dtype=int),
               neighbour_count: wp.array(dtype=int), rows: RowSums, fx: Fx):
        """Pressure, viscosity, wall and effect forces over the neighbours ``density`` listed
        (the cells again for a particle with more than the list holds; with ``rows.on`` the
        rows' pair sums of `forces_rows`, added in row order); symplectic Euler; speed cap;
        projection out of the wall; the contact cell (-1 when d >= r_c) at the new position,
        and the effects' contact hooks there.  The new state goes to x_out, v_out (live
        particles only; `finish` copies it back); the largest speed and acceleration to stats
        (read by the next substep's clock).  Thread k takes sorted position k, as `density`.
        A raindrop still falling (``falling[i]`` = 1: no neighbour and no wall within h since
        its emission) is at its terminal velocity, gravity balanced by air drag: it keeps its
        emission velocity; its first neighbour or wall ends that for good.  Launch ``part`` of
        ``parts``, as `density`."""
        dt = clock.dt[0]
        if dt <= 0.0:
            return
        k = slot_of_thread(wp.tid(), part, parts)
        if k >= x.shape[0]:
            return
        i = cells.order[k]
        if alive[i] != 1:
            cell[i] = -1
            return
        h = fluid.h
        xi = x[i]
        vi = v[i]
        pi = pressure[i]
        rho_i = rho[i]
        pi_over_rho2 = pi / (rho_i * rho_i)
        f_p = wp.vec3(0.0, 0.0, 0.0)
        f_v = wp.vec3(0.0, 0.0, 0.0)
        f_av = wp.vec3(0.0, 0.0, 0.0)
        found = int(0)
        listed = neighbour_count[k]
        # pos4[j] = (x_j, p_j / rho_j^2), vel4[j] = (v_j, rho_j) by sorted position: two 16-byte loads a neighbour
        if rows.on != 0:                          # `forces_rows` summed the pairs, a row each
            for r in range(ROWS):
                f_p += rows.f_p[r, k]
                f_v += rows.f_v[r, k]
                f_av += rows.f_av[r, k]
                found += rows.found[r, k]
        elif listed <= NEIGHBOUR_SLOTS:
            f_p, f_v, f_av, found = pairs_in_list(fluid, xi, vi, pi_over_rho2, rho_i, neighbours, 0, listed, k,
                                                  pos4, vel4, f_p, f_v, f_av, found)
        else:
            q = grid_point(cells, xi)
            for seg in range(cells.segments):
                span = row_span(cells, q, seg // 2, seg % 2)
                f_p, f_v, f_av, found = pairs_in_run(fluid, xi, vi, pi_over_rho2, rho_i, span[0], span[1], k,
                                                     pos4, vel4, f_p, f_v, f_av, found)
        # force densities: f_p = -rho_i sum_j m (p_i/rho_i^2 + p_j/rho_j^2) grad W (standard
        # symmetric WCSPH form; Muller's (p_i + p_j)/(2 rho_j) gives half the gradient)
        f_p = (rho_i * fluid.mass) * f_p
        f_v = (fluid.mu * fluid.mass) * f_v + (rho_i * fluid.mass) * f_av
        a = wp.vec3(0.0, 0.0, 0.0)
        ws = wall[i]
        d = ws[0]
        n = wp.vec3(ws[1], ws[2], ws[3])
        has_wall = wp.length_sq(n) > 0.0
        if has_wall and d < h:
            # wall particles with p_j = p_i, rho_j = rho0 in the same symmetric form
            wall_factor = rho_i * fluid.rho0 * (1.0 / (rho_i * rho_i) + 1.0 / (fluid.rho0 * fluid.rho0))
            f_p += pi * wall_factor * table_lookup(tables.pressure, tables.inv_step, d) * n
            f_v -= fluid.mu * table_lookup(tables.viscosity, tables.inv_step, d) * vi
            for k in range(wp.static(len(WALL_ACCEL))):
                a += wp.static(WALL_ACCEL[k])(tables, surf, xi, d, n, fx)
        if falling[i] == 1 and (found > 0 or (has_wall and d < h)):
            falling[i] = 0
        if falling[i] == 0:
            a += (f_p + f_v) / rho_i + fluid.gravity
            for k in range(wp.static(len(ACCEL))):
                a += wp.static(ACCEL[k])(vi, has_wall and d < fluid.contact, fx)
        v_new = vi + dt * a
        speed = wp.length(v_new)
        if speed > fluid.speed_cap:
            v_new = v_new * (fluid.speed_cap / speed)
            wp.atomic_add(counters, COUNT_SPEED_CAPPED, 1)
        x_new = xi + dt * v_new
        if not (wp.isfinite(x_new) and wp.isfinite(v_new)):
            alive[i] = 2
            x_out[i] = xi
            v_out[i] = wp.vec3(0.0, 0.0, 0.0)
            cell[i] = -1
            return
        ws = sample_wall(field, x_new)
        d = ws[0]
        n = wp.vec3(ws[1], ws[2], ws[3])
        has_wall = wp.length_sq(n) > 0.0
        blocked = False
        if has_wall and d < fluid.d_min:
            if d < 0.0:
                wp.atomic_max(penetration, 0, -d)
            x_out_of_wall = x_new + (fluid.d_min - d) * n
            if sample_wall(field, x_out_of_wall)[0] < 0.0:
                # a crevice (two faces meeting at an acute angle): the normal of one face
                # pushes into the other: do not move in
                blocked = True
            else:
                x_new = x_out_of_wall
                vn = wp.dot(v_new, n)
                if vn < 0.0:
                    v_new = v_new - (1.0 + fluid.restitution) * vn * n
                d = fluid.d_min
        elif d < 0.0 and not has_wall:
            # inside a feature too thin for a normal (knife edge, |n| < 0.5): do not move in
            blocked = True
        if blocked:
            wp.atomic_add(counters, COUNT_BLOCKED, 1)
            x_new = xi
            v_new = -fluid.restitution * v_new
            ws = wall[i]
            d = ws[0]
            n = wp.vec3(ws[1], ws[2], ws[3])
            has_wall = wp.length_sq(n) > 0.0
        x_out[i] = x_new
        v_out[i] = v_new
        c_new = int(-1)
        if has_wall and d < fluid.contact:
            c_new = surface_cell(surf, x_new - d * n)
        cell[i] = stat_slot(surf, c_new, n)      # the side of the cell this particle wets
        speed = wp.length(v_new)            # after the projection, for the exchange and dt
        if c_new >= 0:
            for k in range(wp.static(len(CONTACT))):
                wp.static(CONTACT[k])(i, c_new, speed, dt, fx)
        # the maxima only grow within a substep: most threads see a larger one and skip the atomic
        if speed > stats[STAT_SPEED]:
            wp.atomic_max(stats, STAT_SPEED, speed)
        accel = wp.length(a)
        if accel > stats[STAT_ACCEL]:
            wp.atomic_max(stats, STAT_ACCEL, accel)

    exchange = None
    if EXCHANGE:
        @kernel
        def exchange(surf: Surface, clock: Clock, alive: wp.array(dtype=int), cell: wp.array(dtype=int), fx: Fx):
            """Exchange pass 2 of the effects that have one (after every contact hook ran)."""
            if clock.dt[0] <= 0.0:
                return
            i = wp.tid()
            c = slot_cell(surf, cell[i])
            if alive[i] != 1 or c < 0:
                return
            for k in range(wp.static(len(EXCHANGE))):
                wp.static(EXCHANGE[k])(i, c, fx)

    @kernel
    def finish(fluid: Fluid, surf: Surface, clock: Clock, x_new: wp.array(dtype=wp.vec3),
               v_new: wp.array(dtype=wp.vec3), x: wp.array(dtype=wp.vec3),
               v: wp.array(dtype=wp.vec3), alive: wp.array(dtype=int), age: wp.array(dtype=float),
               water: wp.array(dtype=wp.float64), cell: wp.array(dtype=int),
               book: wp.array(dtype=wp.float64), counters: wp.array(dtype=int),
               free_stack: wp.array(dtype=int), free_top: wp.array(dtype=int),
               last_cell: wp.array(dtype=int), fx: Fx):
        """The new state (x_new, v_new from `forces`) becomes the state (x, v); the effects'
        settle hooks (cell updates), the contact fields, water loss, ageing, and the end of
        life: water booked to the surface at a contact cell, else lost, the effects' die hooks;
        the particle is parked and its slot freed."""
        dt = clock.dt[0]
        if dt <= 0.0:
            return
        i = wp.tid()
        status = alive[i]
        if status == 0:
            return
        dx = wp.vec3(0.0, 0.0, 0.0)
        if status == 1:
            dx = x_new[i] - x[i]
            x[i] = x_new[i]
            v[i] = v_new[i]
        c = cell[i]                   # statistics slot (two-sided); the hooks get its cell
        for k in range(wp.static(len(SETTLE))):
            wp.static(SETTLE[k])(i, slot_cell(surf, c), fx)
        w = water[i]
        if c >= 0:
            wf = float(w)
            wp.atomic_add(surf.wetness, c, wf * dt)
            wp.atomic_add(surf.flow, c, wf * wp.length(v[i]) * dt)
            wp.atomic_add(book, BOOK_WATER_CONTACT + i % CONTACT_STRIPES, wp.float64(wf * dt))
        if status == 1:
            record_contact(surf, i, c, float(w), dx, dt, clock.count[COUNT_STEPS], last_cell)
        dead = status == 2
        w_before = w
        for k in range(wp.static(len(LOSE_WATER))):
            w = wp.static(LOSE_WATER[k])(i, w, dt, fx)
        if wp.static(len(LOSE_WATER) > 0):
            water[i] = w
            if c >= 0:
                wp.atomic_add(surf.water_loss, c, float(w_before - w))
        for k in range(wp.static(len(DIES))):
            if wp.static(DIES[k])(i, w, fx):
                dead = True
        a = age[i] + dt
        age[i] = a
        if a > fluid.max_lifetime or not in_domain(fluid, x[i]):
            dead = True
        if not dead:
            return
        wp.atomic_add(counters, COUNT_DIED, 1)
        if status == 2:
            wp.atomic_add(counters, COUNT_NAN, 1)
            c = -1
        if c >= 0:
            wp.atomic_add(book, BOOK_WATER_SURFACE, w)
            wp.atomic_add(surf.water_loss, c, float(w))     # dries where it ends
        else:
            wp.atomic_add(book, BOOK_WATER_LOST, w)
            prev = last_cell[i]
            if prev <= -2:
                wp.atomic_add(surf.drip, -(prev + 2), float(w))     # fell off the object
        for k in range(wp.static(len(DIE))):
            wp.static(DIE[k])(i, slot_cell(surf, c), book, fx)
        water[i] = wp.float64(0.0)
        alive[i] = 0
        x[i] = parked_position(fluid, i)
        v[i] = wp.vec3(0.0, 0.0, 0.0)
        push_free_slot(free_stack, free_top, i)

    return {"emit": emit, "density": density, "forces": forces, "exchange": exchange,
            "finish": finish}
