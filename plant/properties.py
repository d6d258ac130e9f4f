"""Refrigerant and moist-air properties.

Saturation properties come from CoolProp (HEOS backend), tabulated once per fluid on a uniform
pressure grid so the plant's compiled inner loop interpolates arrays instead of calling
CoolProp (~3-30 us a call). The tables are cached on disk (:mod:`plant.property_cache`), so
CoolProp is imported only to build them. ``tests/test_properties.py`` checks them against
CoolProp.

Units: pressure kPa, temperature K, density kg/m3, enthalpy J/kg; derivatives per kPa.
"""

from __future__ import annotations

import math
from typing import NamedTuple
from functools import lru_cache

import numpy as np
from numba import njit

from plant.property_cache import cached_arrays

#: Table spacing [kPa]: linear interpolation error in T_sat < 5 mK (tested).
TABLE_STEP_KPA = 2.0
#: Lowest tabulated pressure [kPa]; below it the plant reports a non-physical state.
TABLE_MIN_KPA = 40.0
#: Highest tabulated pressure as a fraction of the critical pressure (two-phase model limit).
TABLE_MAX_FRACTION_OF_CRITICAL = 0.95
#: Grid of the isentropic-compression table (suction x discharge pressure) [kPa].
ISENTROPIC_SUCTION_GRID_KPA = np.linspace(60.0, 1600.0, 36)
ISENTROPIC_DISCHARGE_POINTS = 48

class SaturationState(NamedTuple):
    """Saturated liquid and vapour at one pressure (SI except pressure in kPa): what
    :func:`saturation_row` returns, compiled or not."""
    t_sat_k: float
    rho_l: float
    rho_g: float
    h_l: float
    h_g: float
    dt_sat_dp: float
    drho_l_dp: float
    drho_g_dp: float
    drhoh_l_dp: float
    drhoh_g_dp: float
    cp_l: float
    cp_g: float


SATURATION_FIELDS = SaturationState._fields


def build_table_arrays(fluid: str) -> dict[str, np.ndarray]:
    """Saturation columns on the pressure grid and the isentropic-rise table, from CoolProp."""
    import CoolProp.CoolProp as CP  # ~2.3 s to import: only when the cache has no entry

    state = CP.AbstractState("HEOS", fluid)
    critical = state.p_critical() / 1000.0
    top = TABLE_MAX_FRACTION_OF_CRITICAL * critical
    n = int((top - TABLE_MIN_KPA) / TABLE_STEP_KPA) + 1
    pressure = TABLE_MIN_KPA + TABLE_STEP_KPA * np.arange(n)
    cols = {k: np.empty(n) for k in SATURATION_FIELDS}
    for i, p in enumerate(pressure * 1000.0):
        state.update(CP.PQ_INPUTS, p, 0.0)
        cols["t_sat_k"][i] = state.T()
        cols["rho_l"][i] = state.rhomass()
        cols["h_l"][i] = state.hmass()
        cols["cp_l"][i] = state.cpmass()
        state.update(CP.PQ_INPUTS, p, 1.0)
        cols["rho_g"][i] = state.rhomass()
        cols["h_g"][i] = state.hmass()
        cols["cp_g"][i] = state.cpmass()
    grad = lambda y: np.gradient(y, TABLE_STEP_KPA)  # noqa: E731  (per kPa)
    cols["dt_sat_dp"] = grad(cols["t_sat_k"])
    cols["drho_l_dp"] = grad(cols["rho_l"])
    cols["drho_g_dp"] = grad(cols["rho_g"])
    cols["drhoh_l_dp"] = grad(cols["rho_l"] * cols["h_l"])
    cols["drhoh_g_dp"] = grad(cols["rho_g"] * cols["h_g"])
    # Isentropic enthalpy rise from saturated vapour at p_suction to p_discharge [J/kg].
    suction = ISENTROPIC_SUCTION_GRID_KPA
    discharge = np.linspace(suction[0], float(pressure[-1]), ISENTROPIC_DISCHARGE_POINTS)
    rise = np.zeros((len(suction), len(discharge)))
    for i, ps in enumerate(suction):
        state.update(CP.PQ_INPUTS, ps * 1000.0, 1.0)
        s_suc, h_suc = state.smass(), state.hmass()
        for j, pd in enumerate(discharge):
            if pd > ps:
                state.update(CP.PSmass_INPUTS, pd * 1000.0, s_suc)
                rise[i, j] = state.hmass() - h_suc
    return {**cols, "pressure_kpa": pressure, "critical_pressure_kpa": np.array(critical),
            "isentropic_suction_kpa": suction, "isentropic_discharge_kpa": discharge,
            "isentropic_rise": rise}


class RefrigerantTables:
    """Tabulated saturation and isentropic-compression properties of one refrigerant."""

    def __init__(self, fluid: str):
        self.fluid = fluid
        key = {"fluid": fluid, "step": TABLE_STEP_KPA, "min": TABLE_MIN_KPA,
               "max_fraction": TABLE_MAX_FRACTION_OF_CRITICAL,
               "suction": ISENTROPIC_SUCTION_GRID_KPA.tolist(), "discharge": ISENTROPIC_DISCHARGE_POINTS}
        arrays = cached_arrays("refrigerant-tables", key, lambda: build_table_arrays(fluid))
        self.critical_pressure_kpa = float(arrays["critical_pressure_kpa"])
        self.pressure_kpa = arrays["pressure_kpa"]
        self.p_min_kpa = float(self.pressure_kpa[0])
        self.p_max_kpa = float(self.pressure_kpa[-1])
        self.columns = {k: arrays[k] for k in SATURATION_FIELDS}
        # Row-major (n, 12): one index computation serves all fields in the compiled plant.
        self.rows = np.ascontiguousarray(np.column_stack([self.columns[k] for k in SATURATION_FIELDS]))
        self.inverse_step_per_kpa = 1.0 / TABLE_STEP_KPA
        suction, discharge = arrays["isentropic_suction_kpa"], arrays["isentropic_discharge_kpa"]
        self.isentropic_suction_kpa = suction
        self.isentropic_discharge_kpa = discharge
        self.isentropic_rise_table = np.ascontiguousarray(arrays["isentropic_rise"], dtype=float)
        n_suction, n_discharge = self.isentropic_rise_table.shape
        self.isentropic_grid = np.array([suction[0], suction[1] - suction[0], discharge[0],
                                         discharge[1] - discharge[0], n_suction - 1.000001,
                                         n_discharge - 1.000001], dtype=float)

    def in_range(self, p_kpa: float) -> bool:
        return self.p_min_kpa <= p_kpa <= self.p_max_kpa

    def saturation_row(self, p_kpa: float) -> SaturationState:
        """Interpolated saturation fields (order of ``SATURATION_FIELDS``) at ``p_kpa``.

        Pressures outside the table are clamped to its ends; callers check :meth:`in_range`.
        """
        return saturation_row(self.rows, self.p_min_kpa, self.inverse_step_per_kpa, p_kpa)

    def saturation_pressure_kpa(self, t_k: float) -> float:
        """Saturation pressure [kPa] at temperature ``t_k`` (linear in the T_sat column)."""
        return float(np.interp(t_k, self.columns["t_sat_k"], self.pressure_kpa))

    def saturation(self, p_kpa: float) -> SaturationState:
        return self.saturation_row(p_kpa)

    def isentropic_rise(self, suction_kpa: float, discharge_kpa: float) -> float:
        """Isentropic enthalpy rise [J/kg] from saturated vapour at ``suction_kpa`` (bilinear)."""
        return isentropic_rise(self.isentropic_rise_table, self.isentropic_grid, suction_kpa, discharge_kpa)


@njit(cache=True, error_model="numpy")
def saturation_row(rows, p_min_kpa, inv_step_per_kpa, p_kpa):
    """Saturation fields (order of ``SATURATION_FIELDS``) at ``p_kpa``, linear between the rows
    of the table ``rows`` (n, 12); clamped to the table's ends."""
    x = (p_kpa - p_min_kpa) * inv_step_per_kpa
    last = rows.shape[0] - 2
    if x != x:   # NaN in, NaN out (compiled int() of NaN is undefined)
        nan = math.nan
        return SaturationState(nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    if x < 0.0:
        x = 0.0
    elif x > last + 1:
        x = float(last + 1)
    i = min(int(x), last)
    f = x - i
    g = 1.0 - f
    a, b = rows[i], rows[i + 1]
    return SaturationState(g * a[0] + f * b[0], g * a[1] + f * b[1], g * a[2] + f * b[2], g * a[3] + f * b[3],
                           g * a[4] + f * b[4], g * a[5] + f * b[5], g * a[6] + f * b[6], g * a[7] + f * b[7],
                           g * a[8] + f * b[8], g * a[9] + f * b[9], g * a[10] + f * b[10],
                           g * a[11] + f * b[11])


#: Entries of ``RefrigerantTables.isentropic_grid``: first suction pressure and step, first
#: discharge pressure and step [kPa], and the highest interpolation coordinates (just inside
#: the last cell).
ISE_S0, ISE_DS, ISE_D0, ISE_DD, ISE_XI_TOP, ISE_XJ_TOP = range(6)


@njit(cache=True, error_model="numpy")
def isentropic_rise(table, grid, suction_kpa, discharge_kpa):
    """Isentropic enthalpy rise [J/kg] from saturated vapour at ``suction_kpa`` to
    ``discharge_kpa``, bilinear in ``table`` (suction x discharge), clamped to the grid."""
    if not (suction_kpa == suction_kpa and discharge_kpa == discharge_kpa):
        return math.nan   # NaN in, NaN out
    if discharge_kpa <= suction_kpa:
        return 0.0
    xi = (suction_kpa - grid[ISE_S0]) / grid[ISE_DS]
    xi = 0.0 if xi < 0.0 else grid[ISE_XI_TOP] if xi > grid[ISE_XI_TOP] else xi
    xj = (discharge_kpa - grid[ISE_D0]) / grid[ISE_DD]
    xj = 0.0 if xj < 0.0 else grid[ISE_XJ_TOP] if xj > grid[ISE_XJ_TOP] else xj
    i, j = int(xi), int(xj)
    fi, fj = xi - i, xj - j
    low = table[i, j] + fj * (table[i, j + 1] - table[i, j])
    high = table[i + 1, j] + fj * (table[i + 1, j + 1] - table[i + 1, j])
    rise = low + fi * (high - low)
    return rise if rise > 0.0 else 0.0


@lru_cache(maxsize=4)
def refrigerant_tables(fluid: str) -> RefrigerantTables:
    """Tables for ``fluid``, built once per process (about 0.1 s)."""
    return RefrigerantTables(fluid)


# --- moist air -------------------------------------------------------------------------------

#: 0 degC in kelvin.
KELVIN = 273.15
#: Pressure unit conversion.
PA_PER_KPA = 1000.0
#: Specific heat of dry air at constant pressure [J/(kg K)], ~300 K.
AIR_SPECIFIC_HEAT_J_PER_KG_K = 1006.0
#: Specific gas constant of dry air [J/(kg K)].
AIR_GAS_CONSTANT_J_PER_KG_K = 287.05
#: Latent heat of condensation of water near 10 degC [J/kg].
WATER_LATENT_HEAT_J_PER_KG = 2.47e6
#: Ratio of molar masses water / dry air.
WATER_AIR_MOLAR_RATIO = 0.62198


@njit(cache=True, error_model="numpy")
def air_density_kg_per_m3(temperature_k: float, pressure_kpa: float) -> float:
    """Dry-air density from the ideal-gas law."""
    return pressure_kpa * 1000.0 / (AIR_GAS_CONSTANT_J_PER_KG_K * temperature_k)


@njit(cache=True, error_model="numpy")
def water_saturation_pressure_kpa(temperature_k: float) -> float:
    """Saturation pressure of water over liquid (Magnus-Tetens, Alduchov & Eskridge 1996)."""
    t_c = temperature_k - KELVIN
    return 0.61094 * math.exp(17.625 * t_c / (t_c + 243.04))


def humidity_ratio(temperature_k: float, relative_humidity: float, pressure_kpa: float) -> float:
    """Humidity ratio [kg water / kg dry air] at a temperature and relative humidity."""
    pv = relative_humidity * water_saturation_pressure_kpa(temperature_k)
    return WATER_AIR_MOLAR_RATIO * pv / (pressure_kpa - pv)
