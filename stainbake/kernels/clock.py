"""The simulation clock on the device: time step choice, time and the rain schedule.

Choosing dt on the device keeps the substep loop free of host round trips, so a chunk of
substeps can be captured once as a CUDA graph and replayed.  One thread of :func:`advance_clock`
opens every substep: it reads the previous substep's maximum speed and acceleration, takes the
smallest of the time step bounds (the same formulas as ``Solver.dt_bounds``, in float64), logs
it, advances the time and says which emission numbers enter the domain this substep.
Once the time reaches the run's end the clock idles: dt = 0 and every kernel of the substep
returns at once, so a chunk may overrun the end without changing anything.
"""

import warp as wp

#: Names of the time step bounds, in the order the clock tests them (ties go to the first);
#: ``limit_log`` holds indices into this tuple.  "effect": the tightest bound of the effects'
#: accelerations (the host names the effect that set it).
LIMITS = ("max", "acoustic", "geometric", "force", "viscous", "effect")

TIME_NOW = wp.constant(0)       # Clock.time slots (s)
TIME_END = wp.constant(1)
COUNT_STEPS = wp.constant(0)    # Clock.count slots
COUNT_EMITTED = wp.constant(1)  # emission numbers handed out so far
COUNT_FIRST = wp.constant(2)    # first emission number of this substep
COUNT_EMIT = wp.constant(3)     # emissions this substep

#: dt rounded to float32 is lowered by a few ulps when rounding went up, so dt <= every bound.
ROUND_DOWN = wp.constant(0.99999976)


@wp.struct
class Clock:
    """Device state of the clock (arrays of a few entries, read back once per chunk)."""

    time: wp.array(dtype=wp.float64)     # [now, end] (s); idle when now >= end - 1e-12
    dt: wp.array(dtype=float)            # [0]: this substep's dt (s), 0 while idle
    count: wp.array(dtype=int)           # [steps, emitted, first emission, emissions] this substep
    dt_log: wp.array(dtype=wp.float64)   # dt of substep k at k % len (s)
    limit_log: wp.array(dtype=int)       # index into LIMITS of the bound that set dt, same slots


@wp.struct
class StepLimits:
    """Constants of the time step bounds and of the rain schedule (float64 like the host's)."""

    dt_max: wp.float64
    cfl_h: wp.float64             # cfl * h (m): acoustic bound cfl h / (c + v_max)
    sound_speed: wp.float64       # c (m/s)
    geometric: wp.float64         # 0.5 voxel / speed cap (s)
    h: wp.float64                 # m: force bound 0.25 sqrt(h / a_max)
    viscous: wp.float64           # 0.125 h^2 / nu (s); 0 when there is no viscosity
    effect: wp.float64            # min over effects of 0.25 sqrt(h / a_effect) (s); 0: none
    drops_per_second: wp.float64  # 1/s
    drop_particles: int
    emit_capacity: int            # most emissions one substep can launch


@wp.kernel(enable_backward=False)
def advance_clock(limits: StepLimits, clock: Clock, stats: wp.array(dtype=float)):
    """One thread: pick dt from stats = [max speed (m/s), max acceleration (m/s^2)] of the last
    substep, log it, advance the time, schedule this substep's emissions, zero the stats."""
    now = clock.time[TIME_NOW]
    if now >= clock.time[TIME_END] - wp.float64(1.0e-12):
        clock.dt[0] = 0.0
        clock.count[COUNT_EMIT] = 0
        return
    v_max = wp.float64(stats[0])
    a_max = wp.float64(stats[1])
    best = limits.dt_max
    which = int(0)
    acoustic = limits.cfl_h / (limits.sound_speed + v_max)
    if acoustic < best:
        best = acoustic
        which = 1
    if limits.geometric < best:
        best = limits.geometric
        which = 2
    if a_max > wp.float64(0.0):
        force = wp.float64(0.25) * wp.sqrt(limits.h / a_max)
        if force < best:
            best = force
            which = 3
    if limits.viscous > wp.float64(0.0) and limits.viscous < best:
        best = limits.viscous
        which = 4
    if limits.effect > wp.float64(0.0) and limits.effect < best:
        best = limits.effect
        which = 5
    dt = float(best)
    if wp.float64(dt) > best:
        dt = dt * ROUND_DOWN
    t_end = now + wp.float64(dt)
    clock.dt[0] = dt
    clock.time[TIME_NOW] = t_end
    step = clock.count[COUNT_STEPS]
    slot = step % clock.dt_log.shape[0]
    clock.dt_log[slot] = wp.float64(dt)
    clock.limit_log[slot] = which
    clock.count[COUNT_STEPS] = step + 1
    # every particle of every drop entering before t_end (drop k enters at k / rate)
    emitted = clock.count[COUNT_EMITTED]
    due = int(0)
    if limits.drops_per_second > wp.float64(0.0):
        drops = int(wp.ceil(t_end * limits.drops_per_second - wp.float64(1.0e-9)))
        due = wp.clamp(drops * limits.drop_particles - emitted, 0, limits.emit_capacity)
    clock.count[COUNT_FIRST] = emitted
    clock.count[COUNT_EMIT] = due
    clock.count[COUNT_EMITTED] = emitted + due
    stats[0] = 0.0
    stats[1] = 0.0
