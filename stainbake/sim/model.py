"""The static model of a rain run: fluid constants, wall field, wall tables, surface grid.

Nothing here changes while the rain falls, except the two contact fields every run keeps on
the surface grid (``surf.wetness``, ``surf.flow``).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from stainbake.grid import SIDES, GridSpec, sided_shape
from stainbake.kernels import sph
from stainbake.sdf import SdfGrid
from stainbake.sim import tables as tbl
from stainbake.sim.settings import SimSettings

GRAVITY = 9.81  #: m/s^2, along -z

_tables_cache: dict[tuple[float, float], tbl.WallTables] = {}

#: Scalar water statistics kept per surface cell and side over the averaging window (see
#: sph.Surface): wetness (kg s), flow (kg m), wet_time (s), arrival, drip, water_loss (kg).
SURFACE_FIELDS = ("wetness", "flow", "wet_time", "arrival", "drip", "water_loss")
#: Most drip events one run records (beyond: counted as dropped, warned about).
LINK_CAPACITY = 4_000_000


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
        surface, n = self.surface, self.ncell
        surf = sph.Surface()
        surf.origin = wp.vec3(*surface.origin)
        surf.inv_voxel = 1.0 / surface.voxel_size
        surf.nx, surf.ny, surf.nz = (int(v) for v in surface.shape)
        surf.ncell = n
        surf.reference = alloc("reference", self.reference_normals(), dtype=wp.vec3)
        slots = SIDES * n
        for name in SURFACE_FIELDS:
            setattr(surf, name, alloc(name, np.zeros(slots, np.float32)))
        surf.flow_vec = alloc("flow_vec", np.zeros((slots, 3), np.float32), dtype=wp.vec3)
        surf.wet_step = alloc("wet_step", np.zeros(slots, np.int32))
        capacity = min(LINK_CAPACITY, 4 * self.settings.max_particles + 65536)
        surf.links = alloc("links", np.zeros((capacity, 3), np.int32), dtype=wp.vec3i)
        surf.link_mass = alloc("link_mass", np.zeros(capacity, np.float32))
        surf.link_count = alloc("link_count", np.zeros(2, np.int32))
        return surf

    def reset_statistics(self) -> None:
        """Zero the surface statistics (the start of the averaging window)."""
        surf = self.surf
        for name in SURFACE_FIELDS + ("flow_vec", "wet_step", "link_count"):
            getattr(surf, name).zero_()

    def reference_normals(self) -> np.ndarray:
        """The wall normal at every surface cell centre, (ncell, 3) float32 (zero where the
        field has none): what tells a cell's two sides apart (:func:`sph.stat_slot`)."""
        from stainbake.kernels.sample import sample_wall_points

        pts = self.surface.centres().reshape(-1, 3).astype(np.float32)
        out = wp.zeros(len(pts), dtype=wp.vec4, device=self.device)
        wp.launch(sample_wall_points, dim=len(pts), inputs=[self.field, wp.array(pts, dtype=wp.vec3, device=self.device), out],
                  device=self.device)
        return np.ascontiguousarray(out.numpy()[:, 1:4], dtype=np.float32)

    def statistics(self) -> dict[str, np.ndarray]:
        """The surface statistics as two-sided grid-shaped float32 arrays ({name: (2, nx, ny,
        nz)}, side 0 the reference side; flow_vec as flow_x/y/z), see :data:`SURFACE_FIELDS`."""
        shape = sided_shape(self.surface)
        surf = self.surf
        out = {name: getattr(surf, name).numpy().reshape(shape).astype(np.float32) for name in SURFACE_FIELDS}
        vec = surf.flow_vec.numpy()
        for axis, name in enumerate(("flow_x", "flow_y", "flow_z")):
            out[name] = vec[:, axis].reshape(shape).astype(np.float32)
        return out

    def drip_links(self) -> tuple[dict[str, np.ndarray], int]:
        """Drip events merged by (from, to) slot: {"from", "to": (E,) int32 flat indices into
        the two-sided grid (2, nx, ny, nz),
        "mass": (E,) float64 kg}, and the number of events the buffer dropped."""
        count, dropped = (int(v) for v in self.surf.link_count.numpy())
        count = min(count, self.surf.link_mass.shape[0])
        links = self.surf.links.numpy()[:count]
        mass = self.surf.link_mass.numpy()[:count].astype(np.float64)
        if count == 0:
            empty = np.zeros(0, np.int32)
            return {"from": empty, "to": empty, "mass": np.zeros(0)}, dropped
        pairs, inverse = np.unique(links[:, :2], axis=0, return_inverse=True)
        merged = np.bincount(inverse.reshape(-1), weights=mass, minlength=len(pairs))
        return {"from": pairs[:, 0].astype(np.int32), "to": pairs[:, 1].astype(np.int32),
                "mass": merged}, dropped

    def surface_distance(self, launch) -> np.ndarray:
        """Wall distance at each surface cell centre (m), (ncell,) float32."""
        from stainbake.kernels.sample import sample_wall_points

        pts = self.surface.centres().reshape(-1, 3).astype(np.float32)
        out = wp.zeros(len(pts), dtype=wp.vec4, device=self.device)
        launch(sample_wall_points, len(pts), [self.field, wp.array(pts, dtype=wp.vec3, device=self.device), out])
        return out.numpy()[:, 0]
