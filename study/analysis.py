"""Analyses that compose plant and controller: the paper's Table 3 weight sets, weight sweeps,
and the prediction model's one-step mismatch against the plant."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

from mpc.parameters import MPCConfig
from plant.baseline import BaselineController
from plant.drive_cycle import DriveCycle
from study.config import ResolvedConfig
from mpc.rollout import rollout_start
from study.identify import Record, Recorder, build_model, integrator_estimates, linearized_predictions, observed
from study.paper import BASELINE, POINTS_OF_INTEREST, table3_weight_sets
from study.runner import make_plant, run_one, score
from study.simulation import closed_loop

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


#: The prediction models ``acstudy mismatch --model`` scores: the configuration's own, or either
#: structure by name.
MISMATCH_MODELS = ("config", "plant", "paper")


def mismatch_model(config: ResolvedConfig, model: str = "config") -> tuple[MPCConfig, str]:
    """The controller configuration whose prediction model ``mismatch`` scores, and its name.

    ``config``: the model the configuration's controller uses (``mpc_for`` the preset, so the
    identified table where ``model.identified`` is on); ``plant`` / ``paper``: that structure,
    with the preset's identified table for ``plant`` and the nominal ``[model]`` values of
    eqs. (6)-(9) for ``paper``.
    """
    if model not in MISMATCH_MODELS:
        raise ValueError(f"model {model!r}: expected one of {', '.join(MISMATCH_MODELS)}")
    mpc = config.mpc_for()
    if model == "paper" and mpc.model.structure != "paper":
        mpc = dataclasses.replace(config.mpc, model=dataclasses.replace(config.mpc.model, structure="paper",
                                                                         identified=False))
    elif model == "plant" and mpc.model.structure != "plant":
        base = dataclasses.replace(config.mpc, model=dataclasses.replace(config.mpc.model, structure="plant",
                                                                         identified=True),
                                   horizon=dataclasses.replace(config.mpc.horizon, discretization="zoh"))
        mpc = dataclasses.replace(config, mpc=base, identified_models={}).mpc_for()
    if mpc.model.structure == "plant":
        source = "identified" if config.identified_models.get(config.preset) and mpc.model.identified else "nominal"
        name = f"plant: the 5-state structured model, {source} [model] values for preset {config.preset!r}"
    else:
        name = "paper: the 2-state model of eqs. (6)-(9), nominal [model] values"
    return mpc, f"{name}, {mpc.horizon.discretization} discretization"


def one_step_mismatch(config: ResolvedConfig, model: str = "config") -> pd.DataFrame:
    """Along a baseline run: the one-step prediction the MPC's QP uses (the linearization at k,
    discretized, with the output-bias correction as configured) of y = [T_eao, W_total] and
    x = [p_c, p_e] at k+1 against what the plant reported, and the raw model outputs at k
    (before any bias correction) against the measured ones."""
    mpc, _ = mismatch_model(config, model)
    plant_config = config.plant
    recorder = Recorder(BaselineController(plant_config.baseline))
    plant = make_plant(config)
    try:
        traj = closed_loop(plant, recorder, config.cycle, config.run_length_s())
    finally:
        getattr(plant, "close", lambda: None)()
    signals = traj.signals
    commands = np.column_stack([signals["clutch_command"], signals["fan_speed_command"],
                                signals["ags_command"], np.zeros(len(signals["ags_command"]))])
    record = Record(recorder.measurements, commands)
    starts = np.arange(len(record) - 1)
    predicted = linearized_predictions(mpc, plant_config, record, starts, 1)[:, 0, :]
    actual = observed(record, starts, 1)[:, 0, :]
    prediction_model = build_model(mpc, plant_config)
    integrators = integrator_estimates(prediction_model, record, mpc.horizon.sample_time_s)
    raw = np.empty((len(starts), 2))
    for k in starts:  # the model's outputs at k, without the bias correction that hides their offset
        u_previous = record.commands[max(k - 1, 0)]
        start = rollout_start(prediction_model, record.measurements[k], integrators[k], u_previous, False)
        raw[k] = start.evaluate(start.x0, u_previous).g
    return pd.DataFrame({
        "time_s": starts.astype(float),
        "condenser_pressure_kpa": actual[:, 2], "predicted_condenser_pressure_kpa": predicted[:, 2],
        "evaporator_pressure_kpa": actual[:, 3], "predicted_evaporator_pressure_kpa": predicted[:, 3],
        "air_out_k": actual[:, 0], "predicted_air_out_k": predicted[:, 0],
        "power_w": actual[:, 1], "predicted_power_w": predicted[:, 1],
        "measured_air_out_k": record.observed[starts, 0], "model_air_out_k": raw[:, 0],
        "measured_power_w": record.observed[starts, 1], "model_power_w": raw[:, 1]})


def mismatch_summary(frame: pd.DataFrame, after_s: float = 60.0) -> dict[str, float]:
    """RMS one-step errors, the mean 1-s changes they compare with, and the raw output biases
    (after pull-down)."""
    f = frame[frame.time_s >= after_s]
    out = {}
    for signal, unit in (("condenser_pressure", "kpa"), ("evaporator_pressure", "kpa"),
                         ("air_out", "k"), ("power", "w")):
        error = f[f"predicted_{signal}_{unit}"] - f[f"{signal}_{unit}"]
        out[f"{signal}_rms_{unit}"] = float(np.sqrt(np.mean(error ** 2)))
        out[f"{signal}_mean_step_{unit}"] = float(f[f"{signal}_{unit}"].diff().abs().mean())
    out["air_out_bias_k"] = float((f.model_air_out_k - f.measured_air_out_k).mean())
    out["power_bias_w"] = float((f.model_power_w - f.measured_power_w).mean())
    return out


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
