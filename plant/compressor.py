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

import math
from typing import NamedTuple

from plant.parameters import Compressor, DisplacementControl
from plant.properties import KELVIN, RefrigerantTables
from plant.results import make_result

CM3_M3 = 1e-6
SECONDS_PER_MINUTE = 60.0
#: Volumetric efficiency never falls below this at extreme pressure ratios: the re-expansion
#: line of a real compressor flattens instead of reaching zero flow.
MIN_VOLUMETRIC_EFFICIENCY = 0.05


class CompressorFlow(NamedTuple):
    """Compressor flows, discharge state and powers at one instant."""
    flow_if_engaged_kg_per_s: float  # theta's m_dot_ref: what an engaged compressor would deliver
    flow_kg_per_s: float
    discharge_enthalpy_j_per_kg: float
    fluid_power_w: float  # work done on the refrigerant
    shaft_power_w: float  # fluid work plus parasitic drag and clutch coil


class CompressorModel:
    def __init__(self, config: Compressor, tables: RefrigerantTables):
        self.config = config
        self.displacement_m3 = config.max_displacement_cm3 * CM3_M3
        self.isentropic_rise = tables.isentropic_rise

    def parasitic_power_w(self, speed_rpm: float) -> float:
        """Power an engaged compressor draws whatever its stroke: friction torque and clutch coil."""
        cm = self.config
        # torque x speed, rpm -> rad/s by pi / 30
        return cm.min_stroke_drag_torque_n_m * speed_rpm * math.pi / 30.0 + cm.clutch_coil_power_w

    def flow(self, discharge_kpa: float, suction_kpa: float, saturation_k: float,
             suction_k: float, suction_density: float, suction_enthalpy: float,
             displacement_fraction: float, clutch_engagement: float, speed_rpm: float,
             parasitic_power_w: float) -> CompressorFlow:
        cm = self.config
        ratio = discharge_kpa / suction_kpa
        eta_vol = max(cm.volumetric_efficiency_at_unit_ratio
                      - cm.volumetric_efficiency_drop_per_ratio * (ratio - 1.0),
                      MIN_VOLUMETRIC_EFFICIENCY)
        mdot_would = (displacement_fraction * self.displacement_m3 * speed_rpm / SECONDS_PER_MINUTE
                      * suction_density * eta_vol)
        mdot = clutch_engagement * mdot_would
        # Isentropic rise from saturated vapour, scaled to the superheated suction (ideal gas).
        dh = self.isentropic_rise(suction_kpa, discharge_kpa) * suction_k / saturation_k \
            / cm.isentropic_efficiency
        w_fluid = mdot * dh
        return make_result(CompressorFlow, (mdot_would, mdot, suction_enthalpy + dh, w_fluid,
                                            w_fluid + clutch_engagement * parasitic_power_w))


class DisplacementCommand(NamedTuple):
    fraction: float  # stroke the control valve asks for, within [min, 1]
    integrator_rate_per_s: float  # zero while the command is saturated the same way (anti-windup)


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
        t_sat = self.tables.saturation_row(self.base_setpoint)[0]
        return self.tables.saturation_pressure_kpa(t_sat + offset_k)

    def command(self, measured: float, setpoint: float, integrator: float) -> DisplacementCommand:
        error = measured - setpoint
        raw = self.proportional_gain * error + integrator
        d_min = self.min_fraction
        windup = (raw > 1.0 and error > 0.0) or (raw < d_min and error < 0.0)
        return make_result(DisplacementCommand, (min(max(raw, d_min), 1.0),
                                                 0.0 if windup else self.integral_gain * error))
