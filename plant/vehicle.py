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
cabin), each a compiled function on its model's ``parameters`` array; :mod:`plant.kernel` composes
them, joins them by the refrigerant mass and energy balances and runs the sub-step loop. This
module packs the parameters and tables into arrays once, holds the state vector and turns the
kernel's status codes into errors.

Integration: explicit Euler with ``simulation.substeps_per_second`` sub-steps per 1-s control
step; first-order actuators use their exact discrete response. Units: pressure kPa, temperature
K, enthalpy J/kg, power W, mass kg.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from plant import kernel
from plant.cabin import CabinModel
from plant.compressor import CompressorModel, DisplacementController
from plant.configuration import ConfigError
from plant.errors import NonPhysicalStateError
from plant.expansion_valve import ExpansionValveModel
from plant.front_end import FrontEndModel, condenser_air_flow_m3_per_s, drag_coefficient_increase
from plant.heat_exchangers import CondenserModel, EvaporatorModel, stored_energy_j
from plant.interface import Commands, Measurements, StepRecord
from plant.kernel import (AGS, CLUTCH, CUTOUT, DISP, FAN, FROST_CUTOUT, I_DISP, M_C, P_C, P_E, T_BULB,
                          T_CAB, T_INT, T_SENSOR, TW_C, TW_E, W_CAB)
from plant.parameters import PlantConfig
from plant.properties import KELVIN, air_density_kg_per_m3, humidity_ratio, refrigerant_tables

__all__ = ["AGS", "CLUTCH", "CUTOUT", "DISP", "FAN", "FROST_CUTOUT", "I_DISP", "M_C", "P_C", "P_E",
           "T_BULB", "T_CAB", "T_INT", "T_SENSOR", "TW_C", "TW_E", "W_CAB", "KELVIN", "STATE_NAMES", "NonPhysicalStateError", "StepRecord", "VehiclePlant",
           "condenser_air_flow_m3_per_s", "drag_coefficient_increase"]

STATE_NAMES = ("condenser_pressure_kpa", "condenser_refrigerant_mass_kg", "condenser_wall_k",
               "evaporator_pressure_kpa", "evaporator_wall_k", "cabin_air_k", "cabin_interior_k",
               "txv_bulb_k", "displacement_integrator", "displacement_fraction",
               "fan_speed", "ags_opening", "clutch_engagement", "evaporator_air_sensor_k",
               "cabin_humidity_ratio", "high_pressure_cutout_open", "frost_cutout_open")


class Conditions(NamedTuple):
    """What one vehicle speed fixes for a whole control step."""
    compressor_speed_rpm: float
    compressor_parasitic_w: float
    condenser_air_in_k: float
    condenser_air_density_kg_per_m3: float
    speed_mps: float
    closed_off_flow_m3_per_s: float  # Q_c with the fan off and the AGS closed
    drag_power_per_cd_w: float  # 1/2 rho_a A_fr v^3, eq. (9) without Delta C_d


class VehiclePlant:
    """The vehicle A/C plant (a :class:`plant.interface.Plant`). ``reset()``, then per second
    ``measure(v)`` and ``advance(u, v)``."""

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
        self.reference_k = c.displacement_control.evaporator_air_reference_c + KELVIN
        self.front_end = FrontEndModel(c.fan, c.front_end, air_density_kg_per_m3(self.t_amb, self.p_atm))
        self.condenser = CondenserModel(c.condenser)
        self.evaporator = EvaporatorModel(c.evaporator, c.blower.air_flow_m3_per_s,
                                          c.blower.recirculation_fraction, self.t_amb, self.w_amb,
                                          self.p_atm)
        self.compressor = CompressorModel(c.compressor)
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
        cm, disp = c.compressor, self.displacement
        tab = self.tables
        values = {"charge_kg": self.charge, "table_min_kpa": tab.p_min_kpa, "table_max_kpa": tab.p_max_kpa,
                  "table_inverse_step_per_kpa": tab.inverse_step_per_kpa, "substep_s": dt,
                  "substeps": self.n_sub, "bulb_response": self.a_bulb, "displacement_response": self.a_disp,
                  "fan_response": self.a_fan, "clutch_response": self.a_clutch,
                  "sensor_response": self.a_sensor, "ags_step": self.ags_step,
                  "cutout_kpa": cm.high_pressure_cutout_kpa, "cutout_reset_kpa": cm.high_pressure_reset_kpa,
                  "frost_protection": 1.0 if self.frost_protection else 0.0,
                  "frost_release_k": self.frost_release_k, "frost_engage_k": self.frost_engage_k,
                  "displacement_proportional_gain": disp.proportional_gain,
                  "displacement_integral_gain": disp.integral_gain,
                  "displacement_min_fraction": disp.min_fraction,
                  "displacement_sensed_state": self.displacement_sensed}
        pt = c.powertrain
        condition_values = {
            "idle_speed_rpm": pt.idle_speed_rpm, "wheel_radius_m": pt.wheel_radius_m,
            "final_drive_ratio": pt.final_drive_ratio, "compressor_pulley_ratio": pt.compressor_pulley_ratio,
            "min_stroke_drag_torque_n_m": cm.min_stroke_drag_torque_n_m, "clutch_coil_power_w": cm.clutch_coil_power_w,
            "ambient_k": self.t_amb, "underhood_recirculation_rise_k": c.condenser.underhood_recirculation_rise_k,
            "recirculation_reference_speed_mps": c.condenser.recirculation_reference_speed_mps,
            "ambient_pressure_kpa": self.p_atm, "ambient_density_kg_per_m3": self.front_end.ambient_density_kg_per_m3,
            "frontal_area_m2": self.front_end.frontal_area_m2}
        blocks = {"front_end": self.front_end.parameters, "condenser": self.condenser.parameters,
                  "evaporator": self.evaporator.parameters, "compressor": self.compressor.parameters,
                  "valve": self.valve.parameters, "cabin": self.cabin.parameters,
                  "conditions": np.array([condition_values[k] for k in kernel.CONDITION_PARAMETERS], dtype=float),
                  "shift_speeds": np.array(pt.shift_speeds_mps, dtype=float),
                  "gear_ratios": np.array(pt.gear_ratios, dtype=float)}
        values["blower_flow_m3_per_s"] = c.blower.air_flow_m3_per_s
        start = len(kernel.PLANT_FIELDS)
        for name in kernel.PARAMETER_BLOCKS:
            values[f"{name}_at"] = start
            start += len(blocks[name])
        values["end_at"] = start
        # What the compiled kernels read: the packed parameters (kernel.PLANT_FIELDS) and the
        # refrigerant tables.
        self.parameters = np.concatenate([np.array([values[k] for k in kernel.PLANT_FIELDS], dtype=float)]
                                         + [blocks[name] for name in kernel.PARAMETER_BLOCKS])
        self._arrays = (self.parameters, tab.rows, tab.isentropic_rise_table, tab.isentropic_grid)
        self._signals = np.zeros(kernel.N_SIGNALS)
        self._record = np.zeros(len(kernel.RECORD_FIELDS))
        self._measured = np.zeros(len(kernel.MEASUREMENT_FIELDS))
        self._state = np.zeros(kernel.N_STATES)
        self._conditions_speed = float("nan")   # the speed ``_conditions`` is for
        self._conditions = np.zeros(len(kernel.CONDITION_FIELDS))
        self.time_s = 0.0

    @property
    def state(self) -> np.ndarray:
        """The state vector (:data:`STATE_NAMES`), advanced in place."""
        return self._state

    @state.setter
    def state(self, values) -> None:
        self._state = np.array(values, dtype=float)

    # --- per-step conditions -------------------------------------------------------------

    def conditions(self, speed_mps: float) -> Conditions:
        """Compressor speed, condenser inlet air and front-end terms at vehicle speed ``speed_mps``
        (compiled: :func:`plant.kernel.conditions`)."""
        out = np.empty(len(kernel.CONDITION_FIELDS))
        kernel.conditions(self.parameters, float(speed_mps), out)
        return Conditions(*out.tolist())

    def _condition_array(self, speed_mps: float) -> np.ndarray:
        """:meth:`conditions` as the kernel's array, computed again only for a new speed (measure
        computes it for its speed, and advance at that speed reuses it)."""
        if speed_mps != self._conditions_speed:
            self._conditions_speed = speed_mps
            kernel.conditions(self.parameters, speed_mps, self._conditions)
        return self._conditions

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
        rho_l, rho_g = sat.rho_l, sat.rho_g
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

    def _raise_for(self, status: int, s: np.ndarray) -> None:
        """The error a kernel status code stands for (nothing for OK)."""
        if status == kernel.NON_FINITE:
            raise NonPhysicalStateError(f"non-finite plant state at t = {self.time_s + 1:.0f} s")
        if status == kernel.OFF_TABLE:
            tab = self.tables
            raise NonPhysicalStateError(
                f"pressure off the property tables: p_c = {s[P_C]:.0f} kPa, p_e = {s[P_E]:.0f} kPa "
                f"(table {tab.p_min_kpa:.0f}-{tab.p_max_kpa:.0f} kPa)")
        if status in (kernel.CONDENSER_NOT_TWO_PHASE, kernel.EVAPORATOR_NOT_TWO_PHASE):
            name = "condenser" if status == kernel.CONDENSER_NOT_TWO_PHASE else "evaporator"
            gamma = self._signals[kernel.SG_STATUS_VALUE]
            raise NonPhysicalStateError(f"{name} left the two-phase region: void fraction {gamma:.3f}")

    def signals(self, speed_mps: float) -> dict[str, float]:
        """Every component's signal at the present state (:data:`plant.kernel.SIGNAL_FIELDS`)."""
        out = self._signals
        status = kernel.evaluate(self._state, *self._arrays, self._condition_array(speed_mps), out)
        self._raise_for(status, self._state)
        return dict(zip(kernel.SIGNAL_FIELDS[:-1], out[:-1].tolist()))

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
        status = kernel.measure(self._state, *self._arrays, self.time_s, speed_mps, self._conditions,
                                self._signals, self._measured)
        self._conditions_speed = speed_mps
        if status != kernel.OK:
            self._raise_for(status, self._state)
        return Measurements(*self._measured.tolist())

    def diagnostics(self, speed_mps: float) -> dict[str, float]:
        """Internal signals at the present state (for trajectories and tests, not controllers)."""
        e = self.signals(speed_mps)
        return {"evaporator_air_out_k": e["evaporator_air_out_k"],
                "suction_temperature_k": e["suction_temperature_k"],
                "superheat_k": e["suction_temperature_k"] - e["evaporator_saturation_k"],
                "subcooling_k": e["subcooling_k"],
                "condenser_void_fraction": e["condenser_void_fraction"],
                "evaporator_void_fraction": e["evaporator_void_fraction"],
                "condenser_air_flow_m3_per_s": e["condenser_air_flow_m3_per_s"],
                "compressor_speed_rpm": float(self._condition_array(speed_mps)[kernel.CN_RPM]),
                "condenser_heat_w": e["condenser_heat_w"], "evaporator_heat_w": e["evaporator_heat_w"],
                "compressor_power_w": e["compressor_power_w"],
                "fan_power_w": e["fan_power_w"], "drag_power_w": e["drag_power_w"],
                "refrigerant_flow_kg_per_s": e["refrigerant_flow_kg_per_s"],
                "valve_flow_kg_per_s": e["valve_flow_kg_per_s"]}

    def advance(self, commands: Commands, speed_mps: float) -> StepRecord:
        """Integrate one 1-s control step holding ``commands`` and ``speed_mps``."""
        s = self._state
        clutch_cmd = 1.0 if commands.clutch_command else 0.0
        fan_cmd = min(max(commands.fan_speed_command, 0.0), 1.0)
        ags_cmd = min(max(commands.ags_command, 0.0), 1.0)
        setpoint = float(self.displacement.setpoint(commands.displacement_setpoint_offset_k))
        status = kernel.advance(s, *self._arrays, self._condition_array(speed_mps), clutch_cmd,
                                fan_cmd, ags_cmd, setpoint, self._signals, self._record)
        if status != kernel.OK:
            self._raise_for(status, s)
        self.time_s += 1.0
        return StepRecord(*self._record.tolist())
