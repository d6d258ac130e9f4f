"""The oracle bound (``acstudy oracle``): the SLMPC's own cost with the plant itself as the
prediction model. An analysis, not a controller a vehicle could run: it reads the plant's
internal state, which no controller sees.

Each step the oracle copies the plant's state and rolls the plant forward over the horizon with
the cycle's true speeds (a perfect preview): once holding the last applied input, and once per
move variable with that move perturbed (the clutch flipped; fan, AGS and, for full-setpoint, the
set-point fraction by ``ORACLE_STEP``). The differences give the prediction as affine maps of the moves, exactly the
form the SLMPC's linearized model gives, and the same :class:`mpc.qp.QPBuilder` turns it into
the same QP, solved and rounded the same way. The gap between the SLMPC and the oracle on the
same weights is what a better prediction model could still win on this plant. A step where one
of these rollouts leaves the plant's physics (for example an evaporator run dry: the plant covers
two-phase coils only) has no prediction: the oracle holds its last input there, a failed step, as
the SLMPC does on a failed solve, and ``acstudy oracle`` says how many there were.

On the same weights the oracle lands elsewhere on the trade-off (with a perfect model the same
cost buys comfort: docs/results.md), so its energy alone is no bound at a comfort level.
:func:`oracle_at_comfort` therefore searches the oracle's K_Tair, the other weights held, for
the least energy at a given comfort (both RMSEs within limits): the oracle's point at the
SLMPC's or the baseline's comfort, what the same cost with a perfect model uses there.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from joblib import Parallel, delayed

from mpc.controller import CLUTCH, SLMPCController
from plant.interface import Commands, Measurements, StepStatus
from plant.errors import NonPhysicalStateError
from plant.vehicle import T_SENSOR, VehiclePlant
from study import families
from study.config import ResolvedConfig
from study.loop.build import make_controller, parameters_in_effect, score
from study.loop.closed_loop import Trajectory, closed_loop
from study.report.findings import within_comfort

#: Perturbation of a fan, AGS or set-point move in the finite-difference rollouts (fraction of travel).
ORACLE_STEP = 0.1


class OracleController:
    """SLMPC whose prediction comes from rolling the plant forward (see the module docstring).

    It is given the closed loop's own plant object to copy its state; after the rollouts it
    restores that state, so the loop then advances the real plant from where it was.
    """

    def __init__(self, slmpc: SLMPCController, plant: VehiclePlant, speeds: list[float]):
        self.slmpc = slmpc
        self.name = f"oracle {slmpc.name}"
        self.plant = plant
        self.speeds = speeds

    def reset(self) -> None:
        self.slmpc.reset()
        self.k = 0

    def _rollout(self, start_state, start_time, inputs: np.ndarray) -> np.ndarray:
        """Plant outputs over the horizon for an input sequence (n_p, 4: clutch, fan, AGS and
        set-point fraction) from this step's second of the cycle: rows [T_sensed K, W_total W, p_c kPa, p_e kPa]
        at steps 1..n_p. Raises :class:`plant.errors.NonPhysicalStateError` where the plant's
        copy leaves its physics (the caller restores the plant's state)."""
        plant = self.plant
        setpoint_k = self.slmpc.config.constraints.setpoint_offset_max_k
        plant.state = list(start_state)
        plant.time_s = start_time
        n = len(inputs)
        out = np.empty((n, 4))
        last = len(self.speeds) - 1
        for i in range(n):
            u = inputs[i]
            rec = plant.advance(Commands(int(u[0] >= 0.5), float(u[1]), float(u[2]), float(u[3]) * setpoint_k),
                                self.speeds[min(self.k + i, last)])
            s = plant.state
            out[i] = (s[T_SENSOR], rec.compressor_power_w + rec.fan_power_w + rec.drag_power_w,
                      s[0], s[3])
        return out

    def step(self, m: Measurements) -> tuple[Commands, StepStatus]:
        try:
            return self._step(m, time.perf_counter())
        finally:
            self.k += 1

    def _step(self, m: Measurements, started: float) -> tuple[Commands, StepStatus]:
        try:
            qp, u_op = self.plan(m)
        except NonPhysicalStateError as exc:
            return self._hold(m, started, f"oracle rollout left the plant's physics: {exc}")
        commands, status = self.slmpc.apply(qp, u_op, started)
        patterns = self.slmpc._patterns
        if patterns is not None:   # the clutch priced by the plant's own rollouts
            saved, saved_time = list(self.plant.state), self.plant.time_s
            try:
                clutch = patterns.choose(lambda inputs: self._rollout(saved, saved_time, inputs)[:, :2],
                                         self.slmpc.last_applied, int(round(u_op[CLUTCH])))
            except NonPhysicalStateError:   # a pattern the plant cannot follow: keep the QP's clutch
                clutch = commands.clutch_command
            finally:
                self.plant.state, self.plant.time_s = saved, saved_time
            self.slmpc.last_applied[CLUTCH] = float(clutch)
            commands = commands._replace(clutch_command=clutch)
        return commands, status

    def _hold(self, m: Measurements, started: float, status: str) -> tuple[Commands, StepStatus]:
        """A step whose prediction could not be rolled out (an input sequence takes the plant's
        copy out of its physics): a failed step, as a failed solve is for the SLMPC
        (:meth:`mpc.controller.SLMPCController.apply`): the last commanded inputs held, the
        baseline logic's for the others."""
        ctl = self.slmpc
        u = ctl.operating_point(m).tolist()
        ctl.last_applied, ctl.last_solution = np.array(u), None
        return ctl.commands(u), StepStatus(status, True, 0.0, time.perf_counter() - started, float("nan"))

    def plan(self, m: Measurements):
        """This step's QP with the prediction from plant rollouts, and the operating input."""
        u_op = self.slmpc.operating_point(m)
        x_op = np.array([m.condenser_pressure_kpa, m.evaporator_pressure_kpa])
        saved, saved_time = list(self.plant.state), self.plant.time_s
        try:
            return self._planned(m, u_op, x_op, saved, saved_time), u_op
        finally:
            self.plant.state, self.plant.time_s = saved, saved_time

    def _planned(self, m: Measurements, u_op, x_op, saved, saved_time):
        """:meth:`plan`'s QP from the rollouts (the plant's state left where they end)."""
        ctl = self.slmpc
        layout = ctl.layout
        n_p, nz = layout.prediction_steps, layout.n_z
        moves = ctl.moves                                    # (n_p, 3, n_z)
        held = np.repeat(u_op[None, :], n_p, axis=0)
        nominal = self._rollout(saved, saved_time, held)
        # Outputs y_i are read at the end of step i-1's input, the states at the end of step i:
        # the same indexing as the linear prediction (y_i = g + C dx_i + D du_{i-1}).
        X = np.zeros((n_p, 2, nz + 1))
        Y = np.zeros((n_p, 2, nz + 1))
        X[:, :, nz] = nominal[:, 2:] - x_op
        Y[:, :, nz] = nominal[:, :2]
        for j in range(layout.n_moves):
            k_input = layout.inputs[j % len(layout.inputs)]
            step = (1.0 - 2.0 * round(u_op[k_input]) if k_input == CLUTCH
                    else (ORACLE_STEP if u_op[k_input] + ORACLE_STEP <= 1.0 else -ORACLE_STEP))
            inputs = held + moves[:, :, j] * step
            rolled = self._rollout(saved, saved_time, inputs)
            X[:, :, j] = (rolled[:, 2:] - nominal[:, 2:]) / step
            Y[:, :, j] = (rolled[:, :2] - nominal[:, :2]) / step
        return ctl.builder.build_from_prediction(X, Y, x_op, u_op, ctl.reference_k)


def oracle_run(config: ResolvedConfig, scenario: str, parameters: dict | None = None,
               preset: str | None = None, clutch: str = "relaxed") -> Trajectory:
    """Closed loop of the oracle for one SLMPC scenario, weight set and clutch treatment
    (``relaxed`` or ``patterns``, each pattern priced by a rollout of the plant)."""
    if not families.family(scenario).is_mpc:
        raise ValueError(f"the oracle replaces an SLMPC's prediction; {scenario!r} is not an SLMPC scenario "
                         f"({', '.join(families.mpc_names())})")
    preset = preset or config.preset
    plant = VehiclePlant(config.plants[preset])
    if clutch not in ("relaxed", "patterns"):
        raise ValueError(f"the oracle takes clutch 'relaxed' or 'patterns', not {clutch!r}")
    slmpc = make_controller(config, scenario, clutch, parameters, preset)
    n = int(round(config.run_length_s(preset)))
    oracle = OracleController(slmpc, plant, config.cycle.per_second(n))
    return closed_loop(plant, oracle, config.cycle, config.run_length_s(preset))


def realized_cost(config: ResolvedConfig, trajectory: Trajectory, parameters: dict | None = None,
                  scenario: str = "full") -> float:
    """The SLMPC's stage cost summed over the run on what actually happened: K_Tair on the
    sensed outlet air's deviation, K_W on power (quadratic or linear as configured), K_dpi_c,
    K_dN, K_dX and K_ds on the applied moves (scaled as the QP scales them,
    mpc.parameters.Weights.move_weight_scales); the same scaling and per-10-step stage weight. Weights not in ``parameters`` are
    ``scenario``'s defaults (mpc.parameters.Weights.for_scenario)."""
    w = config.mpc.weights.for_scenario(scenario)
    k = {**{"k_tair": w.k_tair, "k_w": w.k_w, "k_dpic": w.k_dpic, "k_dsetpoint": w.k_dsetpoint}, **(parameters or {})}
    sc, h = config.mpc.scaling, config.mpc.horizon
    stage = h.reference_horizon_steps / h.prediction_steps
    s = trajectory.signals
    err = (s["evaporator_air_sensed_c"] - trajectory.reference_c) / sc.temperature_scale_k
    power = s["total_power_w"] / sc.power_scale_w
    energy = power if w.energy_cost == "linear" else power ** 2
    # The move weights scale as in the QP (mpc/qp.py, weights.move_weight_scales); the
    # set-point moves as a fraction of its range.
    per_k_w, per_k_tair = w.move_weight_scales(k["k_tair"], k["k_w"])
    setpoint_fraction = s["setpoint_offset_command_k"] / config.mpc.constraints.setpoint_offset_max_k
    moves = (k["k_dpic"] * np.diff(s["clutch_command"]) ** 2
             + per_k_w * (w.k_dfan * np.diff(s["fan_speed_command"]) ** 2 + w.k_dags * np.diff(s["ags_command"]) ** 2)
             + per_k_tair * k["k_dsetpoint"] * np.diff(setpoint_fraction) ** 2)
    return float(stage * np.sum(k["k_tair"] * err ** 2 + k["k_w"] * energy) + np.sum(moves))


#: The oracle's metrics a comfort search records per trial.
TRIAL_METRICS = ("energy_total_kj", "rmse_c", "rmse_settled_c", "clutch_changes_per_min")
#: K_Tair steps while the comfort level is not yet bracketed: each round tries the last K_Tair
#: times or over these factors (two runs a round, one per worker), so a round spans a decade.
BRACKET_FACTORS = (10 ** 0.5, 10.0)
#: Oracle runs a round of the comfort search (one per worker): :meth:`ComfortSearch.next_k_tair`
#: proposes this many K_Tair values at a time (a bracketing step each, or the trisection's two).
RUNS_PER_ROUND = len(BRACKET_FACTORS)
#: Bracketing rounds before the search stops: the first tries the start and half a decade below
#: it (a known first trial: a half and a whole decade below), each later one a decade further, so
#: the search looks 3.5 (with a known trial 4) decades either way.
MAX_BRACKET_ROUNDS = 4


@dataclass
class ComfortSearch:
    """The oracle's K_Tair search at a comfort level: every trial (k_tair and
    :data:`TRIAL_METRICS`, in the order run) and whether it met both limits."""
    limit_rmse_c: float
    limit_settled_c: float
    trials: list[dict] = field(default_factory=list)
    #: why the search stopped (set by :func:`oracle_at_comfort`)
    ended: str = ""

    def meets(self, trial: dict) -> bool:
        """Both RMSEs within the limits: :func:`study.report.findings.within_comfort`."""
        return within_comfort(trial["rmse_c"], trial["rmse_settled_c"], (self.limit_rmse_c, self.limit_settled_c))

    @property
    def best(self) -> dict | None:
        """The least-energy trial that meets the comfort level (None: no trial does)."""
        meeting = [t for t in self.trials if self.meets(t)]
        return min(meeting, key=lambda t: t["energy_total_kj"]) if meeting else None

    @property
    def bracketed(self) -> bool:
        """Whether some trial meets the comfort level and some does not."""
        return len({self.meets(t) for t in self.trials}) == 2

    def next_k_tair(self, start: float, upper: float) -> list[float]:
        """The next round's K_Tair values (:data:`RUNS_PER_ROUND`), or [] when there is nowhere left
        to look. RMSE is taken to fall as K_Tair rises (the trail shows where it does not): the
        search brackets the least K_Tair that meets the comfort, then trisects the bracket in
        log K_Tair. The first round tries ``start`` and a step below it (with a perfect model the
        same cost buys comfort, so the oracle at the SLMPC's K_Tair usually meets it)."""
        if not self.trials:
            return [start, start / BRACKET_FACTORS[0]]
        meeting = [t["k_tair"] for t in self.trials if self.meets(t)]
        failing = [t["k_tair"] for t in self.trials if not self.meets(t)]
        high = min(meeting, default=None)
        low = max([k for k in failing if high is None or k < high], default=None)
        if low is None:   # meets down to `high`: look lower
            return [high / f for f in BRACKET_FACTORS]
        if high is None:   # fails up to `low`: look higher, within the weight's range
            return sorted({min(low * f, upper) for f in BRACKET_FACTORS} - {low}) if low < upper else []
        step = (math.log(high) - math.log(low)) / 3.0
        return [math.exp(math.log(low) + step), math.exp(math.log(low) + 2.0 * step)]


def _oracle_metrics(config: ResolvedConfig, scenario: str, parameters: dict, preset: str | None,
                    clutch: str) -> dict:
    m = score(config, oracle_run(config, scenario, parameters, preset, clutch))
    return {"k_tair": parameters["k_tair"], **{k: m[k] for k in TRIAL_METRICS}}


def oracle_at_comfort(config: ResolvedConfig, scenario: str, parameters: dict | None, limits: tuple[float, float],
                      preset: str | None = None, clutch: str = "relaxed", refinements: int = 3, workers: int = 2,
                      progress: Callable[[dict, bool], None] | None = None, known: dict | None = None) -> ComfortSearch:
    """The oracle's least energy with whole-cycle and settled RMSE within ``limits`` [degC]:
    K_Tair searched (:meth:`ComfortSearch.next_k_tair`), from ``parameters``' (or the
    scenario's default) K_Tair, the other weights held. Two oracle runs a round on ``workers``
    processes: up to :data:`MAX_BRACKET_ROUNDS` rounds to bracket the comfort level, then
    ``refinements`` rounds that each shrink the bracket three times (SC03: ~13 s a round).
    :attr:`ComfortSearch.ended` says why it stopped.
    ``progress(trial, meets)`` is called per trial. ``known``: the oracle's metrics at
    ``parameters`` already run (:data:`TRIAL_METRICS`), taken as the first trial."""
    held = parameters_in_effect(config, scenario, parameters, preset)
    if not held["k_tair"] > 0.0:
        raise ValueError(f"the comfort search steps K_Tair on a log scale; it needs K_Tair > 0, not {held['k_tair']:g}")
    upper = families.family(scenario).parameters["k_tair"].hi
    search = ComfortSearch(*limits)
    if known is not None:
        search.trials.append({"k_tair": held["k_tair"], **{k: known[k] for k in TRIAL_METRICS}})
        if progress is not None:
            progress(search.trials[0], search.meets(search.trials[0]))
    rounds = {False: 0, True: 0}   # bracketing, refining
    with Parallel(n_jobs=max(1, workers)) as parallel:
        while True:
            values = search.next_k_tair(held["k_tair"], upper)
            phase = search.bracketed
            if not values or rounds[phase] >= (refinements if phase else MAX_BRACKET_ROUNDS):
                lowest = min(t["k_tair"] for t in search.trials)
                search.ended = ("the bracket refined" if phase else
                                f"K_Tair's upper limit {upper:g} reached" if not values else
                                f"{MAX_BRACKET_ROUNDS} rounds without bracketing the comfort, at K_Tair "
                                f"{lowest if search.best else max(t['k_tair'] for t in search.trials):g}")
                return search
            rounds[phase] += 1
            trials = parallel(delayed(_oracle_metrics)(config, scenario, {**held, "k_tair": k}, preset, clutch)
                              for k in values)
            for trial in trials:
                search.trials.append(trial)
                if progress is not None:
                    progress(trial, search.meets(trial))
