"""The structured prediction model as an object (``[model] structure = "plant"``): its
parameters packed into the array the compiled equations of :mod:`mpc.structured` read, its
property fits, the controller's copy of the vehicle's displacement control law, the state
estimate from measurements and f, g and the Jacobians as a :class:`mpc.linearization.Linearization`.
"""

from __future__ import annotations

import numpy as np

from mpc.linearization import Linearization
from mpc.model import model_fits
from mpc.parameters import MPCConfig
from mpc.structured import (CM3_M3, N_STATES, SP_AIR_DENSITY, SP_COIL_POWER_W, SP_COMPRESSOR_EFFICIENCY,
                            SP_CONDENSER_AIR_REFERENCE_FLOW, SP_CONDENSER_AIR_UA, SP_DRAG_TORQUE_N_M,
                            SP_EVAPORATOR_AIR_REFERENCE_FLOW, SP_EVAPORATOR_AIR_UA, SP_FAN_EFFICIENCY,
                            SP_FAN_PRESSURE_PA, SP_FLOW_EXPONENT, SP_INTEGRAL_GAIN, SP_MIN_STROKE,
                            SP_MOMENTUM_LOSS, SP_OFFSET_MAX_K, SP_PROPORTIONAL_GAIN, SP_REFERENCE_K,
                            SP_REFRIGERANT_UA, SP_RHO_CP, SP_SENSOR_TIME_CONSTANT, SP_SUCTION,
                            SP_SUCTION_SETPOINT_KPA, SP_SWEPT_VOLUME_M3, SP_WALL_HEAT_CAPACITY,
                            control_error, evaluate, integrated, measured_state, qp_step, stroke,
                            suction_setpoint)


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
        m = self.model
        self.integrator = integrated(m.parameters, m.fit_table, np.asarray(x, dtype=float), float(dt_s),
                                     float(setpoint_fraction), float(self.integrator))


class StructuredModel:
    """The five-state model with the plant's structure; ``evaluate`` gives f, g and Jacobians
    (the compiled :func:`mpc.structured.evaluate` on this model's :attr:`parameters` and fit table)."""

    n_states = N_STATES
    #: The controller step's one compiled call (:meth:`mpc.qp.QPBuilder.build_measured`).
    step_kernel = staticmethod(qp_step)

    def __init__(self, config: MPCConfig, refrigerant: str, reference_k: float):
        m = config.model
        self.params = m
        self.reference_k = reference_k
        # The wall is a state here, so the evaporator's pressure capacitance holds refrigerant only.
        self.fits = model_fits(config, refrigerant, 0.0)
        self.fit_table = self.fits.table()
        self.rho_cp = m.air_density_kg_per_m3 * m.air_specific_heat_j_per_kg_k
        self.suction = m.displacement_regulated == "suction_pressure"
        self.offset_max_k = config.constraints.setpoint_offset_max_k
        kp, ki = self.gain()
        values = {SP_RHO_CP: self.rho_cp, SP_FLOW_EXPONENT: m.air_side_flow_exponent,
                  SP_CONDENSER_AIR_UA: m.condenser_air_ua_w_per_k,
                  SP_CONDENSER_AIR_REFERENCE_FLOW: m.condenser_air_reference_flow_m3_per_s,
                  SP_EVAPORATOR_AIR_UA: m.evaporator_air_ua_w_per_k,
                  SP_EVAPORATOR_AIR_REFERENCE_FLOW: m.evaporator_air_reference_flow_m3_per_s,
                  SP_REFRIGERANT_UA: m.evaporator_refrigerant_ua_w_per_k,
                  SP_WALL_HEAT_CAPACITY: m.evaporator_wall_heat_capacity_j_per_k,
                  SP_SENSOR_TIME_CONSTANT: m.sensor_time_constant_s,
                  SP_COMPRESSOR_EFFICIENCY: m.compressor_efficiency,
                  SP_SWEPT_VOLUME_M3: m.compressor_displacement_cm3 * CM3_M3 * m.compressor_volumetric_efficiency,
                  SP_DRAG_TORQUE_N_M: m.compressor_drag_torque_n_m, SP_COIL_POWER_W: m.clutch_coil_power_w,
                  SP_FAN_PRESSURE_PA: m.fan_max_total_pressure_pa, SP_FAN_EFFICIENCY: m.fan_efficiency,
                  SP_AIR_DENSITY: m.air_density_kg_per_m3, SP_MOMENTUM_LOSS: m.momentum_loss_fraction,
                  SP_SUCTION: 1.0 if self.suction else 0.0, SP_PROPORTIONAL_GAIN: kp, SP_INTEGRAL_GAIN: ki,
                  SP_MIN_STROKE: m.displacement_min_fraction, SP_REFERENCE_K: reference_k,
                  SP_OFFSET_MAX_K: self.offset_max_k,
                  SP_SUCTION_SETPOINT_KPA: m.displacement_suction_setpoint_kpa}
        self.parameters = np.array([values[i] for i in range(len(values))], dtype=float)

    # --- the vehicle's displacement control law ----------------------------------------------

    def control_error(self, x, setpoint_fraction: float = 0.0) -> tuple[float, float]:
        """e of the law and de/ds (:func:`mpc.structured.control_error`)."""
        return control_error(self.parameters, self.fit_table, np.asarray(x, dtype=float), float(setpoint_fraction))

    def suction_setpoint(self, offset_k: float) -> tuple[float, float]:
        """p_set(offset) [kPa] and dp_set/d offset [kPa/K] (:func:`mpc.structured.suction_setpoint`)."""
        return suction_setpoint(self.parameters, self.fit_table, float(offset_k))

    def gain(self) -> tuple[float, float]:
        m = self.params
        if self.suction:
            return m.displacement_suction_proportional_gain_per_kpa, m.displacement_suction_integral_gain_per_kpa_s
        return m.displacement_proportional_gain_per_k, m.displacement_integral_gain_per_k_s

    def stroke(self, e: float, integrator: float) -> tuple[float, float]:
        """D = clamp(K_p e + I, D_min, 1) and dD/draw (:func:`mpc.structured.stroke`)."""
        return stroke(self.parameters, float(e), float(integrator))

    # --- state estimate from measurements ----------------------------------------------------

    def state(self, measurements, integrator: float) -> np.ndarray:
        """x from a measurement: the wall by inverting the air-side map at the sensed air
        (:func:`mpc.structured.measured_state`)."""
        return self.estimate(measurements, integrator)[0]

    def estimate(self, measurements, integrator: float, setpoint_fraction: float = 0.0) -> tuple[np.ndarray, float]:
        """:meth:`state` of a measurement and mu_meas [kg/s per unit stroke], theta_1 over the
        stroke the law gives there (:func:`mpc.structured.measured_state`, as the controller step's one call)."""
        return measured_state(self.parameters, self.fit_table, np.array(measurements, dtype=float),
                              float(integrator), float(setpoint_fraction))

    def flow_scales(self, speeds_mps: np.ndarray, measured_speed_mps: float) -> np.ndarray:
        """A previewed step's factor on the measured flow per unit stroke: the compressor-speed
        map at its speed over the map at the measured speed (ones where the map is empty)."""
        m = self.params
        speeds = np.asarray(speeds_mps, dtype=float)
        if not m.compressor_speed_map_rpm:
            return np.ones_like(speeds)
        grid, rpm = m.compressor_speed_map_vehicle_speeds_mps, m.compressor_speed_map_rpm
        return np.interp(speeds, grid, rpm) / np.interp(measured_speed_mps, grid, rpm)

    # --- dynamics ------------------------------------------------------------------------------

    def evaluate(self, x, u, theta, flow_per_stroke: float, measured_evaporator_pressure_kpa: float) -> Linearization:
        """f = dx/dt, g = y and the analytic Jacobians A, B, C, D (eq. 10) at (x, u, theta)."""
        u4 = np.zeros(4)
        u4[:len(u)] = u
        return Linearization(*evaluate(self.parameters, self.fit_table, np.asarray(x, dtype=float), u4,
                                       np.asarray(theta, dtype=float), float(flow_per_stroke),
                                       float(measured_evaporator_pressure_kpa)))
