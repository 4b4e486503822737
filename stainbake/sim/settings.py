"""Numerical settings of the rain simulation (the quality preset's ``[simulate]`` table)."""

from __future__ import annotations

from dataclasses import dataclass

from stainbake.params import param


@dataclass(frozen=True)
class SimSettings:
    """Numerics of the SPH rain run; SI units.  Physical scene choices live in the effects."""

    particle_spacing: float = param(0.025, lo=0.002, hi=0.2, unit="m",
                                    doc="rest spacing l0 of the SPH particles (object is ~1 m)")
    smoothing_ratio: float = param(2.0, lo=1.2, hi=3.0, unit="",
                                   doc="kernel support h / l0 (2.0: ~30 neighbours in bulk)")
    max_particles: int = param(20000, lo=1, hi=50_000_000, unit="",
                               doc="live particle budget (rain beyond it is not emitted, counted)")
    duration: float = param(2.0, lo=0.0, hi=600.0, unit="s",
                            doc="averaging window: simulated seconds of steady rain whose surface "
                                "water statistics the exposure integrates")
    spinup_max: float = param(3.0, lo=0.0, hi=600.0, unit="s",
                              doc="longest spin-up before the window starts; the window starts "
                                  "earlier once the water on the wall is steady")
    steady_tolerance: float = param(0.05, lo=0.0, hi=1.0, unit="",
                                    doc="wall water is steady when it changes by less than this "
                                        "fraction between two spin-up intervals of 0.2 s")
    cfl: float = param(0.4, lo=0.05, hi=1.0, unit="", doc="acoustic CFL factor C in C h / (c + v_max)")
    speed_cap: float = param(3.0, lo=0.1, hi=50.0, unit="m/s",
                             doc="particle speeds are clamped to this (keeps c and dt affordable)")
    sound_speed_factor: float = param(3.0, lo=1.0, hi=20.0, unit="",
                                      doc="numerical sound speed c = factor * speed_cap "
                                          "(density error ~ 1/factor^2)")
    viscosity: float = param(2.0, lo=0.0, hi=50.0, unit="Pa s",
                             doc="artificial dynamic viscosity mu of fluid pairs and the wall")
    artificial_viscosity: float = param(0.3, lo=0.0, hi=2.0, unit="",
                                        doc="Monaghan alpha: damping of approaching pairs, "
                                            "nu ~ alpha c h / 10 (kills acoustic noise)")
    restitution: float = param(0.05, lo=0.0, hi=1.0, unit="",
                               doc="normal restitution when a particle is projected out of the wall")
    contact_factor: float = param(1.0, lo=0.25, hi=3.0, unit="",
                                  doc="contact distance r_c = factor * l0 (surface exchange range)")
    max_lifetime: float = param(4.0, lo=0.01, hi=600.0, unit="s",
                                doc="a particle older than this deposits what it carries and respawns")
    dt_max: float = param(0.005, lo=1e-6, hi=0.1, unit="s", doc="upper bound of the time step")
    hash_grid_dim: int = param(128, lo=8, hi=1024, unit="",
                               doc="cells per axis of the neighbour search's cell grid before its keys "
                                   "wrap (8 B a cell: 16 MB at 128)")

    @property
    def h(self) -> float:
        """Kernel support radius (m)."""
        return self.smoothing_ratio * self.particle_spacing

    @property
    def sound_speed(self) -> float:
        """Numerical sound speed c (m/s)."""
        return self.sound_speed_factor * self.speed_cap
