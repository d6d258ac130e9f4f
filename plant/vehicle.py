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
  anti-windup on the sensed evaporator air-out temperature;
* condenser air flow from the paper's eq. (7), fan power from fan laws, underhood drag
  (eq. 9) bounded by the ram-drag limit, hot-air recirculation at low speed;
* blower with recirculation, latent load on the evaporator, a two-node cabin with solar,
  ambient and occupant loads, a 10-minute engine-off soak before the cycle;
* actuator realism: fan spin-up lag, AGS rate limit, clutch engagement lag, sensor lag.

Integration: explicit Euler with ``simulation.substeps_per_second`` sub-steps per 1-s control
step; first-order actuators use their exact discrete response. Units: pressure kPa, temperature
K, enthalpy J/kg, power W, mass kg.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from plant.interface import Commands, Measurements
from plant.parameters import PlantConfig
from plant.properties import (AIR_SPECIFIC_HEAT_J_PER_KG_K, WATER_LATENT_HEAT_J_PER_KG,
                              air_density_kg_per_m3, humidity_ratio, refrigerant_tables,
                              water_saturation_pressure_kpa, WATER_AIR_MOLAR_RATIO)

KELVIN = 273.15

# Paper eq. (7): condenser air flow Q_c [m3/s] from fan N_hat, vehicle speed v [m/s], AGS X.
Q_C_FAN = 0.07722
Q_C_SPEED = 0.01057
Q_C_SPEED_SQ = 4.913e-5
Q_C_AGS_FAN = 0.2039
Q_C_AGS_SPEED = 0.002671

# Indices of the state vector.
(P_C, M_C, TW_C, P_E, TW_E, T_CAB, T_INT, T_BULB, I_DISP, DISP, FAN, AGS, CLUTCH,
 T_SENSOR, W_CAB, CUTOUT) = range(16)
STATE_NAMES = ("condenser_pressure_kpa", "condenser_refrigerant_mass_kg", "condenser_wall_k",
               "evaporator_pressure_kpa", "evaporator_wall_k", "cabin_air_k", "cabin_interior_k",
               "txv_bulb_k", "displacement_integrator", "displacement_fraction",
               "fan_speed", "ags_opening", "clutch_engagement", "evaporator_air_sensor_k",
               "cabin_humidity_ratio", "high_pressure_cutout_open")


class NonPhysicalStateError(ValueError):
    """The plant left the region its physics covers (a pressure off the tables, a heat
    exchanger all liquid or all vapour, a non-finite value)."""


def condenser_air_flow_m3_per_s(fan_speed: float, ags_opening: float, speed_mps: float) -> float:
    """Condenser air flow Q_c [m3/s], paper eq. (7)."""
    return (Q_C_FAN * fan_speed + Q_C_SPEED * speed_mps + Q_C_SPEED_SQ * speed_mps * speed_mps
            + Q_C_AGS_FAN * ags_opening * fan_speed + Q_C_AGS_SPEED * ags_opening * speed_mps)


def drag_coefficient_increase(air_flow_m3_per_s: float, closed_off_flow_m3_per_s: float,
                              speed_mps: float, frontal_area_m2: float,
                              momentum_loss_fraction: float) -> float:
    """Delta C_d from the extra underhood flow an open AGS and a running fan cause.

    The extra flow dQ = Q_c - Q_c(fan off, AGS closed) loses the share ``momentum_loss_fraction``
    of its ram momentum rho v dQ; the result is bounded by the ram-drag limit 2 Q_c / (A_fr v).
    """
    if speed_mps <= 0.0:
        return 0.0
    extra = max(air_flow_m3_per_s - closed_off_flow_m3_per_s, 0.0)
    ram_limit = 2.0 * air_flow_m3_per_s / (frontal_area_m2 * speed_mps)
    return min(2.0 * momentum_loss_fraction * extra / (frontal_area_m2 * speed_mps), ram_limit)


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
    clutch_applied: float  # the controller's command after the high-pressure switch, at step end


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
        self.rho_amb = air_density_kg_per_m3(self.t_amb, self.p_atm)
        self.q_solar = (c.ambient.solar_irradiance_w_per_m2 * c.cabin.glazing_area_m2
                        * c.cabin.solar_transmitted_fraction)
        self.q_occupants = c.cabin.occupants * c.cabin.sensible_heat_per_occupant_w
        self.charge = c.refrigerant.charge_kg
        cc, ce = c.condenser.core, c.evaporator.core
        self.v_c = cc.refrigerant_volume_l * 1e-3
        self.v_e = ce.refrigerant_volume_l * 1e-3
        self.cw_c = cc.wall_mass_kg * cc.wall_specific_heat_j_per_kg_k
        self.cw_e = ce.wall_mass_kg * ce.wall_specific_heat_j_per_kg_k
        self.cab_air_cap = (c.cabin.air_volume_m3 * air_density_kg_per_m3(self.t_amb, self.p_atm)
                            * AIR_SPECIFIC_HEAT_J_PER_KG_K)
        self.v_disp = c.compressor.max_displacement_cm3 * 1e-6
        self.t_ref = c.displacement_control.evaporator_air_reference_c + KELVIN
        ev = c.expansion_valve
        self.txv_area = ev.txv_max_flow_area_mm2 * 1e-6
        self.orifice_area = math.pi * (ev.orifice_diameter_mm * 1e-3) ** 2 / 4.0
        self.use_txv = ev.kind == "txv"
        # Exact one-sub-step responses of the first-order lags.
        self.a_clutch = 1.0 - math.exp(-dt / c.compressor.clutch_time_constant_s)
        self.a_disp = 1.0 - math.exp(-dt / c.compressor.displacement_time_constant_s)
        self.a_fan = 1.0 - math.exp(-dt / c.fan.time_constant_s)
        self.a_bulb = 1.0 - math.exp(-dt / ev.txv_bulb_time_constant_s)
        self.a_sensor = 1.0 - math.exp(-dt / c.sensor.evaporator_air_time_constant_s)
        self.ags_step = c.front_end.ags_rate_per_s * dt
        self.state: list[float] = []
        self.time_s = 0.0
        self.nonphysical_reason = ""

    # --- powertrain --------------------------------------------------------------------------

    def engine_speed_rpm(self, speed_mps: float) -> float:
        """Engine speed from vehicle speed through the gear schedule, never below idle."""
        pt = self.config.powertrain
        gear = bisect.bisect_right(pt.shift_speeds_mps, speed_mps)
        wheel_rpm = speed_mps / pt.wheel_radius_m * 60.0 / (2.0 * math.pi)
        return max(pt.idle_speed_rpm, wheel_rpm * pt.gear_ratios[gear] * pt.final_drive_ratio)

    # --- initial state -----------------------------------------------------------------------

    def soaked_cabin(self) -> tuple[float, float]:
        """Cabin air and interior temperatures [K] after the engine-off soak (blower off)."""
        c = self.config
        t_air = t_int = c.soak.presoak_cabin_temperature_c + KELVIN
        h_int = c.cabin.interior_air_ua_w_per_k
        steps = int(round(c.soak.duration_s))
        for _ in range(steps):  # 1-s Euler; slowest-fast mode ~17 s
            q_int_air = h_int * (t_int - t_air)
            # Nobody is in the car during the soak: no occupant load.
            d_air = (q_int_air + c.cabin.body_ua_w_per_k * (self.t_amb - t_air)
                     + c.cabin.solar_fraction_to_air * self.q_solar) / self.cab_air_cap
            d_int = ((1.0 - c.cabin.solar_fraction_to_air) * self.q_solar - q_int_air) \
                / c.cabin.interior_heat_capacity_j_per_k
            t_air += d_air
            t_int += d_int
        return t_air, t_int

    def reset(self) -> None:
        """SC03 start: after the soak, refrigerant equalised at its soaked temperature, A/C off."""
        c = self.config
        tab = self.tables
        t_ref_soak = c.soak.refrigerant_temperature_c + KELVIN
        p0 = self._saturation_pressure_kpa(t_ref_soak)
        sat = tab.saturation_row(p0)
        rho_l, rho_g = sat[1], sat[2]
        liquid_e = 0.5 * c.evaporator.liquid_fraction_dry_out  # liquid migrates to the condenser
        m_e = self.v_e * (liquid_e * rho_l + (1.0 - liquid_e) * rho_g)
        m_c = self.charge - m_e
        gamma_c = (rho_l - m_c / self.v_c) / (rho_l - rho_g)
        if not 0.0 < gamma_c < 1.0:
            raise NonPhysicalStateError(
                f"refrigerant.charge_kg = {self.charge} kg does not fit the condenser volume "
                f"at the soak state (void fraction {gamma_c:.2f}); lower the charge or raise "
                "condenser.core.refrigerant_volume_l")
        t_cab, t_int = self.soaked_cabin()
        ti_e = self._evaporator_air_in(t_cab)
        self.state = [p0, m_c, t_ref_soak, p0, t_ref_soak, t_cab, t_int, t_ref_soak, 0.0,
                      c.compressor.min_displacement_fraction, 0.0, 0.0, 0.0, ti_e, self.w_amb, 0.0]
        self.time_s = 0.0

    def _saturation_pressure_kpa(self, t_k: float) -> float:
        col = self.tables.columns["t_sat_k"]
        return float(np.interp(t_k, col, self.tables.pressure_kpa))

    def _evaporator_air_in(self, t_cabin: float) -> float:
        r = self.config.blower.recirculation_fraction
        return r * t_cabin + (1.0 - r) * self.t_amb

    # --- physics -----------------------------------------------------------------------------

    def _rates(self, s: list[float], speed: float, comp_rpm: float) -> tuple:
        """Time derivatives and diagnostics at state ``s`` (one explicit evaluation)."""
        c = self.config
        tab = self.tables
        p_c, m_c, tw_c, p_e, tw_e = s[P_C], s[M_C], s[TW_C], s[P_E], s[TW_E]
        fan, ags, clutch = s[FAN], s[AGS], s[CLUTCH]
        if not (tab.p_min_kpa < p_e and p_c < tab.p_max_kpa and p_e < tab.p_max_kpa):
            raise NonPhysicalStateError(
                f"pressure off the property tables: p_c = {p_c:.0f} kPa, p_e = {p_e:.0f} kPa "
                f"(table {tab.p_min_kpa:.0f}-{tab.p_max_kpa:.0f} kPa)")
        (tc, rl_c, rg_c, hl_c, hg_c, dt_c, drl_c, drg_c, drhl_c, drhg_c, cpl_c, _cpg_c) = \
            tab.saturation_row(p_c)
        (te, rl_e, rg_e, hl_e, hg_e, dt_e, drl_e, drg_e, drhl_e, drhg_e, _cpl_e, cpg_e) = \
            tab.saturation_row(p_e)
        cp_air = AIR_SPECIFIC_HEAT_J_PER_KG_K

        # Condenser void fraction and outlet state from its liquid inventory.
        gamma_c = (rl_c - m_c / self.v_c) / (rl_c - rg_c)
        m_e = self.charge - m_c
        gamma_e = (rl_e - m_e / self.v_e) / (rl_e - rg_e)
        if not (0.0 < gamma_c < 1.0 and 0.0 < gamma_e < 1.0):
            raise NonPhysicalStateError(
                f"heat exchanger left the two-phase region: condenser void fraction "
                f"{gamma_c:.3f}, evaporator void fraction {gamma_e:.3f}")
        cd = c.condenser
        liquid_c = 1.0 - gamma_c
        ti_c = self.t_amb + cd.underhood_recirculation_rise_k / (
            1.0 + speed / cd.recirculation_reference_speed_mps)
        if liquid_c < cd.liquid_fraction_saturated_outlet:
            x_out = 1.0 - liquid_c / cd.liquid_fraction_saturated_outlet
            h_out_c = hl_c + x_out * (hg_c - hl_c)
            rho_valve = 1.0 / ((1.0 - x_out) / rl_c + x_out / rg_c)
            subcool = 0.0
            flooded = 0.0
        else:
            flooded = min((liquid_c - cd.liquid_fraction_saturated_outlet)
                          / (cd.liquid_fraction_full_subcooling - cd.liquid_fraction_saturated_outlet), 1.0)
            subcool = min(cd.max_subcooling_k * flooded, max(tc - ti_c, 0.0))
            h_out_c = hl_c - cpl_c * subcool
            rho_valve = rl_c
        ua_ref_c = cd.core.refrigerant_side_ua_w_per_k * (1.0 - cd.flooded_area_loss * flooded)
        q_ref_wall_c = ua_ref_c * (tc - tw_c)  # refrigerant -> wall

        # Condenser air side (eq. 7 flow, epsilon-NTU).
        q_c = condenser_air_flow_m3_per_s(fan, ags, speed)
        rho_air_c = air_density_kg_per_m3(ti_c, self.p_atm)
        q_air_c = cd.core.natural_convection_ua_w_per_k * (tw_c - ti_c)
        if q_c > 0.0:
            mdot_air_c = rho_air_c * q_c
            ua_air = cd.core.air_side_ua_w_per_k * (q_c / cd.core.air_reference_flow_m3_per_s) ** cd.core.air_side_flow_exponent
            eff = 1.0 - math.exp(-ua_air / (mdot_air_c * cp_air))
            q_air_c += eff * mdot_air_c * cp_air * (tw_c - ti_c)

        # Evaporator outlet state from its liquid inventory.
        ev = c.evaporator
        liquid_e = 1.0 - gamma_e
        if liquid_e < ev.liquid_fraction_dry_out:
            # Vapour cannot leave hotter than the wall that superheats it.
            superheat = min(ev.max_superheat_k * (1.0 - liquid_e / ev.liquid_fraction_dry_out),
                            max(tw_e - te, 0.0))
            h_out_e = hg_e + cpg_e * superheat
            rho_suction = rg_e * te / (te + superheat)  # ideal-gas correction for superheat
        elif liquid_e > ev.liquid_fraction_wet_outlet:
            superheat = 0.0
            x_suc = 1.0 - ev.max_wet_quality_loss * min(
                (liquid_e - ev.liquid_fraction_wet_outlet) / (1.0 - ev.liquid_fraction_wet_outlet), 1.0)
            h_out_e = hl_e + x_suc * (hg_e - hl_e)
            rho_suction = 1.0 / ((1.0 - x_suc) / rl_e + x_suc / rg_e)
        else:
            superheat = 0.0
            h_out_e = hg_e
            rho_suction = rg_e
        # Boiling needs wetted wall: below the dry-out inventory the dry share of the area only
        # superheats vapour, with a far lower coefficient. Without this a starved evaporator
        # would keep boiling and could never pull its pressure down.
        wetted = min(liquid_e / ev.liquid_fraction_dry_out, 1.0)
        ua_ref_e = ev.core.refrigerant_side_ua_w_per_k * (
            wetted + (1.0 - wetted) * ev.dry_area_heat_transfer_ratio)
        q_ref_wall_e = ua_ref_e * (tw_e - te)  # wall -> refrigerant

        # Evaporator air side: blower flow, recirculation mix, sensible + latent.
        t_cab = s[T_CAB]
        ti_e = self._evaporator_air_in(t_cab)
        q_e = c.blower.air_flow_m3_per_s
        mdot_air_e = air_density_kg_per_m3(ti_e, self.p_atm) * q_e
        ua_air_e = ev.core.air_side_ua_w_per_k * (q_e / ev.core.air_reference_flow_m3_per_s) ** ev.core.air_side_flow_exponent
        eff_e = 1.0 - math.exp(-ua_air_e / (mdot_air_e * cp_air))
        q_sens = eff_e * mdot_air_e * cp_air * (ti_e - tw_e)
        t_out_e = ti_e - q_sens / (mdot_air_e * cp_air)
        recirc = c.blower.recirculation_fraction
        w_in = recirc * s[W_CAB] + (1.0 - recirc) * self.w_amb
        pv_wall = water_saturation_pressure_kpa(tw_e)
        w_wall = WATER_AIR_MOLAR_RATIO * pv_wall / (self.p_atm - pv_wall)
        condensed = 0.0  # kg water / kg air removed on the wet coil (bypass-factor model)
        if w_in > w_wall:
            condensed = eff_e * (w_in - w_wall)
        q_lat = mdot_air_e * condensed * WATER_LATENT_HEAT_J_PER_KG
        q_air_e = q_sens + q_lat

        # Compressor: flow it would deliver engaged, isentropic + parasitic power.
        cm = c.compressor
        ratio = p_c / p_e
        eta_vol = max(cm.volumetric_efficiency_at_unit_ratio
                      - cm.volumetric_efficiency_drop_per_ratio * (ratio - 1.0), 0.05)
        mdot_would = s[DISP] * self.v_disp * comp_rpm / 60.0 * rho_suction * eta_vol
        mdot_comp = clutch * mdot_would
        dh_s = tab.isentropic_rise(p_e, p_c) * (te + superheat) / te
        dh = dh_s / cm.isentropic_efficiency
        h_dis = h_out_e + dh
        w_fluid = mdot_comp * dh
        w_comp = w_fluid + clutch * (cm.min_stroke_drag_torque_n_m * comp_rpm * math.pi / 30.0
                                     + cm.clutch_coil_power_w)

        # Expansion device.
        dp_pa = max(p_c - p_e, 0.0) * 1000.0
        vx = c.expansion_valve
        if self.use_txv:
            # The diaphragm sees the bulb temperature (lagged) against the evaporator
            # saturation temperature (immediate): a falling suction pressure opens the valve.
            opening = (s[T_BULB] - te - vx.txv_static_superheat_k) / vx.txv_opening_superheat_span_k
            opening = min(max(opening, vx.txv_min_opening), 1.0)
            area = opening * self.txv_area
        else:
            area = self.orifice_area
        mdot_valve = vx.discharge_coefficient * area * math.sqrt(2.0 * rho_valve * dp_pa)

        # Refrigerant mass and energy balances -> pressure rates (states p, M).
        du_c = mdot_comp * h_dis - mdot_valve * h_out_c - q_ref_wall_c
        dm_c = mdot_comp - mdot_valve
        du_e = mdot_valve * h_out_c + q_ref_wall_e - mdot_comp * h_out_e
        dp_c = self._pressure_rate(du_c, dm_c, gamma_c, rl_c, rg_c, hl_c, hg_c, drl_c, drg_c,
                                   drhl_c, drhg_c, self.v_c)
        dp_e = self._pressure_rate(du_e, -dm_c, gamma_e, rl_e, rg_e, hl_e, hg_e, drl_e, drg_e,
                                   drhl_e, drhg_e, self.v_e)

        # Cabin: supply air at T_out_e, interior surface node, shell, occupants, solar.
        cab = c.cabin
        q_int_air = cab.interior_air_ua_w_per_k * (s[T_INT] - t_cab)
        dt_cab = (mdot_air_e * cp_air * (t_out_e - t_cab) + q_int_air
                  + cab.body_ua_w_per_k * (self.t_amb - t_cab) + self.q_occupants
                  + cab.solar_fraction_to_air * self.q_solar) / self.cab_air_cap
        dt_int = ((1.0 - cab.solar_fraction_to_air) * self.q_solar - q_int_air) \
            / cab.interior_heat_capacity_j_per_k
        # Cabin moisture: supply air leaves the coil drier by `condensed`; no occupant moisture.
        dw_cab = mdot_air_e * (w_in - condensed - s[W_CAB]) / (self.cab_air_cap / cp_air)

        # Fan (fan laws: total pressure ~ N^2) and underhood drag (eq. 9).
        w_fan = q_c * c.fan.max_total_pressure_pa * fan * fan / c.fan.efficiency
        fe = c.front_end
        q_closed = condenser_air_flow_m3_per_s(0.0, 0.0, speed)
        d_cd = drag_coefficient_increase(q_c, q_closed, speed, fe.frontal_area_m2, fe.momentum_loss_fraction)
        w_drag = 0.5 * self.rho_amb * fe.frontal_area_m2 * speed ** 3 * d_cd

        return (dp_c, dm_c, (q_ref_wall_c - q_air_c) / self.cw_c, dp_e,
                (q_air_e - q_ref_wall_e) / self.cw_e, dt_cab, dt_int, te + superheat,
                t_out_e, w_comp, w_fan, w_drag, w_fluid, q_air_c, q_air_e, mdot_comp,
                mdot_would, mdot_valve, h_dis, h_out_e, ti_c, ti_e, q_c, subcool, gamma_c,
                gamma_e, mdot_air_e, dw_cab)

    @staticmethod
    def _pressure_rate(du, dm, gamma, rl, rg, hl, hg, drl, drg, drhl, drhg, volume):
        """dp/dt [kPa/s] of a lumped two-phase volume from dU/dt [W] and dM/dt [kg/s].

        U(p, M) = V [gamma rho_g h_g + (1 - gamma) rho_l h_l - P] with
        gamma = (rho_l - M/V) / (rho_l - rho_g); cf. the paper's eq. (6) denominator, here with
        the void fraction free to move because mass is a state.
        """
        dgamma_dp = (drl - gamma * (drl - drg)) / (rl - rg)
        du_dp = volume * (gamma * drhg + (1.0 - gamma) * drhl - 1000.0
                          + (rg * hg - rl * hl) * dgamma_dp)
        du_dm = (rl * hl - rg * hg) / (rl - rg)
        return (du - du_dm * dm) / du_dp

    def stored_energy_j(self) -> float:
        """Internal energy of refrigerant (both volumes) and of the two walls [J]."""
        s = self.state
        total = self.cw_c * s[TW_C] + self.cw_e * s[TW_E]
        for p, m, v in ((s[P_C], s[M_C], self.v_c), (s[P_E], self.charge - s[M_C], self.v_e)):
            _, rl, rg, hl, hg = self.tables.saturation_row(p)[:5]
            gamma = (rl - m / v) / (rl - rg)
            total += v * (gamma * rg * hg + (1.0 - gamma) * rl * hl - 1000.0 * p)
        return total

    # --- control-step interface -------------------------------------------------------------

    def measure(self, speed_mps: float) -> Measurements:
        """Measurements y, x, theta at the present state for vehicle speed ``speed_mps``."""
        s = self.state
        comp_rpm = self.engine_speed_rpm(speed_mps) * self.config.powertrain.compressor_pulley_ratio
        r = self._rates(s, speed_mps, comp_rpm)
        return Measurements(
            time_s=self.time_s, evaporator_air_out_k=s[T_SENSOR],
            total_power_w=r[9] + r[10] + r[11], condenser_pressure_kpa=s[P_C],
            evaporator_pressure_kpa=s[P_E], refrigerant_flow_kg_per_s=r[16],
            evaporator_air_flow_m3_per_s=self.config.blower.air_flow_m3_per_s,
            condenser_air_in_k=r[20], evaporator_air_in_k=r[21],
            condenser_inlet_enthalpy_j_per_kg=r[18], vehicle_speed_mps=speed_mps,
            compressor_inlet_enthalpy_j_per_kg=r[19])

    def diagnostics(self, speed_mps: float) -> dict[str, float]:
        """Internal signals at the present state (for trajectories and tests, not controllers)."""
        comp_rpm = self.engine_speed_rpm(speed_mps) * self.config.powertrain.compressor_pulley_ratio
        r = self._rates(self.state, speed_mps, comp_rpm)
        return {"evaporator_air_out_k": r[8], "suction_temperature_k": r[7],
                "superheat_k": r[7] - self.tables.saturation_row(self.state[P_E])[0],
                "subcooling_k": r[23],
                "condenser_void_fraction": r[24], "evaporator_void_fraction": r[25],
                "condenser_air_flow_m3_per_s": r[22], "compressor_speed_rpm": comp_rpm,
                "condenser_heat_w": r[13], "evaporator_heat_w": r[14],
                "compressor_power_w": r[9], "fan_power_w": r[10], "drag_power_w": r[11],
                "refrigerant_flow_kg_per_s": r[15], "valve_flow_kg_per_s": r[17]}

    def advance(self, commands: Commands, speed_mps: float) -> StepRecord:
        """Integrate one 1-s control step holding ``commands`` and ``speed_mps``."""
        c = self.config
        s = self.state
        dt, n = self.dt, self.n_sub
        comp_rpm = self.engine_speed_rpm(speed_mps) * c.powertrain.compressor_pulley_ratio
        clutch_cmd = 1.0 if commands.clutch_command else 0.0
        fan_cmd = min(max(commands.fan_speed_command, 0.0), 1.0)
        ags_cmd = min(max(commands.ags_command, 0.0), 1.0)
        dc = c.displacement_control
        cm = c.compressor
        d_min = cm.min_displacement_fraction
        sums = [0.0] * 8
        t_out_e = s[T_SENSOR]
        for _ in range(n):
            r = self._rates(s, speed_mps, comp_rpm)
            (dp_c, dm_c, dtw_c, dp_e, dtw_e, dt_cab, dt_int, t_suction, t_out_e, w_comp, w_fan,
             w_drag, w_fluid, q_air_c, q_air_e, mdot_comp, _, mdot_valve) = r[:18]
            # Built-in displacement PI with conditional-integration anti-windup.
            error = s[T_SENSOR] - self.t_ref
            raw = dc.proportional_gain_per_k * error + s[I_DISP]
            disp_cmd = min(max(raw, d_min), 1.0)
            if not ((raw > 1.0 and error > 0.0) or (raw < d_min and error < 0.0)):
                s[I_DISP] += dc.integral_gain_per_k_s * error * dt
            s[P_C] += dp_c * dt
            s[M_C] += dm_c * dt
            s[TW_C] += dtw_c * dt
            s[P_E] += dp_e * dt
            s[TW_E] += dtw_e * dt
            s[T_CAB] += dt_cab * dt
            s[T_INT] += dt_int * dt
            s[W_CAB] += r[27] * dt
            s[T_BULB] += (t_suction - s[T_BULB]) * self.a_bulb
            s[DISP] += (disp_cmd - s[DISP]) * self.a_disp
            s[FAN] += (fan_cmd - s[FAN]) * self.a_fan
            step = ags_cmd - s[AGS]
            s[AGS] += max(-self.ags_step, min(self.ags_step, step))
            # High-pressure safety switch: opens the clutch whatever the controller says.
            if s[P_C] > cm.high_pressure_cutout_kpa:
                s[CUTOUT] = 1.0
            elif s[CUTOUT] and s[P_C] < cm.high_pressure_reset_kpa:
                s[CUTOUT] = 0.0
            s[CLUTCH] += (clutch_cmd * (1.0 - s[CUTOUT]) - s[CLUTCH]) * self.a_clutch
            s[T_SENSOR] += (t_out_e - s[T_SENSOR]) * self.a_sensor
            sums[0] += w_comp
            sums[1] += w_fan
            sums[2] += w_drag
            sums[3] += q_air_c
            sums[4] += q_air_e
            sums[5] += w_fluid
            sums[6] += mdot_comp
            sums[7] += mdot_valve
        if not all(math.isfinite(x) for x in s):
            raise NonPhysicalStateError(f"non-finite plant state at t = {self.time_s + 1:.0f} s")
        self.time_s += 1.0
        inv = 1.0 / n
        applied = clutch_cmd * (1.0 - s[CUTOUT])
        return StepRecord(sums[0] * inv, sums[1] * inv, sums[2] * inv, sums[3] * inv,
                          sums[4] * inv, sums[5] * inv, sums[6] * inv, sums[7] * inv, t_out_e,
                          applied)
