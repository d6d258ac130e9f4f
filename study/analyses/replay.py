"""A run's per-second commands replayed on the plant (:class:`ReplayController`), and run again
from any second from the plant states saved by the last run kept (:class:`Replay`): what the seeded
bound (:mod:`study.analyses.seeded_bound`) searches with. A replay is the run it came from, value
for value (tests/test_seeded_bound.py)."""

from __future__ import annotations

import math

import numpy as np

from plant.interface import NO_SOLVE, Commands, Measurements, StepStatus
from plant.vehicle import VehiclePlant
from study.config import ResolvedConfig
from study.loop.closed_loop import Trajectory

#: The replayed signals, in :class:`Commands` order.
COMMAND_SIGNALS = ("clutch_command", "fan_speed_command", "ags_command", "setpoint_offset_command_k")
CLUTCH, FAN, AGS, SETPOINT = 0, 1, 2, 3


class ReplayController:
    """Plays a per-second command table (n, 4; :data:`COMMAND_SIGNALS` order), whatever the
    measurements say. Plant interface only."""

    name = "seeded schedule"

    def __init__(self, commands: np.ndarray):
        self.commands = np.asarray(commands, dtype=float)

    def reset(self) -> None:
        pass

    def step(self, m: Measurements) -> tuple[Commands, StepStatus]:
        u = self.commands[min(int(round(m.time_s)), len(self.commands) - 1)]
        return Commands(u[0] != 0.0, float(u[1]), float(u[2]), float(u[3])), NO_SOLVE   # the plant's reading


def seed_commands(trajectory: Trajectory) -> np.ndarray:
    """A run's per-second commands as a :class:`ReplayController` table."""
    return np.column_stack([np.asarray(trajectory.signals[name], dtype=float) for name in COMMAND_SIGNALS])


class Replay:
    """Runs a command table on the plant from any second, from the states saved by the last
    accepted run, and keeps that run's per-second power, outlet-air error and applied clutch."""

    def __init__(self, config: ResolvedConfig, preset: str, commands: np.ndarray):
        self.plant = VehiclePlant(config.plants[preset])
        self.n = len(commands)
        self.speeds = config.cycle.per_second(self.n)
        self.settled = np.arange(self.n) >= config.study.settled_from_s
        self.plant.reset()
        self.reference = self.plant.reference_k
        self.states = [(self.plant.state.copy(), self.plant.time_s)]
        self.commands = np.array(commands, dtype=float)
        self.evaluations = 0
        self.power, self.error, self.applied, self.states = self.run(self.commands, 0)
        self.current = self.values(self.power, self.error, self.applied)   # the kept run's values

    def run(self, commands: np.ndarray, k0: int):
        """``commands`` (equal to the current ones before second ``k0``) run from second ``k0``: the
        whole run's per-second power, outlet-air error and applied clutch, and the states saved
        (what :meth:`keep` takes). Keeps nothing."""
        plant = self.plant
        plant.state, plant.time_s = self.states[k0][0].copy(), self.states[k0][1]
        steps = self.n - k0
        power, error, applied = np.empty(steps), np.empty(steps), np.empty(steps)
        states = self.states[:k0]
        for k in range(k0, self.n):
            states.append((plant.state.copy(), plant.time_s))
            u = commands[k]
            rec = plant.advance(Commands(u[0] != 0.0, u[1], u[2], u[3]), self.speeds[k])
            power[k - k0] = rec.compressor_power_w + rec.fan_power_w + rec.drag_power_w
            error[k - k0] = rec.evaporator_air_out_k - self.reference   # as metrics() scores it
            applied[k - k0] = rec.clutch_applied
        self.evaluations += 1
        return (np.concatenate([self.power[:k0], power]) if k0 else power,
                np.concatenate([self.error[:k0], error]) if k0 else error,
                np.concatenate([self.applied[:k0], applied]) if k0 else applied, states)

    def values(self, power, error, applied) -> tuple[float, float, float, int]:
        """Energy [kJ], whole-cycle and settled RMSE [K], applied clutch changes."""
        sq = error * error
        settled = sq[self.settled]
        return (float(power.sum()) * 1e-3, math.sqrt(sq.mean()), math.sqrt(settled.mean()) if settled.size else math.nan,
                int(np.count_nonzero(np.diff(applied))))

    def attempt(self, commands: np.ndarray, k0: int, accept) -> bool:
        """Run ``commands`` (equal to the current ones before second ``k0``); keep them if
        ``accept(values)`` says so."""
        run = self.run(commands, k0)
        values = self.values(*run[:3])
        if accept(values):
            self.keep(commands, run, values)
            return True
        return False

    def keep(self, commands: np.ndarray, run, values) -> None:
        """Make ``commands`` (whose :meth:`run` gave ``run`` and ``values``) the current ones."""
        self.power, self.error, self.applied, self.states = run
        self.commands, self.current = commands, values
