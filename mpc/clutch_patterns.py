"""The clutch treatment ``patterns``: the clutch priced over the horizon by nonlinear rollouts.

The relaxed QP predicts a clutch move by its linear effect at the operating point, which is what
fails beyond 30 steps (``acstudy identify``: 15.4 K of outlet-air error at 30 steps with the
nonlinear free response against 3.3 K for the model rolled out under the same commands). Here,
each step, the clutch follows the cheapest of a few patterns over the horizon:

* hold the present state;
* switch now and hold (``switch``);
* switch now and back after each of ``clutch_patterns.off_durations_s``.

Each is priced by a nonlinear rollout of the prediction model (:func:`mpc.rollout.rollout`) with
the other inputs at what the relaxed QP chose for this step, under the QP's own stage cost
(K_Tair on ((T - T_ref) / s_T)^2, K_W on (W / s_W)^2 or W / s_W, stage weight
reference_horizon / n_p) plus K_dpic per clutch change. No change is allowed within
``clutch_patterns.dwell_s`` of the last.
"""

from __future__ import annotations

import numpy as np

from mpc.parameters import MPCConfig
from mpc.rollout import rollout, rollout_start


class ClutchPatterns:
    """The pattern decision of one run (it keeps the time since the last change)."""

    def __init__(self, config: MPCConfig, reference_k: float):
        self.config, self.reference_k = config, reference_k
        n = config.horizon.prediction_steps
        dt = config.horizon.sample_time_s
        self.steps = n
        self.offsets = sorted({min(n, max(1, int(round(d / dt)))) for d in config.clutch_patterns.off_durations_s})
        self.dwell_steps = int(round(config.clutch_patterns.dwell_s / dt))
        self.reset()

    def reset(self) -> None:
        self.since_change = 10 ** 9

    def cost(self, outputs: np.ndarray, changes: int) -> float:
        """The QP's stage cost of predicted outputs (n, 2: sensed air K, power W) and the moves'."""
        w, sc = self.config.weights, self.config.scaling
        stage = self.config.horizon.reference_horizon_steps / self.steps
        temperature = (outputs[:, 0] - self.reference_k) / sc.temperature_scale_k
        power = outputs[:, 1] / sc.power_scale_w
        energy = np.sum(power) if w.energy_cost == "linear" else np.sum(power ** 2)
        return stage * (w.k_tair * float(np.sum(temperature ** 2)) + w.k_w * float(energy)) + w.k_dpic * changes

    def candidates(self, state: int) -> list[tuple[np.ndarray, int]]:
        """(clutch levels over the horizon, clutch changes) of every pattern from ``state``."""
        n = self.steps
        out = [(np.full(n, float(state)), 0)]
        if self.since_change >= self.dwell_steps:
            out.append((np.full(n, float(1 - state)), 1))
            for d in self.offsets:
                if d < n:
                    levels = np.full(n, float(state))
                    levels[:d] = 1 - state
                    out.append((levels, 2))
        return out

    def decide(self, model, measurements, integrator, u_previous: np.ndarray, u: np.ndarray, state: int) -> int:
        """The clutch for this step: the first level of the cheapest pattern (the first of equal
        costs, so holding wins ties). ``u`` is this step's input vector (fan, AGS and set-point
        as the QP chose them), ``u_previous`` the one applied last (for the output bias, as the
        QP takes it) and ``state`` the clutch applied last."""
        start = rollout_start(model, measurements, integrator, u_previous,
                              self.config.horizon.output_bias_correction)
        dt = self.config.horizon.sample_time_s
        return self.choose(lambda commands: rollout(start, commands, dt)[1], u, state)

    def choose(self, predict, u: np.ndarray, state: int) -> int:
        """:meth:`decide` with any predictor: ``predict(commands (n, 4)) -> outputs (n, 2)``
        (the oracle passes the plant itself)."""
        best, best_cost = state, np.inf
        commands = np.tile(np.asarray(u, dtype=float), (self.steps, 1))
        for levels, changes in self.candidates(state):
            commands[:, 0] = levels
            c = self.cost(predict(commands), changes)
            if c < best_cost:
                best, best_cost = int(levels[0]), c
        self.since_change = 0 if best != state else self.since_change + 1
        return best
