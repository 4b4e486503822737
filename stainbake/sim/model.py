"""The static model of a rain run: fluid constants, wall field, wall tables, surface grid.

Nothing here changes while the rain falls, except the two contact fields every run keeps on
the surface grid (``surf.wetness``, ``surf.flow``).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from stainbake.grid import GridSpec
from stainbake.kernels import sph
from stainbake.sdf import SdfGrid
from stainbake.sim import tables as tbl
from stainbake.sim.settings import SimSettings

GRAVITY = 9.81  #: m/s^2, along -z

_tables_cache: dict[tuple[float, float], tbl.WallTables] = {}


def wall_tables_for(l0: float, h: float) -> tbl.WallTables:
    """Wall tables for (l0, h), computed once per process and spacing."""
    key = (round(l0, 12), round(h, 12))
    if key not in _tables_cache:
        _tables_cache[key] = tbl.wall_tables(l0, h)
    return _tables_cache[key]


class SimModel:
    """Fluid constants (``fluid``), wall field (``field``), wall tables (``tables``, host copy
    ``table_host``) and surface grid (``surf``: geometry + wetness, flow) of one run on ``device``.

    Particle mass m = rho_water l0^3 (kg); rest density rho0 calibrated for (l0, h) (kg/m^3).
    """

    def __init__(self, wall: SdfGrid, surface: GridSpec, settings: SimSettings, device: str, alloc):
        s = settings
        self.wall, self.surface, self.settings, self.device = wall, surface, settings, device
        self.l0, self.h = s.particle_spacing, s.h
        self.mass = tbl.RHO_WATER * self.l0 ** 3
        self.rho0 = tbl.rest_density(self.l0, self.h)
        self.field = wall.to_warp(device)
        self.fluid = self._fluid()
        self.table_host = wall_tables_for(self.l0, self.h)
        self.tables = self._tables(alloc)
        self.ncell = int(np.prod(surface.shape))
        self.surf = self._surface(alloc)

    def _fluid(self) -> sph.Fluid:
        s, l0, h = self.settings, self.l0, self.h
        c = s.sound_speed
        fluid = sph.Fluid()
        fluid.mass = self.mass
        fluid.h = h
        fluid.poly6_coef = 315.0 / (64.0 * math.pi * h ** 9)
        fluid.spiky_coef = 45.0 / (math.pi * h ** 6)
        fluid.rho0 = self.rho0
        fluid.tait_b = self.rho0 * c * c / 7.0
        fluid.mu = s.viscosity
        fluid.alpha_c_h = s.artificial_viscosity * c * h
        fluid.gravity = wp.vec3(0.0, 0.0, -GRAVITY)
        fluid.d_min = 0.5 * l0
        fluid.contact = s.contact_factor * l0
        fluid.restitution = s.restitution
        fluid.speed_cap = s.speed_cap
        lower, upper = self.wall.spec.lower, self.wall.spec.upper
        fluid.lower = wp.vec3(*lower)
        fluid.upper = wp.vec3(*upper)
        fluid.park = wp.vec3(*(lower - 1000.0))
        fluid.max_lifetime = s.max_lifetime
        return fluid

    def _tables(self, alloc) -> sph.Tables:
        table = self.table_host
        tables = sph.Tables()
        tables.density = alloc("table_density", table.density.astype(np.float32))
        tables.pressure = alloc("table_pressure", table.pressure.astype(np.float32))
        tables.viscosity = alloc("table_viscosity", table.viscosity.astype(np.float32))
        tables.adhesion = alloc("table_adhesion", table.adhesion.astype(np.float32))
        tables.inv_step = 1.0 / table.step
        return tables

    def _surface(self, alloc) -> sph.Surface:
        surface = self.surface
        surf = sph.Surface()
        surf.origin = wp.vec3(*surface.origin)
        surf.inv_voxel = 1.0 / surface.voxel_size
        surf.nx, surf.ny, surf.nz = (int(v) for v in surface.shape)
        surf.wetness = alloc("wetness", np.zeros(self.ncell, np.float32))
        surf.flow = alloc("flow", np.zeros(self.ncell, np.float32))
        return surf

    def surface_distance(self, launch) -> np.ndarray:
        """Wall distance at each surface cell centre (m), (ncell,) float32."""
        from stainbake.kernels.sample import sample_wall_points

        pts = self.surface.centres().reshape(-1, 3).astype(np.float32)
        out = wp.zeros(len(pts), dtype=wp.vec4, device=self.device)
        launch(sample_wall_points, len(pts), [self.field, wp.array(pts, dtype=wp.vec3, device=self.device), out])
        return out.numpy()[:, 0]
