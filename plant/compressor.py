"""Variable-displacement compressor and its built-in displacement controller.

The clutch gates the compressor; an engaged one delivers the flow its displacement, speed,
suction density and volumetric efficiency allow, takes isentropic work over its isentropic
efficiency (the compressor term of the paper's eq. 9), and draws parasitic power that does not
shrink with stroke (friction at minimum stroke, clutch coil). The displacement controller is the
vehicle's own (cf. the paper's 4.2): a PI with conditional-integration anti-windup, always active,
on the evaporator outlet air (externally controlled compressor) or on the suction pressure
(mechanically controlled compressor).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from plant.parameters import Compressor, DisplacementControl
from plant.properties import KELVIN, RefrigerantTables, isentropic_rise

CM3_M3 = 1e-6
SECONDS_PER_MINUTE = 60.0
#: Volumetric efficiency never falls below this at extreme pressure ratios: the re-expansion
#: line of a real compressor flattens instead of reaching zero flow.
MIN_VOLUMETRIC_EFFICIENCY = 0.05


#: Entries of :attr:`CompressorModel.parameters`, the array the compiled plant reads.
CM_DISPLACEMENT_M3, CM_VOLUMETRIC_AT_UNIT_RATIO, CM_VOLUMETRIC_DROP_PER_RATIO, CM_ISENTROPIC_EFFICIENCY = range(4)
class CompressorFlow(NamedTuple):
    """What :func:`compressor_flow` returns: theta's m_dot_ref (what an engaged compressor would
    deliver), the flow, the discharge enthalpy, the work done on the refrigerant and the shaft
    power (fluid work plus parasitic drag and clutch coil)."""
    flow_if_engaged_kg_per_s: float
    flow_kg_per_s: float
    discharge_enthalpy_j_per_kg: float
    fluid_power_w: float
    shaft_power_w: float


@njit(cache=True, error_model="numpy")
def compressor_flow(p, rise_table, rise_grid, discharge_kpa, suction_kpa, saturation_k, suction_k,
                    suction_density, suction_enthalpy, displacement_fraction, clutch_engagement,
                    speed_rpm, parasitic_power_w):
    """Flows, discharge state and powers of :class:`CompressorFlow`; ``p`` is
    :attr:`CompressorModel.parameters`, ``rise_table``/``rise_grid`` the refrigerant tables'
    isentropic rise."""
    ratio = discharge_kpa / suction_kpa
    eta_vol = max(p[CM_VOLUMETRIC_AT_UNIT_RATIO] - p[CM_VOLUMETRIC_DROP_PER_RATIO] * (ratio - 1.0),
                  MIN_VOLUMETRIC_EFFICIENCY)
    mdot_would = (displacement_fraction * p[CM_DISPLACEMENT_M3] * speed_rpm / SECONDS_PER_MINUTE
                  * suction_density * eta_vol)
    mdot = clutch_engagement * mdot_would
    # Isentropic rise from saturated vapour, scaled to the superheated suction (ideal gas).
    dh = isentropic_rise(rise_table, rise_grid, suction_kpa, discharge_kpa) * suction_k / saturation_k \
        / p[CM_ISENTROPIC_EFFICIENCY]
    w_fluid = mdot * dh
    return CompressorFlow(mdot_would, mdot, suction_enthalpy + dh, w_fluid, w_fluid + clutch_engagement * parasitic_power_w)


class CompressorModel:
    def __init__(self, config: Compressor):
        self.config = config
        self.displacement_m3 = config.max_displacement_cm3 * CM3_M3
        self.parameters = np.array([self.displacement_m3, config.volumetric_efficiency_at_unit_ratio,
                                    config.volumetric_efficiency_drop_per_ratio,
                                    config.isentropic_efficiency], dtype=float)


@njit(cache=True, error_model="numpy")
def displacement_command(proportional_gain, integral_gain, min_fraction, measured, setpoint, integrator):
    """The displacement PI's stroke command within [min, 1] and its integrator rate [1/s], zero
    while the command is saturated the same way (conditional-integration anti-windup)."""
    error = measured - setpoint
    raw = proportional_gain * error + integrator
    windup = (raw > 1.0 and error > 0.0) or (raw < min_fraction and error < 0.0)
    return min(max(raw, min_fraction), 1.0), 0.0 if windup else integral_gain * error


class DisplacementController:
    """PI with conditional-integration anti-windup on what ``config.regulated`` names.

    ``outlet_air``: error = T_air,out,e (sensed) - T_ref [K]. ``suction_pressure``: error =
    p_e - p_set [kPa]. A positive error (too warm, or suction too high) asks for more stroke.
    """

    def __init__(self, config: DisplacementControl, min_fraction: float, tables: RefrigerantTables):
        self.regulates_suction = config.regulated == "suction_pressure"
        if self.regulates_suction:
            self.proportional_gain = config.suction_proportional_gain_per_kpa
            self.integral_gain = config.suction_integral_gain_per_kpa_s
            self.base_setpoint = config.suction_pressure_setpoint_kpa
        else:
            self.proportional_gain = config.proportional_gain_per_k
            self.integral_gain = config.integral_gain_per_k_s
            self.base_setpoint = config.evaporator_air_reference_c + KELVIN
        self.min_fraction = min_fraction
        self.tables = tables

    def setpoint(self, offset_k: float) -> float:
        """Set-point shifted by ``offset_k`` kelvin: T_ref + offset [K], or the saturation
        pressure at T_sat(p_set) + offset [kPa]."""
        if offset_k == 0.0:
            return self.base_setpoint
        if not self.regulates_suction:
            return self.base_setpoint + offset_k
        t_sat = self.tables.saturation_row(self.base_setpoint).t_sat_k
        return self.tables.saturation_pressure_kpa(t_sat + offset_k)
