"""The vehicle A/C plant: the stand-in for the paper's GT-Suite vehicle model.

Richer than the controller's prediction model on purpose:

* condenser and evaporator are lumped two-phase volumes whose states are pressure *and*
  refrigerant mass (mass and energy balances, so charge migrates between them), each with a
  wall thermal mass of its own and an epsilon-NTU air side;
* the outlet states follow the liquid inventory: a flooded condenser subcools and loses
  condensing area, a starved one passes two-phase; a starved evaporator superheats;
* a TXV (sensing-bulb lag, proportional opening on superheat) or an orifice tube;
* a variable-displacement compressor with clutch lag, volumetric and isentropic efficiencies,
  parasitic drag at minimum stroke, and its built-in PI displacement controller with
  anti-windup on the sensed evaporator air-out temperature (externally controlled) or on the
  suction pressure (mechanically controlled), its set-point shiftable by a command;
* a high-pressure cut-out and an optional evaporator frost switch, latches that open the clutch
  whatever the controller commands;
* condenser air flow from the paper's eq. (7), fan power from fan laws, underhood drag
  (eq. 9) bounded by the ram-drag limit, hot-air recirculation at low speed;
* blower with recirculation, latent load on the evaporator, a two-node cabin with solar,
  ambient and occupant loads, a 10-minute engine-off soak before the cycle;
* actuator realism: fan spin-up lag, AGS rate limit, clutch engagement lag, sensor lag.

Components live in their own modules (front_end, heat_exchangers, compressor, expansion_valve,
cabin), each returning a NamedTuple of named results; this module holds the state vector,
composes the components and joins them by the refrigerant mass and energy balances.

Integration: explicit Euler with ``simulation.substeps_per_second`` sub-steps per 1-s control
step; first-order actuators use their exact discrete response. Units: pressure kPa, temperature
K, enthalpy J/kg, power W, mass kg.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import NamedTuple

from plant.cabin import CabinModel, CabinRates
from plant.compressor import CompressorFlow, CompressorModel, DisplacementController
from plant.configuration import ConfigError
from plant.errors import NonPhysicalStateError
from plant.expansion_valve import ExpansionValveModel, ValveFlow
from plant.front_end import (FrontEndFlow, FrontEndModel, FrontEndSpeed,
                             condenser_air_flow_m3_per_s, drag_coefficient_increase)
from plant.heat_exchangers import (CondenserModel, CondenserState, EvaporatorModel,
                                   EvaporatorState, stored_energy_j,
                                   two_phase_pressure_rate_kpa_per_s)
from plant.interface import Commands, Measurements
from plant.parameters import PlantConfig
from plant.properties import KELVIN, air_density_kg_per_m3, humidity_ratio, refrigerant_tables
from plant.results import make_result

__all__ = ["KELVIN", "STATE_NAMES", "NonPhysicalStateError", "StepRecord", "VehiclePlant",
           "condenser_air_flow_m3_per_s", "drag_coefficient_increase"]

# Indices of the state vector.
(P_C, M_C, TW_C, P_E, TW_E, T_CAB, T_INT, T_BULB, I_DISP, DISP, FAN, AGS, CLUTCH,
 T_SENSOR, W_CAB, CUTOUT, FROST_CUTOUT) = range(17)
STATE_NAMES = ("condenser_pressure_kpa", "condenser_refrigerant_mass_kg", "condenser_wall_k",
               "evaporator_pressure_kpa", "evaporator_wall_k", "cabin_air_k", "cabin_interior_k",
               "txv_bulb_k", "displacement_integrator", "displacement_fraction",
               "fan_speed", "ags_opening", "clutch_engagement", "evaporator_air_sensor_k",
               "cabin_humidity_ratio", "high_pressure_cutout_open", "frost_cutout_open")


@dataclass(frozen=True)
class StepRecord:
    """Signals over one control step: powers and heats are step means, states at step end."""
    compressor_power_w: float
    fan_power_w: float
    drag_power_w: float
    condenser_heat_w: float
    evaporator_heat_w: float
    refrigerant_work_w: float
    compressor_flow_kg_per_s: float
    valve_flow_kg_per_s: float
    evaporator_air_out_k: float
    clutch_applied: float  # the controller's command after the high-pressure and frost switches, at step end


class Conditions(NamedTuple):
    """What one vehicle speed fixes for a whole control step."""
    compressor_speed_rpm: float
    compressor_parasitic_w: float
    condenser_air_in_k: float
    condenser_air_density_kg_per_m3: float
    front_end: FrontEndSpeed


class Evaluation(NamedTuple):
    """Every component's result at one state, and the refrigerant balances that couple them."""
    front_end: FrontEndFlow
    condenser: CondenserState
    evaporator: EvaporatorState
    compressor: CompressorFlow
    valve: ValveFlow
    cabin: CabinRates
    condenser_pressure_rate_kpa_per_s: float
    condenser_mass_rate_kg_per_s: float
    evaporator_pressure_rate_kpa_per_s: float


class VehiclePlant:
    """The vehicle A/C plant. ``reset()``, then per second ``measure(v)`` and ``advance(u, v)``."""

    def __init__(self, config: PlantConfig):
        self.config = config
        c = config
        self.tables = refrigerant_tables(c.refrigerant.fluid)
        self.dt = 1.0 / c.simulation.substeps_per_second
        self.n_sub = c.simulation.substeps_per_second
        dt = self.dt
        self.t_amb = c.ambient.temperature_c + KELVIN
        self.p_atm = c.ambient.pressure_kpa
        self.w_amb = humidity_ratio(self.t_amb, c.ambient.relative_humidity, self.p_atm)
        self.charge = c.refrigerant.charge_kg
        self.t_ref = c.displacement_control.evaporator_air_reference_c + KELVIN
        self.front_end = FrontEndModel(c.fan, c.front_end, air_density_kg_per_m3(self.t_amb, self.p_atm))
        self.condenser = CondenserModel(c.condenser, self.t_amb, self.p_atm)
        self.evaporator = EvaporatorModel(c.evaporator, c.blower.air_flow_m3_per_s,
                                          c.blower.recirculation_fraction, self.t_amb, self.w_amb,
                                          self.p_atm)
        self.compressor = CompressorModel(c.compressor, self.tables)
        self.displacement = DisplacementController(c.displacement_control,
                                                   c.compressor.min_displacement_fraction,
                                                   self.tables)
        # What the displacement controller senses: suction pressure or the outlet-air sensor.
        self.displacement_sensed = P_E if self.displacement.regulates_suction else T_SENSOR
        frost = c.frost_protection
        self.frost_protection = frost.enabled
        self.frost_release_k = frost.release_below_c + KELVIN
        self.frost_engage_k = frost.engage_above_c + KELVIN
        self.valve = ExpansionValveModel(c.expansion_valve)
        self.cabin = CabinModel(c.cabin, self.t_amb, self.p_atm, c.ambient.solar_irradiance_w_per_m2)
        # Exact one-sub-step responses of the first-order lags.
        self.a_clutch = 1.0 - math.exp(-dt / c.compressor.clutch_time_constant_s)
        self.a_disp = 1.0 - math.exp(-dt / c.compressor.displacement_time_constant_s)
        self.a_fan = 1.0 - math.exp(-dt / c.fan.time_constant_s)
        self.a_bulb = 1.0 - math.exp(-dt / c.expansion_valve.txv_bulb_time_constant_s)
        self.a_sensor = 1.0 - math.exp(-dt / c.sensor.evaporator_air_time_constant_s)
        self.ags_step = c.front_end.ags_rate_per_s * dt
        self.state: list[float] = []
        self.time_s = 0.0

    # --- powertrain --------------------------------------------------------------------------

    def engine_speed_rpm(self, speed_mps: float) -> float:
        """Engine speed from vehicle speed through the gear schedule, never below idle."""
        pt = self.config.powertrain
        gear = bisect.bisect_right(pt.shift_speeds_mps, speed_mps)
        wheel_rpm = speed_mps / pt.wheel_radius_m * 60.0 / (2.0 * math.pi)
        return max(pt.idle_speed_rpm, wheel_rpm * pt.gear_ratios[gear] * pt.final_drive_ratio)

    def conditions(self, speed_mps: float) -> Conditions:
        """Compressor speed, condenser inlet air and front-end terms at vehicle speed ``speed_mps``."""
        rpm = self.engine_speed_rpm(speed_mps) * self.config.powertrain.compressor_pulley_ratio
        air_in_k = self.condenser.air_in_k(speed_mps)
        return Conditions(rpm, self.compressor.parasitic_power_w(rpm), air_in_k,
                          self.condenser.air_in_density_kg_per_m3(air_in_k),
                          self.front_end.at_speed(speed_mps))

    # --- initial state -----------------------------------------------------------------------

    def soaked_cabin(self) -> tuple[float, float]:
        """Cabin air and interior temperatures [K] after the engine-off soak (blower off)."""
        soak = self.config.soak
        return self.cabin.soaked(soak.presoak_cabin_temperature_c + KELVIN, soak.duration_s)

    def reset(self) -> None:
        """SC03 start: after the soak, refrigerant equalised at its soaked temperature, A/C off."""
        c = self.config
        tab = self.tables
        t_ref_soak = c.soak.refrigerant_temperature_c + KELVIN
        p0 = tab.saturation_pressure_kpa(t_ref_soak)
        sat = tab.saturation_row(p0)
        rho_l, rho_g = sat[1], sat[2]
        v_c, v_e = self.condenser.volume_m3, self.evaporator.volume_m3
        liquid_e = 0.5 * c.evaporator.liquid_fraction_dry_out  # liquid migrates to the condenser
        m_e = v_e * (liquid_e * rho_l + (1.0 - liquid_e) * rho_g)
        m_c = self.charge - m_e
        gamma_c = (rho_l - m_c / v_c) / (rho_l - rho_g)
        if not 0.0 < gamma_c < 1.0:
            # The condenser is two-phase (0 < void fraction < 1) only if it holds between its volume
            # of saturated vapour and its volume of saturated liquid, beside the evaporator's m_e.
            least_kg, most_kg = m_e + v_c * rho_g, m_e + v_c * rho_l
            problem = (f"too little for the evaporator's liquid inventory ({m_e:.3f} kg) and a condenser "
                       "holding vapour" if gamma_c >= 1.0 else
                       f"too much: the condenser ({c.condenser.core.refrigerant_volume_l:g} L) would be "
                       "filled with liquid")
            raise ConfigError(
                f"refrigerant.charge_kg = {self.charge:g} kg is {problem} at the soak state "
                f"({c.soak.refrigerant_temperature_c:g} degC); charges that fit this plant lie in "
                f"({least_kg:.3f}, {most_kg:.3f}) kg (condenser.core.refrigerant_volume_l and "
                "evaporator.core.refrigerant_volume_l move the range)")
        t_cab, t_int = self.soaked_cabin()
        ti_e = self.evaporator.air_in_k(t_cab)
        self.state = [p0, m_c, t_ref_soak, p0, t_ref_soak, t_cab, t_int, t_ref_soak, 0.0,
                      c.compressor.min_displacement_fraction, 0.0, 0.0, 0.0, ti_e, self.w_amb, 0.0, 0.0]
        self.time_s = 0.0

    # --- physics -----------------------------------------------------------------------------

    def _evaluate(self, s: list[float], at: Conditions) -> Evaluation:
        """All components at state ``s`` and the refrigerant balances joining them."""
        tab = self.tables
        p_c, p_e = s[P_C], s[P_E]
        if not (tab.p_min_kpa < p_e and p_c < tab.p_max_kpa and p_e < tab.p_max_kpa):
            raise NonPhysicalStateError(
                f"pressure off the property tables: p_c = {p_c:.0f} kPa, p_e = {p_e:.0f} kPa "
                f"(table {tab.p_min_kpa:.0f}-{tab.p_max_kpa:.0f} kPa)")
        sat_c = tab.saturation_row(p_c)
        sat_e = tab.saturation_row(p_e)
        front = self.front_end.flow(s[FAN], s[AGS], at.front_end)
        cond = self.condenser.state(sat_c, s[M_C], s[TW_C], at.condenser_air_in_k,
                                    front.condenser_air_flow_m3_per_s,
                                    at.condenser_air_density_kg_per_m3)
        evap = self.evaporator.state(sat_e, self.charge - s[M_C], s[TW_E], s[T_CAB], s[W_CAB])
        comp = self.compressor.flow(p_c, p_e, sat_e[0], evap.suction_temperature_k,
                                    evap.suction_density_kg_per_m3, evap.outlet_enthalpy_j_per_kg,
                                    s[DISP], s[CLUTCH], at.compressor_speed_rpm,
                                    at.compressor_parasitic_w)
        valve = self.valve.flow(p_c, p_e, sat_e[0], s[T_BULB], cond.outlet_density_kg_per_m3)
        cabin = self.cabin.rates(s[T_CAB], s[T_INT], s[W_CAB], evap.air_out_k,
                                 evap.air_mass_flow_kg_per_s, evap.air_in_humidity_ratio,
                                 evap.condensed_water_kg_per_kg_air)
        # Refrigerant mass and energy balances of the two volumes -> pressure rates (eq. 6).
        mdot_comp, mdot_valve = comp.flow_kg_per_s, valve.flow_kg_per_s
        h_valve = cond.outlet_enthalpy_j_per_kg
        du_c = mdot_comp * comp.discharge_enthalpy_j_per_kg - mdot_valve * h_valve \
            - cond.refrigerant_to_wall_w
        dm_c = mdot_comp - mdot_valve
        du_e = mdot_valve * h_valve + evap.wall_to_refrigerant_w \
            - mdot_comp * evap.outlet_enthalpy_j_per_kg
        dp_c = two_phase_pressure_rate_kpa_per_s(du_c, dm_c, cond.void_fraction, sat_c,
                                                 self.condenser.volume_m3)
        dp_e = two_phase_pressure_rate_kpa_per_s(du_e, -dm_c, evap.void_fraction, sat_e,
                                                 self.evaporator.volume_m3)
        return make_result(Evaluation, (front, cond, evap, comp, valve, cabin, dp_c, dm_c, dp_e))

    def stored_energy_j(self) -> float:
        """Internal energy of refrigerant (both volumes) and of the two walls [J]."""
        s = self.state
        cnd, evp = self.condenser, self.evaporator
        total = cnd.wall_heat_capacity_j_per_k * s[TW_C] + evp.wall_heat_capacity_j_per_k * s[TW_E]
        for p, m, v in ((s[P_C], s[M_C], cnd.volume_m3), (s[P_E], self.charge - s[M_C], evp.volume_m3)):
            total += stored_energy_j(self.tables.saturation_row(p), p, m, v)
        return total

    # --- control-step interface -------------------------------------------------------------

    def measure(self, speed_mps: float) -> Measurements:
        """Measurements y, x, theta at the present state for vehicle speed ``speed_mps``."""
        s = self.state
        at = self.conditions(speed_mps)
        e = self._evaluate(s, at)
        return Measurements(
            time_s=self.time_s, evaporator_air_out_k=s[T_SENSOR],
            total_power_w=e.compressor.shaft_power_w + e.front_end.fan_power_w
            + e.front_end.drag_power_w,
            condenser_pressure_kpa=s[P_C], evaporator_pressure_kpa=s[P_E],
            refrigerant_flow_kg_per_s=e.compressor.flow_if_engaged_kg_per_s,
            evaporator_air_flow_m3_per_s=self.config.blower.air_flow_m3_per_s,
            condenser_air_in_k=at.condenser_air_in_k, evaporator_air_in_k=e.evaporator.air_in_k,
            condenser_inlet_enthalpy_j_per_kg=e.compressor.discharge_enthalpy_j_per_kg,
            vehicle_speed_mps=speed_mps,
            compressor_inlet_enthalpy_j_per_kg=e.evaporator.outlet_enthalpy_j_per_kg)

    def diagnostics(self, speed_mps: float) -> dict[str, float]:
        """Internal signals at the present state (for trajectories and tests, not controllers)."""
        at = self.conditions(speed_mps)
        e = self._evaluate(self.state, at)
        cond, evap = e.condenser, e.evaporator
        return {"evaporator_air_out_k": evap.air_out_k,
                "suction_temperature_k": evap.suction_temperature_k,
                "superheat_k": evap.suction_temperature_k - self.tables.saturation_row(self.state[P_E])[0],
                "subcooling_k": cond.subcooling_k,
                "condenser_void_fraction": cond.void_fraction,
                "evaporator_void_fraction": evap.void_fraction,
                "condenser_air_flow_m3_per_s": e.front_end.condenser_air_flow_m3_per_s,
                "compressor_speed_rpm": at.compressor_speed_rpm,
                "condenser_heat_w": cond.air_heat_w, "evaporator_heat_w": evap.air_heat_w,
                "compressor_power_w": e.compressor.shaft_power_w,
                "fan_power_w": e.front_end.fan_power_w, "drag_power_w": e.front_end.drag_power_w,
                "refrigerant_flow_kg_per_s": e.compressor.flow_kg_per_s,
                "valve_flow_kg_per_s": e.valve.flow_kg_per_s}

    def advance(self, commands: Commands, speed_mps: float) -> StepRecord:
        """Integrate one 1-s control step holding ``commands`` and ``speed_mps``."""
        cm = self.config.compressor
        cutout_kpa, reset_kpa = cm.high_pressure_cutout_kpa, cm.high_pressure_reset_kpa
        s = self.state
        dt, n = self.dt, self.n_sub
        at = self.conditions(speed_mps)
        clutch_cmd = 1.0 if commands.clutch_command else 0.0
        fan_cmd = min(max(commands.fan_speed_command, 0.0), 1.0)
        ags_cmd = min(max(commands.ags_command, 0.0), 1.0)
        displacement = self.displacement.command
        setpoint = self.displacement.setpoint(commands.displacement_setpoint_offset_k)
        sensed = self.displacement_sensed
        frost_protection = self.frost_protection
        evaluate = self._evaluate
        a_bulb, a_disp, a_fan, a_clutch, a_sensor = (self.a_bulb, self.a_disp, self.a_fan,
                                                     self.a_clutch, self.a_sensor)
        ags_step = self.ags_step
        e_comp = e_fan = e_drag = e_cond = e_evap = e_fluid = m_comp = m_valve = 0.0
        t_out_e = s[T_SENSOR]
        for _ in range(n):
            e = evaluate(s, at)
            front, cond, evap, comp, cabin = e.front_end, e.condenser, e.evaporator, e.compressor, e.cabin
            t_out_e = evap.air_out_k
            # Built-in displacement PI with conditional-integration anti-windup.
            disp = displacement(s[sensed], setpoint, s[I_DISP])
            s[I_DISP] += disp.integrator_rate_per_s * dt
            s[P_C] += e.condenser_pressure_rate_kpa_per_s * dt
            s[M_C] += e.condenser_mass_rate_kg_per_s * dt
            s[TW_C] += cond.wall_rate_k_per_s * dt
            s[P_E] += e.evaporator_pressure_rate_kpa_per_s * dt
            s[TW_E] += evap.wall_rate_k_per_s * dt
            s[T_CAB] += cabin.air_k_per_s * dt
            s[T_INT] += cabin.interior_k_per_s * dt
            s[W_CAB] += cabin.humidity_ratio_per_s * dt
            s[T_BULB] += (evap.suction_temperature_k - s[T_BULB]) * a_bulb
            s[DISP] += (disp.fraction - s[DISP]) * a_disp
            s[FAN] += (fan_cmd - s[FAN]) * a_fan
            step = ags_cmd - s[AGS]
            s[AGS] += max(-ags_step, min(ags_step, step))
            # High-pressure safety switch: opens the clutch whatever the controller says.
            if s[P_C] > cutout_kpa:
                s[CUTOUT] = 1.0
            elif s[CUTOUT] and s[P_C] < reset_kpa:
                s[CUTOUT] = 0.0
            # Frost switch on the evaporator fin temperature: a latch with hysteresis.
            if frost_protection:
                if s[TW_E] < self.frost_release_k:
                    s[FROST_CUTOUT] = 1.0
                elif s[FROST_CUTOUT] and s[TW_E] > self.frost_engage_k:
                    s[FROST_CUTOUT] = 0.0
            s[CLUTCH] += (clutch_cmd * (1.0 - s[CUTOUT]) * (1.0 - s[FROST_CUTOUT]) - s[CLUTCH]) \
                * a_clutch
            s[T_SENSOR] += (t_out_e - s[T_SENSOR]) * a_sensor
            e_comp += comp.shaft_power_w
            e_fan += front.fan_power_w
            e_drag += front.drag_power_w
            e_cond += cond.air_heat_w
            e_evap += evap.air_heat_w
            e_fluid += comp.fluid_power_w
            m_comp += comp.flow_kg_per_s
            m_valve += e.valve.flow_kg_per_s
        if not all(math.isfinite(x) for x in s):
            raise NonPhysicalStateError(f"non-finite plant state at t = {self.time_s + 1:.0f} s")
        self.time_s += 1.0
        inv = 1.0 / n
        applied = clutch_cmd * (1.0 - s[CUTOUT]) * (1.0 - s[FROST_CUTOUT])
        return StepRecord(e_comp * inv, e_fan * inv, e_drag * inv, e_cond * inv, e_evap * inv,
                          e_fluid * inv, m_comp * inv, m_valve * inv, t_out_e, applied)
