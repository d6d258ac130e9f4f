"""How well a prediction model predicts the plant: what a controller saw and commanded over a
closed loop (:class:`Record`), the model's nonlinear rollouts and its once-linearized prediction
from each start, persistence, their multi-step RMS errors, and the model's drag of an engaged
compressor against the plant's. ``acstudy identify`` fits on these and ``acstudy mismatch``
scores with them."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mpc.layout import CLUTCH
from mpc.model import PredictionModel
from mpc.parameters import MPCConfig
from mpc.rollout import clutch_switch_effect, move_effects, rollout, rollout_start
from mpc.structured_model import DisplacementEstimate, StructuredModel
from plant.interface import Measurements
from plant.parameters import PlantConfig
from study.config import ResolvedConfig
from study.loop.build import make_plant
from study.loop.closed_loop import closed_loop

KELVIN = 273.15
#: Prediction horizons [steps] whose errors are reported.
REPORT_HORIZONS = (1, 10, 30, 60)
#: The recorded commands' continuous inputs (fan, AGS; the set-point stays at its base):
#: ``move_response = "rollout"`` gives each of their moves a rollout of its own.
ROLLED_INPUTS = (1, 2)
#: Outputs of the error table, in the order of the prediction arrays' last axis.
ERROR_COLUMNS = ("t_eao_rms_k", "power_rms_w", "condenser_pressure_rms_kpa", "evaporator_pressure_rms_kpa")

class Recorder:
    """Wraps a controller and keeps every measurement it was given."""

    def __init__(self, inner):
        self.inner, self.name = inner, inner.name
        self.measurements: list[Measurements] = []

    def reset(self) -> None:
        self.inner.reset()
        self.measurements = []

    def step(self, m):
        self.measurements.append(m)
        return self.inner.step(m)


@dataclass
class Record:
    """What a controller saw and the plant applied: measurements at k, inputs applied from k, and the
    plant's drag of an engaged compressor over step k (its shaft power less the work on the
    refrigerant, where the clutch was fully engaged; NaN elsewhere or if the plant gives neither)."""
    measurements: list[Measurements]
    commands: np.ndarray                       # (n, 4) clutch, fan, AGS, set-point fraction
    plant_parasitic_w: np.ndarray | None = None
    observed: np.ndarray = field(init=False)   # (n, 4) T_eao sensed K, W_total W, p_c, p_e kPa

    def __post_init__(self):
        self.observed = np.array([(m.evaporator_air_out_k, m.total_power_w, m.condenser_pressure_kpa,
                                   m.evaporator_pressure_kpa) for m in self.measurements])

    def __len__(self) -> int:
        return len(self.measurements)


def recorded_run(config: ResolvedConfig, preset: str, controller) -> Record:
    """Closed loop of ``controller`` over ``config.cycle``: what it saw, and the inputs the plant
    applied (the clutch after its high-pressure and frost switches, which the prediction model
    does not know: a model is fitted and scored on what the actuators did)."""
    recorder = Recorder(controller)
    plant = make_plant(config, preset)
    try:
        traj = closed_loop(plant, recorder, config.cycle, config.run_length_s(preset))
    finally:
        getattr(plant, "close", lambda: None)()
    # u = [pi_c, N_hat, X, s]: these controllers leave the displacement set-point at its base
    # (s = 0); the set-point acts through the known control law, with nothing to fit.
    s = traj.signals
    commands = np.column_stack([s["clutch_applied"], s["fan_speed_command"], s["ags_command"],
                                np.zeros(len(s["ags_command"]))])
    engaged = np.asarray(s["clutch_engagement"]) > 0.999
    drag = np.where(engaged, np.asarray(s["compressor_power_w"]) - np.asarray(s["refrigerant_work_w"]), np.nan)
    return Record(recorder.measurements, commands, drag)


def inferred_flow_and_density(model: StructuredModel, m: Measurements, integrator: float | None) -> tuple[float, float]:
    """What the controller infers from measurement ``m`` (its displacement integrator at
    ``integrator``): the flow per unit stroke mu of its state estimate [kg/s] and the suction
    vapour density rho_g at the measured evaporator pressure [kg/m3]."""
    from mpc.fits import FIT_EVAPORATOR_VAPOUR_DENSITY, log_log_cubic
    _, mu = model.estimate(m, integrator)
    return mu, log_log_cubic(model.fit_table[FIT_EVAPORATOR_VAPOUR_DENSITY], m.evaporator_pressure_kpa)[0]


def parasitic_match(mpc: MPCConfig, plant_config: PlantConfig, record: Record) -> dict[str, float]:
    """The structured model's drag of an engaged compressor (:func:`mpc.structured.parasitic_power_w`
    at each measured state) against the plant's over ``record``'s fully engaged steps: the energy
    of each [kJ], the model's error on it [%] and the median error of a step [%]."""
    from mpc.structured import parasitic_power_w
    model = build_model(mpc, plant_config)
    plant = record.plant_parasitic_w
    if not isinstance(model, StructuredModel) or plant is None:
        return {}
    integrators = integrator_estimates(model, record, mpc.horizon.sample_time_s)
    modelled = np.full(len(record), np.nan)
    for k, m in enumerate(record.measurements):
        if math.isfinite(plant[k]):
            modelled[k] = parasitic_power_w(model.parameters, *inferred_flow_and_density(model, m, integrators[k]))
    ok = np.isfinite(plant) & np.isfinite(modelled)
    model_kj, plant_kj = float(np.sum(modelled[ok])) / 1e3, float(np.sum(plant[ok])) / 1e3
    return {"steps": int(ok.sum()), "model_kj": model_kj, "plant_kj": plant_kj,
            "energy_error_pct": 100.0 * (model_kj / plant_kj - 1.0) if plant_kj else math.nan,
            "median_step_error_pct": float(np.median(np.abs(modelled[ok] / plant[ok] - 1.0))) * 100.0,
            "plant_min_w": float(np.min(plant[ok])), "plant_max_w": float(np.max(plant[ok]))}


def build_model(mpc: MPCConfig, plant_config: PlantConfig):
    reference_k = plant_config.displacement_control.evaporator_air_reference_c + KELVIN
    if mpc.model.structure == "plant":
        return StructuredModel(mpc, plant_config.refrigerant.fluid, reference_k)
    return PredictionModel(mpc, plant_config.refrigerant.fluid)


def integrator_estimates(model, record: Record, sample_time_s: float) -> list[float | None]:
    """The controller's displacement-integrator estimate at each k (before k's update), as
    :class:`mpc.controller.SLMPCController` keeps it; None for the paper model."""
    if not isinstance(model, StructuredModel):
        return [None] * len(record)
    estimate = DisplacementEstimate(model)
    out = []
    for m in record.measurements:
        out.append(estimate.integrator)
        estimate.update(model.state(m, estimate.integrator), sample_time_s)
    return out


def predictions(mpc: MPCConfig, plant_config: PlantConfig, record: Record, starts: np.ndarray,
                horizon: int, speed_preview: bool = False) -> np.ndarray:
    """Rollouts from each start: array (starts, horizon, 4) of [T_eao sensed K, W_total W, p_c
    kPa, p_e kPa] at steps k+1 .. k+horizon (NaN past the record's end). ``speed_preview``
    (structured model): the recorded speeds previewed, with the flow per unit stroke following
    the model's compressor-speed map (held where it has none), as the MPC's preview takes them."""
    model = build_model(mpc, plant_config)
    dt = mpc.horizon.sample_time_s
    integrators = integrator_estimates(model, record, dt)
    speeds = np.array([m.vehicle_speed_mps for m in record.measurements])
    out = np.full((len(starts), horizon, 4), np.nan)
    for row, k in zip(out, starts):
        k = int(k)
        n = min(horizon, len(record) - 1 - k)
        start = rollout_start(model, record.measurements[k], integrators[k],
                              record.commands[max(k - 1, 0)], mpc.horizon.output_bias_correction)
        if speed_preview:
            start.speeds = speeds[k:k + n]
            start.flow_scales = model.flow_scales(start.speeds, speeds[k])
        states, outputs = rollout(start, record.commands[k:k + n], dt)
        row[:n, :2] = outputs
        row[:n, 2:] = states[:, :2]
    return out


def linearized_predictions(mpc: MPCConfig, plant_config: PlantConfig, record: Record,
                           starts: np.ndarray, horizon: int, free_response: str = "linear",
                           clutch_response: str = "linear", move_response: str = "linear") -> np.ndarray:
    """The MPC's own prediction: one linearization at k, discretized, propagated under the
    recorded moves (``free_response = "linear"``, the default's); with ``"nonlinear"`` the
    inputs-held part is the model's nonlinear rollout and the moves keep their linear effect, as
    :meth:`mpc.qp.QPBuilder.build` takes it; with ``clutch_response = "rollout"`` as well, the
    clutch's moves take the effect of a rollout with the clutch switched at k, shifted to each
    move (:meth:`mpc.qp.QPBuilder.replace_clutch_columns`); with ``move_response = "rollout"`` too,
    each recorded move of fan and AGS takes the effect of a rollout with that move made at its
    step (:func:`mpc.rollout.move_effects`). Same layout as :func:`predictions`."""
    from mpc.qp import discretize
    model = build_model(mpc, plant_config)
    h = mpc.horizon
    integrators = integrator_estimates(model, record, h.sample_time_s)
    method = "zoh" if isinstance(model, StructuredModel) else h.discretization
    nonlinear = free_response == "nonlinear"
    secant = nonlinear and clutch_response == "rollout"
    out = np.full((len(starts), horizon, 4), np.nan)
    for row, k in zip(out, starts):
        k = int(k)
        u_op = record.commands[max(k - 1, 0)]
        start = rollout_start(model, record.measurements[k], integrators[k], u_op, h.output_bias_correction)
        lin = start.evaluate(start.x0, u_op)
        a_d, b_d, drift = discretize(lin, h.sample_time_s, method)
        n = min(horizon, len(record) - 1 - k)
        if nonlinear:
            held = np.tile(u_op, (n, 1))
            free_x, free_y = rollout(start, held, h.sample_time_s)
            drift = np.zeros_like(drift)
        if secant:   # the effect per unit clutch move of switching at k, and the clutch's moves
            effect_x, effect_y = clutch_switch_effect(start, held, (free_x, free_y), h.sample_time_s)
            clutch = record.commands[k:k + n, CLUTCH] - u_op[CLUTCH]
            clutch_moves = np.diff(clutch, prepend=0.0)
        rolled, effects = [], []   # (input, step, size) of each recorded fan and AGS move, and its effect
        if nonlinear and move_response == "rollout":
            steps = np.diff(record.commands[k:k + n] - u_op, axis=0, prepend=0.0)
            rolled = [(j, t, steps[t, j]) for j in ROLLED_INPUTS for t in range(n) if steps[t, j] != 0.0]
            effects = move_effects(start, held, h.sample_time_s, np.array([j for j, _, _ in rolled], dtype=np.int64),
                                   np.array([t for _, t, _ in rolled], dtype=np.int64))
        dx = np.zeros(len(start.x0))
        for i in range(n):
            du = record.commands[k + i] - u_op
            if secant or rolled:
                du = du.copy()
            if secant:
                du[CLUTCH] = 0.0   # its effect comes from the switched rollout
            if rolled:
                du[list(ROLLED_INPUTS)] = 0.0   # theirs from their own rollouts
            dx = a_d @ dx + b_d @ du + drift
            if nonlinear:
                row[i, :2] = free_y[i] + lin.C @ dx + lin.D @ du
                row[i, 2:] = free_x[i, :2] + dx[:2]
                if secant:
                    moved = clutch_moves[:i + 1][::-1]   # the move at k + i - j acts j steps on
                    row[i, :2] += moved @ effect_y[:i + 1]
                    row[i, 2:] += moved @ effect_x[:i + 1, :2]
                for (_, _, size), (effect_states, effect_outputs) in zip(rolled, effects):
                    row[i, :2] += size * effect_outputs[i]
                    row[i, 2:] += size * effect_states[i, :2]
            else:
                row[i, :2] = lin.g + lin.C @ dx + lin.D @ du + start.output_bias
                row[i, 2:] = start.x0[:2] + dx[:2]
    return out


def observed(record: Record, starts: np.ndarray, horizon: int) -> np.ndarray:
    """What the sensors reported at k+1 .. k+horizon, same layout as :func:`predictions`."""
    out = np.full((len(starts), horizon, 4), np.nan)
    for row, k in zip(out, starts):
        seg = record.observed[int(k) + 1:int(k) + 1 + horizon]
        row[:len(seg)] = seg
    return out


def persistence(record: Record, starts: np.ndarray, horizon: int) -> np.ndarray:
    """The last measured value held over the horizon."""
    return np.repeat(record.observed[starts][:, None, :], horizon, axis=1)


def error_table(predicted: np.ndarray, actual: np.ndarray, label: str) -> list[dict]:
    """RMS errors at the report horizons, one row per horizon."""
    rows = []
    for n in REPORT_HORIZONS:
        if n > predicted.shape[1]:
            continue
        e = predicted[:, n - 1, :] - actual[:, n - 1, :]
        ok = np.isfinite(e).all(axis=1)
        rms = np.sqrt(np.mean(e[ok] ** 2, axis=0)) if ok.any() else np.full(4, np.nan)
        rows.append({"predictor": label, "steps": n, **dict(zip(ERROR_COLUMNS, rms.tolist()))})
    return rows
