"""Property tables against CoolProp itself."""

import CoolProp.CoolProp as CP
import numpy as np
import pytest

from plant.properties import (humidity_ratio, refrigerant_tables,
                              water_saturation_pressure_kpa)


@pytest.mark.parametrize("fluid", ["R134a", "R1234yf"])
def test_saturation_table_matches_coolprop(fluid):
    tables = refrigerant_tables(fluid)
    rng = np.random.default_rng(1)
    state = CP.AbstractState("HEOS", fluid)
    for p in rng.uniform(100.0, 0.9 * tables.critical_pressure_kpa, 40):
        row = tables.saturation(p)
        state.update(CP.PQ_INPUTS, p * 1e3, 0.0)
        assert row.t_sat_k == pytest.approx(state.T(), abs=5e-3)  # 5 mK
        assert row.rho_l == pytest.approx(state.rhomass(), rel=1e-4)
        assert row.h_l == pytest.approx(state.hmass(), abs=30.0)  # J/kg
        dT = state.first_saturation_deriv(CP.iT, CP.iP) * 1e3  # K per kPa
        assert row.dt_sat_dp == pytest.approx(dT, rel=2e-3)
        state.update(CP.PQ_INPUTS, p * 1e3, 1.0)
        assert row.rho_g == pytest.approx(state.rhomass(), rel=1e-3)
        assert row.h_g == pytest.approx(state.hmass(), abs=30.0)
        drho_g = state.first_saturation_deriv(CP.iDmass, CP.iP) * 1e3
        assert row.drho_g_dp == pytest.approx(drho_g, rel=5e-3)


def test_isentropic_rise_matches_coolprop():
    tables = refrigerant_tables("R134a")
    state = CP.AbstractState("HEOS", "R134a")
    for ps, pd in [(250.0, 1200.0), (300.0, 1650.0), (400.0, 2100.0), (180.0, 900.0)]:
        state.update(CP.PQ_INPUTS, ps * 1e3, 1.0)
        h1, s1 = state.hmass(), state.smass()
        state.update(CP.PSmass_INPUTS, pd * 1e3, s1)
        assert tables.isentropic_rise(ps, pd) == pytest.approx(state.hmass() - h1, rel=0.01)
    assert tables.isentropic_rise(500.0, 400.0) == 0.0


def test_psychrometrics_against_reference_values():
    # Water saturation pressure at 20 degC is 2.339 kPa (IAPWS); Magnus within 0.5 %.
    assert water_saturation_pressure_kpa(293.15) == pytest.approx(2.339, rel=5e-3)
    # 35 degC, 40 % RH at sea level: ~14.1 g/kg (ASHRAE chart), SC03's "100 grains/lb" ~ 14.3.
    assert humidity_ratio(308.15, 0.40, 101.325) == pytest.approx(0.0142, rel=0.02)
