"""The equal-comfort bound (``acstudy bound``): the least energy a schedule of the inputs can
use over the whole cycle at a comfort level, found on the plant itself with the whole cycle known.

An analysis, not a controller: it knows the future (every speed of the cycle) and searches the
plant's own response, so no causal controller commanding the same inputs can do better than the
schedule's true optimum. What it answers is "how much does this plant allow at the baseline's
comfort", the question the receding-horizon oracle (:mod:`study.analyses.oracle`) cannot: that one
minimises the SLMPC's weighted cost over 60 s at a time, which trades comfort against energy and
can end anywhere on the trade-off (docs/controllers.md, "The equal-comfort bound").

The problem (what the study's equal-comfort tables ask of a controller)::

    minimise   E(x)  = sum_k W_T,k            (total A/C energy, kJ)
    subject to RMSE_whole(x)   <= limit_whole   (both RMSEs of eq. 36 as the study scores them)
               RMSE_settled(x) <= limit_settled
               x in [0, 1]^n  (set-point offset fraction)  or  [-1, 1]^n  (fan, AGS offsets)

x holds one value per input and block of ``block_s`` seconds. The set-point offset is the
fraction s of ``constraints.setpoint_offset_max_k`` the full-setpoint SLMPC commands; the fan and
the AGS are offsets added to the baseline logic's own command (clipped to [0, 1]), so x = 0 is
the baseline and the search starts from a feasible point. The clutch stays engaged: the bound is
of strategies that do not cycle it.

Its Lagrangian, E + lambda_w MSE_whole + lambda_s MSE_settled, is the economic cost (energy linear,
comfort quadratic) with the whole cycle as horizon: the bound is the SLMPC's cost with the plant as
model, a perfect preview and the multipliers that meet the comfort level. It is solved by the
method of multipliers (an augmented Lagrangian, L-BFGS-B on the bounds inside; an iterate just
outside the comfort level is scaled back towards the baseline until it meets it), with forward
difference gradients on the plant: a block's perturbation only changes the run from that block
on, so each is simulated from the state saved at the block's start. A local search: the result is
a schedule the plant really runs (its metrics are a closed loop's, :func:`closed_loop`), an upper
estimate of the true least energy; the multipliers and the history say how it converged.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from plant.baseline import baseline_fan_speed, clamp01
from plant.interface import NO_SOLVE, Commands, Measurements, StepStatus
from plant.parameters import BaselineLogic
from plant.vehicle import VehiclePlant
from study.config import ResolvedConfig
from study.loop.build import run_one, score
from study.loop.closed_loop import Trajectory, closed_loop

#: The inputs a bound may schedule and each one's bounds on x.
BOUND_INPUTS = {"setpoint": (0.0, 1.0), "fan": (-1.0, 1.0), "ags": (-1.0, 1.0)}
#: Forward-difference step on x (a fraction of the input's travel: 0.09 K of set-point, 1 % of
#: fan speed). The plant's response has small jumps: during pull-down a 9e-5 K set-point shift
#: moves the run's energy by 0.8 J whatever its size (measured at h = 1e-5 ... 1e-3), which at
#: h = 1e-3 is 4x the true slope; at 1e-2 it is a third of it, and the search converges.
GRADIENT_STEP = 1e-2
#: Stop once a feasible outer iteration moves the energy by less than this fraction of it.
CONVERGED = 1e-5
#: The method of multipliers' penalty on the scaled constraints (each RMSE^2 over its limit^2,
#: minus 1): its start, and its growth whenever an outer iteration fails to cut the largest
#: violation to this share of the last (the usual rule of augmented Lagrangian methods).
INITIAL_PENALTY = 10.0
PENALTY_GROWTH = 4.0
REQUIRED_DECREASE = 0.25
#: Bisections that scale an iterate just outside the comfort level back inside it (2^-12 of it).
RESTORATION_BISECTIONS = 12
#: A schedule meets the comfort level if both RMSEs are within this of their limits [K]
#: (the study prints RMSEs to 0.01 K and compares them as stored; 1e-4 K is far below both).
COMFORT_TOLERANCE_K = 1e-4


class ScheduleController:
    """Plays a block schedule: the clutch engaged, the scheduled inputs from ``schedule``
    (n_blocks, inputs), the rest by the baseline logic. Plant interface only."""

    name = "bound schedule"

    def __init__(self, logic: BaselineLogic, inputs: tuple[str, ...], schedule: np.ndarray, block_s: int,
                 setpoint_max_k: float):
        self.logic = logic
        self.inputs = inputs
        self.schedule = np.asarray(schedule, dtype=float)
        self.block_s = block_s
        self.setpoint_max_k = setpoint_max_k

    def reset(self) -> None:
        pass

    def step(self, m: Measurements) -> tuple[Commands, StepStatus]:
        block = self.schedule[min(int(round(m.time_s)) // self.block_s, len(self.schedule) - 1)]
        value = dict(zip(self.inputs, block.tolist()))
        fan = baseline_fan_speed(self.logic, m.condenser_pressure_kpa, m.vehicle_speed_mps)
        fan = clamp01(fan + value.get("fan", 0.0))
        ags = clamp01(self.logic.ags_open_fraction + value.get("ags", 0.0))
        return Commands(1, fan, ags, self.setpoint_max_k * value.get("setpoint", 0.0)), NO_SOLVE


@dataclass
class BoundResult:
    """The schedule found and what it does: ``metrics`` are the study's of its closed loop."""
    inputs: tuple[str, ...]
    block_s: int
    schedule: np.ndarray            # (n_blocks, inputs)
    trajectory: Trajectory
    metrics: dict[str, float]
    baseline: dict[str, float]
    limits_c: tuple[float, float]   # whole-cycle and settled RMSE limits
    multipliers: tuple[float, float]
    history: list[dict] = field(default_factory=list)
    evaluations: int = 0
    wall_time_s: float = 0.0

    @property
    def saving(self) -> float:
        """Energy saved against the baseline, a fraction."""
        return 1.0 - self.metrics["energy_total_kj"] / self.baseline["energy_total_kj"]

    @property
    def feasible(self) -> bool:
        whole, settled = self.limits_c
        return (self.metrics["rmse_c"] <= whole + COMFORT_TOLERANCE_K
                and self.metrics["rmse_settled_c"] <= settled + COMFORT_TOLERANCE_K)


class _Evaluator:
    """E, MSE_whole and MSE_settled of a schedule on the plant, and their gradients by forward
    differences, each perturbed block run from its saved start state."""

    def __init__(self, config: ResolvedConfig, preset: str, inputs: tuple[str, ...], block_s: int):
        self.plant = VehiclePlant(config.plants[preset])
        self.n = int(round(config.run_length_s(preset)))
        self.speeds = config.cycle.per_second(self.n)
        self.block_s = block_s
        self.n_blocks = -(-self.n // block_s)
        self.inputs = inputs
        self.controller = ScheduleController(config.plants[preset].baseline, inputs,
                                             np.zeros((self.n_blocks, len(inputs))), block_s,
                                             config.mpc_for(preset).constraints.setpoint_offset_max_k)
        self.settled = np.arange(self.n) >= config.study.settled_from_s
        self.plant.reset()
        self.start = (self.plant.state.copy(), self.plant.time_s)
        self.evaluations = 0

    def _run(self, x: np.ndarray, k0: int, start) -> tuple[np.ndarray, np.ndarray, list]:
        """Power [W] and outlet-air error [K] of steps k0.. and the states at the blocks' starts."""
        plant, ctl = self.plant, self.controller
        plant.state, plant.time_s = start[0].copy(), start[1]
        ctl.schedule = x.reshape(self.n_blocks, len(self.inputs))
        reference = plant.reference_k
        steps = self.n - k0
        power, error, starts = np.empty(steps), np.empty(steps), []
        for k in range(k0, self.n):
            if k % self.block_s == 0:
                starts.append((plant.state.copy(), plant.time_s))
            v = self.speeds[k]
            commands, _ = ctl.step(plant.measure(v))
            rec = plant.advance(commands, v)
            error[k - k0] = rec.evaporator_air_out_k - reference   # as metrics() scores it
            power[k - k0] = rec.compressor_power_w + rec.fan_power_w + rec.drag_power_w
        self.evaluations += 1
        return power, error, starts

    def values(self, power: np.ndarray, error: np.ndarray) -> np.ndarray:
        """[energy kJ, MSE whole K^2, MSE settled K^2]."""
        sq = error * error
        return np.array([power.sum() * 1e-3, sq.mean(), sq[self.settled].mean()])

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """The values only."""
        power, error, _ = self._run(x, 0, self.start)
        return self.values(power, error)

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The values and their (n_x, 3) gradient."""
        power, error, starts = self._run(x, 0, self.start)
        f0 = self.values(power, error)
        grad = np.empty((x.size, 3))
        per_block = len(self.inputs)
        upper = np.array([BOUND_INPUTS[name][1] for name in self.inputs] * self.n_blocks)
        for j in range(x.size):
            block = j // per_block
            h = GRADIENT_STEP if x[j] + GRADIENT_STEP <= upper[j] else -GRADIENT_STEP
            xp = x.copy()
            xp[j] += h
            k0 = block * self.block_s
            pj, ej, _ = self._run(xp, k0, starts[block])
            grad[j] = (self.values(np.concatenate([power[:k0], pj]), np.concatenate([error[:k0], ej])) - f0) / h
        return f0, grad


def restored(evaluator: _Evaluator, x: np.ndarray, values: np.ndarray, limits) -> tuple[np.ndarray, np.ndarray]:
    """``x`` if it meets the comfort level, else the largest t x (t in [0, 1], by bisection) that
    does: x = 0 is the baseline, which meets it, so an iterate just outside the level still
    yields a schedule that meets it. Returns the schedule (``x`` itself if it meets the level)
    and its values."""
    def meets(v):
        return bool(np.all(np.sqrt(v[1:]) <= np.asarray(limits) + COMFORT_TOLERANCE_K))
    if meets(values):
        return x, values
    low, high, low_values = 0.0, 1.0, evaluator.evaluate(np.zeros_like(x))
    for _ in range(RESTORATION_BISECTIONS):
        middle = 0.5 * (low + high)
        v = evaluator.evaluate(middle * x)
        if meets(v):
            low, low_values = middle, v
        else:
            high = middle
    return low * x, low_values


def equal_comfort_bound(config: ResolvedConfig, inputs: tuple[str, ...] = ("setpoint",), block_s: int = 10,
                        budget_k: float = 0.0, preset: str | None = None, outer_iterations: int = 8,
                        inner_iterations: int = 30, progress=None) -> BoundResult:
    """The least-energy schedule of ``inputs`` at the baseline's comfort plus ``budget_k`` on both
    RMSEs (the report's equal-comfort budgets), by the method of multipliers (module docstring).

    ``progress(outer, step)`` is called after each outer iteration (``step``: its entry of the
    history; ``restored``: the iterate was outside the comfort level and was scaled back). It stops
    early once an iterate meets the level by itself and no longer moves the energy
    (``CONVERGED``). Raises ValueError for an unknown input or a block length outside
    (0, run length].
    """
    unknown = [name for name in inputs if name not in BOUND_INPUTS]
    if unknown or not inputs or len(set(inputs)) != len(inputs):
        raise ValueError(f"inputs {','.join(inputs)!s}: each one of {', '.join(BOUND_INPUTS)}, once")
    preset = preset or config.preset
    run_length = int(round(config.run_length_s(preset)))
    if not 0 < block_s <= run_length:
        raise ValueError(f"block length {block_s} s: between 1 s and the run length ({run_length} s)")
    if not run_length > config.study.settled_from_s:
        raise ValueError(f"the run ends at {run_length} s, before the settled window starts (study.settled_from_s = "
                         f"{config.study.settled_from_s:g} s): the settled RMSE the bound holds is undefined; run "
                         "longer (--run-length)")
    started = time.perf_counter()
    baseline = score(config, run_one(config, "baseline", preset=preset))
    limits = (baseline["rmse_c"] + budget_k, baseline["rmse_settled_c"] + budget_k)
    evaluator = _Evaluator(config, preset, inputs, block_s)
    energy0 = baseline["energy_total_kj"]
    scale = np.array([1.0 / energy0, 1.0 / limits[0] ** 2, 1.0 / limits[1] ** 2])
    bounds = [BOUND_INPUTS[name] for name in inputs] * evaluator.n_blocks
    x = np.zeros(len(bounds))
    multipliers, penalty = np.zeros(2), INITIAL_PENALTY
    best, best_x, history = None, x.copy(), []

    def lagrangian(z):
        f, g = evaluator(z)
        f, g = f * scale, g * scale
        c = f[1:] - 1.0                                   # constraints c <= 0
        shifted = np.maximum(0.0, c + multipliers / penalty)
        value = f[0] + 0.5 * penalty * float(np.sum(shifted ** 2 - (multipliers / penalty) ** 2))
        return value, g[:, 0] + penalty * g[:, 1:] @ shifted

    violation_before = math.inf
    for outer in range(outer_iterations):
        result = minimize(lagrangian, x, jac=True, method="L-BFGS-B", bounds=bounds,
                          options={"maxiter": inner_iterations})
        x = result.x
        values = evaluator.evaluate(x)
        c = values[1:] * scale[1:] - 1.0
        candidate, candidate_values = restored(evaluator, x, values, limits)
        rmse = np.sqrt(candidate_values[1:])
        feasible = bool(np.all(rmse <= np.array(limits) + COMFORT_TOLERANCE_K))
        step = {"outer": outer, "energy_kj": float(candidate_values[0]), "rmse_c": float(rmse[0]),
                "rmse_settled_c": float(rmse[1]), "feasible": feasible, "restored": candidate is not x,
                "multipliers": tuple(float(m) for m in multipliers), "inner_iterations": int(result.nit)}
        history.append(step)
        if progress is not None:
            progress(outer, step)
        # converged: the iterate itself meets the level (no restoration) and no longer moves
        converged = (candidate is x and best is not None
                     and abs(candidate_values[0] - best) <= CONVERGED * best)
        if feasible and (best is None or candidate_values[0] < best):
            best, best_x = float(candidate_values[0]), candidate.copy()
        if converged:
            break
        multipliers = np.maximum(0.0, multipliers + penalty * c)
        violation = float(np.max(np.maximum(c, 0.0)))
        if violation > REQUIRED_DECREASE * violation_before:
            penalty *= PENALTY_GROWTH
        violation_before = violation
    schedule = best_x.reshape(evaluator.n_blocks, len(inputs))
    plant_config = config.plants[preset]
    controller = ScheduleController(plant_config.baseline, inputs, schedule, block_s,
                                    config.mpc_for(preset).constraints.setpoint_offset_max_k)
    trajectory = closed_loop(VehiclePlant(plant_config), controller, config.cycle, config.run_length_s(preset))
    return BoundResult(tuple(inputs), block_s, schedule, trajectory, score(config, trajectory), baseline, limits,
                       tuple(float(m) for m in multipliers), history, evaluator.evaluations,
                       time.perf_counter() - started)
