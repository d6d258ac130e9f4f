"""The prediction model's own property fits (cf. the paper's eq. 7 polynomial T_ref,c(p_c)).

Fitted once per refrigerant from CoolProp over each heat exchanger's pressure bounds (eq. 31):
condenser fits over [700, 3000] kPa, evaporator fits over [100, 1300] kPa. The paper's eq. (7)
is a cubic in p_c; over the full bound range a cubic in ln p is markedly more accurate for the
evaporator, so every fit here is a cubic in ln(p / 1 kPa) (max errors are checked in
``tests/test_mpc_model.py``). They know nothing of the plant's tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from plant.property_cache import cached_arrays

FIT_POINTS = 120
FIT_DEGREE = 3


@dataclass(frozen=True)
class LogPressureCubic:
    """y(p) = sum_k c_k (ln p)^k with p in kPa; value and dy/dp."""
    coefficients: tuple[float, ...]  # lowest power first

    @classmethod
    def fit(cls, p_kpa: np.ndarray, y: np.ndarray) -> "LogPressureCubic":
        c = np.polynomial.polynomial.polyfit(np.log(p_kpa), y, FIT_DEGREE)
        return cls(tuple(float(v) for v in c))

    def value_and_slope(self, p_kpa: float) -> tuple[float, float]:
        return log_cubic(np.array(self.coefficients), p_kpa)


@dataclass(frozen=True)
class LogLogCubic:
    """y(p) = exp(sum_k c_k (ln p)^k): for quantities spanning decades (vapour density)."""
    log_fit: LogPressureCubic

    @classmethod
    def fit(cls, p_kpa: np.ndarray, y: np.ndarray) -> "LogLogCubic":
        return cls(LogPressureCubic.fit(p_kpa, np.log(y)))

    def value_and_slope(self, p_kpa: float) -> tuple[float, float]:
        return log_log_cubic(np.array(self.log_fit.coefficients), p_kpa)


@dataclass(frozen=True)
class IsentropicRiseFit:
    """Isentropic enthalpy rise [J/kg] from saturated vapour at p_e to p_c.

    dh_s = L (a1 + a2 L + a3 p_e' + a4 L p_e'), L = ln(p_c / p_e), p_e' = p_e / 1000 kPa.
    """
    coefficients: tuple[float, float, float, float]

    def value_and_gradient(self, p_c: float, p_e: float) -> tuple[float, float, float]:
        return isentropic_rise_fit(np.array(self.coefficients), p_c, p_e)


@njit(cache=True, error_model="numpy")
def _cubic(c0, c1, c2, c3, z, p_kpa):
    """sum_k c_k z^k at z = ln p and its slope d/dp."""
    value = c0 + z * (c1 + z * (c2 + z * c3))
    slope = (c1 + z * (2.0 * c2 + 3.0 * z * c3)) / p_kpa
    return value, slope


@njit(cache=True, error_model="numpy")
def _exp(log_y, dlog_dp):
    """y = exp(log y) and dy/dp from d(log y)/dp."""
    y = math.exp(log_y)
    return y, y * dlog_dp


@njit(cache=True, error_model="numpy")
def log_cubic(c, p_kpa):
    """y(p) = sum_k c_k (ln p)^k and dy/dp (:class:`LogPressureCubic`; compiled, for the models)."""
    return _cubic(c[0], c[1], c[2], c[3], math.log(p_kpa), p_kpa)


@njit(cache=True, error_model="numpy")
def cubic_row(fits, row, z, p_kpa):
    """:func:`log_cubic` of the fit in ``row`` of a fit table, read in place (a row view costs a
    reference count per call, more than the cubic), with z = ln p given: several fits of one
    pressure share its logarithm."""
    return _cubic(fits[row, 0], fits[row, 1], fits[row, 2], fits[row, 3], z, p_kpa)


@njit(cache=True, error_model="numpy")
def log_log_cubic(c, p_kpa):
    """y(p) = exp(sum_k c_k (ln p)^k) and dy/dp (:class:`LogLogCubic`)."""
    return _exp(*log_cubic(c, p_kpa))


@njit(cache=True, error_model="numpy")
def exp_cubic_row(fits, row, z, p_kpa):
    """:func:`log_log_cubic` of the fit in ``row`` of a fit table, as :func:`cubic_row`."""
    return _exp(*cubic_row(fits, row, z, p_kpa))


@njit(cache=True, error_model="numpy")
def isentropic_rise_fit(a, p_c, p_e):
    """dh_s and its partials d/dp_c, d/dp_e (:class:`IsentropicRiseFit`)."""
    if p_c <= p_e:
        return 0.0, 0.0, 0.0
    L = math.log(p_c / p_e)
    pe = p_e / 1000.0
    value = L * (a[0] + a[1] * L + a[2] * pe + a[3] * L * pe)
    d_dL = a[0] + 2.0 * a[1] * L + a[2] * pe + 2.0 * a[3] * L * pe
    d_dpe_direct = L * (a[2] + a[3] * L) / 1000.0
    return value, d_dL / p_c, -d_dL / p_e + d_dpe_direct


@dataclass(frozen=True)
class PropertyFits:
    """Saturation temperature, liquid enthalpy and pressure capacitance of both exchangers."""
    condenser_saturation_k: LogPressureCubic
    condenser_liquid_enthalpy: LogPressureCubic
    condenser_capacitance: LogPressureCubic   # J/kPa, eq. (6) denominator
    evaporator_saturation_k: LogPressureCubic
    evaporator_capacitance: LogPressureCubic
    evaporator_vapour_density: LogLogCubic  # saturated vapour, kg/m3 (suction density)
    isentropic_rise: IsentropicRiseFit

    def table(self) -> np.ndarray:
        """The coefficients as rows (order of :data:`FIT_ROWS`), for the compiled models."""
        return np.array([self.condenser_saturation_k.coefficients, self.condenser_liquid_enthalpy.coefficients,
                         self.condenser_capacitance.coefficients, self.evaporator_saturation_k.coefficients,
                         self.evaporator_capacitance.coefficients, self.evaporator_vapour_density.log_fit.coefficients,
                         self.isentropic_rise.coefficients], dtype=float)


#: Rows of :meth:`PropertyFits.table` (the vapour density row is its log fit's).
FIT_ROWS = ("condenser_saturation_k", "condenser_liquid_enthalpy", "condenser_capacitance",
            "evaporator_saturation_k", "evaporator_capacitance", "evaporator_vapour_density",
            "isentropic_rise")
(FIT_CONDENSER_SATURATION, FIT_CONDENSER_LIQUID_ENTHALPY, FIT_CONDENSER_CAPACITANCE,
 FIT_EVAPORATOR_SATURATION, FIT_EVAPORATOR_CAPACITANCE, FIT_EVAPORATOR_VAPOUR_DENSITY,
 FIT_ISENTROPIC_RISE) = range(len(FIT_ROWS))


def saturation_data(fluid: str, p_kpa: np.ndarray) -> dict[str, np.ndarray]:
    """Saturated liquid/vapour properties from CoolProp at ``p_kpa`` (cached on disk)."""
    p_kpa = np.asarray(p_kpa, dtype=float)

    def build():
        import CoolProp.CoolProp as CP  # imported only when the cache has no entry
        state = CP.AbstractState("HEOS", fluid)
        out = {k: np.empty(len(p_kpa)) for k in ("t", "rho_l", "rho_g", "h_l", "h_g", "s_g")}
        for i, p in enumerate(p_kpa * 1e3):
            state.update(CP.PQ_INPUTS, p, 0.0)
            out["t"][i], out["rho_l"][i], out["h_l"][i] = state.T(), state.rhomass(), state.hmass()
            state.update(CP.PQ_INPUTS, p, 1.0)
            out["rho_g"][i], out["h_g"][i], out["s_g"][i] = state.rhomass(), state.hmass(), state.smass()
        return out

    return cached_arrays("saturation-data", {"fluid": fluid, "p_kpa": p_kpa.tolist()}, build)


def capacitance_j_per_kpa(data: dict, p_kpa: np.ndarray, volume_m3: float, void_fraction: float,
                          wall_heat_capacity_j_per_k: float) -> np.ndarray:
    """Eq. (6) denominator with a fixed mean void fraction:
    V[(1-g) d(rho_l h_l)/dp + g d(rho_g h_g)/dp - 1] + m_H c_H dT_wall/dp, wall at T_sat."""
    d = lambda y: np.gradient(y, p_kpa)  # noqa: E731
    refrigerant = volume_m3 * ((1.0 - void_fraction) * d(data["rho_l"] * data["h_l"])
                               + void_fraction * d(data["rho_g"] * data["h_g"]) - 1000.0)
    return refrigerant + wall_heat_capacity_j_per_k * d(data["t"])


def isentropic_samples(fluid: str, pe_range: tuple[float, float], pc_range: tuple[float, float]) -> dict[str, np.ndarray]:
    """(p_e, p_c, isentropic rise) samples from CoolProp over the bound ranges (cached)."""
    def build():
        import CoolProp.CoolProp as CP  # imported only when the cache has no entry
        state = CP.AbstractState("HEOS", fluid)
        pe_list, pc_list, rise = [], [], []
        for pe in np.linspace(max(pe_range[0], 120.0), min(pe_range[1], 900.0), 14):
            state.update(CP.PQ_INPUTS, pe * 1e3, 1.0)
            h1, s1 = state.hmass(), state.smass()
            for pc in np.linspace(pc_range[0], pc_range[1], 18):
                if pc <= pe * 1.2:
                    continue
                state.update(CP.PSmass_INPUTS, pc * 1e3, s1)
                pe_list.append(pe)
                pc_list.append(pc)
                rise.append(state.hmass() - h1)
        return {"p_e": np.array(pe_list), "p_c": np.array(pc_list), "rise": np.array(rise)}

    return cached_arrays("isentropic-samples", {"fluid": fluid, "pe": list(pe_range), "pc": list(pc_range)}, build)


def fit_isentropic(fluid: str, pe_range: tuple[float, float], pc_range: tuple[float, float]) -> IsentropicRiseFit:
    data = isentropic_samples(fluid, pe_range, pc_range)
    L = np.log(data["p_c"] / data["p_e"])
    pe = data["p_e"] / 1000.0
    rows = np.column_stack([L, L * L, L * pe, L * L * pe])
    coef, *_ = np.linalg.lstsq(rows, data["rise"], rcond=None)
    return IsentropicRiseFit(tuple(float(c) for c in coef))


@lru_cache(maxsize=8)
def property_fits(fluid: str, condenser_range: tuple[float, float], evaporator_range: tuple[float, float],
                  condenser_volume_m3: float, condenser_void: float, condenser_wall_j_per_k: float,
                  evaporator_volume_m3: float, evaporator_void: float, evaporator_wall_j_per_k: float) -> PropertyFits:
    pc = np.geomspace(*condenser_range, FIT_POINTS)
    pe = np.geomspace(*evaporator_range, FIT_POINTS)
    dc, de = saturation_data(fluid, pc), saturation_data(fluid, pe)
    cap_c = capacitance_j_per_kpa(dc, pc, condenser_volume_m3, condenser_void, condenser_wall_j_per_k)
    cap_e = capacitance_j_per_kpa(de, pe, evaporator_volume_m3, evaporator_void, evaporator_wall_j_per_k)
    return PropertyFits(
        condenser_saturation_k=LogPressureCubic.fit(pc, dc["t"]),
        condenser_liquid_enthalpy=LogPressureCubic.fit(pc, dc["h_l"]),
        condenser_capacitance=LogPressureCubic.fit(pc, cap_c),
        evaporator_saturation_k=LogPressureCubic.fit(pe, de["t"]),
        evaporator_capacitance=LogPressureCubic.fit(pe, cap_e),
        evaporator_vapour_density=LogLogCubic.fit(pe, de["rho_g"]),
        isentropic_rise=fit_isentropic(fluid, evaporator_range, condenser_range))
