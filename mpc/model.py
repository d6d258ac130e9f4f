"""The controller's prediction model: the 2-state semi-analytical A/C model of eqs. (6)-(9).

States x = [p_c, p_e] [kPa] (eq. 27), inputs u = [pi_c, N_hat, X] (eq. 28), outputs
y = [T_air,out,e [K], W_total [W]] (eq. 29), parameters theta (eq. 8) from the plant each step.

Simpler than the plant on purpose: fixed mean void fractions (no charge migration), walls at
saturation temperature (lumped into the pressure capacitance), saturated liquid leaving the
condenser, no displacement controller, no actuator lags. The condenser inlet enthalpy is
theta_5 as in the paper.

Two choices beyond the paper's text, both measured to matter (docs/controllers.md, "Decisions beyond the paper's text"):
the compressor is volumetric - theta_1 is the flow at the measured suction pressure, and the
model scales it with the suction vapour density, m(p_e) = theta_1 rho_g(p_e) / rho_g(p_e,meas);
and compressor power uses the isentropic rise of the model's own fit, so it sees the head
pressure; and an engaged compressor draws a nominal parasitic power (drag at minimum stroke,
clutch coil) that declutching saves - the reason declutching can save energy at all. With
theta_1 held fixed instead, extra condenser air shows up as a colder evaporator and *more*
compressor work, and full control never opens the AGS.

``evaluate`` returns f = dx/dt, g = y and the Jacobians A, B, C, D of eq. (10), all analytic
(checked against central finite differences in ``tests/test_mpc_model.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mpc import kernels
from mpc.fits import (FIT_CONDENSER_CAPACITANCE, FIT_CONDENSER_LIQUID_ENTHALPY, FIT_CONDENSER_SATURATION,
                      FIT_EVAPORATOR_CAPACITANCE, FIT_EVAPORATOR_SATURATION, FIT_EVAPORATOR_VAPOUR_DENSITY,
                      FIT_ISENTROPIC_RISE, PropertyFits, isentropic_rise_fit, log_cubic, log_log_cubic,
                      property_fits)
from mpc.linearization import Linearization
from mpc.parameters import MPCConfig
from mpc.qp_records import step_record
from plant.interface import Measurements

# Paper eq. (7): Q_c = a N + b v + c v^2 + d X N + e X v [m3/s].
Q_C_FAN, Q_C_SPEED, Q_C_SPEED_SQ, Q_C_AGS_FAN, Q_C_AGS_SPEED = 0.07722, 0.01057, 4.913e-5, 0.2039, 0.002671
#: Smallest air flow [m3/s] used in the epsilon-NTU conductance (avoids 0/0 at standstill).
MIN_AIR_FLOW_M3_PER_S = 1e-6

#: Positions in a :class:`plant.interface.Measurements` as an array (the models' ``qp_step``
#: read it); theta (eq. 8) is the seven entries from the engaged flow on, in the paper's order.
(M_AIR_OUT, M_PC, M_PE, M_FLOW, M_AIR_FLOW, M_AIR_IN) = (
    Measurements._fields.index(name) for name in ("evaporator_air_out_k", "condenser_pressure_kpa",
                                                   "evaporator_pressure_kpa", "refrigerant_flow_kg_per_s",
                                                   "evaporator_air_flow_m3_per_s", "evaporator_air_in_k"))
M_POWER = Measurements._fields.index("total_power_w")
M_THETA = M_FLOW   # theta = measured[M_THETA:M_THETA + 7]

#: Entries of :attr:`PredictionModel.parameters`, the array the compiled model reads.
(PM_RHO_CP, PM_FLOW_EXPONENT, PM_CONDENSER_AIR_UA, PM_CONDENSER_AIR_REFERENCE_FLOW, PM_EVAPORATOR_AIR_UA,
 PM_EVAPORATOR_AIR_REFERENCE_FLOW, PM_COMPRESSOR_EFFICIENCY, PM_COMPRESSOR_PARASITIC_W, PM_FAN_PRESSURE_PA,
 PM_FAN_EFFICIENCY, PM_AIR_DENSITY, PM_MOMENTUM_LOSS) = range(12)


@njit(cache=True, error_model="numpy")
def conductance(rho_cp: float, exponent: float, flow: float, ua_ref: float,
                flow_ref: float) -> tuple[float, float]:
    """G(Q) = rho c_p Q (1 - exp(-NTU)) [W/K] and dG/dQ, NTU = UA(Q) / (rho c_p Q) (eq. 6),
    with UA(Q) = ua_ref (Q / flow_ref)^exponent."""
    q = max(flow, MIN_AIR_FLOW_M3_PER_S)
    z = ua_ref * (q / flow_ref) ** exponent / (rho_cp * q)
    e = math.exp(-z)
    g = rho_cp * q * (1.0 - e)
    dg = rho_cp * (1.0 - e) + rho_cp * e * (exponent - 1.0) * z
    return g, (dg if flow > MIN_AIR_FLOW_M3_PER_S else 0.0)


def model_fits(config: MPCConfig, refrigerant: str, evaporator_wall_j_per_k: float) -> PropertyFits:
    """The model's property fits over the bounds of eq. (31); the evaporator's pressure
    capacitance includes ``evaporator_wall_j_per_k`` of wall (0 where the wall is a state)."""
    m, c = config.model, config.constraints
    return property_fits(
        refrigerant,
        (c.condenser_pressure_min_kpa, c.condenser_pressure_max_kpa),
        (c.evaporator_pressure_min_kpa, c.evaporator_pressure_max_kpa),
        m.condenser_volume_l * 1e-3, m.condenser_void_fraction, m.condenser_wall_heat_capacity_j_per_k,
        m.evaporator_volume_l * 1e-3, m.evaporator_void_fraction, evaporator_wall_j_per_k)


@njit(cache=True, error_model="numpy")
def speed_partials(air_density_kg_per_m3, momentum_loss_fraction, fan_max_total_pressure_pa, fan_efficiency,
                   v, fan, ags, dg_c, t_c, t_in_c, cap_c):
    """d(dp_c/dt)/dv [kPa/s per m/s] and dW_total/dv [W per m/s] through eq. (7)'s air flow,
    the fan law and eq. (9)'s drag: what a speed preview changes in the prediction."""
    dq_dv = Q_C_SPEED + 2.0 * Q_C_SPEED_SQ * v + Q_C_AGS_SPEED * ags
    d_pc = -dg_c * dq_dv * (t_c - t_in_c) / cap_c
    rho_loss = air_density_kg_per_m3 * momentum_loss_fraction
    extra_flow = Q_C_FAN * fan + Q_C_AGS_FAN * ags * fan + Q_C_AGS_SPEED * ags * v
    d_power = (dq_dv * fan_max_total_pressure_pa * fan * fan / fan_efficiency
               + 2.0 * rho_loss * v * extra_flow + rho_loss * v * v * Q_C_AGS_SPEED * ags)
    return d_pc, d_power


@njit(cache=True, error_model="numpy")
def evaluate(p, fits, x, u, theta, measured_evaporator_pressure_kpa):
    """Dynamics f, outputs g and the analytic Jacobians A, B, C, D (eq. 10), E and F (speed) of
    eqs. (6)-(9) at (x, u = [pi_c, N_hat, X, s], theta); ``p`` is
    :attr:`PredictionModel.parameters`, ``fits`` its fit table."""
    p_c, p_e = x[0], x[1]
    pi_c, fan, ags = u[0], u[1], u[2]
    flow_measured, q_e, t_in_c, t_in_e, h_in_c, v, h_in_comp = (theta[0], theta[1], theta[2], theta[3],
                                                                 theta[4], theta[5], theta[6])
    rho_cp = p[PM_RHO_CP]
    rho_meas, _ = log_log_cubic(fits[FIT_EVAPORATOR_VAPOUR_DENSITY], measured_evaporator_pressure_kpa)
    rho_suc, drho_suc = log_log_cubic(fits[FIT_EVAPORATOR_VAPOUR_DENSITY], p_e)
    mdot = flow_measured * rho_suc / rho_meas      # volumetric compressor
    dmdot = flow_measured * drho_suc / rho_meas    # d mdot / d p_e

    # Condenser air flow, eq. (7), and its input sensitivities.
    q_c = (Q_C_FAN * fan + Q_C_SPEED * v + Q_C_SPEED_SQ * v * v + Q_C_AGS_FAN * ags * fan
           + Q_C_AGS_SPEED * ags * v)
    dq_dfan = Q_C_FAN + Q_C_AGS_FAN * ags
    dq_dags = Q_C_AGS_FAN * fan + Q_C_AGS_SPEED * v

    t_c, dt_c = log_cubic(fits[FIT_CONDENSER_SATURATION], p_c)
    h_l, dh_l = log_cubic(fits[FIT_CONDENSER_LIQUID_ENTHALPY], p_c)
    cap_c, dcap_c = log_cubic(fits[FIT_CONDENSER_CAPACITANCE], p_c)
    t_e, dt_e = log_cubic(fits[FIT_EVAPORATOR_SATURATION], p_e)
    cap_e, dcap_e = log_cubic(fits[FIT_EVAPORATOR_CAPACITANCE], p_e)
    g_c, dg_c = conductance(rho_cp, p[PM_FLOW_EXPONENT], q_c, p[PM_CONDENSER_AIR_UA],
                            p[PM_CONDENSER_AIR_REFERENCE_FLOW])
    g_e, _ = conductance(rho_cp, p[PM_FLOW_EXPONENT], q_e, p[PM_EVAPORATOR_AIR_UA],
                         p[PM_EVAPORATOR_AIR_REFERENCE_FLOW])

    # Eq. (6), condenser: air carries heat away, refrigerant brings pi_c m (h_in,c - h_l).
    num_c = -g_c * (t_c - t_in_c) + pi_c * mdot * (h_in_c - h_l)
    f1 = num_c / cap_c
    # Eq. (6), evaporator: air heats the refrigerant, flow brings h_l and removes h_in,comp.
    num_e = g_e * (t_in_e - t_e) + pi_c * mdot * (h_l - h_in_comp)
    f2 = num_e / cap_e

    # Eq. (6) outlet air: T_out,e = T_ref,e + (T_in,e - T_ref,e) exp(-NTU_e).
    exp_ntu_e = 1.0 - g_e / (rho_cp * max(q_e, MIN_AIR_FLOW_M3_PER_S))
    g1 = t_e + (t_in_e - t_e) * exp_ntu_e
    # Eq. (9): compressor + fan + underhood drag.
    dh_s, ddh_pc, ddh_pe = isentropic_rise_fit(fits[FIT_ISENTROPIC_RISE], p_c, p_e)
    eta = p[PM_COMPRESSOR_EFFICIENCY]
    parasitic = p[PM_COMPRESSOR_PARASITIC_W]
    w_comp = pi_c * (mdot * dh_s / eta + parasitic)
    dp_fan, fan_efficiency = p[PM_FAN_PRESSURE_PA], p[PM_FAN_EFFICIENCY]
    w_fan = q_c * dp_fan * fan * fan / fan_efficiency
    drag_k = p[PM_AIR_DENSITY] * v * v * p[PM_MOMENTUM_LOSS]
    extra_flow = Q_C_FAN * fan + Q_C_AGS_FAN * ags * fan + Q_C_AGS_SPEED * ags * v
    w_drag = drag_k * extra_flow  # 1/2 rho A v^3 dC_d with dC_d = 2 k dQ / (A v)
    g2 = w_comp + w_fan + w_drag

    # The squares are products here (correctly rounded); the interpreted model squared through
    # libm's pow, which differs by an ulp for ~0.07 % of arguments: the paper study's metrics
    # moved by at most 1.2e-11 relative, in 1 of its 601 tasks.
    a = np.empty((2, 2))
    a[0, 0] = (-g_c * dt_c - pi_c * mdot * dh_l) / cap_c - num_c * dcap_c / cap_c ** 2
    a[0, 1] = pi_c * dmdot * (h_in_c - h_l) / cap_c
    a[1, 0] = pi_c * mdot * dh_l / cap_e
    a[1, 1] = (-g_e * dt_e + pi_c * dmdot * (h_l - h_in_comp)) / cap_e - num_e * dcap_e / cap_e ** 2
    # The set-point offset (column 4) acts through the vehicle's displacement control,
    # which eqs. (6)-(9) do not model: zero here (full-setpoint needs the structured model).
    b = np.zeros((2, 4))
    b[0, 0] = mdot * (h_in_c - h_l) / cap_c
    b[0, 1] = -dg_c * dq_dfan * (t_c - t_in_c) / cap_c
    b[0, 2] = -dg_c * dq_dags * (t_c - t_in_c) / cap_c
    b[1, 0] = mdot * (h_l - h_in_comp) / cap_e
    c = np.empty((2, 2))
    c[0, 0] = 0.0
    c[0, 1] = dt_e * (1.0 - exp_ntu_e)
    c[1, 0] = pi_c * mdot * ddh_pc / eta
    c[1, 1] = pi_c * (mdot * ddh_pe + dmdot * dh_s) / eta
    fan_power_per_fan = (dq_dfan * fan * fan + 2.0 * q_c * fan) * dp_fan / fan_efficiency
    d = np.zeros((2, 4))
    d[1, 0] = mdot * dh_s / eta + parasitic
    d[1, 1] = fan_power_per_fan + drag_k * dq_dfan
    d[1, 2] = dq_dags * dp_fan * fan * fan / fan_efficiency + drag_k * dq_dags
    d_pc, d_power = speed_partials(p[PM_AIR_DENSITY], p[PM_MOMENTUM_LOSS], dp_fan, fan_efficiency,
                                   v, fan, ags, dg_c, t_c, t_in_c, cap_c)
    return (np.array([f1, f2]), np.array([g1, g2]), a, b, c, d, np.array([d_pc, 0.0]),
            np.array([0.0, d_power]))


@njit(cache=True, error_model="numpy")
def qp_step(p, fits, measured, integrator, u_op, bias_correction, *step):
    """A controller step's QP from the measurement array in one call, for eqs. (6)-(9): the
    measured pressures as the state, :func:`evaluate` there (theta held), then
    :func:`mpc.kernels.measured_qp` (``integrator`` is unused: :func:`mpc.structured.qp_step`
    takes the same arguments). Returns x_op and the cost constant."""
    x = np.array([measured[M_PC], measured[M_PE]])
    f, g, a, b, c, d, _e, _f = evaluate(p, fits, x, u_op, measured[M_THETA:M_THETA + 7], measured[M_PE])
    return x, kernels.measured_qp(a, b, f, c, d, g, x, u_op, measured[M_AIR_OUT], measured[M_POWER],
                                  bias_correction, step_record(step))


class PredictionModel:
    """Eqs. (6)-(9) with the model's own nominal parameters and property fits; ``evaluate`` is
    the compiled :func:`evaluate` on :attr:`parameters` and the fit table."""

    n_states = 2
    #: The controller step's one compiled call (:meth:`mpc.qp.QPBuilder.build_measured`).
    step_kernel = staticmethod(qp_step)

    def __init__(self, config: MPCConfig, refrigerant: str):
        m = config.model
        self.params = m
        self.fits = model_fits(config, refrigerant, m.evaporator_wall_heat_capacity_j_per_k)
        self.fit_table = self.fits.table()
        self.rho_cp = m.air_density_kg_per_m3 * m.air_specific_heat_j_per_kg_k
        values = {PM_RHO_CP: self.rho_cp, PM_FLOW_EXPONENT: m.air_side_flow_exponent,
                  PM_CONDENSER_AIR_UA: m.condenser_air_ua_w_per_k,
                  PM_CONDENSER_AIR_REFERENCE_FLOW: m.condenser_air_reference_flow_m3_per_s,
                  PM_EVAPORATOR_AIR_UA: m.evaporator_air_ua_w_per_k,
                  PM_EVAPORATOR_AIR_REFERENCE_FLOW: m.evaporator_air_reference_flow_m3_per_s,
                  PM_COMPRESSOR_EFFICIENCY: m.compressor_efficiency,
                  PM_COMPRESSOR_PARASITIC_W: m.compressor_parasitic_power_w,
                  PM_FAN_PRESSURE_PA: m.fan_max_total_pressure_pa, PM_FAN_EFFICIENCY: m.fan_efficiency,
                  PM_AIR_DENSITY: m.air_density_kg_per_m3, PM_MOMENTUM_LOSS: m.momentum_loss_fraction}
        self.parameters = np.array([values[i] for i in range(len(values))], dtype=float)

    def evaluate(self, x, u, theta, measured_evaporator_pressure_kpa: float | None = None) -> Linearization:
        """Dynamics, outputs and analytic Jacobians at (x, u, theta).

        ``measured_evaporator_pressure_kpa`` is the suction pressure at which theta_1 was
        measured (default: x's own p_e, i.e. evaluating at the measured state).
        """
        x = np.asarray(x, dtype=float)[:2]
        u4 = np.zeros(4)
        u4[:min(len(u), 4)] = np.asarray(u, dtype=float)[:4]
        p_meas = x[1] if measured_evaporator_pressure_kpa is None else measured_evaporator_pressure_kpa
        return Linearization(*evaluate(self.parameters, self.fit_table, np.ascontiguousarray(x), u4,
                                       np.asarray(theta, dtype=float), float(p_meas)))

    def dynamics(self, x, u, theta, measured_evaporator_pressure_kpa=None) -> np.ndarray:
        return self.evaluate(x, u, theta, measured_evaporator_pressure_kpa).f

    def outputs(self, x, u, theta, measured_evaporator_pressure_kpa=None) -> np.ndarray:
        return self.evaluate(x, u, theta, measured_evaporator_pressure_kpa).g
