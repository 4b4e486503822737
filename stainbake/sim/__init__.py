"""The rain simulation: SPH rain on a wall field, adhesion, evaporation, and the surface water
statistics the exposure reads.

Public API: :class:`SimSettings`, :data:`EFFECTS`, :func:`parse_effects`, :func:`simulate`,
:class:`SimResult`.  The physics is described in docs/physics.md.
"""

from __future__ import annotations

from stainbake.grid import GridSpec
from stainbake.sdf import SdfGrid
from stainbake.effects import EFFECTS, default_effects, parse_effects
from stainbake.sim.result import FIELD_UNITS, SimResult
from stainbake.sim.settings import SimSettings

__all__ = ["EFFECTS", "FIELD_UNITS", "SimResult", "SimSettings", "default_effects", "parse_effects",
           "simulate"]


def simulate(wall: SdfGrid, surface: GridSpec, settings: SimSettings, effects: dict[str, object],
             seed: int, device: str, progress=None, surface_inputs: dict | None = None) -> SimResult:
    """Rain on the object of ``wall``: a spin-up until the water on the wall is steady (at most
    ``settings.spinup_max`` s), then an averaging window of ``settings.duration`` simulated
    seconds whose surface water statistics the result holds.

    wall: SDF + normal grid in the simulation frame (z up, m); the domain is its box.
    surface: grid of the surface fields (the stain volume grid, same box, often coarser).
    effects: ``{name: Params}`` from :func:`parse_effects` ('rain' required).
    seed: keys the counter-based rain generator (same seed -> same rain at any dt).
    device: Warp device ("cpu", "cuda", "cuda:0").
    progress: optional callable(fraction in [0, 1]), called every 200 substeps.
    surface_inputs: optional per-surface-cell arrays of shape ``surface.shape``:
      ``"kw_multiplier"`` (float, >= 0): multiplies k_w (effect ``adhesion_map``; default 1);
      ``"soluble_source"`` (0..1): where soluble dirt lies at the start (effect ``soluble_dirt``,
      ``source_density`` kg/m^2 times this mask).
    Returns a :class:`SimResult`: fields in :data:`FIELD_UNITS`, ledgers closed to ~1e-12 relative,
    diagnostics (steps, dt statistics, particle counts, neighbours, guard counters).
    """
    from stainbake.sim.solver import Solver

    solver = Solver(wall, surface, settings, effects, seed, device, surface_inputs)
    total = settings.spinup_max + settings.duration
    report = (lambda f: None) if progress is None else progress
    solver.spin_up(lambda f: report(f * settings.spinup_max / max(total, 1e-12)))
    start = solver.time
    solver.run(settings.duration,
               lambda f: report((start + f * settings.duration) / max(start + settings.duration, 1e-12)))
    return solver.result()
