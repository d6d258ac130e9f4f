"""How far the MPC's prediction drifts from the plant, one step ahead (``acstudy mismatch``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from mpc.parameters import MPCConfig
from mpc.rollout import rollout_start
from plant.baseline import BaselineController
from study.analyses.prediction_errors import (build_model, integrator_estimates, linearized_predictions, observed,
                                             recorded_run)
from study.config import ResolvedConfig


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
    record = recorded_run(config, config.preset, BaselineController(plant_config.baseline))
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
