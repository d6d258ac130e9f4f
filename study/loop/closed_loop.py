"""The closed loop: one pure function from (plant, controller, cycle, run length) to a trajectory.

It prints nothing and writes nothing. Each 1-s step k: the plant is measured at vehicle speed
v_k, the controller returns commands, and the plant integrates one second holding them::

        +-----------+   y, x, theta    +------------+
        |   plant   | ---------------> | controller |
        | (physics) | <--------------- | (baseline/ |
        +-----------+  [pi_c, N, X]    |  SLMPC)    |
              ^                        +------------+
              | v(t) from the drive cycle

Metrics (docs/plants.md, "Comfort metrics"): T_eao RMSE (eq. 36) over the whole run and settled
(after a fixed pull-down time), W_T and its parts, clutch changes per minute of the run's own
length, fan/AGS travel and fan, AGS and displacement set-point reversals.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from plant.drive_cycle import DriveCycle
from plant.interface import Commands, Controller, Measurements, Plant, StepRecord, StepStatus
from plant.properties import KELVIN
from study.settings import SETTLED_FROM_S, WARM_BAND_K

#: Distance to T_ref [K] that counts as "pulled down".
PULLDOWN_BAND_K = 3.0
#: Slack [kPa] above which a step counts as using the soft pressure bounds.
SLACK_USE_THRESHOLD_KPA = 1e-3
#: A command step smaller than this (fraction of full travel) is no movement when counting
#: direction changes: numerical noise of a converged QP is not an actuator reversal.
DIRECTION_DEADBAND = 1e-3
#: The same for the displacement set-point offset [K]: 1e-3 of the default 9-K travel
#: (``constraints.setpoint_offset_max_k``), rounded up to 0.01 K.
SETPOINT_DIRECTION_DEADBAND_K = 0.01


@dataclass
class Trajectory:
    """Every signal of a closed-loop run at 1 Hz, plus run-level facts.

    ``signals`` maps a column name (units in the name) to a numpy array of one value per control
    step. Commands and measurements are at the step start t = k s; powers and heats are means
    over [k, k+1); ``evaporator_air_out_c`` and the ``*_end`` states are at t = k+1 s.
    """
    signals: dict[str, np.ndarray]
    reference_c: float
    run_length_s: float
    wall_time_s: float
    stored_energy_start_j: float
    stored_energy_end_j: float
    controller_name: str
    cycle_name: str

    def to_frame(self) -> pd.DataFrame:
        return pd.DataFrame(self.signals)


def closed_loop(plant: Plant, controller: Controller, cycle: DriveCycle,
                run_length_s: float) -> Trajectory:
    """Simulate ``controller`` driving ``plant`` over the first ``run_length_s`` of ``cycle``.

    ``run_length_s`` = 0 runs the cycle's own length. Raises
    :class:`plant.vehicle.NonPhysicalStateError` if the plant leaves its physics and
    :class:`plant.drive_cycle.DriveCycleError` for a run length past the cycle's end.
    """
    n = int(round(cycle.run_length_s(run_length_s)))  # past the cycle's end: DriveCycleError
    speeds = cycle.per_second(n)
    plant.reset()
    controller.reset()
    measured, commanded, statuses, recorded = [], [], [], []
    e_start = plant.stored_energy_j()
    started = time.perf_counter()
    for k in range(n):
        v = speeds[k]
        m = plant.measure(v)
        u, st = controller.step(m)
        measured.append(m)
        commanded.append(u)
        statuses.append(st)
        recorded.append(plant.advance(u, v))
    wall = time.perf_counter() - started
    cols = _signal_columns(np.arange(n, dtype=float), np.asarray(speeds[:n], dtype=float),
                           measured, commanded, statuses, recorded)
    return Trajectory(signals=cols, reference_c=plant.reference_k - KELVIN, run_length_s=float(n),
                      wall_time_s=wall, stored_energy_start_j=e_start,
                      stored_energy_end_j=plant.stored_energy_j(),
                      controller_name=controller.name, cycle_name=cycle.name)


SIGNALS = ("time_s", "vehicle_speed_mps", "evaporator_air_sensed_c", "evaporator_air_out_c",
           "condenser_pressure_kpa", "evaporator_pressure_kpa", "clutch_command",
           "fan_speed_command", "ags_command", "clutch_engagement", "fan_speed", "ags_opening",
           "displacement_fraction", "compressor_power_w", "fan_power_w", "drag_power_w",
           "total_power_w", "condenser_heat_w", "evaporator_heat_w", "refrigerant_work_w",
           "compressor_flow_kg_per_s", "valve_flow_kg_per_s", "refrigerant_flow_if_engaged_kg_per_s",
           "cabin_air_c", "evaporator_air_in_c", "condenser_air_in_c", "qp_failed", "slack_kpa",
           "controller_time_s", "relaxed_clutch", "clutch_applied", "high_pressure_cutout_open",
           "frost_cutout_open", "setpoint_offset_command_k")


def _signal_columns(time_s: np.ndarray, speed_mps: np.ndarray, measured: list[Measurements],
                    commanded: list[Commands], statuses: list[StepStatus],
                    recorded: list[StepRecord]) -> dict[str, np.ndarray]:
    """:data:`SIGNALS` (and ``solver_status``) from a run's per-step named tuples, a column at a
    time: the loop only keeps what crossed the interface."""
    n = len(time_s)

    def table(rows, fields, text=()):   # transposed by zip: a column per field
        columns = zip(*rows) if rows else ((),) * len(fields)
        return {name: np.array(column, dtype=object if name in text else float).reshape(n)
                for name, column in zip(fields, columns)}

    m = table(measured, Measurements._fields)
    u = table(commanded, Commands._fields)
    r = table(recorded, StepRecord._fields)
    st = table(statuses, StepStatus._fields, text=("solver_status",))
    cols = {
        "time_s": time_s, "vehicle_speed_mps": speed_mps,
        "evaporator_air_sensed_c": m["evaporator_air_out_k"] - KELVIN,
        "evaporator_air_out_c": r["evaporator_air_out_k"] - KELVIN,
        "condenser_pressure_kpa": m["condenser_pressure_kpa"], "evaporator_pressure_kpa": m["evaporator_pressure_kpa"],
        "clutch_command": u["clutch_command"], "fan_speed_command": u["fan_speed_command"],
        "ags_command": u["ags_command"],
        **{name: r[name] for name in ("clutch_engagement", "fan_speed", "ags_opening", "displacement_fraction",
                                      "compressor_power_w", "fan_power_w", "drag_power_w")},
        "total_power_w": r["compressor_power_w"] + r["fan_power_w"] + r["drag_power_w"],
        **{name: r[name] for name in ("condenser_heat_w", "evaporator_heat_w", "refrigerant_work_w",
                                      "compressor_flow_kg_per_s", "valve_flow_kg_per_s")},
        "refrigerant_flow_if_engaged_kg_per_s": m["refrigerant_flow_kg_per_s"],
        "cabin_air_c": r["cabin_air_k"] - KELVIN,
        "evaporator_air_in_c": m["evaporator_air_in_k"] - KELVIN,
        "condenser_air_in_c": m["condenser_air_in_k"] - KELVIN,
        "qp_failed": st["qp_failed"], "slack_kpa": st["slack_kpa"],
        "controller_time_s": st["controller_time_s"], "relaxed_clutch": st["relaxed_clutch"],
        "clutch_applied": r["clutch_applied"], "high_pressure_cutout_open": r["high_pressure_cutout_open"],
        "frost_cutout_open": r["frost_cutout_open"],
        "setpoint_offset_command_k": u["displacement_setpoint_offset_k"],
    }
    assert tuple(cols) == SIGNALS
    cols["solver_status"] = st["solver_status"]
    return cols


def _direction_changes(command: np.ndarray, deadband: float = DIRECTION_DEADBAND) -> int:
    """Sign reversals of a command's 1-s steps, ignoring steps smaller than ``deadband``."""
    steps = np.diff(command)
    signs = np.sign(steps[np.abs(steps) > deadband])
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


def metrics(traj: Trajectory, *, settled_from_s: float = SETTLED_FROM_S,
            warm_band_k: float = WARM_BAND_K) -> dict[str, float]:
    """Run metrics (the module docstring): RMSE, energies, clutch frequency, bookkeeping.

    Settled comfort: the RMSE and the outlet-air mean/min/max over samples at
    t >= ``settled_from_s`` (a fixed time, the same for every controller), and the seconds in
    that window with the outlet air above T_ref + ``warm_band_k``. Actuator smoothness: fan and
    AGS command travel over the run, and their direction changes per minute in the settled
    window (after pull-down).
    """
    s = traj.signals
    t_out = s["evaporator_air_out_c"]
    err = t_out - traj.reference_c
    rmse = float(np.sqrt(np.mean(err * err)))  # eq. (36), every 1-s sample
    settled = s["time_s"] >= settled_from_s
    settled_err = err[settled]
    kj = 1e-3  # 1-s steps: sum of W -> J
    e_comp = float(np.sum(s["compressor_power_w"])) * kj
    e_fan = float(np.sum(s["fan_power_w"])) * kj
    e_drag = float(np.sum(s["drag_power_w"])) * kj
    # Clutch wear counts the clutch as applied (after the high-pressure switch), step to step.
    applied_steps = np.diff(s["clutch_applied"])
    changes = int(np.count_nonzero(applied_steps))
    # Safety switches: count each latch's openings (the clutch released whatever was commanded).
    cutouts = int(np.count_nonzero(np.diff(s["high_pressure_cutout_open"], prepend=0.0) > 0))
    frost = int(np.count_nonzero(np.diff(s["frost_cutout_open"], prepend=0.0) > 0))
    minutes = traj.run_length_s / 60.0
    inside = np.nonzero(np.abs(err) <= PULLDOWN_BAND_K)[0]
    pulldown = float(s["time_s"][inside[0]] + 1.0) if inside.size else math.nan
    q_cond = float(np.sum(s["condenser_heat_w"]))
    q_evap = float(np.sum(s["evaporator_heat_w"]))
    w_ref = float(np.sum(s["refrigerant_work_w"]))
    d_stored = traj.stored_energy_end_j - traj.stored_energy_start_j
    closure = (q_cond - (q_evap + w_ref - d_stored)) / q_cond if q_cond > 0 else math.nan
    ctl_ms = s["controller_time_s"] * 1e3
    slack = s["slack_kpa"]
    fan, ags = s["fan_speed_command"], s["ags_command"]
    settled_minutes = max(np.count_nonzero(settled), 1) / 60.0
    nan = math.nan
    return {
        "rmse_c": rmse,
        "rmse_settled_c": float(np.sqrt(np.mean(settled_err ** 2))) if settled_err.size else nan,
        "seconds_warm_s": float(np.count_nonzero(settled_err > warm_band_k)),
        "settled_air_mean_c": float(np.mean(t_out[settled])) if settled_err.size else nan,
        "settled_air_min_c": float(np.min(t_out[settled])) if settled_err.size else nan,
        "settled_air_max_c": float(np.max(t_out[settled])) if settled_err.size else nan,
        "energy_total_kj": e_comp + e_fan + e_drag,
        "energy_compressor_kj": e_comp,
        "energy_fan_kj": e_fan,
        "energy_drag_kj": e_drag,
        "clutch_changes": changes,
        "clutch_changes_per_min": changes / minutes,
        "clutch_engaged_fraction": float(np.mean(s["clutch_applied"])),
        "high_pressure_cutouts": cutouts,
        "frost_cutouts": frost,
        "fan_travel": float(np.sum(np.abs(np.diff(fan)))),
        "fan_reversals_per_min": _direction_changes(fan[settled]) / settled_minutes,
        "ags_travel": float(np.sum(np.abs(np.diff(ags)))),
        "ags_reversals_per_min": _direction_changes(ags[settled]) / settled_minutes,
        "setpoint_offset_mean_k": float(np.mean(s["setpoint_offset_command_k"])),
        "setpoint_reversals_per_min": _direction_changes(s["setpoint_offset_command_k"][settled],
                                                         SETPOINT_DIRECTION_DEADBAND_K) / settled_minutes,
        "qp_failures": int(np.sum(s["qp_failed"])),
        "slack_steps": int(np.count_nonzero(slack > SLACK_USE_THRESHOLD_KPA)),
        "max_slack_kpa": float(np.max(slack)) if slack.size else 0.0,
        "min_condenser_pressure_kpa": float(np.min(s["condenser_pressure_kpa"])),
        "max_condenser_pressure_kpa": float(np.max(s["condenser_pressure_kpa"])),
        "min_evaporator_pressure_kpa": float(np.min(s["evaporator_pressure_kpa"])),
        "max_evaporator_pressure_kpa": float(np.max(s["evaporator_pressure_kpa"])),
        "settled_min_condenser_pressure_kpa": float(np.min(s["condenser_pressure_kpa"][settled])) if settled_err.size else nan,
        "settled_max_condenser_pressure_kpa": float(np.max(s["condenser_pressure_kpa"][settled])) if settled_err.size else nan,
        "settled_min_evaporator_pressure_kpa": float(np.min(s["evaporator_pressure_kpa"][settled])) if settled_err.size else nan,
        "settled_max_evaporator_pressure_kpa": float(np.max(s["evaporator_pressure_kpa"][settled])) if settled_err.size else nan,
        "pulldown_time_s": pulldown,
        "energy_closure_error": closure,
        "controller_time_median_ms": float(np.median(ctl_ms)),
        "controller_time_p95_ms": float(np.percentile(ctl_ms, 95)),
        "wall_time_s": traj.wall_time_s,
        "run_length_s": traj.run_length_s,
    }
