"""The seeded bound (``acstudy bound --seed CONTROLLER``): a closed-loop run's own commands,
clutch included, improved on the plant with the whole cycle known, never leaving a comfort level
or a cap on clutch changes.

The equal-comfort bound (:mod:`study.analyses.bound`) keeps the clutch engaged, so it says nothing
about what clutch cycling buys; and the receding-horizon oracle (:mod:`study.analyses.oracle`)
minimises the SLMPC's weighted cost, which can end using more energy than the SLMPC at the same
comfort (docs/results.md, "The oracle at equal comfort"). This search starts from a run instead:

1. The seed (an SLMPC's run or a peer's, :func:`study.loop.build.run_one`) is replayed as its
   per-second commands (clutch, fan, AGS, set-point offset) on a fresh plant: the same run, value
   for value (:class:`ReplayController`; tests/test_seeded_bound.py).
2. A local search changes those commands, one change at a time, and keeps a change only if the
   run then uses less energy while both RMSEs stay within the comfort level and the clutch, as
   the study counts it (applied, after the safety switches), changes no more often than the cap
   (within the study's own slack, :data:`study.report.findings.COMFORT_SLACK_K`, so the result
   counts as at that comfort in the report's equal-comfort tables):

   - each clutch switch moved later or earlier by each of :data:`SWITCH_SHIFTS_S` (coarse to
     fine; never across its neighbouring switches);
   - each clutch interval between two switches removed (two changes fewer);
   - while the cap leaves room, an interval of the opposite value inserted, each of
     :data:`INSERT_LENGTHS_S` long, every :data:`INSERT_EVERY_S` seconds (two changes more);
   - the fan and the AGS shifted by :data:`FAN_STEP` / :data:`AGS_STEP` of their travel, and the
     displacement set-point offset by :data:`SETPOINT_STEP_K`, either way, over each block of
     ``block_s`` seconds (clipped to their travel: [0, 1]; the set-point from 0 to the SLMPC's
     ``constraints.setpoint_offset_max_k``, widened to the seed's own offsets, e.g. a set-point
     peer's up to 12 K);

   each only for an input searched: by default those the seed's family commands (the seed's
   actuators), or any of :data:`SEARCHED_INPUTS` (e.g. full's three from a thermostat's run).

   Each candidate is simulated from the plant state saved at its first changed second. A round
   tries every change once; the search ends after a round that kept none, or ``rounds`` rounds.

   A seed that changes the clutch more often than the cap is first brought within it: the
   interval whose removal leaves the least energy with both RMSEs within the comfort level is
   removed, again and again, until the applied changes meet the cap (:func:`_meet_cap`; the
   energy may rise, and the saving it reports counts from the seed). With several caps
   (:func:`clutch_rate_frontier`, descending) each cap's result is the next one's start: what
   the plant allows, from that seed, at each clutch rate.

Within the seed's own cap it only ever descends from the seed, so what it returns never uses
more energy than the seed at the same comfort and clutch rate; and its commands are a run the plant really makes, so the true
least energy there is at most what it prints. For an SLMPC's seed that is the SLMPC's gap to
what the plant allows with the same actuators, the same comfort and no more clutch cycling. It
is a local search from one seed, not a proof: another seed can end lower.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from plant.vehicle import VehiclePlant
from study import families
from study.analyses.replay import AGS, CLUTCH, FAN, SETPOINT, Replay, ReplayController, seed_commands
from study.config import ResolvedConfig
from study.loop.build import run_one, score
from study.loop.closed_loop import Trajectory, closed_loop
from study.report.findings import within_comfort

#: Shifts of a clutch switch tried, coarse to fine [s]: from a quarter of a typical SLMPC on/off
#: interval (about a minute at 2-4 changes a minute) down to the 1-s control step.
SWITCH_SHIFTS_S = (16, 8, 4, 2, 1)
#: Steps of the fan and the AGS command over a block, as a share of their travel: a tenth of the
#: fan's (0.1 is about 30 W of fan power here), a quarter of the AGS's (a vane position apart).
FAN_STEP = 0.1
AGS_STEP = 0.25
#: The step of the displacement set-point offset over a block [K]: 0.25 K, the set-point peer's
#: grid step (configs/study.toml, [peers.setpoint]), a thirty-sixth of its 9-K travel.
SETPOINT_STEP_K = 0.25
#: Inserted clutch intervals (the value opposite to the one around them) [s], tried every
#: ``INSERT_EVERY_S`` seconds while the cap leaves room for two more changes: the thermostat's
#: on/off intervals at 4-11 changes a minute last 10-30 s.
INSERT_LENGTHS_S = (8, 16, 32)
INSERT_EVERY_S = 10
#: A clutch-rate cap is read as printed, to 0.01 a minute: ``--max-clutch-rate 13.89`` admits the
#: 138 changes of a run printed at 13.89 a minute (13.893 over 9.93 minutes).
RATE_RESOLUTION_PER_MIN = 0.01
#: A change is kept if it saves more than this [kJ]: far below the 0.1-kJ resolution the report
#: prints, far above the summation's rounding.
IMPROVEMENT_KJ = 1e-6
#: The inputs the search may change, and the command of a family (``study.families``) each is.
SEARCHED_INPUTS = {"clutch": "clutch_command", "fan": "fan_speed_command", "ags": "ags_command",
                   "setpoint": "displacement_setpoint_offset_k"}
#: The kinds of change the search tries, as its history counts them, and the input each changes.
MOVE_KINDS = {"removed to meet the cap": "clutch", "switch moved": "clutch", "interval removed": "clutch",
              "interval inserted": "clutch", "fan stepped": "fan", "AGS stepped": "ags", "set-point stepped": "setpoint"}
#: The kind of the cap stage's removals (:func:`_meet_cap`): the one kind whose saving can be negative.
TO_THE_CAP = "removed to meet the cap"


@dataclass
class SeededResult:
    """The seed and what the search made of it: ``metrics`` are the study's of its closed loop."""
    seed: dict[str, float]
    metrics: dict[str, float]
    baseline: dict[str, float]
    commands: np.ndarray                 # (n, 4), COMMAND_SIGNALS
    trajectory: Trajectory
    limits_c: tuple[float, float]        # whole-cycle and settled RMSE limits
    max_changes: int                     # applied clutch changes allowed over the run
    inputs: tuple[str, ...]              # the commands searched (SEARCHED_INPUTS)
    rate_cap: float | None = None        # the cap asked for, changes a minute (None: the seed's own number)
    start_energy_kj: float = math.nan    # where this cap's search started: the seed, or the cap before
    history: list[dict] = field(default_factory=list)
    evaluations: int = 0
    wall_time_s: float = 0.0

    def saved_by_kind(self) -> dict[str, tuple[int, float]]:
        """(changes kept, kJ saved) per kind of change (:data:`MOVE_KINDS`) of the inputs
        searched, over the cap stage (if it ran) and every round: they add up to
        ``start_energy_kj`` less the result's energy."""
        return {kind: (sum(step["kept_by_kind"][kind] for step in self.history),
                       sum(step["saved_kj_by_kind"][kind] for step in self.history))
                for kind, name in MOVE_KINDS.items() if name in self.inputs
                and (kind != TO_THE_CAP or any(step["round"] == TO_THE_CAP for step in self.history))}

    def saving(self, metrics: dict[str, float] | None = None) -> float:
        """Energy saved against the baseline (a fraction): the result's, or ``metrics``'."""
        return 1.0 - (metrics or self.metrics)["energy_total_kj"] / self.baseline["energy_total_kj"]


def _switch_move(clutch: np.ndarray, i: int, shift: int, later: bool):
    """(first changed second, new clutch column) with switch ``i`` of ``clutch`` moved ``shift``
    seconds later (the earlier value held longer) or earlier, or None where that reaches its
    neighbouring switch (or the run's start or end)."""
    switches = np.flatnonzero(np.diff(clutch)) + 1
    s = switches[i]
    new = clutch.copy()
    if later:
        if s + shift >= (switches[i + 1] if i + 1 < len(switches) else len(clutch)):
            return None
        new[s:s + shift] = clutch[s - 1]
        return s, new
    if s - shift <= (switches[i - 1] if i > 0 else 0):
        return None
    new[s - shift:s] = clutch[s]
    return s - shift, new


def _interval_removed(clutch: np.ndarray, i: int):
    """(first changed second, new clutch column) with the interval between switches ``i`` and
    ``i + 1`` filled with the value before it: two changes fewer."""
    switches = np.flatnonzero(np.diff(clutch)) + 1
    new = clutch.copy()
    new[switches[i]:switches[i + 1]] = clutch[switches[i] - 1]
    return int(switches[i]), new


def _interval_inserted(clutch: np.ndarray, start: int, length: int):
    """(start, new clutch column) with ``length`` seconds of the value opposite to the one
    around them from ``start``: two changes more; None unless [start - 1, start + length] holds
    one value (no switch moved or merged) and the interval ends before the run does."""
    end = start + length
    if start < 1 or end >= len(clutch) or np.any(clutch[start - 1:end + 1] != clutch[start]):
        return None
    new = clutch.copy()
    new[start:end] = 0.0 if clutch[start] != 0.0 else 1.0
    return start, new


def _switch_count(clutch: np.ndarray) -> int:
    """Commanded clutch changes (the applied ones, after the safety switches, are the cap's)."""
    return int(np.count_nonzero(np.diff(clutch)))


def searched_inputs(controller: str, inputs: tuple[str, ...] | None = None) -> tuple[str, ...]:
    """The inputs the search changes: ``inputs``, checked, or by default those of
    :data:`SEARCHED_INPUTS` the family ``controller`` commands. Raises ValueError (naming
    ``--search``) when none is left or a name is unknown or repeated."""
    commanded = families.family(controller).inputs
    if inputs is None:
        inputs = tuple(name for name, command in SEARCHED_INPUTS.items() if command in commanded)
    if not inputs or any(name not in SEARCHED_INPUTS for name in inputs) or len(set(inputs)) != len(inputs):
        raise ValueError(f"nothing to search: {','.join(inputs) or 'no input'} (the seed {controller} commands "
                         f"{', '.join(commanded) or 'none of clutch, fan, AGS and set-point'}); name the commands "
                         f"to change with --search, a comma list of {', '.join(SEARCHED_INPUTS)}, each at most once")
    return tuple(inputs)


#: The inputs stepped over blocks of ``block_s`` seconds (the clutch's changes are per second).
BLOCK_INPUTS = ("fan", "ags", "setpoint")


class CapNotMet(ValueError):
    """A cap the cap stage could not remove intervals down to; ``results`` are the caps before it."""

    def __init__(self, message: str, results: list[SeededResult]):
        super().__init__(message)
        self.results = results


def seeded_bound(config: ResolvedConfig, controller: str, parameters: dict | None = None,
                 clutch: str = "relaxed", *, max_clutch_rate: float | None = None, **options) -> SeededResult:
    """The seed run of ``controller`` (``parameters``, ``clutch``), improved by the module's
    local search at a comfort level, with at most the seed's clutch changes or
    ``max_clutch_rate`` a minute: :func:`clutch_rate_frontier` at that one cap (``options`` are
    its keywords)."""
    return clutch_rate_frontier(config, controller, parameters, clutch, rates=(max_clutch_rate,), **options)[0]


def clutch_rate_frontier(config: ResolvedConfig, controller: str, parameters: dict | None = None,
                         clutch: str = "relaxed", *, rates: tuple[float | None, ...] = (None,), comfort: str = "seed",
                         budget_k: float = 0.0, block_s: int = 30, rounds: int = 10,
                         inputs: tuple[str, ...] | None = None, preset: str | None = None,
                         progress=None) -> list[SeededResult]:
    """The seed run of ``controller`` (``parameters``, ``clutch``), improved by the module's
    local search at a comfort level, the seed's own RMSEs (``comfort="seed"``) or the baseline's,
    plus ``budget_k`` (``"baseline"``), at each clutch cap of ``rates`` in turn: changes a
    minute (read to :data:`RATE_RESOLUTION_PER_MIN`), descending, or None alone for the seed's
    own number of changes. A cap below the seed's changes is met first by removing intervals
    (:func:`_meet_cap`); room above them is for inserted intervals. Each cap starts from the cap
    before's commands; one :class:`SeededResult` per cap.

    ``inputs`` (of :data:`SEARCHED_INPUTS`) are the commands it may change; by default those the
    seed's family commands (clutch-only: the clutch; its fan and AGS stay the baseline logic's as
    they ran), so the result uses the seed's own actuators. ``progress(stage, entry)`` follows the
    cap stage (``stage`` :data:`TO_THE_CAP`) and each round (``stage`` its number from 0). Raises
    ValueError for an FMU plant (the search restarts the bundled plant from saved states), a run
    that ends before the settled window, no input to change, caps not descending, a seed outside
    the comfort level, or a cap the seed's intervals cannot be removed down to within it; the
    messages name the command line's options."""
    if comfort not in ("seed", "baseline"):
        raise ValueError(f"comfort {comfort!r} (--comfort): expected seed or baseline")
    if not rates or (None in rates and len(rates) > 1) or any(
            later >= earlier for earlier, later in zip(rates, rates[1:])):
        raise ValueError(f"--max-clutch-rate {','.join(map(str, rates))}: one rate, or rates each below the one "
                         "before (each cap's search starts from the one before)")
    if config.plant_source is not None:
        raise ValueError("the seeded bound restarts the bundled plant from saved states: not with an FMU plant (--plant)")
    if not config.run_length_s(preset) > config.study.settled_from_s:
        raise ValueError(f"the run ends at {config.run_length_s(preset):g} s, before the settled window starts "
                         f"(study.settled_from_s = {config.study.settled_from_s:g} s): the settled RMSE the "
                         "search holds is undefined; run longer (--run-length)")
    inputs = searched_inputs(controller, inputs)
    preset = preset or config.preset
    started = time.perf_counter()
    seed_run = run_one(config, controller, clutch, parameters, preset)
    seed = score(config, seed_run)
    baseline = score(config, run_one(config, "baseline", preset=preset))
    source = seed if comfort == "seed" else baseline
    limits = (source["rmse_c"] + budget_k, source["rmse_settled_c"] + budget_k)
    minutes = seed_run.run_length_s / 60.0
    replay = Replay(config, preset, seed_commands(seed_run))
    seed_setpoints = replay.commands[:, SETPOINT]
    setpoint_travel = (min(0.0, float(seed_setpoints.min())),   # the SLMPC's, or the seed's own if wider
                       max(config.mpc_for(preset).constraints.setpoint_offset_max_k, float(seed_setpoints.max())))
    _, whole, settled, _ = replay.current
    if not within_comfort(whole, settled, limits):
        raise ValueError(f"the seed ({controller}) runs at RMSE {whole:.3f} / {settled:.3f} °C, outside the "
                         f"comfort level {limits[0]:.3f} / {limits[1]:.3f} °C (--comfort {comfort}, --budget-k "
                         f"{budget_k:g}): the search starts from a seed that meets it")
    results = []
    for rate in rates:
        max_changes = (int(seed["clutch_changes"]) if rate is None
                       else int(math.floor((rate + RATE_RESOLUTION_PER_MIN / 2) * minutes)))
        start_kj, start_changes, history = replay.current[0], replay.current[3], []
        start = f"the seed ({controller})" if not results else f"the result at {results[-1].rate_cap:g} a minute"
        if start_changes > max_changes:
            if "clutch" not in inputs:
                raise ValueError(f"--max-clutch-rate {rate:g}: the seed ({controller}) changes the clutch "
                                 f"{start_changes} times, more than it allows ({max_changes}), and the search "
                                 "does not change the clutch; name it in --search")
            removed, _ = _meet_cap(replay, limits, max_changes)
            if replay.current[3] > max_changes:
                reached = replay.current[3]
                needed = math.ceil(100 * reached / minutes) / 100
                raise CapNotMet(f"{start} changes the clutch {start_changes} times ({start_changes / minutes:.2f} "
                                f"a minute); removing its intervals within the comfort level leaves {reached} "
                                f"({reached / minutes:.2f} a minute), more than --max-clutch-rate {rate:g} allows "
                                f"({max_changes}): allow at least {needed:.2f}", results)
            history.append(_entry(TO_THE_CAP, replay, {TO_THE_CAP: removed}, {TO_THE_CAP: start_kj - replay.current[0]}))
            if progress is not None:
                progress(TO_THE_CAP, history[-1])
        history += _descend(replay, limits, max_changes, inputs, block_s, rounds, setpoint_travel, progress)
        # The result as the study scores a run: the closed loop of the commands found.
        trajectory = closed_loop(VehiclePlant(config.plants[preset]), ReplayController(replay.commands),
                                 config.cycle, config.run_length_s(preset))
        results.append(SeededResult(seed, score(config, trajectory), baseline, replay.commands.copy(), trajectory,
                                    limits, max_changes, tuple(inputs), rate, start_kj, history,
                                    replay.evaluations, time.perf_counter() - started))
    return results


def _entry(stage, replay: Replay, kept: dict, saved: dict) -> dict:
    """A stage's history entry: where it left the run, and the changes it kept and saved by kind."""
    energy, whole, settled, changes = replay.current
    return {"round": stage, "energy_kj": energy, "rmse_c": whole, "rmse_settled_c": settled,
            "clutch_changes": changes, "kept": sum(kept.values()),
            "kept_by_kind": {kind: kept.get(kind, 0) for kind in MOVE_KINDS},
            "saved_kj_by_kind": {kind: saved.get(kind, 0.0) for kind in MOVE_KINDS}, "evaluations": replay.evaluations}


def _meet_cap(replay: Replay, limits: tuple[float, float], max_changes: int) -> tuple[int, float]:
    """Remove clutch intervals until the applied changes meet ``max_changes``: each time the one
    whose removal leaves the least energy (the first of equals) among those that keep both RMSEs
    within ``limits`` and lower the applied changes. Stops early when none does. Returns the
    intervals removed and the energy [kJ] they added (negative: saved)."""
    before, removed = replay.current[0], 0
    while replay.current[3] > max_changes:
        best = None
        for i in range(_switch_count(replay.commands[:, CLUTCH]) - 1):
            k0, column = _interval_removed(replay.commands[:, CLUTCH], i)
            candidate = replay.commands.copy()
            candidate[:, CLUTCH] = column
            run = replay.run(candidate, k0)
            values = replay.values(*run[:3])
            if (values[3] < replay.current[3] and within_comfort(values[1], values[2], limits)
                    and (best is None or values[0] < best[2][0])):
                best = (candidate, run, values)
        if best is None:
            break
        replay.keep(*best)
        removed += 1
    return removed, replay.current[0] - before


def _descend(replay: Replay, limits, max_changes: int, inputs, block_s: int, rounds: int, setpoint_travel,
             progress) -> list[dict]:
    """The rounds of the local search (the module's docstring) on ``replay``; their history."""
    n = replay.n

    def accept(values):
        return (values[0] < replay.current[0] - IMPROVEMENT_KJ and within_comfort(values[1], values[2], limits)
                and values[3] <= max_changes)

    def attempt(kind, move=None, signal=None, k0=0, values=None) -> bool:
        """Try one change of ``kind`` (:data:`MOVE_KINDS`): a new clutch column (``move`` =
        (first changed second, column)) or ``values`` of ``signal`` over the block from ``k0``;
        count what a kept one saved."""
        candidate = replay.commands.copy()
        if move is not None:
            k0, candidate[:, CLUTCH] = move
        else:
            candidate[k0:k0 + block_s, signal] = values
        before = replay.current[0]
        if not replay.attempt(candidate, k0, accept):
            return False
        kept[kind] += 1
        saved[kind] += before - replay.current[0]
        return True

    history = []
    steps = (("fan", FAN, FAN_STEP, (0.0, 1.0)), ("ags", AGS, AGS_STEP, (0.0, 1.0)),
             ("setpoint", SETPOINT, SETPOINT_STEP_K, setpoint_travel))
    for round_ in range(rounds):
        kept, saved = dict.fromkeys(MOVE_KINDS, 0), dict.fromkeys(MOVE_KINDS, 0.0)   # this round's, by kind
        if "clutch" in inputs:
            for shift in SWITCH_SHIFTS_S:     # the switches keep their order and count
                for i in range(_switch_count(replay.commands[:, CLUTCH])):
                    for later in (True, False):   # once one way is kept, the other would undo it
                        move = _switch_move(replay.commands[:, CLUTCH], i, shift, later)
                        if move is not None and attempt("switch moved", move):
                            break
            i = 0
            while i + 1 < _switch_count(replay.commands[:, CLUTCH]):
                if not attempt("interval removed", _interval_removed(replay.commands[:, CLUTCH], i)):
                    i += 1    # else two switches fewer: the next interval is now interval i
            for start in range(INSERT_EVERY_S, n, INSERT_EVERY_S):
                for length in INSERT_LENGTHS_S:
                    if replay.current[3] + 2 > max_changes:
                        break
                    move = _interval_inserted(replay.commands[:, CLUTCH], start, length)
                    if move is not None and attempt("interval inserted", move):
                        break
        for name, signal, step, (low, high) in steps:
            if name not in inputs:
                continue
            kind = next(k for k, v in MOVE_KINDS.items() if v == name)
            for k0 in range(0, n, block_s):
                tried = []
                for direction in (-1.0, 1.0):   # once one way is kept, the other would undo it
                    block = replay.commands[k0:k0 + block_s, signal]
                    shifted = np.clip(block + direction * step, low, high)
                    if np.array_equal(shifted, block) or any(np.array_equal(shifted, t) for t in tried):
                        continue
                    tried.append(shifted)
                    if attempt(kind, signal=signal, k0=k0, values=shifted):
                        break
        history.append(_entry(round_, replay, kept, saved))
        if progress is not None:
            progress(round_, history[-1])
        if not history[-1]["kept"]:
            break
    return history
