"""The plant's compiled core: every component at one state, and the sub-step loop of a control step.

:func:`evaluate` composes the components' compiled physics (front end, condenser, evaporator,
compressor, expansion valve, cabin) at a state and joins them by the refrigerant mass and energy
balances; :func:`advance` integrates one 1-s control step of explicit-Euler sub-steps with the
displacement PI, the actuator lags and the safety latches. :func:`conditions` gives
what a vehicle speed fixes for a step and :func:`measure` what the sensors report.
:class:`plant.vehicle.VehiclePlant` packs the parameters once into one array (:data:`PLANT_FIELDS`
and each component's ``parameters`` after it) and calls these with the refrigerant tables and
the state vector in place.

numba compiles them with its on-disk cache (``cache=True``, plant/__init__.py), so a machine
compiles once (``acstudy bench --compile-cost`` states it); the arithmetic is the same
expression by expression as the interpreted plant it replaced, and the closed-loop results
equal its results bit for bit.

A non-physical state is reported by a status code (:data:`OK`, :data:`OFF_TABLE`,
:data:`CONDENSER_NOT_TWO_PHASE`, :data:`EVAPORATOR_NOT_TWO_PHASE`, :data:`NON_FINITE` after a step),
which the plant turns into
:class:`plant.errors.NonPhysicalStateError` with the offending values.
"""

from __future__ import annotations

import math

from numba import njit

from plant.cabin import cabin_rates
from plant.compressor import compressor_flow, displacement_command
from plant.expansion_valve import valve_flow
from plant.front_end import condenser_air_flow_m3_per_s, front_end_flow
from plant.heat_exchangers import (CD_VOLUME_M3, EV_VOLUME_M3, condenser_state, evaporator_state,
                                   two_phase_pressure_rate_kpa_per_s)
from plant.properties import air_density_kg_per_m3, saturation_row

# Indices of the state vector.
(P_C, M_C, TW_C, P_E, TW_E, T_CAB, T_INT, T_BULB, I_DISP, DISP, FAN, AGS, CLUTCH,
 T_SENSOR, W_CAB, CUTOUT, FROST_CUTOUT) = range(17)
N_STATES = 17

#: The one parameter array the kernels read (:meth:`plant.vehicle.VehiclePlant` packs it, one
#: array rather than one per component: each array argument costs a compiled call ~0.1 us).
#: It starts with these plant-level values; the ``*_at`` entries are where each block starts,
#: each block ending where the next starts: the components' ``parameters`` (front end, condenser,
#: evaporator, compressor, expansion valve, cabin), :data:`CONDITION_PARAMETERS`, the upshift
#: speeds [m/s] and the gear ratios of the powertrain.
PLANT_FIELDS = ("charge_kg", "table_min_kpa", "table_max_kpa", "table_inverse_step_per_kpa",
                "substep_s", "substeps", "bulb_response", "displacement_response", "fan_response",
                "clutch_response", "sensor_response", "ags_step", "cutout_kpa", "cutout_reset_kpa",
                "frost_protection", "frost_release_k", "frost_engage_k", "displacement_proportional_gain",
                "displacement_integral_gain", "displacement_min_fraction", "displacement_sensed_state",
                "blower_flow_m3_per_s", "front_end_at", "condenser_at", "evaporator_at", "compressor_at",
                "valve_at", "cabin_at", "conditions_at", "shift_speeds_at", "gear_ratios_at", "end_at")
(PL_CHARGE, PL_TABLE_MIN, PL_TABLE_MAX, PL_TABLE_INV_STEP, PL_SUBSTEP_S, PL_SUBSTEPS,
 PL_BULB_RESPONSE, PL_DISP_RESPONSE, PL_FAN_RESPONSE, PL_CLUTCH_RESPONSE, PL_SENSOR_RESPONSE,
 PL_AGS_STEP, PL_CUTOUT_KPA, PL_RESET_KPA, PL_FROST_PROTECTION, PL_FROST_RELEASE_K,
 PL_FROST_ENGAGE_K, PL_DISP_KP, PL_DISP_KI, PL_DISP_MIN, PL_DISP_SENSED, PL_BLOWER_FLOW,
 PL_FRONT_END_AT, PL_CONDENSER_AT, PL_EVAPORATOR_AT, PL_COMPRESSOR_AT, PL_VALVE_AT, PL_CABIN_AT,
 PL_CONDITIONS_AT, PL_SHIFT_SPEEDS_AT, PL_GEAR_RATIOS_AT, PL_END_AT) = range(len(PLANT_FIELDS))
#: The blocks after the plant-level values, in order (their ``*_at`` fields follow each other).
PARAMETER_BLOCKS = ("front_end", "condenser", "evaporator", "compressor", "valve", "cabin", "conditions",
                    "shift_speeds", "gear_ratios")


@njit(cache=True, error_model="numpy")
def block(params, at_field):
    """The parameter block starting at ``params[at_field]`` (a view)."""
    return params[int(params[at_field]):int(params[at_field + 1])]

#: Entries of the array :func:`conditions` reads (:meth:`plant.vehicle.VehiclePlant` builds it):
#: the powertrain, the engaged compressor's drag, the condenser face air and the front end.
CONDITION_PARAMETERS = ("idle_speed_rpm", "wheel_radius_m", "final_drive_ratio", "compressor_pulley_ratio",
                        "min_stroke_drag_torque_n_m", "clutch_coil_power_w", "ambient_k",
                        "underhood_recirculation_rise_k", "recirculation_reference_speed_mps",
                        "ambient_pressure_kpa", "ambient_density_kg_per_m3", "frontal_area_m2")
(CP_IDLE_RPM, CP_WHEEL_RADIUS_M, CP_FINAL_DRIVE, CP_PULLEY_RATIO, CP_DRAG_TORQUE_N_M, CP_COIL_POWER_W,
 CP_AMBIENT_K, CP_RECIRCULATION_RISE_K, CP_RECIRCULATION_SPEED_MPS, CP_AMBIENT_PRESSURE_KPA,
 CP_AMBIENT_DENSITY, CP_FRONTAL_AREA_M2) = range(len(CONDITION_PARAMETERS))

#: Entries of the per-control-step conditions array (what one vehicle speed fixes).
CONDITION_FIELDS = ("compressor_speed_rpm", "compressor_parasitic_w", "condenser_air_in_k",
                    "condenser_air_density_kg_per_m3", "speed_mps", "closed_off_flow_m3_per_s",
                    "drag_power_per_cd_w")
(CN_RPM, CN_PARASITIC, CN_AIR_IN, CN_AIR_DENSITY, CN_SPEED, CN_CLOSED_OFF, CN_DRAG_PER_CD) = range(7)

#: Signals :func:`evaluate` writes, in order.
SIGNAL_FIELDS = ("condenser_air_flow_m3_per_s", "fan_power_w", "drag_power_w",
                 "condenser_void_fraction", "condenser_outlet_enthalpy_j_per_kg", "subcooling_k",
                 "condenser_heat_w", "condenser_wall_rate_k_per_s",
                 "evaporator_void_fraction", "superheat_k", "suction_temperature_k",
                 "evaporator_outlet_enthalpy_j_per_kg", "evaporator_air_in_k", "evaporator_air_out_k",
                 "evaporator_heat_w", "evaporator_wall_rate_k_per_s",
                 "flow_if_engaged_kg_per_s", "refrigerant_flow_kg_per_s", "discharge_enthalpy_j_per_kg",
                 "fluid_power_w", "compressor_power_w", "valve_flow_kg_per_s",
                 "cabin_air_rate_k_per_s", "cabin_interior_rate_k_per_s", "cabin_humidity_rate_per_s",
                 "condenser_pressure_rate_kpa_per_s", "condenser_mass_rate_kg_per_s",
                 "evaporator_pressure_rate_kpa_per_s", "evaporator_saturation_k", "status_value")
(SG_Q_C, SG_FAN_POWER, SG_DRAG_POWER, SG_COND_VOID, SG_COND_H_OUT, SG_SUBCOOLING, SG_COND_HEAT,
 SG_COND_WALL_RATE, SG_EVAP_VOID, SG_SUPERHEAT, SG_SUCTION_T, SG_EVAP_H_OUT, SG_EVAP_AIR_IN,
 SG_EVAP_AIR_OUT, SG_EVAP_HEAT, SG_EVAP_WALL_RATE, SG_FLOW_IF_ENGAGED, SG_FLOW, SG_DISCHARGE_H,
 SG_FLUID_POWER, SG_COMPRESSOR_POWER, SG_VALVE_FLOW, SG_CABIN_AIR_RATE, SG_CABIN_INTERIOR_RATE,
 SG_CABIN_HUMIDITY_RATE, SG_DP_C, SG_DM_C, SG_DP_E, SG_EVAP_SATURATION_K, SG_STATUS_VALUE) = range(len(SIGNAL_FIELDS))
N_SIGNALS = len(SIGNAL_FIELDS)

#: Fields of the per-control-step record :func:`advance` writes, those of
#: :class:`plant.interface.StepRecord` in its order: powers and heats are step means, the rest
#: at step end.
RECORD_FIELDS = ("compressor_power_w", "fan_power_w", "drag_power_w", "condenser_heat_w",
                 "evaporator_heat_w", "refrigerant_work_w", "compressor_flow_kg_per_s",
                 "valve_flow_kg_per_s", "evaporator_air_out_k", "clutch_applied", "clutch_engagement",
                 "fan_speed", "ags_opening", "displacement_fraction", "cabin_air_k",
                 "high_pressure_cutout_open", "frost_cutout_open")

#: Status codes of :func:`evaluate` and :func:`advance`.
OK, OFF_TABLE, CONDENSER_NOT_TWO_PHASE, EVAPORATOR_NOT_TWO_PHASE, NON_FINITE = range(5)


@njit(cache=True, error_model="numpy")
def conditions(params, speed_mps, out):
    """What vehicle speed ``speed_mps`` fixes for a control step, into ``out``
    (:data:`CONDITION_FIELDS`)."""
    cp = block(params, PL_CONDITIONS_AT)
    shift_speeds_mps = block(params, PL_SHIFT_SPEEDS_AT)
    gear_ratios = block(params, PL_GEAR_RATIOS_AT)
    # Engine speed through the gear schedule (the gear is the number of upshift speeds passed),
    # never below idle; the compressor turns at the pulley ratio.
    gear = 0
    while gear < shift_speeds_mps.shape[0] and shift_speeds_mps[gear] <= speed_mps:
        gear += 1
    wheel_rpm = speed_mps / cp[CP_WHEEL_RADIUS_M] * 60.0 / (2.0 * math.pi)
    rpm = max(cp[CP_IDLE_RPM], wheel_rpm * gear_ratios[gear] * cp[CP_FINAL_DRIVE]) * cp[CP_PULLEY_RATIO]
    out[CN_RPM] = rpm
    # An engaged compressor's drag whatever its stroke: friction torque x speed (rpm -> rad/s
    # by pi / 30) and the clutch coil.
    out[CN_PARASITIC] = cp[CP_DRAG_TORQUE_N_M] * rpm * math.pi / 30.0 + cp[CP_COIL_POWER_W]
    # Condenser face air: ambient plus hot-air recirculation at low speed.
    air_in_k = cp[CP_AMBIENT_K] + cp[CP_RECIRCULATION_RISE_K] / (1.0 + speed_mps / cp[CP_RECIRCULATION_SPEED_MPS])
    out[CN_AIR_IN] = air_in_k
    out[CN_AIR_DENSITY] = air_density_kg_per_m3(air_in_k, cp[CP_AMBIENT_PRESSURE_KPA])
    out[CN_SPEED] = speed_mps
    out[CN_CLOSED_OFF] = condenser_air_flow_m3_per_s(0.0, 0.0, speed_mps)
    # 1/2 rho_a A_fr v^3: eq. (9)'s drag power per unit Delta C_d.
    # (math.pow as Python's float ** int: the same rounding as the interpreted plant had.)
    out[CN_DRAG_PER_CD] = 0.5 * cp[CP_AMBIENT_DENSITY] * cp[CP_FRONTAL_AREA_M2] * math.pow(speed_mps, 3.0)


@njit(cache=True, error_model="numpy")
def evaluate(s, plant_p, rows, rise_table, rise_grid, at, out):
    """All components at state ``s`` and the refrigerant balances joining them, into ``out``
    (:data:`SIGNAL_FIELDS`); returns a status code (the void fraction that left (0, 1) in
    ``out[SG_STATUS_VALUE]``). ``plant_p`` is the packed parameter array (:data:`PLANT_FIELDS`)."""
    front_p, cond_p = block(plant_p, PL_FRONT_END_AT), block(plant_p, PL_CONDENSER_AT)
    evap_p, comp_p = block(plant_p, PL_EVAPORATOR_AT), block(plant_p, PL_COMPRESSOR_AT)
    valve_p, cabin_p = block(plant_p, PL_VALVE_AT), block(plant_p, PL_CABIN_AT)
    p_c, p_e = s[P_C], s[P_E]
    if not (plant_p[PL_TABLE_MIN] < p_e and p_c < plant_p[PL_TABLE_MAX] and p_e < plant_p[PL_TABLE_MAX]):
        return OFF_TABLE
    sat_c = saturation_row(rows, plant_p[PL_TABLE_MIN], plant_p[PL_TABLE_INV_STEP], p_c)
    sat_e = saturation_row(rows, plant_p[PL_TABLE_MIN], plant_p[PL_TABLE_INV_STEP], p_e)
    q_c, w_fan, w_drag = front_end_flow(front_p, s[FAN], s[AGS], at[CN_SPEED], at[CN_CLOSED_OFF],
                                        at[CN_DRAG_PER_CD])
    cond = condenser_state(cond_p, sat_c, s[M_C], s[TW_C], at[CN_AIR_IN], q_c, at[CN_AIR_DENSITY])
    if not 0.0 < cond.void_fraction < 1.0:
        out[SG_STATUS_VALUE] = cond.void_fraction
        return CONDENSER_NOT_TWO_PHASE
    evap = evaporator_state(evap_p, sat_e, plant_p[PL_CHARGE] - s[M_C], s[TW_E], s[T_CAB], s[W_CAB])
    if not 0.0 < evap.void_fraction < 1.0:
        out[SG_STATUS_VALUE] = evap.void_fraction
        return EVAPORATOR_NOT_TWO_PHASE
    comp = compressor_flow(comp_p, rise_table, rise_grid, p_c, p_e, sat_e.t_sat_k, evap.suction_temperature_k,
                           evap.suction_density_kg_per_m3, evap.outlet_enthalpy_j_per_kg,
                           s[DISP], s[CLUTCH], at[CN_RPM], at[CN_PARASITIC])
    valve = valve_flow(valve_p, p_c, p_e, sat_e.t_sat_k, s[T_BULB], cond.outlet_density_kg_per_m3)
    cabin = cabin_rates(cabin_p, s[T_CAB], s[T_INT], s[W_CAB], evap.air_out_k, evap.air_mass_flow_kg_per_s,
                        evap.air_in_humidity_ratio, evap.condensed_water_kg_per_kg_air)
    # Refrigerant mass and energy balances of the two volumes -> pressure rates (eq. 6).
    mdot_comp, mdot_valve = comp.flow_kg_per_s, valve.flow_kg_per_s
    h_valve = cond.outlet_enthalpy_j_per_kg
    du_c = mdot_comp * comp.discharge_enthalpy_j_per_kg - mdot_valve * h_valve - cond.refrigerant_to_wall_w
    dm_c = mdot_comp - mdot_valve
    du_e = mdot_valve * h_valve + evap.wall_to_refrigerant_w - mdot_comp * evap.outlet_enthalpy_j_per_kg
    out[SG_Q_C], out[SG_FAN_POWER], out[SG_DRAG_POWER] = q_c, w_fan, w_drag
    out[SG_COND_VOID], out[SG_COND_H_OUT] = cond.void_fraction, cond.outlet_enthalpy_j_per_kg
    out[SG_SUBCOOLING], out[SG_COND_HEAT], out[SG_COND_WALL_RATE] = cond.subcooling_k, cond.air_heat_w, cond.wall_rate_k_per_s
    out[SG_EVAP_VOID], out[SG_SUPERHEAT] = evap.void_fraction, evap.superheat_k
    out[SG_SUCTION_T], out[SG_EVAP_H_OUT] = evap.suction_temperature_k, evap.outlet_enthalpy_j_per_kg
    out[SG_EVAP_AIR_IN], out[SG_EVAP_AIR_OUT] = evap.air_in_k, evap.air_out_k
    out[SG_EVAP_HEAT], out[SG_EVAP_WALL_RATE] = evap.air_heat_w, evap.wall_rate_k_per_s
    out[SG_FLOW_IF_ENGAGED], out[SG_FLOW] = comp.flow_if_engaged_kg_per_s, comp.flow_kg_per_s
    out[SG_DISCHARGE_H], out[SG_FLUID_POWER] = comp.discharge_enthalpy_j_per_kg, comp.fluid_power_w
    out[SG_COMPRESSOR_POWER], out[SG_VALVE_FLOW] = comp.shaft_power_w, valve.flow_kg_per_s
    out[SG_CABIN_AIR_RATE], out[SG_CABIN_INTERIOR_RATE], out[SG_CABIN_HUMIDITY_RATE] = cabin
    out[SG_DP_C] = two_phase_pressure_rate_kpa_per_s(du_c, dm_c, cond.void_fraction, sat_c, cond_p[CD_VOLUME_M3])
    out[SG_DM_C] = dm_c
    out[SG_DP_E] = two_phase_pressure_rate_kpa_per_s(du_e, -dm_c, evap.void_fraction, sat_e, evap_p[EV_VOLUME_M3])
    out[SG_EVAP_SATURATION_K] = sat_e.t_sat_k
    return OK


@njit(cache=True, error_model="numpy")
def advance(s, plant_p, rows, rise_table, rise_grid, at, clutch_cmd, fan_cmd, ags_cmd, setpoint, signals,
            record):
    """Integrate one control step in place on ``s`` holding the commands (clutch 0/1, fan and
    AGS clamped to [0, 1], the displacement set-point) and the conditions ``at``; writes
    :data:`RECORD_FIELDS` into ``record`` and returns a status code (``signals`` holds the
    failing evaluation's values)."""
    dt = plant_p[PL_SUBSTEP_S]
    n = int(plant_p[PL_SUBSTEPS])
    a_bulb, a_disp, a_fan = plant_p[PL_BULB_RESPONSE], plant_p[PL_DISP_RESPONSE], plant_p[PL_FAN_RESPONSE]
    a_clutch, a_sensor, ags_step = plant_p[PL_CLUTCH_RESPONSE], plant_p[PL_SENSOR_RESPONSE], plant_p[PL_AGS_STEP]
    cutout_kpa, reset_kpa = plant_p[PL_CUTOUT_KPA], plant_p[PL_RESET_KPA]
    frost_protection = plant_p[PL_FROST_PROTECTION] != 0.0
    sensed = int(plant_p[PL_DISP_SENSED])
    e_comp = e_fan = e_drag = e_cond = e_evap = e_fluid = m_comp = m_valve = 0.0
    t_out_e = s[T_SENSOR]
    for _ in range(n):
        status = evaluate(s, plant_p, rows, rise_table, rise_grid, at, signals)
        if status != OK:
            return status
        t_out_e = signals[SG_EVAP_AIR_OUT]
        # Built-in displacement PI with conditional-integration anti-windup.
        fraction, integrator_rate = displacement_command(plant_p[PL_DISP_KP], plant_p[PL_DISP_KI],
                                                         plant_p[PL_DISP_MIN], s[sensed], setpoint, s[I_DISP])
        s[I_DISP] += integrator_rate * dt
        s[P_C] += signals[SG_DP_C] * dt
        s[M_C] += signals[SG_DM_C] * dt
        s[TW_C] += signals[SG_COND_WALL_RATE] * dt
        s[P_E] += signals[SG_DP_E] * dt
        s[TW_E] += signals[SG_EVAP_WALL_RATE] * dt
        s[T_CAB] += signals[SG_CABIN_AIR_RATE] * dt
        s[T_INT] += signals[SG_CABIN_INTERIOR_RATE] * dt
        s[W_CAB] += signals[SG_CABIN_HUMIDITY_RATE] * dt
        s[T_BULB] += (signals[SG_SUCTION_T] - s[T_BULB]) * a_bulb
        s[DISP] += (fraction - s[DISP]) * a_disp
        s[FAN] += (fan_cmd - s[FAN]) * a_fan
        step = ags_cmd - s[AGS]
        s[AGS] += max(-ags_step, min(ags_step, step))
        # High-pressure safety switch: opens the clutch whatever the controller says.
        if s[P_C] > cutout_kpa:
            s[CUTOUT] = 1.0
        elif s[CUTOUT] != 0.0 and s[P_C] < reset_kpa:
            s[CUTOUT] = 0.0
        # Frost switch on the evaporator fin temperature: a latch with hysteresis.
        if frost_protection:
            if s[TW_E] < plant_p[PL_FROST_RELEASE_K]:
                s[FROST_CUTOUT] = 1.0
            elif s[FROST_CUTOUT] != 0.0 and s[TW_E] > plant_p[PL_FROST_ENGAGE_K]:
                s[FROST_CUTOUT] = 0.0
        s[CLUTCH] += (clutch_cmd * (1.0 - s[CUTOUT]) * (1.0 - s[FROST_CUTOUT]) - s[CLUTCH]) * a_clutch
        s[T_SENSOR] += (t_out_e - s[T_SENSOR]) * a_sensor
        e_comp += signals[SG_COMPRESSOR_POWER]
        e_fan += signals[SG_FAN_POWER]
        e_drag += signals[SG_DRAG_POWER]
        e_cond += signals[SG_COND_HEAT]
        e_evap += signals[SG_EVAP_HEAT]
        e_fluid += signals[SG_FLUID_POWER]
        m_comp += signals[SG_FLOW]
        m_valve += signals[SG_VALVE_FLOW]
    inv = 1.0 / n
    record[0], record[1], record[2] = e_comp * inv, e_fan * inv, e_drag * inv
    record[3], record[4], record[5] = e_cond * inv, e_evap * inv, e_fluid * inv
    record[6], record[7], record[8] = m_comp * inv, m_valve * inv, t_out_e
    record[9] = clutch_cmd * (1.0 - s[CUTOUT]) * (1.0 - s[FROST_CUTOUT])
    record[10], record[11], record[12], record[13] = s[CLUTCH], s[FAN], s[AGS], s[DISP]
    record[14], record[15], record[16] = s[T_CAB], s[CUTOUT], s[FROST_CUTOUT]
    for i in range(s.shape[0]):
        if not math.isfinite(s[i]):
            return NON_FINITE
    return OK


#: Entries :func:`measure` writes: :class:`plant.interface.Measurements` in its order.
MEASUREMENT_FIELDS = ("time_s", "evaporator_air_out_k", "total_power_w", "condenser_pressure_kpa",
                      "evaporator_pressure_kpa", "refrigerant_flow_kg_per_s", "evaporator_air_flow_m3_per_s",
                      "condenser_air_in_k", "evaporator_air_in_k", "condenser_inlet_enthalpy_j_per_kg",
                      "vehicle_speed_mps", "compressor_inlet_enthalpy_j_per_kg")


@njit(cache=True, error_model="numpy")
def measure(s, plant_p, rows, rise_table, rise_grid, time_s, speed_mps, at, signals, out):
    """What the sensors report at state ``s`` and vehicle speed ``speed_mps``: the conditions of
    that speed into ``at``, every signal into ``signals`` and :data:`MEASUREMENT_FIELDS` into
    ``out``; returns :func:`evaluate`'s status code."""
    conditions(plant_p, speed_mps, at)
    status = evaluate(s, plant_p, rows, rise_table, rise_grid, at, signals)
    if status != OK:
        return status
    out[0], out[1] = time_s, s[T_SENSOR]
    out[2] = signals[SG_COMPRESSOR_POWER] + signals[SG_FAN_POWER] + signals[SG_DRAG_POWER]
    out[3], out[4], out[5] = s[P_C], s[P_E], signals[SG_FLOW_IF_ENGAGED]
    out[6], out[7], out[8] = plant_p[PL_BLOWER_FLOW], at[CN_AIR_IN], signals[SG_EVAP_AIR_IN]
    out[9], out[10], out[11] = signals[SG_DISCHARGE_H], speed_mps, signals[SG_EVAP_H_OUT]
    return OK
