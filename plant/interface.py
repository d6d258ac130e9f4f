"""The narrow interface where plant and controller meet.

Each 1-s control step the plant hands a controller :class:`Measurements` - outputs
y = [T_air,out,e, W_total], states x = [p_c, p_e] and the parameter vector theta of the paper's
eq. (8) - and the controller answers with :class:`Commands` u = [pi_c, N_hat, X] and a
:class:`StepStatus`. Nothing else crosses: a controller never reads plant internals.

A :class:`Plant` is what the closed loop drives: the bundled physics plant
(:class:`plant.vehicle.VehiclePlant`) or a plant exported as an FMU (:class:`plant.fmu.FMUPlant`).
It answers each step with a :class:`StepRecord` of the signals the metrics use; a signal a plant
cannot give is NaN.

The four per-step values are named tuples: immutable like frozen dataclasses, and built in
under 1 us where a frozen dataclass of 12-17 fields takes 3-4 us - per step, four of them, in a
loop whose whole budget is ~15 us (``acstudy bench``). Change one with ``value._replace(...)``.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol


class Measurements(NamedTuple):
    """What the vehicle's sensors and energy-management model report each control step.

    y (eq. 29): ``evaporator_air_out_k`` (T_air,out,e, sensed), ``total_power_w`` (W_total).
    x (eq. 27): ``condenser_pressure_kpa`` (p_c), ``evaporator_pressure_kpa`` (p_e).
    theta (eq. 8): ``refrigerant_flow_kg_per_s`` (m_dot_ref, the flow an engaged compressor
    would deliver at the present speed and displacement - not 0 with the clutch open),
    ``evaporator_air_flow_m3_per_s`` (Q_e), ``condenser_air_in_k`` (T_air,in,c),
    ``evaporator_air_in_k`` (T_air,in,e), ``condenser_inlet_enthalpy_j_per_kg`` (h_in,c),
    ``vehicle_speed_mps`` (v), ``compressor_inlet_enthalpy_j_per_kg`` (h_in,comp).
    """
    time_s: float
    evaporator_air_out_k: float
    total_power_w: float
    condenser_pressure_kpa: float
    evaporator_pressure_kpa: float
    refrigerant_flow_kg_per_s: float
    evaporator_air_flow_m3_per_s: float
    condenser_air_in_k: float
    evaporator_air_in_k: float
    condenser_inlet_enthalpy_j_per_kg: float
    vehicle_speed_mps: float
    compressor_inlet_enthalpy_j_per_kg: float

    @property
    def theta(self) -> tuple[float, ...]:
        """theta of eq. (8) in the paper's order."""
        return (self.refrigerant_flow_kg_per_s, self.evaporator_air_flow_m3_per_s,
                self.condenser_air_in_k, self.evaporator_air_in_k,
                self.condenser_inlet_enthalpy_j_per_kg, self.vehicle_speed_mps,
                self.compressor_inlet_enthalpy_j_per_kg)


class Commands(NamedTuple):
    """Actuator commands u (eq. 28): clutch pi_c in {0, 1}, fan N_hat and AGS X in [0, 1].

    ``displacement_setpoint_offset_k`` (beyond the paper, default 0) shifts the set-point of
    the compressor's built-in displacement controller by this many kelvin: with outlet-air
    control (``displacement_control.regulated = "outlet_air"``) the controller holds
    T_ref + offset; with suction-pressure control it holds the saturation pressure at
    T_sat(p_set) + offset, so a positive offset raises the suction pressure and the coil
    temperature alike. The baseline controller always sends 0.
    """
    clutch_command: int
    fan_speed_command: float
    ags_command: float
    displacement_setpoint_offset_k: float = 0.0


class StepStatus(NamedTuple):
    """What a controller reports about one step (all zero for rule-based controllers)."""
    solver_status: str = "none"
    qp_failed: bool = False
    slack_kpa: float = 0.0
    controller_time_s: float = 0.0
    relaxed_clutch: float = float("nan")


#: The status of a step no optimiser ran in (rule-based controllers), built once.
NO_SOLVE = StepStatus()


class StepRecord(NamedTuple):
    """Signals over one control step: powers, heats and flows are step means, the rest at step
    end. NaN where a plant does not provide the signal (an FMU's map declares which it does)."""
    compressor_power_w: float
    fan_power_w: float
    drag_power_w: float
    condenser_heat_w: float
    evaporator_heat_w: float
    refrigerant_work_w: float
    compressor_flow_kg_per_s: float
    valve_flow_kg_per_s: float
    evaporator_air_out_k: float
    clutch_applied: float  # the controller's command after the high-pressure and frost switches
    clutch_engagement: float
    fan_speed: float
    ags_opening: float
    displacement_fraction: float
    cabin_air_k: float
    high_pressure_cutout_open: float
    frost_cutout_open: float


class Plant(Protocol):
    """What :func:`study.loop.closed_loop.closed_loop` needs of a plant: ``reset`` to the cycle's start,
    then per 1-s step ``measure(v)`` and ``advance(u, v)``; the stored energy for the energy
    balance (NaN if unknown) and the outlet-air reference the RMSE is taken against."""

    reference_k: float

    def reset(self) -> None: ...

    def measure(self, speed_mps: float) -> Measurements: ...

    def advance(self, commands: Commands, speed_mps: float) -> StepRecord: ...

    def stored_energy_j(self) -> float: ...


class Controller(Protocol):
    """Measurements in, commands and a status out; ``reset`` before each run."""

    name: str

    def reset(self) -> None: ...

    def step(self, measurements: Measurements) -> tuple[Commands, StepStatus]: ...
