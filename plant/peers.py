"""Rule-based peers of the SLMPC: what a practitioner would deploy instead.

Both keep the vehicle's baseline fan/AGS logic (:func:`plant.baseline.baseline_fan_speed`) and
leave the compressor's built-in displacement control active, so they differ from the baseline
only in what the issue of each names:

* :class:`ThermostatController` cycles the clutch with hysteresis on the sensed evaporator-outlet
  air: engage above T_ref + ``centre_offset_k`` + ``upper_band_k``, release below T_ref +
  ``centre_offset_k`` - ``lower_band_k``, with optional minimum on and off times (the classic
  cycling-clutch thermostat; the centre offset puts the band where a preset's air settles, which
  on a suction-pressure-controlled compressor is not T_ref).
* :class:`SetpointController` never cycles: it shifts the built-in displacement controller's
  set-point by ``setpoint_offset_k`` (for a suction-controlled compressor, its suction set-point's
  saturation temperature), i.e. it simply cools less.
* :class:`ThermostatSetpointController` does both: the thermostat's clutch cycling on top of a
  shifted set-point.

Parameters validate at construction, so no path can build an out-of-range peer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant.baseline import baseline_fan_speed
from plant.configuration import plain
from plant.interface import NO_SOLVE, Commands, Measurements, StepStatus
from plant.parameters import BaselineLogic

KELVIN = 273.15
#: Allowed set-point shift [K]: from 4 K colder to 12 K warmer than T_ref (above ~16 degC air
#: out the evaporator no longer dehumidifies; below ~0 degC the coil frosts).
SETPOINT_OFFSET_RANGE_K = (-4.0, 12.0)
#: Widest thermostat band half [K] and longest minimum on/off time [s] accepted.
MAX_BAND_K = 20.0
MAX_MIN_TIME_S = 600.0


def _finite_in(value: float, lo: float, hi: float, what: str, unit: str) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{what} = {plain(value)}: expected a value in [{lo:g}, {hi:g}] {unit}")


@dataclass(frozen=True)
class ThermostatSettings:
    """Hysteresis band around T_ref + ``centre_offset_k`` [K] and minimum clutch on/off times [s]."""
    upper_band_k: float = 1.0
    lower_band_k: float = 0.0
    min_on_s: float = 0.0
    min_off_s: float = 0.0
    centre_offset_k: float = 0.0

    def __post_init__(self):
        _finite_in(self.centre_offset_k, -MAX_BAND_K, MAX_BAND_K, "centre_offset_k", "K")
        _finite_in(self.upper_band_k, 0.0, MAX_BAND_K, "upper_band_k", "K")
        _finite_in(self.lower_band_k, 0.0, MAX_BAND_K, "lower_band_k", "K")
        _finite_in(self.min_on_s, 0.0, MAX_MIN_TIME_S, "min_on_s", "s")
        _finite_in(self.min_off_s, 0.0, MAX_MIN_TIME_S, "min_off_s", "s")
        if self.upper_band_k + self.lower_band_k <= 0.0:
            raise ValueError("upper_band_k + lower_band_k must be > 0 K (the engage threshold "
                             "above the release threshold), got 0")


@dataclass(frozen=True)
class SetpointSettings:
    """Shift of the built-in displacement controller's set-point [K]."""
    setpoint_offset_k: float = 3.0

    def __post_init__(self):
        _finite_in(self.setpoint_offset_k, *SETPOINT_OFFSET_RANGE_K, "setpoint_offset_k", "K")


class ThermostatController:
    """Clutch cycling with hysteresis on the sensed outlet air; baseline fan and AGS."""

    name = "thermostat"

    def __init__(self, settings: ThermostatSettings, logic: BaselineLogic, reference_c: float):
        self.settings = settings
        self.logic = logic
        centre_k = reference_c + KELVIN + settings.centre_offset_k
        self.engage_above_k = centre_k + settings.upper_band_k
        self.release_below_k = centre_k - settings.lower_band_k
        self.reset()

    def reset(self) -> None:
        self.engaged = 1  # the A/C is switched on at max at t = 0
        self.since_change_s = math.inf

    def step(self, m: Measurements) -> tuple[Commands, StepStatus]:
        s = self.settings
        air = m.evaporator_air_out_k
        if self.engaged and air < self.release_below_k and self.since_change_s >= s.min_on_s:
            self.engaged, self.since_change_s = 0, 0.0
        elif not self.engaged and air > self.engage_above_k and self.since_change_s >= s.min_off_s:
            self.engaged, self.since_change_s = 1, 0.0
        self.since_change_s += 1.0  # one control step
        fan = baseline_fan_speed(self.logic, m.condenser_pressure_kpa, m.vehicle_speed_mps)
        return Commands(self.engaged, fan, self.logic.ags_open_fraction), NO_SOLVE


class SetpointController:
    """Clutch always engaged, displacement set-point shifted by ``setpoint_offset_k``; baseline fan/AGS."""

    name = "setpoint"

    def __init__(self, settings: SetpointSettings, logic: BaselineLogic):
        self.settings = settings
        self.logic = logic

    def reset(self) -> None:
        pass

    def step(self, m: Measurements) -> tuple[Commands, StepStatus]:
        fan = baseline_fan_speed(self.logic, m.condenser_pressure_kpa, m.vehicle_speed_mps)
        return (Commands(1, fan, self.logic.ags_open_fraction, self.settings.setpoint_offset_k),
                NO_SOLVE)


class ThermostatSetpointController(ThermostatController):
    """The thermostat's clutch cycling with the displacement set-point shifted by
    ``setpoint_offset_k``; baseline fan/AGS."""

    name = "thermostat-setpoint"

    def __init__(self, settings: ThermostatSettings, offset: SetpointSettings, logic: BaselineLogic,
                 reference_c: float):
        super().__init__(settings, logic, reference_c)
        self.offset = offset

    def step(self, m: Measurements) -> tuple[Commands, StepStatus]:
        commands, status = super().step(m)
        return commands._replace(displacement_setpoint_offset_k=self.offset.setpoint_offset_k), status
