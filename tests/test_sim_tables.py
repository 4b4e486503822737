"""Wall weight tables (lattice sums) against their continuum forms, and the rest density."""

import numpy as np
import pytest

from stainbake.sim import tables as T


@pytest.fixture(scope="module", params=[(0.025, 2.0), (0.016, 1.6)])
def case(request):
    l0, ratio = request.param
    h = ratio * l0
    return l0, h, T.wall_tables(l0, h)


def _rel(table, oracle):
    return float(np.abs(table - oracle).max() / oracle[0])


def test_density_table_matches_continuum(case):
    l0, h, tab = case
    assert _rel(tab.density, T.density_continuum(tab.d, h, T.RHO_WATER)) < 0.01
    assert tab.density[0] == pytest.approx(T.RHO_WATER / 2, rel=0.01)   # half space at d = 0


def test_pressure_table_matches_continuum(case):
    l0, h, tab = case
    assert _rel(tab.pressure, T.pressure_continuum(tab.d, h)) < 0.01


def test_viscosity_table_matches_continuum(case):
    l0, h, tab = case
    assert _rel(tab.viscosity, T.viscosity_continuum(tab.d, h)) < 0.01
    assert tab.viscosity[0] == pytest.approx(15 / (2 * h * h), rel=0.01)


def test_adhesion_table_matches_continuum(case):
    l0, h, tab = case
    assert _rel(tab.adhesion_lattice, T.adhesion_continuum(tab.d, h, l0)) < 0.01
    assert tab.adhesion_lattice[0] == pytest.approx(np.pi * h**3 / (3 * l0**3), rel=0.01)


def test_tables_vanish_at_support_and_decrease(case):
    _, _, tab = case
    for values in (tab.density, tab.pressure, tab.viscosity, tab.adhesion):
        assert abs(values[-1]) < 1e-6 * values[0]
        assert np.all(np.diff(values) <= 1e-9 * values[0])


def test_rest_density_lattice_sum():
    # reference: a cubic lattice at l0/h = 0.59 gives 0.965 rho0 with poly6
    l0 = 0.02
    assert T.rest_density(l0, l0 / 0.59) == pytest.approx(0.965 * T.RHO_WATER, rel=0.005)
    # finer kernels converge to the continuum density
    assert T.rest_density(l0, 4 * l0) == pytest.approx(T.RHO_WATER, rel=0.005)
