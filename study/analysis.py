"""Analyses that compose plant and controller: the paper's Table 3 weight sets, weight sweeps,
and the prediction model's one-step mismatch against the plant."""

from __future__ import annotations

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

from mpc.model import PredictionModel
from plant.baseline import BaselineController
from plant.drive_cycle import DriveCycle
from study.config import ResolvedConfig
from study.runner import make_plant
from study.paper import BASELINE, POINTS_OF_INTEREST, table3_weight_sets
from study.runner import run_one, score

SUMMARY_METRICS = ("rmse_c", "rmse_settled_c", "seconds_warm_s", "energy_total_kj",
                   "clutch_changes_per_min", "energy_compressor_kj",
                   "energy_fan_kj", "energy_drag_kj", "clutch_engaged_fraction", "qp_failures",
                   "slack_steps")


def _task(config, controller, clutch, parameters):
    m = score(config, run_one(config, controller, clutch, parameters))
    return {k: m[k] for k in SUMMARY_METRICS}


def run_weight_sets(config: ResolvedConfig, jobs: list[tuple[str, str, dict | None]],
                    workers: int) -> list[dict]:
    """Metrics of (controller, clutch, parameters) jobs, in parallel, in the order given."""
    return Parallel(n_jobs=min(workers, len(jobs)))(
        delayed(_task)(config, c, k, w) for c, k, w in jobs)


def table2(config: ResolvedConfig, clutch: str = "relaxed", workers: int = 2) -> pd.DataFrame:
    """Our metrics at the paper's Table 3 weights (both scenarios) beside the paper's Table 2."""
    sets = table3_weight_sets()
    jobs = [("baseline", "relaxed", None)] + [(scenario, clutch, w) for _, scenario, w in sets]
    results = run_weight_sets(config, jobs, workers)
    base = results[0]
    rows = [{"poi": "baseline", "scenario": "baseline", "k_tair": np.nan, "k_w": np.nan,
             "k_dpic": np.nan, **{f"ours_{k}": base[k] for k in SUMMARY_METRICS},
             **{f"paper_{k}": BASELINE[k] for k in ("rmse_c", "energy_total_kj", "clutch_changes_per_min")}}]
    for (poi, scenario, w), res in zip(sets, results[1:]):
        paper = POINTS_OF_INTEREST[poi][scenario]
        rows.append({"poi": poi, "scenario": scenario, **w,
                     **{f"ours_{k}": res[k] for k in SUMMARY_METRICS},
                     **{f"paper_{k}": paper[k] for k in ("rmse_c", "energy_total_kj", "clutch_changes_per_min")}})
    frame = pd.DataFrame(rows)
    frame["ours_energy_vs_baseline_pct"] = 100.0 * (frame.ours_energy_total_kj / base["energy_total_kj"] - 1.0)
    frame["paper_energy_vs_baseline_pct"] = 100.0 * (frame.paper_energy_total_kj / BASELINE["energy_total_kj"] - 1.0)
    return frame


def one_step_mismatch(config: ResolvedConfig) -> pd.DataFrame:
    """Along a baseline run: the prediction model's forward-Euler one-step prediction of
    x_{k+1} = [p_c, p_e] and its outputs y_k against what the plant did (eqs. 3-6)."""
    plant = make_plant(config)
    controller = BaselineController(config.plant.baseline)
    model = PredictionModel(config.mpc, config.plant.refrigerant.fluid)
    n = int(round(config.run_length_s()))
    speeds = config.cycle.per_second(n)
    plant.reset()
    rows = []
    dt = config.mpc.horizon.sample_time_s
    for k in range(n):
        m = plant.measure(speeds[k])
        u, _ = controller.step(m)
        x = np.array([m.condenser_pressure_kpa, m.evaporator_pressure_kpa])
        lin = model.evaluate(x, [u.clutch_command, u.fan_speed_command, u.ags_command], m.theta)
        predicted = x + dt * lin.f
        plant.advance(u, speeds[k])
        after = plant.measure(speeds[k])   # x_{k+1}: the pressures the step left
        rows.append({"time_s": k, "condenser_pressure_kpa": after.condenser_pressure_kpa,
                     "evaporator_pressure_kpa": after.evaporator_pressure_kpa,
                     "predicted_condenser_pressure_kpa": predicted[0],
                     "predicted_evaporator_pressure_kpa": predicted[1],
                     "measured_air_out_k": m.evaporator_air_out_k, "model_air_out_k": lin.g[0],
                     "measured_power_w": m.total_power_w, "model_power_w": lin.g[1]})
    return pd.DataFrame(rows)


def mismatch_summary(frame: pd.DataFrame, after_s: float = 60.0) -> dict[str, float]:
    """RMS and mean errors of the one-step predictions (after pull-down)."""
    f = frame[frame.time_s >= after_s]
    e_pc = f.predicted_condenser_pressure_kpa - f.condenser_pressure_kpa
    e_pe = f.predicted_evaporator_pressure_kpa - f.evaporator_pressure_kpa
    step_pc = f.condenser_pressure_kpa.diff().abs().mean()
    step_pe = f.evaporator_pressure_kpa.diff().abs().mean()
    return {
        "condenser_pressure_rms_kpa": float(np.sqrt(np.mean(e_pc ** 2))),
        "evaporator_pressure_rms_kpa": float(np.sqrt(np.mean(e_pe ** 2))),
        "condenser_pressure_mean_step_kpa": float(step_pc),
        "evaporator_pressure_mean_step_kpa": float(step_pe),
        "air_out_bias_k": float((f.model_air_out_k - f.measured_air_out_k).mean()),
        "power_bias_w": float((f.model_power_w - f.measured_power_w).mean()),
    }


class HoldCommands:
    """A controller holding fixed commands: open-loop operating points of the plant."""
    name = "hold"

    def __init__(self, clutch: int, fan: float, ags: float):
        from plant.interface import Commands
        self.commands = Commands(clutch, fan, ags)

    def reset(self) -> None:
        pass

    def step(self, measurements):
        from plant.interface import NO_SOLVE
        return self.commands, NO_SOLVE


def plant_map(config: ResolvedConfig, speeds_mps, fans, ags_values, settle_s: float = 400.0,
              average_s: float = 60.0) -> pd.DataFrame:
    """Steady operating points of the plant at constant speed, clutch engaged, the built-in
    displacement controller holding T_ref: powers and pressures per (speed, fan, AGS)."""
    from plant.fmu import FMUError
    from plant.vehicle import NonPhysicalStateError
    from study.simulation import closed_loop
    rows = []
    n = int(settle_s)
    for v in speeds_mps:
        t = np.arange(n + 1, dtype=float)
        cycle = DriveCycle(f"constant {v} m/s", t, np.full_like(t, float(v)))
        for fan in fans:
            for ags in ags_values:
                row = {"speed_mps": v, "fan": fan, "ags": ags}
                try:
                    traj = closed_loop(make_plant(config), HoldCommands(1, fan, ags), cycle, n)
                    tail = traj.to_frame().iloc[-int(average_s):].mean(numeric_only=True)
                    row.update({k: float(tail[k]) for k in (
                        "total_power_w", "compressor_power_w", "fan_power_w", "drag_power_w",
                        "condenser_pressure_kpa", "evaporator_pressure_kpa", "evaporator_air_out_c",
                        "displacement_fraction", "clutch_applied")})
                except (NonPhysicalStateError, FMUError) as exc:
                    row["error"] = str(exc)
                rows.append(row)
    return pd.DataFrame(rows)


TABLE1_METRICS = ("rmse_c", "rmse_settled_c", "energy_total_kj", "energy_compressor_kj", "energy_fan_kj",
                  "energy_drag_kj", "clutch_changes_per_min", "settled_air_mean_c", "settled_air_min_c",
                  "settled_air_max_c", "settled_min_condenser_pressure_kpa", "settled_max_condenser_pressure_kpa",
                  "settled_min_evaporator_pressure_kpa", "settled_max_evaporator_pressure_kpa",
                  "energy_closure_error")


def preset_baselines(configs: dict[str, ResolvedConfig]) -> pd.DataFrame:
    """Table 1 for every preset: the baseline's metrics on each, beside the paper's GT-Suite."""
    rows = [{"model": "paper: baseline GT-Suite (SC03)", **{k: BASELINE.get(k, np.nan) for k in TABLE1_METRICS}}]
    for preset, config in configs.items():
        m = score(config, run_one(config, "baseline"))
        rows.append({"model": f"ours: baseline, preset {preset} ({config.cycle.name})",
                     **{k: m[k] for k in TABLE1_METRICS}})
    return pd.DataFrame(rows)
