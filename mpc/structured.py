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
temperature (:class:`mpc.structured_model.DisplacementEstimate`), the wall from the measured
outlet air by inverting the air-side map. Parameters are in ``[model]`` of ``mpc.toml`` (identified by ``acstudy
identify``). The model's equations are compiled (numba, on-disk cache): the controller
linearizes it every step and ``acstudy identify`` rolls it out thousands of times. This module
holds the compiled equations; :class:`mpc.structured_model.StructuredModel` is the model as an
object, with its parameters packed into the array they read.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mpc.fits import (FIT_CONDENSER_CAPACITANCE, FIT_CONDENSER_LIQUID_ENTHALPY, FIT_CONDENSER_SATURATION,
                      FIT_EVAPORATOR_CAPACITANCE, FIT_EVAPORATOR_SATURATION, FIT_EVAPORATOR_VAPOUR_DENSITY,
                      FIT_ISENTROPIC_RISE, cubic_row, exp_cubic_row, isentropic_rise_fit, log_cubic,
                      log_log_cubic)
from mpc.model import (M_AIR_FLOW, M_AIR_IN, M_AIR_OUT, M_FLOW, M_PC, M_PE, M_POWER, M_THETA,
                       MIN_AIR_FLOW_M3_PER_S, Q_C_AGS_FAN, Q_C_AGS_SPEED, Q_C_FAN, Q_C_SPEED, Q_C_SPEED_SQ,
                       conductance, speed_partials)
from mpc import kernels
from mpc.qp_records import step_record

#: State indices of the structured model.
PC, PE, TW, TS, INTEGRATOR = range(5)
N_STATES = 5

#: Entries of :attr:`mpc.structured_model.StructuredModel.parameters`, the array the compiled model reads.
(SP_RHO_CP, SP_FLOW_EXPONENT, SP_CONDENSER_AIR_UA, SP_CONDENSER_AIR_REFERENCE_FLOW, SP_EVAPORATOR_AIR_UA,
 SP_EVAPORATOR_AIR_REFERENCE_FLOW, SP_REFRIGERANT_UA, SP_WALL_HEAT_CAPACITY, SP_SENSOR_TIME_CONSTANT,
 SP_COMPRESSOR_EFFICIENCY, SP_SWEPT_VOLUME_M3, SP_DRAG_TORQUE_N_M, SP_COIL_POWER_W, SP_FAN_PRESSURE_PA,
 SP_FAN_EFFICIENCY, SP_AIR_DENSITY, SP_MOMENTUM_LOSS, SP_SUCTION, SP_PROPORTIONAL_GAIN, SP_INTEGRAL_GAIN,
 SP_MIN_STROKE, SP_REFERENCE_K, SP_OFFSET_MAX_K, SP_SUCTION_SETPOINT_KPA) = range(24)
#: cm3 -> m3.
CM3_M3 = 1e-6


@njit(cache=True, error_model="numpy")
def parasitic_power_w(p, flow_per_stroke, suction_vapour_density):
    """Drag of an engaged compressor at its present speed (beyond eq. 9; why declutching saves
    energy): P = P_coil + tau omega. The speed comes from the flow per unit stroke at the
    measured suction state, mu = V_swept rho_g n, with V_swept the displacement times the
    volumetric efficiency: omega = 2 pi mu / (rho_g V_swept) [rad/s]."""
    return p[SP_COIL_POWER_W] + p[SP_DRAG_TORQUE_N_M] * compressor_speed_rad_per_s(p, flow_per_stroke,
                                                                                 suction_vapour_density)


@njit(cache=True, error_model="numpy")
def compressor_speed_rad_per_s(p, flow_per_stroke, suction_vapour_density):
    """The compressor's speed from its flow per unit stroke at the suction state:
    mu = V_swept rho_g n, so omega = 2 pi mu / (rho_g V_swept) [rad/s]."""
    return 2.0 * np.pi * flow_per_stroke / (suction_vapour_density * p[SP_SWEPT_VOLUME_M3])


# --- the vehicle's displacement control law (compiled) -----------------------------------------

@njit(cache=True, error_model="numpy")
def suction_setpoint(p, fits, offset_k):
    """p_set(offset) [kPa] and dp_set/d offset [kPa/K]: the model's saturation fit inverted by
    Newton steps from the base set-point."""
    fit = fits[FIT_EVAPORATOR_SATURATION]
    p_set = p[SP_SUCTION_SETPOINT_KPA]
    t_target = log_cubic(fit, p_set)[0] + offset_k
    for _ in range(4 if offset_k != 0.0 else 0):
        t, slope = log_cubic(fit, p_set)
        p_set -= (t - t_target) / slope
    return p_set, 1.0 / log_cubic(fit, p_set)[1]


@njit(cache=True, error_model="numpy")
def setpoint_terms(p, fits, setpoint_fraction):
    """What the law's error subtracts at set-point offset fraction s: (p_set [kPa], or 0 for
    outlet-air control; the offset s x offset_max [K]; de/ds)."""
    offset = setpoint_fraction * p[SP_OFFSET_MAX_K]
    if p[SP_SUCTION] != 0.0:
        p_set, dp_dt = suction_setpoint(p, fits, offset)
        return p_set, offset, -dp_dt * p[SP_OFFSET_MAX_K]
    return 0.0, offset, -p[SP_OFFSET_MAX_K]


@njit(cache=True, error_model="numpy")
def error_from(p, x, p_set, offset):
    """e of the law at x for :func:`setpoint_terms`' p_set and offset."""
    if p[SP_SUCTION] != 0.0:
        return x[PE] - p_set
    return x[TS] - p[SP_REFERENCE_K] - offset


@njit(cache=True, error_model="numpy")
def control_error(p, fits, x, setpoint_fraction):
    """e of the law and de/ds: sensed air minus T_set [K], or suction pressure minus p_set
    [kPa], with the set-point shifted by s x offset_max kelvin (for the suction valve: p_set at
    T_sat(p_set) + offset, as the vehicle's ``setpoint``)."""
    p_set, offset, de_ds = setpoint_terms(p, fits, setpoint_fraction)
    return error_from(p, x, p_set, offset), de_ds


@njit(cache=True, error_model="numpy")
def stroke(p, e, integrator):
    """D = clamp(K_p e + I, D_min, 1) and dD/draw (1 inside the bounds, else 0)."""
    raw = p[SP_PROPORTIONAL_GAIN] * e + integrator
    d_min = p[SP_MIN_STROKE]
    if raw <= d_min:
        return d_min, 0.0
    if raw >= 1.0:
        return 1.0, 0.0
    return raw, 1.0


@njit(cache=True, error_model="numpy")
def integrator_rate(p, e, integrator):
    """dI/dt = K_i e, frozen while the law saturates outward (conditional integration)."""
    raw = p[SP_PROPORTIONAL_GAIN] * e + integrator
    if (raw > 1.0 and e > 0.0) or (raw < p[SP_MIN_STROKE] and e < 0.0):
        return 0.0
    return p[SP_INTEGRAL_GAIN] * e


@njit(cache=True, error_model="numpy")
def integrated(p, fits, x, dt_s, setpoint_fraction, integrator):
    """The integrator after one step of ``dt_s`` of the law at ``x`` (explicit Euler)."""
    e, _ = control_error(p, fits, x, setpoint_fraction)
    return integrator + dt_s * integrator_rate(p, e, integrator)


@njit(cache=True, error_model="numpy")
def evaporator_air(p, q_e):
    """Evaporator air conductance G_e [W/K] and exp(-NTU_e) at blower flow ``q_e``."""
    rho_cp = p[SP_RHO_CP]
    g_e, _ = conductance(rho_cp, p[SP_FLOW_EXPONENT], q_e, p[SP_EVAPORATOR_AIR_UA],
                         p[SP_EVAPORATOR_AIR_REFERENCE_FLOW])
    return g_e, 1.0 - g_e / (rho_cp * max(q_e, MIN_AIR_FLOW_M3_PER_S))


@njit(cache=True, error_model="numpy")
def held_terms(p, fits, u, theta, flow_per_stroke, measured_evaporator_pressure_kpa):
    """The terms of :func:`evaluate` that depend on the inputs u and on theta only, not on x, so a
    rollout computes them once per command: the condenser's eq. (7) air flow and eq. (6) conductance,
    the evaporator's air side, the law's set-point, the suction density at the measured pressure,
    the parasitic, fan and drag powers (eq. 9)."""
    fan, ags = u[1], u[2]
    q_e, v = theta[1], theta[5]
    q_c = Q_C_FAN * fan + Q_C_SPEED * v + Q_C_SPEED_SQ * v * v + Q_C_AGS_FAN * ags * fan + Q_C_AGS_SPEED * ags * v
    g_c, dg_c = conductance(p[SP_RHO_CP], p[SP_FLOW_EXPONENT], q_c, p[SP_CONDENSER_AIR_UA],
                            p[SP_CONDENSER_AIR_REFERENCE_FLOW])
    g_e, eps = evaporator_air(p, q_e)
    p_set, offset, de_ds = setpoint_terms(p, fits, u[3])
    rho_meas, _ = log_log_cubic(fits[FIT_EVAPORATOR_VAPOUR_DENSITY], measured_evaporator_pressure_kpa)
    parasitic = parasitic_power_w(p, flow_per_stroke, rho_meas)  # at the measured speed, held like theta
    w_fan = q_c * p[SP_FAN_PRESSURE_PA] * fan * fan / p[SP_FAN_EFFICIENCY]
    drag_k = p[SP_AIR_DENSITY] * v * v * p[SP_MOMENTUM_LOSS]
    extra_flow = Q_C_FAN * fan + Q_C_AGS_FAN * ags * fan + Q_C_AGS_SPEED * ags * v
    return q_c, g_c, dg_c, g_e, eps, p_set, offset, de_ds, rho_meas, parasitic, w_fan, drag_k, drag_k * extra_flow


@njit(cache=True, error_model="numpy")
def engaged_flow(p, fits, x, flow_per_stroke, held, log_pe):
    """The displacement law and the engaged flow m_e = D mu(p_e) at x, with ``log_pe`` = ln p_e:
    (e, D, dD/draw, mu, dmu/dp_e, m_e)."""
    p_set, offset, rho_meas = held[5], held[6], held[8]
    e = error_from(p, x, p_set, offset)
    d_stroke, inside = stroke(p, e, x[INTEGRATOR])
    rho, drho = exp_cubic_row(fits, FIT_EVAPORATOR_VAPOUR_DENSITY, log_pe, x[PE])
    mu, dmu = flow_per_stroke * rho / rho_meas, flow_per_stroke * drho / rho_meas
    return e, d_stroke, inside, mu, dmu, d_stroke * mu


@njit(cache=True, error_model="numpy")
def state_terms(p, fits, x, u, theta, flow_per_stroke, held):
    """f = dx/dt at x under u with ``held`` (:func:`held_terms`), and the state's terms the
    Jacobians read; each pressure's logarithm is taken once for all its fits."""
    g_c, g_e, eps = held[1], held[3], held[4]
    p_c, p_e, t_w, t_s, integ = x[PC], x[PE], x[TW], x[TS], x[INTEGRATOR]
    pi_c = u[0]
    t_in_c, t_in_e, h_in_c, h_in_comp = theta[2], theta[3], theta[4], theta[6]

    log_pe, log_pc = math.log(p_e), math.log(p_c)
    e, d_stroke, inside, mu, dmu, m_e = engaged_flow(p, fits, x, flow_per_stroke, held, log_pe)
    flow = pi_c * m_e

    # Condenser: eq. (6) with eq. (7) air flow.
    t_c, dt_c = cubic_row(fits, FIT_CONDENSER_SATURATION, log_pc, p_c)
    h_l, dh_l = cubic_row(fits, FIT_CONDENSER_LIQUID_ENTHALPY, log_pc, p_c)
    cap_c, dcap_c = cubic_row(fits, FIT_CONDENSER_CAPACITANCE, log_pc, p_c)
    num_c = -g_c * (t_c - t_in_c) + flow * (h_in_c - h_l)

    # Evaporator refrigerant, wall, outlet air and sensor.
    t_e, dt_e = cubic_row(fits, FIT_EVAPORATOR_SATURATION, log_pe, p_e)
    cap_e, dcap_e = cubic_row(fits, FIT_EVAPORATOR_CAPACITANCE, log_pe, p_e)
    q_ref = p[SP_REFRIGERANT_UA] * (t_w - t_e)
    num_e = q_ref + flow * (h_l - h_in_comp)
    t_out = t_w + (t_in_e - t_w) * eps
    rates = (num_c / cap_c, num_e / cap_e, (g_e * (t_in_e - t_w) - q_ref) / p[SP_WALL_HEAT_CAPACITY],
             (t_out - t_s) / p[SP_SENSOR_TIME_CONSTANT], integrator_rate(p, e, integ))
    return rates, (d_stroke, inside, mu, dmu, m_e, flow, t_c, dt_c, h_l, dh_l, cap_c, dcap_c, num_c,
                   dt_e, cap_e, dcap_e, num_e)


@njit(cache=True, error_model="numpy")
def total_power_w(p, pi_c, m_e, dh_s, held):
    """W_total of eq. (9): the engaged compressor's isentropic power (``dh_s`` the isentropic
    rise, :func:`mpc.fits.isentropic_rise_fit`) and parasitic, fan and drag."""
    return pi_c * (m_e * dh_s / p[SP_COMPRESSOR_EFFICIENCY] + held[9]) + held[10] + held[12]


@njit(cache=True, error_model="numpy")
def state_jacobians_into(p, x, u, theta, held, terms, integrating, A, B):
    """A = df/dx and B = df/du of :func:`evaluate` at (x, u) into zeroed A (5, 5) and B (5, 4),
    from :func:`held_terms`' ``held`` and :func:`state_terms`' ``terms``; ``integrating``: the
    integrator runs there (dI/dt != 0). Returns dm_e/dx, which the output Jacobians read."""
    g_c, dg_c, g_e, eps, de_ds = held[1], held[2], held[3], held[4], held[7]
    d_stroke, inside, mu, dmu, m_e, flow, t_c, dt_c, h_l, dh_l, cap_c, dcap_c, num_c, dt_e, cap_e, dcap_e, num_e = terms
    pi_c, fan, ags, v = u[0], u[1], u[2], theta[5]
    t_in_c, h_in_c, h_in_comp = theta[2], theta[4], theta[6]
    kp, ki = p[SP_PROPORTIONAL_GAIN], p[SP_INTEGRAL_GAIN]
    dq_dfan = Q_C_FAN + Q_C_AGS_FAN * ags
    dq_dags = Q_C_AGS_FAN * fan + Q_C_AGS_SPEED * v
    ua_r, c_w, tau = p[SP_REFRIGERANT_UA], p[SP_WALL_HEAT_CAPACITY], p[SP_SENSOR_TIME_CONSTANT]
    dm_e = np.zeros(N_STATES)          # d m_e / d x
    dm_e[PE] = d_stroke * dmu
    de = np.zeros(N_STATES)            # d e / d x
    de[PE if p[SP_SUCTION] != 0.0 else TS] = 1.0
    dm_e += mu * inside * (kp * de)
    dm_e[INTEGRATOR] += mu * inside

    # Rows entry by entry (mpc.kernels.copy_into says why).
    for j in range(N_STATES):
        A[PC, j] = (h_in_c - h_l) * pi_c * dm_e[j] / cap_c
        A[PE, j] = (h_l - h_in_comp) * pi_c * dm_e[j] / cap_e
    A[PC, PC] += (-g_c * dt_c - flow * dh_l) / cap_c - num_c * dcap_c / cap_c ** 2
    A[PE, PC] += flow * dh_l / cap_e
    A[PE, PE] += -ua_r * dt_e / cap_e - num_e * dcap_e / cap_e ** 2
    A[PE, TW] += ua_r / cap_e
    A[TW, PE] = ua_r * dt_e / c_w
    A[TW, TW] = (-g_e - ua_r) / c_w
    A[TS, TW] = (1.0 - eps) / tau
    A[TS, TS] = -1.0 / tau
    if integrating:  # d(dI/dt)/dx = K_i de/dx while the integrator runs
        for j in range(N_STATES):
            A[INTEGRATOR, j] = ki * de[j]

    dm_ds = mu * inside * kp * de_ds    # d m_e / d s: the law strokes against the new set-point
    B[PC, 0] = m_e * (h_in_c - h_l) / cap_c
    B[PC, 1] = -dg_c * dq_dfan * (t_c - t_in_c) / cap_c
    B[PC, 2] = -dg_c * dq_dags * (t_c - t_in_c) / cap_c
    B[PE, 0] = m_e * (h_l - h_in_comp) / cap_e
    B[PC, 3] = (h_in_c - h_l) * pi_c * dm_ds / cap_c
    B[PE, 3] = (h_l - h_in_comp) * pi_c * dm_ds / cap_e
    if integrating:
        B[INTEGRATOR, 3] = ki * de_ds
    return dm_e


@njit(cache=True, error_model="numpy")
def output_jacobians_into(p, u, theta, held, terms, dm_e, isentropic, C, D):
    """C = dg/dx and D = dg/du of :func:`evaluate` into zeroed C (2, 5) and D (2, 4), with
    ``dm_e`` from :func:`state_jacobians_into` and ``isentropic`` the isentropic rise and its
    partials (:func:`mpc.fits.isentropic_rise_fit`)."""
    q_c, de_ds, parasitic, drag_k = held[0], held[7], held[9], held[11]
    inside, mu, m_e = terms[1], terms[2], terms[4]
    pi_c, fan, ags, v = u[0], u[1], u[2], theta[5]
    dh_s, ddh_pc, ddh_pe = isentropic
    eta, kp = p[SP_COMPRESSOR_EFFICIENCY], p[SP_PROPORTIONAL_GAIN]
    fan_pressure, fan_efficiency = p[SP_FAN_PRESSURE_PA], p[SP_FAN_EFFICIENCY]
    dq_dfan = Q_C_FAN + Q_C_AGS_FAN * ags
    dq_dags = Q_C_AGS_FAN * fan + Q_C_AGS_SPEED * v
    dm_ds = mu * inside * kp * de_ds
    C[0, TS] = 1.0
    for j in range(N_STATES):
        C[1, j] = pi_c * dh_s * dm_e[j] / eta
    C[1, PC] += pi_c * m_e * ddh_pc / eta
    C[1, PE] += pi_c * m_e * ddh_pe / eta
    fan_power_per_fan = (dq_dfan * fan * fan + 2.0 * q_c * fan) * fan_pressure / fan_efficiency
    D[1, 3] = pi_c * dh_s * dm_ds / eta
    D[1, 0] = m_e * dh_s / eta + parasitic
    D[1, 1] = fan_power_per_fan + drag_k * dq_dfan
    D[1, 2] = dq_dags * fan_pressure * fan * fan / fan_efficiency + drag_k * dq_dags


@njit(cache=True, error_model="numpy")
def evaluate(p, fits, x, u, theta, flow_per_stroke, measured_evaporator_pressure_kpa, jacobians=True):
    """f = dx/dt, g = y and the analytic Jacobians A, B, C, D (eq. 10), E and F (speed), at
    (x, u = [pi_c, N_hat, X, s], theta). ``jacobians=False`` (f and g only) returns empty arrays
    in their place, the same f and g."""
    held = held_terms(p, fits, u, theta, flow_per_stroke, measured_evaporator_pressure_kpa)
    dg_c = held[2]
    rates, terms = state_terms(p, fits, x, u, theta, flow_per_stroke, held)
    m_e, t_c, cap_c = terms[4], terms[6], terms[10]
    p_c, p_e = x[PC], x[PE]
    pi_c, fan, ags, v = u[0], u[1], u[2], theta[5]
    t_in_c = theta[2]
    dh_s, ddh_pc, ddh_pe = isentropic_rise_fit(fits[FIT_ISENTROPIC_RISE], p_c, p_e)
    f = np.array(rates)
    g = np.array([x[TS], total_power_w(p, pi_c, m_e, dh_s, held)])
    if not jacobians:
        none = np.empty((0, 0))
        return f, g, none, none, none, none, np.empty(0), np.empty(0)
    A, B = np.zeros((N_STATES, N_STATES)), np.zeros((N_STATES, 4))
    C, D = np.zeros((2, N_STATES)), np.zeros((2, 4))
    dm_e = state_jacobians_into(p, x, u, theta, held, terms, f[INTEGRATOR] != 0.0, A, B)
    output_jacobians_into(p, u, theta, held, terms, dm_e, (dh_s, ddh_pc, ddh_pe), C, D)
    fan_pressure, fan_efficiency = p[SP_FAN_PRESSURE_PA], p[SP_FAN_EFFICIENCY]
    d_pc, d_power = speed_partials(p[SP_AIR_DENSITY], p[SP_MOMENTUM_LOSS], fan_pressure, fan_efficiency,
                                   v, fan, ags, dg_c, t_c, t_in_c, cap_c)
    e_v = np.zeros(N_STATES)
    e_v[PC] = d_pc
    return f, g, A, B, C, D, e_v, np.array([0.0, d_power])


@njit(cache=True, error_model="numpy")
def measured_state(p, fits, measured, integrator, setpoint_fraction):
    """x from a measurement array, the wall by inverting the air-side map at the sensed air, and
    mu_meas, theta_1 over the stroke the law gives there (:meth:`mpc.structured_model.StructuredModel.estimate`)."""
    _g_e, eps = evaporator_air(p, measured[M_AIR_FLOW])
    t_out = measured[M_AIR_OUT]
    wall = (t_out - eps * measured[M_AIR_IN]) / (1.0 - eps)
    x = np.array([measured[M_PC], measured[M_PE], wall, t_out, integrator])
    d_stroke, _ = stroke(p, control_error(p, fits, x, setpoint_fraction)[0], x[INTEGRATOR])
    return x, measured[M_FLOW] / d_stroke


@njit(cache=True, error_model="numpy")
def qp_step(p, fits, measured, integrator, u_op, bias_correction, *step):
    """A controller step's QP from the measurement array in one call: the state estimate, the
    model and its Jacobians at (x, u_op) (theta held), then :func:`mpc.kernels.measured_qp` (the
    output bias and the QP), the arithmetic of those steps one by one. Returns the state x_op
    and the cost constant."""
    x, mu = measured_state(p, fits, measured, integrator, u_op[3])
    f, g, a, b, c, d, _e, _f = evaluate(p, fits, x, u_op, measured[M_THETA:M_THETA + 7], mu, measured[M_PE])
    return x, kernels.measured_qp(a, b, f, c, d, g, x[:2], u_op, measured[M_AIR_OUT], measured[M_POWER],
                                  bias_correction, step_record(step))
