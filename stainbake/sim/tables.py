"""Wall weight tables and rest density for a particle spacing (host precompute, numpy).

The wall is modelled as a half space ``z < 0`` of virtual particles on the cubic lattice of the
fluid (spacing ``l0``, volume ``V = l0^3`` each, sites ``z = -(k l0 + s)``).  A fluid particle at distance ``d`` above the wall plane sees the
lattice sums below; sums are averaged over ``shifts^3`` offsets ``s`` of the lattice (in plane and
along the normal).  Real fluid next to a wall is not a lattice aligned with it, so the averaged
(expected) wall is the right model; a single aligned lattice at h/l0 = 2 is off by 5-17 %.  Each table is sampled on ``d in [0, h]`` at ``samples`` points; the continuum forms of
docs/physics.md (sections 2.2-3) are the oracles the tests compare against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RHO_WATER = 1000.0  #: nominal water density (kg/m^3) giving the particle mass m = rho l0^3


def poly6(r: np.ndarray, h: float) -> np.ndarray:
    """Müller poly6 kernel W(r) (1/m^3)."""
    q = np.clip(h * h - r * r, 0.0, None)
    return 315.0 / (64.0 * np.pi * h**9) * q**3


def spiky_grad_mag(r: np.ndarray, h: float) -> np.ndarray:
    """|grad W_spiky|(r) = 45/(pi h^6) (h - r)^2 (1/m^4); direction r_vec / r."""
    q = np.clip(h - r, 0.0, None)
    return 45.0 / (np.pi * h**6) * q**2


def visc_lap(r: np.ndarray, h: float) -> np.ndarray:
    """Viscosity kernel Laplacian 45/(pi h^6) (h - r) (1/m^5), zero beyond h."""
    return np.where(r < h, 45.0 / (np.pi * h**6) * (h - r), 0.0)


def _wall_sites(l0: float, reach: float, sx: float, sy: float, sz: float) -> np.ndarray:
    """Wall lattice sites (P, 3) at z = -(k l0 + sz) < 0 within ``reach`` of the column x = y = 0."""
    n = int(np.ceil(reach / l0)) + 1
    ax = np.arange(-n, n + 1) * l0
    kz = -(np.arange(0, n + 1) * l0 + sz)
    x, y, z = np.meshgrid(ax + sx, ax + sy, kz, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


@dataclass(frozen=True)
class WallTables:
    """1D wall tables on ``d = linspace(0, h, samples)`` (m).

    density: Z_rho(d), kg/m^3, added to the fluid density sum;
    pressure: Z_p(d), 1/m, pressure force density p_i Z_p n (N/m^3 once times p);
    viscosity: Z_v(d), 1/m^2, wall viscous force density -mu v Z_v;
    adhesion: Z_w(d), dimensionless, adhesion force density -k_w n Z_w (range r_e = h): the
    continuum form (its kernel jumps at r_e, so raw lattice sums are a staircase; the shift-averaged
    sum ``adhesion_lattice`` converges to it and is what the tests compare).
    """

    d: np.ndarray
    density: np.ndarray
    pressure: np.ndarray
    viscosity: np.ndarray
    adhesion: np.ndarray
    adhesion_lattice: np.ndarray

    @property
    def step(self) -> float:
        return float(self.d[1] - self.d[0])


def wall_tables(l0: float, h: float, samples: int = 256, shifts: int = 8) -> WallTables:
    """Lattice sums of the wall weight functions for spacing ``l0`` and support ``h``."""
    m = RHO_WATER * l0**3
    vol = l0**3
    d = np.linspace(0.0, h, samples)
    zr = np.zeros(samples)
    zp = np.zeros(samples)
    zv = np.zeros(samples)
    zw = np.zeros(samples)
    offsets = (np.arange(shifts) + 0.5) / shifts * l0
    sites = np.concatenate([_wall_sites(l0, h, sx, sy, sz)
                            for sx in offsets for sy in offsets for sz in offsets])
    rho2 = (sites[:, :2] ** 2).sum(axis=1)
    keep = rho2 < h * h
    # sites sharing (in-plane radius, height) contribute alike: sum each class once, weighted
    classes, weight = np.unique(np.stack([np.round(rho2[keep] / l0**2, 9),
                                          np.round(sites[keep, 2] / l0, 9)], axis=1),
                                axis=0, return_counts=True)
    rho2, zs = classes[:, 0] * l0**2, classes[:, 1] * l0
    for start in range(0, samples, 16):
        dz = d[start:start + 16, None] - zs[None, :]             # (x_i - x_j).n > 0
        r = np.sqrt(rho2[None, :] + dz * dz)
        inside = r < h
        cos = np.where(inside, dz / np.maximum(r, 1e-12), 0.0)
        zr[start:start + 16] = m * poly6(r, h) @ weight
        # Z_p = |sum_j V grad W_spiky|: the wall pushes along +n with p_i Z_p
        zp[start:start + 16] = vol * (spiky_grad_mag(r, h) * cos) @ weight
        zv[start:start + 16] = vol * visc_lap(r, h) @ weight
        zw[start:start + 16] = cos @ weight
    scale = 1.0 / shifts**3
    return WallTables(d=d, density=zr * scale, pressure=zp * scale, viscosity=zv * scale,
                      adhesion=adhesion_continuum(d, h, l0), adhesion_lattice=zw * scale)


def rest_density(l0: float, h: float) -> float:
    """Density (kg/m^3) a particle of a full cubic lattice computes with poly6, self included."""
    n = int(np.ceil(h / l0)) + 1
    ax = np.arange(-n, n + 1) * l0
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    return float(RHO_WATER * l0**3 * poly6(r, h).sum())


# --- continuum oracles (docs/physics.md) -------------------------------------------------------

def density_continuum(d: np.ndarray, h: float, rho: float) -> np.ndarray:
    """Z_rho(d) = rho (315/256) h^-9 [F(h) - F(d)] for a continuum wall of density rho."""
    def big_f(z):
        return h**8 * z - 4 / 3 * h**6 * z**3 + 6 / 5 * h**4 * z**5 - 4 / 7 * h**2 * z**7 + z**9 / 9
    d = np.clip(d, 0.0, h)
    return rho * 315.0 / 256.0 / h**9 * (big_f(h) - big_f(d))


def pressure_continuum(d: np.ndarray, h: float) -> np.ndarray:
    """Z_p(d) = 3/(2 h^6) (h - d)^4 (h + 4 d)."""
    d = np.clip(d, 0.0, h)
    return 3.0 / (2.0 * h**6) * (h - d) ** 4 * (h + 4 * d)


def viscosity_continuum(d: np.ndarray, h: float) -> np.ndarray:
    """Z_v(d) = 15/h^3 (h/2 - d + d^3/h^2 - d^4/(2 h^3))."""
    d = np.clip(d, 0.0, h)
    return 15.0 / h**3 * (h / 2 - d + d**3 / h**2 - d**4 / (2 * h**3))


def adhesion_continuum(d: np.ndarray, r_e: float, l0: float) -> np.ndarray:
    """Z_w(d) = pi / (3 l0^3) (r_e - d)^2 (r_e + 2 d) on [0, r_e], 0 beyond."""
    d = np.clip(d, 0.0, r_e)
    return np.pi / (3.0 * l0**3) * (r_e - d) ** 2 * (r_e + 2 * d)
