"""A prediction model with the plant's structure (``[model] structure = "plant"``).

The paper's eqs. (6)-(9) model freezes the compressor flow theta_1 over the horizon and reads
the outlet air off the refrigerant saturation temperature. The vehicle it controls has neither
property: its compressor's built-in displacement control strokes to hold its set-point, and the
air leaves a coil wall that sits several kelvin above saturation and stores heat. This model keeps
eqs. (6)-(9)'s condenser and power equations and adds what is missing, still control-oriented
(five states, analytic Jacobians):

    x = [p_c, p_e, T_w, T_s, I]   condenser and evaporator pressure [kPa], evaporator coil wall
                                  [K], sensed outlet air [K], displacement-control integrator [-]
    D = clamp(K_p e + I, D_min, 1)           the vehicle's displacement control law, with
    e = T_s - T_set (outlet-air control)     e = p_e - p_set for a suction-pressure valve
    m = pi_c D mu(p_e)                        mu: flow per unit stroke, from theta_1 / D_hat
    C_w dT_w/dt = G_e (T_in,e - T_w) - UA_r (T_w - T_sat,e(p_e))      coil wall
    cap_e dp_e/dt = UA_r (T_w - T_sat,e) + m (h_l(p_c) - h_in,comp)   refrigerant side
    T_out = T_w + (T_in,e - T_w) exp(-NTU_e),  tau_s dT_s/dt = T_out - T_s   (sensor lag)
    dI/dt = K_i e (conditional integration: frozen while the law saturates outward)

Outputs y = [T_s, W_total] (eq. 29, with eq. 9 power). The unmeasured wall and integrator are
estimated each step: the integrator by running the same control law on the measured sensor
temperature (:class:`DisplacementEstimate`), the wall from the measured outlet air by inverting
the air-side map. Parameters are in ``[model]`` of ``mpc.toml`` (identified by ``acstudy
identify``).
"""

from __future__ import annotations


import numpy as np

from mpc.model import (MIN_AIR_FLOW_M3_PER_S, Q_C_AGS_FAN, Q_C_AGS_SPEED, Q_C_FAN, Q_C_SPEED,
                       Q_C_SPEED_SQ, Linearization, conductance, model_fits, speed_partials)
from mpc.parameters import MPCConfig

#: State indices of the structured model.
PC, PE, TW, TS, INTEGRATOR = range(5)
N_STATES = 5


class DisplacementEstimate:
    """The controller's copy of the vehicle's displacement control law, run on measurements.

    It integrates the same error the vehicle's controller sees (the sensed outlet air, or the
    suction pressure for a mechanical valve) once per control step, with the same conditional
    anti-windup, so its integrator tracks the vehicle's without reading it.
    """

    def __init__(self, model: "StructuredModel"):
        self.model = model
        self.integrator = model.params.displacement_min_fraction

    def update(self, x, dt_s: float, setpoint_fraction: float = 0.0) -> None:
        """One step of the law, with the set-point offset fraction s applied over it."""
        e, _ = self.model.control_error(x, setpoint_fraction)
        self.integrator += dt_s * self.model.integrator_rate(e, self.integrator)


class StructuredModel:
    """The five-state model with the plant's structure; ``evaluate`` gives f, g and Jacobians."""

    n_states = N_STATES

    def __init__(self, config: MPCConfig, refrigerant: str, reference_k: float):
        m = config.model
        self.params = m
        self.reference_k = reference_k
        # The wall is a state here, so the evaporator's pressure capacitance holds refrigerant only.
        self.fits = model_fits(config, refrigerant, 0.0)
        self.rho_cp = m.air_density_kg_per_m3 * m.air_specific_heat_j_per_kg_k
        self.suction = m.displacement_regulated == "suction_pressure"
        self.offset_max_k = config.constraints.setpoint_offset_max_k

    # --- the vehicle's displacement control law ----------------------------------------------

    def control_error(self, x, setpoint_fraction: float = 0.0) -> tuple[float, float]:
        """e of the law and de/ds: sensed air minus T_set [K], or suction pressure minus p_set
        [kPa], with the set-point shifted by s x ``setpoint_offset_max_k`` kelvin (for the
        suction valve: p_set at T_sat(p_set) + offset, as the vehicle's ``setpoint``)."""
        offset = setpoint_fraction * self.offset_max_k
        if self.suction:
            p_set, dp_dt = self.suction_setpoint(offset)
            return float(x[PE]) - p_set, -dp_dt * self.offset_max_k
        return float(x[TS]) - self.reference_k - offset, -self.offset_max_k

    def suction_setpoint(self, offset_k: float) -> tuple[float, float]:
        """p_set(offset) [kPa] and dp_set/d offset [kPa/K]: the model's saturation fit inverted
        by Newton steps from the base set-point."""
        fit = self.fits.evaporator_saturation_k
        p = self.params.displacement_suction_setpoint_kpa
        t_target = fit.value_and_slope(p)[0] + offset_k
        for _ in range(4 if offset_k else 0):
            t, slope = fit.value_and_slope(p)
            p -= (t - t_target) / slope
        return p, 1.0 / fit.value_and_slope(p)[1]

    def gain(self) -> tuple[float, float]:
        m = self.params
        if self.suction:
            return m.displacement_suction_proportional_gain_per_kpa, m.displacement_suction_integral_gain_per_kpa_s
        return m.displacement_proportional_gain_per_k, m.displacement_integral_gain_per_k_s

    def stroke(self, e: float, integrator: float) -> tuple[float, float]:
        """D = clamp(K_p e + I, D_min, 1) and dD/draw (1 inside the bounds, else 0)."""
        kp, _ = self.gain()
        raw = kp * e + integrator
        d_min = self.params.displacement_min_fraction
        if raw <= d_min:
            return d_min, 0.0
        if raw >= 1.0:
            return 1.0, 0.0
        return raw, 1.0

    def integrator_rate(self, e: float, integrator: float) -> float:
        kp, ki = self.gain()
        raw = kp * e + integrator
        if (raw > 1.0 and e > 0.0) or (raw < self.params.displacement_min_fraction and e < 0.0):
            return 0.0
        return ki * e

    # --- state estimate from measurements ----------------------------------------------------

    def state(self, measurements, integrator: float) -> np.ndarray:
        """x from a measurement: the wall by inverting the air-side map at the sensed air."""
        m = measurements
        _g_e, eps = self._evaporator_air(m.evaporator_air_flow_m3_per_s)
        t_in = m.evaporator_air_in_k
        wall = (m.evaporator_air_out_k - eps * t_in) / (1.0 - eps)
        return np.array([m.condenser_pressure_kpa, m.evaporator_pressure_kpa, wall,
                         m.evaporator_air_out_k, integrator])

    def flow_per_stroke(self, measurements, integrator: float, setpoint_fraction: float = 0.0) -> float:
        """mu_meas [kg/s per unit stroke]: theta_1 over the estimated stroke."""
        x = self.state(measurements, integrator)
        stroke, _ = self.stroke(self.control_error(x, setpoint_fraction)[0], integrator)
        return measurements.refrigerant_flow_kg_per_s / stroke

    # --- dynamics ------------------------------------------------------------------------------

    def _evaporator_air(self, q_e: float) -> tuple[float, float]:
        m = self.params
        g_e, _ = conductance(self.rho_cp, m.air_side_flow_exponent, q_e, m.evaporator_air_ua_w_per_k,
                             m.evaporator_air_reference_flow_m3_per_s)
        return g_e, 1.0 - g_e / (self.rho_cp * max(q_e, MIN_AIR_FLOW_M3_PER_S))

    def evaluate(self, x, u, theta, flow_per_stroke: float, measured_evaporator_pressure_kpa: float) -> Linearization:
        """f = dx/dt, g = y and the analytic Jacobians A, B, C, D (eq. 10) at (x, u, theta)."""
        p_c, p_e, t_w, t_s, integ = (float(v) for v in x)
        pi_c, fan, ags = float(u[0]), float(u[1]), float(u[2])
        s_frac = float(u[3]) if len(u) > 3 else 0.0
        _flow, q_e, t_in_c, t_in_e, h_in_c, v, h_in_comp = (float(t) for t in theta)
        m, fits = self.params, self.fits

        # The displacement law and the engaged flow m_e = D mu(p_e).
        e, de_ds = self.control_error(x, s_frac)
        stroke, inside = self.stroke(e, integ)
        kp, ki = self.gain()
        rho_meas, _ = fits.evaporator_vapour_density.value_and_slope(measured_evaporator_pressure_kpa)
        rho, drho = fits.evaporator_vapour_density.value_and_slope(p_e)
        mu, dmu = flow_per_stroke * rho / rho_meas, flow_per_stroke * drho / rho_meas
        m_e = stroke * mu
        dm_e = np.zeros(N_STATES)          # d m_e / d x
        dm_e[PE] = stroke * dmu
        de = np.zeros(N_STATES)            # d e / d x
        de[PE if self.suction else TS] = 1.0
        dm_e += mu * inside * (kp * de)
        dm_e[INTEGRATOR] += mu * inside
        flow = pi_c * m_e

        # Condenser: eq. (6) with eq. (7) air flow.
        q_c = Q_C_FAN * fan + Q_C_SPEED * v + Q_C_SPEED_SQ * v * v + Q_C_AGS_FAN * ags * fan + Q_C_AGS_SPEED * ags * v
        dq_dfan = Q_C_FAN + Q_C_AGS_FAN * ags
        dq_dags = Q_C_AGS_FAN * fan + Q_C_AGS_SPEED * v
        g_c, dg_c = conductance(self.rho_cp, m.air_side_flow_exponent, q_c, m.condenser_air_ua_w_per_k,
                                m.condenser_air_reference_flow_m3_per_s)
        t_c, dt_c = fits.condenser_saturation_k.value_and_slope(p_c)
        h_l, dh_l = fits.condenser_liquid_enthalpy.value_and_slope(p_c)
        cap_c, dcap_c = fits.condenser_capacitance.value_and_slope(p_c)
        num_c = -g_c * (t_c - t_in_c) + flow * (h_in_c - h_l)

        # Evaporator refrigerant, wall, outlet air and sensor.
        t_e, dt_e = fits.evaporator_saturation_k.value_and_slope(p_e)
        cap_e, dcap_e = fits.evaporator_capacitance.value_and_slope(p_e)
        ua_r = m.evaporator_refrigerant_ua_w_per_k
        q_ref = ua_r * (t_w - t_e)
        num_e = q_ref + flow * (h_l - h_in_comp)
        g_e, eps = self._evaporator_air(q_e)
        c_w = m.evaporator_wall_heat_capacity_j_per_k
        t_out = t_w + (t_in_e - t_w) * eps
        tau = m.sensor_time_constant_s

        f = np.array([num_c / cap_c, num_e / cap_e, (g_e * (t_in_e - t_w) - q_ref) / c_w,
                      (t_out - t_s) / tau, self.integrator_rate(e, integ)])

        A = np.zeros((N_STATES, N_STATES))
        A[PC] = (h_in_c - h_l) * pi_c * dm_e / cap_c
        A[PC, PC] += (-g_c * dt_c - flow * dh_l) / cap_c - num_c * dcap_c / cap_c ** 2
        A[PE] = (h_l - h_in_comp) * pi_c * dm_e / cap_e
        A[PE, PC] += flow * dh_l / cap_e
        A[PE, PE] += -ua_r * dt_e / cap_e - num_e * dcap_e / cap_e ** 2
        A[PE, TW] += ua_r / cap_e
        A[TW, PE] = ua_r * dt_e / c_w
        A[TW, TW] = (-g_e - ua_r) / c_w
        A[TS, TW] = (1.0 - eps) / tau
        A[TS, TS] = -1.0 / tau
        if f[INTEGRATOR] != 0.0:  # d(dI/dt)/dx = K_i de/dx while the integrator runs
            A[INTEGRATOR] = ki * de

        B = np.zeros((N_STATES, 4))
        dm_ds = mu * inside * kp * de_ds    # d m_e / d s: the law strokes against the new set-point
        B[PC, 0] = m_e * (h_in_c - h_l) / cap_c
        B[PC, 1] = -dg_c * dq_dfan * (t_c - t_in_c) / cap_c
        B[PC, 2] = -dg_c * dq_dags * (t_c - t_in_c) / cap_c
        B[PE, 0] = m_e * (h_l - h_in_comp) / cap_e
        B[PC, 3] = (h_in_c - h_l) * pi_c * dm_ds / cap_c
        B[PE, 3] = (h_l - h_in_comp) * pi_c * dm_ds / cap_e
        if f[INTEGRATOR] != 0.0:
            B[INTEGRATOR, 3] = ki * de_ds

        # Outputs: sensed air and eq. (9) power.
        dh_s, ddh_pc, ddh_pe = fits.isentropic_rise.value_and_gradient(p_c, p_e)
        eta = m.compressor_efficiency
        w_fan = q_c * m.fan_max_total_pressure_pa * fan * fan / m.fan_efficiency
        drag_k = m.air_density_kg_per_m3 * v * v * m.momentum_loss_fraction
        extra_flow = Q_C_FAN * fan + Q_C_AGS_FAN * ags * fan + Q_C_AGS_SPEED * ags * v
        g = np.array([t_s, pi_c * (m_e * dh_s / eta + m.compressor_parasitic_power_w) + w_fan + drag_k * extra_flow])
        C = np.zeros((2, N_STATES))
        C[0, TS] = 1.0
        C[1] = pi_c * dh_s * dm_e / eta
        C[1, PC] += pi_c * m_e * ddh_pc / eta
        C[1, PE] += pi_c * m_e * ddh_pe / eta
        fan_power_per_fan = (dq_dfan * fan * fan + 2.0 * q_c * fan) * m.fan_max_total_pressure_pa / m.fan_efficiency
        D = np.zeros((2, 4))
        D[1, 3] = pi_c * dh_s * dm_ds / eta
        D[1, 0] = m_e * dh_s / eta + m.compressor_parasitic_power_w
        D[1, 1] = fan_power_per_fan + drag_k * dq_dfan
        D[1, 2] = dq_dags * m.fan_max_total_pressure_pa * fan * fan / m.fan_efficiency + drag_k * dq_dags
        d_pc, d_power = speed_partials(m, v, fan, ags, dg_c, t_c, t_in_c, cap_c)
        e_v = np.zeros(N_STATES)
        e_v[PC] = d_pc
        return Linearization(f, g, A, B, C, D, e_v, np.array([0.0, d_power]))
