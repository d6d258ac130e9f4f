"""The vehicle's production-style A/C logic: the paper's Table 1 baseline.

Clutch engaged all cycle (the built-in displacement controller inside the plant regulates the
evaporator air); condenser fan running whenever the A/C is on, faster with high-side pressure or
at low vehicle speed; AGS fully open. It over-cools the condenser on purpose, as the paper says
GT-Suite's logic did.
"""

from __future__ import annotations

from plant.interface import NO_SOLVE, Commands, Measurements, StepStatus
from plant.parameters import BaselineLogic


def clamp01(value: float) -> float:
    return 0.0 if value < 0.0 else 1.0 if value > 1.0 else value


def baseline_fan_speed(logic: BaselineLogic, condenser_pressure_kpa: float,
                       vehicle_speed_mps: float) -> float:
    """Fan command N_hat in [0, 1]: the larger of a floor, a high-side ramp and a low-speed ramp."""
    pressure_term = clamp01((condenser_pressure_kpa - logic.fan_pressure_start_kpa)
                            / (logic.fan_pressure_full_kpa - logic.fan_pressure_start_kpa))
    speed_term = 0.0
    if logic.fan_low_speed_threshold_mps > 0.0:
        speed_term = clamp01(1.0 - vehicle_speed_mps / logic.fan_low_speed_threshold_mps)
    return max(logic.fan_minimum_when_on, pressure_term, speed_term)


class BaselineController:
    """Clutch always engaged; fan and AGS by :func:`baseline_fan_speed` and a fixed AGS opening."""

    name = "baseline"

    def __init__(self, logic: BaselineLogic):
        self.logic = logic

    def reset(self) -> None:
        pass

    def step(self, m: Measurements) -> tuple[Commands, StepStatus]:
        fan = baseline_fan_speed(self.logic, m.condenser_pressure_kpa, m.vehicle_speed_mps)
        return Commands(1, fan, self.logic.ags_open_fraction), NO_SOLVE
