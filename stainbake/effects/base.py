"""What an effect is: its parameters and every piece of code it adds to a bake.

An effect is one module in :mod:`stainbake.effects` defining a subclass of :class:`Effect` and
one line in the registry (``stainbake/effects/__init__.py``).  Every method has a default that
adds nothing, so an effect overrides only the places it acts in:

* **simulate**: ``State`` (a ``wp.struct`` of its device arrays and constants), :meth:`allocate`,
  :meth:`kernel_pieces` (``wp.func`` hooks composed into the step kernels at compile time, see
  :data:`HOOKS`), :meth:`particle_arrays`, :meth:`accel_bound`, :meth:`rain_velocity`,
  :meth:`ledger`, :meth:`fields`, :meth:`surface_inputs`;
* **expose**: :meth:`expose` (what the exposure does with the rain's steady water paths, see
  :mod:`stainbake.exposure`), :meth:`surface_inputs`;
* **accumulate**: :meth:`channels` (stain channels from the simulation's and exposure's fields);
* **resample**: :meth:`tints` (how its channels colour the albedo and change the roughness).

``stage`` names the first stage whose output the effect changes: its parameters enter that
stage's cache key (and so every later one), never an earlier one.  An effect of stage
``accumulate`` changes no simulation: the rain is not rerun when its parameters change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Stages an effect can act in, in pipeline order.
STAGES = ("simulate", "expose", "accumulate", "resample")

#: Kernel hook points (:meth:`Effect.kernel_pieces`).  Each hook is a ``wp.func`` whose last
#: argument ``fx`` is the bake's combined effect struct (one field per effect with a ``State``,
#: named after the effect), annotated ``typing.Any``.  Hooks of one point run in registry order.
HOOKS = {
    "emit": "emit(i: int, water: wp.float64, fx): a new particle of `water` kg enters slot i",
    "wall_accel": "wall_accel(tables, surf, x: vec3, d: float, n: vec3, fx) -> vec3: acceleration "
                  "(m/s^2) of a particle within h of the wall (d: distance, n: wall normal)",
    "accel": "accel(v: vec3, in_contact: bool, fx) -> vec3: acceleration (m/s^2) anywhere",
    "contact": "contact(i: int, c: int, speed: float, dt: float, fx): particle i is in contact "
               "with surface cell c after its move (exchange pass 1)",
    "exchange": "exchange(i: int, c: int, fx): exchange pass 2, after every contact hook ran "
                "(an extra kernel, launched only when some effect has this hook)",
    "settle": "settle(i: int, c: int, fx): exchange pass 3, cell updates (c may be -1)",
    "lose_water": "lose_water(i: int, w: wp.float64, dt: float, fx) -> wp.float64: the "
                  "particle's water after this substep",
    "dies": "dies(i: int, w: wp.float64, fx) -> bool: the particle ends this substep",
    "die": "die(i: int, c: int, book: array(float64), fx): particle i ends; c: its contact cell "
           "or -1; book: the water ledger (sph.BOOK_*)",
}


@dataclass(frozen=True)
class Tint:
    """One layer of the look: the albedo tints toward ``color`` (linear RGB) by ``strength`` x
    the channel's amount; ``dirt``: the layer counts as dirt (roughness, the dirt map, and no
    wash lightening under it)."""

    channel: str
    color: tuple[float, float, float]
    dirt: bool = True


@dataclass(frozen=True)
class TexelDeposit:
    """A pre-deposit known in closed form, evaluated at each texel instead of per stain cell.

    The texel's amount of ``channel`` is 1 - exp(-x0 s) (1 - d): x0 = ``density`` (1 + ``gain``
    max(n_z, 0)) the pre-deposit (and any dust landed over the exposure) over the look's density
    at the texel's smooth normal n (sim frame, z up; :func:`stainbake.mesh.corner_normals`), s = channel ``<channel>_survived`` (the
    fraction of it the water never picked up, from the cell) and d = channel ``<channel>_settled``
    (the visible amount of what the water left there, from the cell).  With the rain off
    (s = 1, d = 0) the map is exactly the closed form of the normal: no voxel shows."""

    channel: str
    density: float
    gain: float


class Effect:
    """Base class: an effect that adds nothing.  Subclasses set ``name`` and ``Params``."""

    name: str = ""
    #: frozen dataclass of ``param()`` fields (the scene's ``[effects.NAME]`` table)
    Params: type = None
    #: effects this one needs in the same scene
    requires: tuple[str, ...] = ()
    #: first stage whose output this effect changes (see :data:`STAGES`)
    stage: str = "simulate"
    #: ``wp.struct`` of the effect's device state, or None
    State = None
    #: device bytes per particle slot and per stain cell it allocates (memory budget)
    particle_bytes: int = 0
    cell_bytes: int = 0
    #: stain channels this effect adds (:meth:`channels`); ``dirt``: they count as dirt (the
    #: ``dirt`` channel is their sum)
    channel_names: tuple[str, ...] = ()
    dirt: bool = False
    #: its :meth:`expose` is host work of seconds that reads only the context, so the expose
    #: stage may run it in a worker thread beside the others (False: in the bake's own thread,
    #: e.g. an effect that drives the device for long, which Ctrl-C must stop at once)
    expose_in_thread: bool = True

    # --- simulate -------------------------------------------------------------------------
    def surface_inputs(self, params) -> dict:
        """{surface input name: :class:`~stainbake.surface_maps.MapSource`} this effect reads;
        the simulate stage paints each on the stain grid and passes it to :meth:`allocate`."""
        return {}

    def kernel_pieces(self, enabled: frozenset) -> dict:
        """{hook name (:data:`HOOKS`): wp.func} for the set of enabled effect names."""
        return {}

    def allocate(self, params, sim):
        """The ``State`` instance for one run.  ``sim``: the :class:`~stainbake.sim.solver.Solver`
        being built (its ``model``, ``particles``, ``surface_inputs`` and ``alloc``/``zeros``)."""
        return None

    def particle_arrays(self, state) -> list:
        """Per-particle arrays of ``state`` that carry over between substeps (sorted with the
        particles every chunk)."""
        return []

    def rain_velocity(self, params, velocity: np.ndarray) -> np.ndarray:
        """The rain's emission velocity (3,) m/s as this effect changes it."""
        return velocity

    def accel_bound(self, params, sim) -> float:
        """Largest acceleration (m/s^2) this effect can add; bounds dt by 0.25 sqrt(h / a)."""
        return 0.0

    def ledger(self, state, sim, live: np.ndarray, ledgers: dict) -> None:
        """Add or amend conservation ledgers in ``ledgers`` ({quantity: terms}, see
        :func:`stainbake.sim.diagnostics.ledger_terms`); ``live``: (n,) bool mask of live slots."""

    def fields(self, state, sim) -> dict[str, np.ndarray]:
        """Surface fields this effect leaves, each (nx, ny, nz) float32 on the stain grid."""
        return {}

    # --- expose ---------------------------------------------------------------------------
    def expose(self, params, context) -> dict:
        """This effect over the exposure.  ``context``: :class:`stainbake.stages.expose.Context`
        (``water``: the :class:`~stainbake.exposure.SurfaceWater`, ``seconds`` of simulated
        rain the exposure stands for, ``surface_input(name, default)`` on its cells).  Returns
        {"fields": {name: grid-shaped float32}, "ledger": terms (optional), "report": {...}}.
        It must not change the context nor depend on another effect's exposure: the effects of
        a scene may expose at once (:attr:`expose_in_thread`)."""
        return {"fields": {}}

    # --- accumulate -----------------------------------------------------------------------
    def channels(self, params, smooth: dict[str, np.ndarray], surface: np.ndarray,
                 channels: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Stain channels in [0, 1] from the blurred fields ``smooth`` (physical units) and the
        channels already made (``channels``: wetness, flow, earlier effects'); ``surface``: the
        mask of surface cells."""
        return {}

    def texel_deposit(self, params, scene) -> "TexelDeposit | None":
        """How this effect's pre-deposit reads at a texel's own normal (:class:`TexelDeposit`),
        or None: the texel reads its channel from the stain volume as it is.  ``scene``: the
        :class:`~stainbake.config.Scene` (other effects and the exposure may add to it)."""
        return None

    # --- resample -------------------------------------------------------------------------
    def tints(self, params, look) -> list[Tint]:
        """Layers of the look this effect adds, in the order they are applied."""
        return []

    def map_names(self) -> dict[str, str]:
        """{channel: map name} of the extra maps written beside the model (``<name>_<map>.png``)."""
        return {}
