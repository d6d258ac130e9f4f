"""Identify the prediction model's free parameters on plant data (``acstudy identify``).

1. Excite the plant over a drive cycle other than SC03 (UDDS by default, so SC03 stays an
   evaluation cycle) with seeded pseudo-random holds of clutch, fan and AGS commands
   (:class:`ExcitationController`, a multi-level PRBS).
2. Predict from windows: at each window start k the model starts from what the controller
   knows at k (measured pressures and air, the displacement integrator its own copy of the
   vehicle's control law has integrated, theta of eq. 8 held) and is rolled out nonlinearly
   under the recorded commands (:func:`mpc.rollout.rollout`).
3. Fit the free parameters by multi-step (simulation-error) least squares over windows of the
   first ``train_share`` of the run with ``scipy.optimize.least_squares``, log-scaled within
   [nominal / FIT_RANGE, nominal x FIT_RANGE]; validate on the held-out rest.
4. Report 1-, 10-, 30- and 60-step RMS errors of T_eao (sensed), W_T, p_c and p_e for
   persistence (the last measured value held), the paper-structure model of eqs. (6)-(9), and
   the structured model with its nominal and its identified values, and - as the MPC predicts by default - both models
   linearized once at k, and the identified one with the nonlinear free response and the moves'
   linear effect (``horizon.free_response = "nonlinear"``), and that with the clutch's effect from a
   rollout with the clutch switched (``horizon.clutch_response = "rollout"``); write the fitted
   ``[model]`` table as TOML.

The vehicle's displacement-control calibration (what it regulates, its gains and set-point) is
copied from the plant preset: the A/C designer knows it. Nothing here reads plant internals; the
data are the measurements and commands a controller sees.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from mpc.parameters import MPCConfig
from plant.interface import NO_SOLVE, Commands, Measurements, StepStatus
from plant.parameters import PlantConfig
from study.analyses.prediction_errors import (REPORT_HORIZONS, Record, build_model, error_table,
                                             inferred_flow_and_density, integrator_estimates,
                                             linearized_predictions, observed, parasitic_match, persistence,
                                             predictions, recorded_run)
from study.config import PREVIEW_MODEL_KEYS, ResolvedConfig

KELVIN = 273.15
#: The error table's labels of the identified model's predictions as the QP takes them, by
#: (horizon.free_response, horizon.clutch_response, horizon.move_response): linearized once at
#: k; the nonlinear free response with the moves' linear effect; with the clutch's effect from a
#: switched rollout; and with each fan and AGS move's from a rollout of its own.
QP_PREDICTORS = {("linear", "linear", "linear"): "identified, linearized",
                 ("nonlinear", "linear", "linear"): "identified, nonlinear free response",
                 ("nonlinear", "rollout", "linear"): "identified, nonlinear free response + clutch rollout",
                 ("nonlinear", "rollout", "rollout"): "identified, nonlinear free response + clutch and move rollouts"}
#: Residual scales of the fit: 1 K of outlet air against 200 W of power (roughly the baseline's
#: fluctuation over a settled minute), so both outputs count alike.
FIT_SCALES = (1.0, 200.0)
#: Free parameters of the structured model: the ones a datasheet does not give (heat-transfer
#: conductances, the coil's thermal mass, the compressor's efficiency). The engaged compressor's
#: drag is the data sheet's map (:func:`mpc.structured.parasitic_power_w`), not a fitted
#: constant: fitted, it took 105 W where the plant's drag is 193-475 W (345 W on average over
#: SC03), and priced declutching 3.3 times too low.
FREE_PARAMETERS = ("evaporator_refrigerant_ua_w_per_k", "evaporator_air_ua_w_per_k",
                   "evaporator_wall_heat_capacity_j_per_k", "condenser_air_ua_w_per_k",
                   "compressor_efficiency")
#: Pressure ratio at which the model's volumetric efficiency is taken from the plant's data:
#: the settled SC03 baseline runs at 4.5-7.5 (p_c 1331-1873 kPa over p_e 249-296 kPa).
TYPICAL_PRESSURE_RATIO = 5.5
#: Scaled residual of a predicted step that is not finite (a rollout that diverged) where the
#: record has a value: 100 K of outlet air or 20 kW of power, worse than any finite prediction.
#: Counted as 0, as it was, a parameter set whose rollouts diverge fitted best: at 43 degC ambient
#: the scaled cost fell from 2.1e5 to 115 onto a model whose 60-step prediction was off by 10^4.
DIVERGED_RESIDUAL = 100.0
#: Each free parameter stays within [nominal / FIT_RANGE, nominal x FIT_RANGE] (and its
#: configuration bounds): a fit that needs more says the structure is wrong, and is reported.
FIT_RANGE = 5.0
#: The compressor-speed map's vehicle-speed bins [m/s]: standstill (the engine idles) below
#: 0.5 m/s, then 2 m/s wide up to 40.5 m/s. A bin of fewer than MAP_MIN_STEPS engaged steps is
#: left out; np.interp holds the map's end values beyond its first and last speeds.
MAP_BIN_EDGES_MPS = (0.0, 0.5) + tuple(2.5 + 2.0 * i for i in range(20))
MAP_MIN_STEPS = 10


@dataclass(frozen=True)
class Excitation:
    """Pseudo-random command holds (multi-level PRBS) for identification."""
    seed: int = 7
    clutch_hold_s: tuple[int, int] = (8, 60)
    actuator_hold_s: tuple[int, int] = (4, 30)
    clutch_engaged_share: float = 0.7
    fan_levels: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    ags_levels: tuple[float, ...] = (0.0, 0.5, 1.0)


class ExcitationController:
    """Clutch, fan and AGS held at random levels for random durations (seeded)."""

    name = "excitation"

    def __init__(self, excitation: Excitation):
        self.excitation = excitation
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.excitation.seed)
        self.clutch, self.fan, self.ags = 1, 0.5, 1.0
        self.clutch_left = self.fan_left = self.ags_left = 0

    def _hold(self, span) -> int:
        return int(self.rng.integers(span[0], span[1] + 1))

    def step(self, m: Measurements) -> tuple[Commands, StepStatus]:
        e = self.excitation
        if self.clutch_left <= 0:
            self.clutch = int(self.rng.random() < e.clutch_engaged_share)
            self.clutch_left = self._hold(e.clutch_hold_s)
        if self.fan_left <= 0:
            self.fan = float(self.rng.choice(e.fan_levels))
            self.fan_left = self._hold(e.actuator_hold_s)
        if self.ags_left <= 0:
            self.ags = float(self.rng.choice(e.ags_levels))
            self.ags_left = self._hold(e.actuator_hold_s)
        self.clutch_left -= 1
        self.fan_left -= 1
        self.ags_left -= 1
        return Commands(self.clutch, self.fan, self.ags), NO_SOLVE


def excite(config: ResolvedConfig, preset: str, excitation: Excitation = Excitation()) -> Record:
    """Closed loop of the excitation controller over ``config.cycle``."""
    return recorded_run(config, preset, ExcitationController(excitation))


def structured_config(mpc: MPCConfig, plant_config: PlantConfig) -> MPCConfig:
    """``mpc`` with the structured model, the preset's displacement-control calibration and its
    compressor's data sheet (displacement, volumetric efficiency, drag torque, clutch coil)."""
    d, c = plant_config.displacement_control, plant_config.compressor
    model = dataclasses.replace(
        mpc.model, structure="plant", displacement_regulated=d.regulated,
        compressor_displacement_cm3=c.max_displacement_cm3,
        compressor_volumetric_efficiency=(c.volumetric_efficiency_at_unit_ratio
                                          - c.volumetric_efficiency_drop_per_ratio * (TYPICAL_PRESSURE_RATIO - 1.0)),
        compressor_drag_torque_n_m=c.min_stroke_drag_torque_n_m, clutch_coil_power_w=c.clutch_coil_power_w,
        displacement_min_fraction=plant_config.compressor.min_displacement_fraction,
        displacement_proportional_gain_per_k=d.proportional_gain_per_k,
        displacement_integral_gain_per_k_s=d.integral_gain_per_k_s,
        displacement_suction_setpoint_kpa=d.suction_pressure_setpoint_kpa,
        displacement_suction_proportional_gain_per_kpa=d.suction_proportional_gain_per_kpa,
        displacement_suction_integral_gain_per_kpa_s=d.suction_integral_gain_per_kpa_s)
    return dataclasses.replace(mpc, model=model)


def with_model(mpc: MPCConfig, values: dict[str, float]) -> MPCConfig:
    return dataclasses.replace(mpc, model=dataclasses.replace(mpc.model, **values))


def _bounds(mpc: MPCConfig, free: tuple[str, ...], nominal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Log-ratio bounds: FIT_RANGE either way, inside each parameter's configuration range."""
    fields = {f.name: f for f in dataclasses.fields(type(mpc.model))}
    lo, hi = [], []
    for name, value in zip(free, nominal):
        meta = fields[name].metadata
        lo.append(max(-math.log(FIT_RANGE), math.log(max(meta.get("lo", 0.0), 1e-12) / value)))
        hi.append(min(math.log(FIT_RANGE), math.log(meta.get("hi", math.inf) / value)))
    return np.array(lo), np.array(hi)


def residual_function(mpc: MPCConfig, plant_config: PlantConfig, record: Record,
                      starts: np.ndarray, horizon: int, free: tuple[str, ...] = FREE_PARAMETERS):
    """r(log_ratio): scaled T_eao and W_T prediction errors over the windows, with the free
    parameters at nominal x exp(log_ratio). A window's steps past the record's end count 0; a
    prediction that is not finite where the record is counts :data:`DIVERGED_RESIDUAL`."""
    nominal = np.array([getattr(mpc.model, k) for k in free], dtype=float)
    actual = observed(record, starts, horizon)[:, :, :2]
    recorded = np.isfinite(actual).ravel()
    scales = np.array(FIT_SCALES)

    def residuals(log_ratio):
        values = dict(zip(free, (nominal * np.exp(log_ratio)).tolist()))
        pred = predictions(with_model(mpc, values), plant_config, record, starts, horizon)[:, :, :2]
        r = ((pred - actual) / scales).ravel()
        return np.where(recorded, np.where(np.isfinite(r), r, DIVERGED_RESIDUAL), 0.0)
    return residuals, nominal


def fit(mpc: MPCConfig, plant_config: PlantConfig, record: Record, starts: np.ndarray, horizon: int,
        free: tuple[str, ...] = FREE_PARAMETERS, max_evaluations: int = 60, progress=None):
    """Multi-step least squares over ``free``: (fitted values, scipy result, log bounds, cost
    at nominal). ``progress(evaluations, cost)`` is called after every rollout of the windows."""
    from scipy.optimize import least_squares
    rollouts, nominal = residual_function(mpc, plant_config, record, starts, horizon, free)
    calls = [0]

    def residuals(log_ratio):
        r = rollouts(log_ratio)
        calls[0] += 1
        if progress is not None:
            progress(calls[0], float(r @ r))   # the scaled sum of squares, as cost_before/after
        return r
    lo, hi = _bounds(mpc, free, nominal)
    x0 = np.clip(np.zeros(len(free)), lo, hi)
    cost_nominal = 0.5 * float(np.sum(residuals(x0) ** 2))
    result = least_squares(residuals, x0, bounds=(lo, hi), diff_step=1e-3, max_nfev=max_evaluations)
    return dict(zip(free, (nominal * np.exp(result.x)).tolist())), result, (lo, hi), cost_nominal


def compressor_speed_map(mpc: MPCConfig, plant_config: PlantConfig, record: Record,
                         steps: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The compressor-speed map (``[model] compressor_speed_map_*``) from the record's ``steps``:
    at each step whose clutch was engaged over the two steps before, the speed the controller
    infers, 60 omega / (2 pi) with omega =
    2 pi mu / (rho_g(p_e) V_swept) and mu = theta_1 / D_hat its state estimate's flow per unit stroke
    (:func:`mpc.structured.compressor_speed_rad_per_s`); per bin of :data:`MAP_BIN_EDGES_MPS`
    the median speed [rpm] at the bin's median vehicle speed [m/s]."""
    from mpc.structured import compressor_speed_rad_per_s
    model = build_model(mpc, plant_config)
    integrators = integrator_estimates(model, record, mpc.horizon.sample_time_s)
    clutch = record.commands[:, 0]
    vehicle, compressor = [], []
    for k in np.asarray(steps, dtype=int):
        m = record.measurements[k]
        # Engaged for two steps: with the clutch open the law's copy strokes on unchecked (on
        # UDDS excitation it infers 20 % more speed there than engaged, external preset).
        if k < 2 or clutch[k - 1] < 1.0 or clutch[k - 2] < 1.0 or m.refrigerant_flow_kg_per_s <= 0.0:
            continue
        vehicle.append(m.vehicle_speed_mps)
        compressor.append(compressor_speed_rad_per_s(model.parameters, *inferred_flow_and_density(model, m, integrators[k]))
                          * 60.0 / (2.0 * math.pi))
    vehicle, compressor = np.array(vehicle), np.array(compressor)
    speeds, rpm = [], []
    for lo, hi in zip(MAP_BIN_EDGES_MPS[:-1], MAP_BIN_EDGES_MPS[1:]):
        inside = (vehicle >= lo) & (vehicle < hi)
        if inside.sum() >= MAP_MIN_STEPS:
            speeds.append(float(np.median(vehicle[inside])))
            rpm.append(float(np.median(compressor[inside])))
    return tuple(speeds), tuple(rpm)


@dataclass
class Identification:
    preset: str
    cycle: str
    model: dict[str, object]    # the fitted [model] table (structure, calibration, free values, speed map)
    errors: pd.DataFrame        # held-out RMS errors, one row per predictor and horizon
    at_bounds: list[str]        # free parameters that ended on a bound of their range
    train_windows: int
    test_windows: int
    cost_before: float
    cost_after: float
    parasitic: dict = field(default_factory=dict)   # parasitic_match of the identified model

    def improvement(self, predictor: str, against: str, column: str, steps: int) -> float:
        """1 - error(predictor) / error(against) at ``steps``: 0.3 means 30 % below."""
        e = self.errors.set_index(["predictor", "steps"])[column]
        return 1.0 - float(e[(predictor, steps)]) / float(e[(against, steps)])


def at_ambient(config: ResolvedConfig, preset: str, ambient_c: float) -> ResolvedConfig:
    """``config`` with ``preset``'s plant at another ambient temperature [degC]."""
    plant = config.plants[preset]
    plant = dataclasses.replace(plant, ambient=dataclasses.replace(plant.ambient, temperature_c=float(ambient_c)))
    return dataclasses.replace(config, plants={**config.plants, preset: plant})


def joined(records: list[Record]) -> tuple[Record, list[tuple[int, int]]]:
    """One record of several runs end to end, and each run's (offset, length) in it: windows are
    taken inside each run, never across a join."""
    spans, offset = [], 0
    for r in records:
        spans.append((offset, len(r)))
        offset += len(r)
    drag = None
    if all(r.plant_parasitic_w is not None for r in records):
        drag = np.concatenate([r.plant_parasitic_w for r in records])
    return Record([m for r in records for m in r.measurements], np.vstack([r.commands for r in records]), drag), spans


def identify(config: ResolvedConfig, preset: str | None = None, *, horizon: int = 30,
             window_every_s: int = 10, train_share: float = 0.6,
             excitation: Excitation = Excitation(), max_evaluations: int = 60,
             progress=None, ambients_c: tuple[float, ...] = ()) -> Identification:
    """Excite, fit on the first ``train_share`` of the run, validate on the rest.
    ``ambients_c``: excite at each of these ambient temperatures [degC] and fit and validate on
    all the runs at once (default: the preset's own ambient only).
    ``progress(evaluations, cost)``: see :func:`fit`."""
    preset = preset or config.preset
    plant_config = config.plants[preset]
    runs = ([excite(at_ambient(config, preset, t), preset, excitation) for t in ambients_c] if ambients_c
            else [excite(config, preset, excitation)])
    record, spans = joined(runs)
    n = min(length for _, length in spans)
    longest = max(REPORT_HORIZONS)
    settle = int(config.study.settled_from_s)  # the pull-down is not what the MPC predicts

    def windows(length: int):
        split = int(train_share * length)
        return (np.arange(settle, split - horizon, window_every_s),
                np.arange(split, length - 1 - longest, max(1, window_every_s // 2)))

    def enough(length: int) -> bool:  # a training window per free parameter, one held out
        train, test = windows(length)
        return len(train) >= len(FREE_PARAMETERS) and len(test) > 0

    if not enough(n):
        need = next(m for m in range(n + 1, 100 * n + 1000) if enough(m))
        raise ValueError(f"cycle {config.cycle.name!r} is too short to identify on ({n} s): it needs "
                         f"{need} s or more")
    train = np.concatenate([offset + windows(length)[0] for offset, length in spans])
    test = np.concatenate([offset + windows(length)[1] for offset, length in spans])
    before = structured_config(config.mpc, plant_config)
    values, result, (lo, hi), cost_nominal = fit(before, plant_config, record, train, horizon,
                                                 max_evaluations=max_evaluations, progress=progress)
    after = with_model(before, values)
    # The paper's model as configs/paper runs it: its nominal values, Euler steps when linearized.
    paper = dataclasses.replace(
        config.mpc, model=dataclasses.replace(config.mpc.model, structure="paper", identified=False),
        horizon=dataclasses.replace(config.mpc.horizon, discretization="euler"))
    actual = observed(record, test, longest)
    rows = error_table(persistence(record, test, longest), actual, "persistence")
    for label, mpc in (("paper", paper), ("nominal", before), ("identified", after)):
        rows += error_table(predictions(mpc, plant_config, record, test, longest), actual, label)
    rows += error_table(linearized_predictions(paper, plant_config, record, test, longest), actual,
                        "paper, linearized")
    for (free_response, clutch_response, move_response), label in QP_PREDICTORS.items():
        predicted = linearized_predictions(after, plant_config, record, test, longest, free_response, clutch_response,
                                           move_response)
        rows += error_table(predicted, actual, label)
    at_bounds = [k for k, r, a, b in zip(FREE_PARAMETERS, result.x, lo, hi) if min(r - a, b - r) < 1e-3]
    model = {k: getattr(after.model, k) for k in
             ("structure", "displacement_regulated", "displacement_min_fraction",
              "displacement_proportional_gain_per_k", "displacement_integral_gain_per_k_s",
              "displacement_suction_setpoint_kpa", "displacement_suction_proportional_gain_per_kpa",
              "displacement_suction_integral_gain_per_kpa_s", "compressor_displacement_cm3",
              "compressor_volumetric_efficiency", "compressor_drag_torque_n_m", "clutch_coil_power_w")}
    model.update(values)
    training_steps = np.concatenate([offset + np.arange(settle, int(train_share * length)) for offset, length in spans])
    speed_map = dict(zip(PREVIEW_MODEL_KEYS, compressor_speed_map(after, plant_config, record, training_steps)))
    model.update(speed_map)
    # The speed preview's prediction: the recorded speeds in the rollouts, the flow per unit
    # stroke held, then following the map.
    no_map = with_model(after, {key: () for key in PREVIEW_MODEL_KEYS})
    rows += error_table(predictions(no_map, plant_config, record, test, longest, speed_preview=True), actual,
                        "identified, speed previewed")
    rows += error_table(predictions(with_model(after, speed_map), plant_config, record, test, longest,
                                    speed_preview=True), actual, "identified, speed and compressor map previewed")
    cycle = config.cycle.name + (f" at {', '.join(f'{t:g}' for t in ambients_c)} degC" if ambients_c else "")
    return Identification(preset, cycle, model, pd.DataFrame(rows), at_bounds,
                          len(train), len(test), 2 * cost_nominal, 2 * float(result.cost),
                          parasitic_match(after, plant_config, record))


def model_toml(ident: Identification, command: str) -> str:
    """The fitted ``[model]`` table as TOML the MPC loads."""
    lines = [f"# Identified by `{command}` (deterministic: seeded excitation, least squares).",
             f"# Preset {ident.preset!r}, cycle {ident.cycle!r}: {ident.train_windows} training windows, "
             f"{ident.test_windows} held-out windows.",
             f"# Scaled cost {ident.cost_before:.6g} with the nominal values, {ident.cost_after:.6g} identified.",
             "[model]"]
    for k, v in ident.model.items():
        if isinstance(v, str):
            lines.append(f'{k} = "{v}"')
        elif isinstance(v, tuple):
            lines.append(f"{k} = [{', '.join(repr(float(x)) for x in v)}]")
        else:
            lines.append(f"{k} = {float(v)!r}")
    return "\n".join(lines) + "\n"
