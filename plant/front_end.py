"""Front end: condenser air flow (paper eq. 7), condenser fan power and underhood drag (eq. 9).

The grille shutter (AGS) opening X and fan speed N_hat set the cooling-air flow Q_c through the
condenser together with the vehicle speed v; the fan's electric power follows the fan laws, and
the extra underhood flow an open AGS and a running fan cause costs aerodynamic drag.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from plant.parameters import Fan, FrontEnd

# Paper eq. (7): condenser air flow Q_c [m3/s] from fan N_hat, vehicle speed v [m/s], AGS X.
Q_C_FAN = 0.07722
Q_C_SPEED = 0.01057
Q_C_SPEED_SQ = 4.913e-5
Q_C_AGS_FAN = 0.2039
Q_C_AGS_SPEED = 0.002671


@njit(cache=True, error_model="numpy")
def condenser_air_flow_m3_per_s(fan_speed: float, ags_opening: float, speed_mps: float) -> float:
    """Condenser air flow Q_c [m3/s], paper eq. (7)."""
    return (Q_C_FAN * fan_speed + Q_C_SPEED * speed_mps + Q_C_SPEED_SQ * speed_mps * speed_mps
            + Q_C_AGS_FAN * ags_opening * fan_speed + Q_C_AGS_SPEED * ags_opening * speed_mps)


@njit(cache=True, error_model="numpy")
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


#: Entries of :attr:`FrontEndModel.parameters`, the array the compiled plant reads.
FAN_PRESSURE_PA, FAN_EFFICIENCY, FRONTAL_AREA_M2, MOMENTUM_LOSS_FRACTION = range(4)
N_FRONT_END_PARAMETERS = 4


@njit(cache=True, error_model="numpy")
def front_end_flow(p, fan_speed, ags_opening, speed_mps, closed_off_flow_m3_per_s, drag_power_per_cd_w):
    """Condenser air flow Q_c [m3/s] (eq. 7), fan electric power Q_c dp_t / eta_fan with
    dp_t ~ N_hat^2 [W] and underhood drag power (eq. 9) [W] at one instant; ``p`` is
    :attr:`FrontEndModel.parameters`."""
    q_c = condenser_air_flow_m3_per_s(fan_speed, ags_opening, speed_mps)
    w_fan = q_c * p[FAN_PRESSURE_PA] * fan_speed * fan_speed / p[FAN_EFFICIENCY]
    d_cd = drag_coefficient_increase(q_c, closed_off_flow_m3_per_s, speed_mps, p[FRONTAL_AREA_M2],
                                     p[MOMENTUM_LOSS_FRACTION])
    return q_c, w_fan, drag_power_per_cd_w * d_cd


class FrontEndModel:
    """Fan laws and drag of the front end: :func:`front_end_flow` per sub-step on
    :attr:`parameters` (what a speed fixes for a control step: :func:`plant.kernel.conditions`)."""

    def __init__(self, fan: Fan, front_end: FrontEnd, ambient_density_kg_per_m3: float):
        self.fan_pressure_pa = fan.max_total_pressure_pa
        self.fan_efficiency = fan.efficiency
        self.frontal_area_m2 = front_end.frontal_area_m2
        self.momentum_loss_fraction = front_end.momentum_loss_fraction
        self.ambient_density_kg_per_m3 = ambient_density_kg_per_m3
        self.parameters = np.array([self.fan_pressure_pa, self.fan_efficiency, self.frontal_area_m2,
                                    self.momentum_loss_fraction], dtype=float)
