"""The condensed QP's layout: which inputs the MPC commands, when they may move, which predicted
steps carry the soft pressure bounds (31), and the sizes and indices that follow.

The horizon configuration builds it (:meth:`mpc.parameters.Horizon.layout`) and the QP builder
and solver adapters read it; it depends on nothing else in the package.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

#: u = [pi_c, N_hat, X, s]: the paper's three actuators (eq. 28) and, beyond the paper, the
#: displacement set-point offset as a fraction s of ``constraints.setpoint_offset_max_k``.
INPUT_NAMES = ("clutch", "fan", "ags", "setpoint")
N_INPUTS = len(INPUT_NAMES)
CLUTCH = 0
SETPOINT = 3
SCENARIO_INPUTS = {"clutch-only": (0,), "full": (0, 1, 2), "full-setpoint": (0, 1, 2, 3)}


@dataclass(frozen=True)
class Layout:
    """Sizes and index sets of the condensed QP for one scenario.

    ``move_times`` are the steps at which the commanded inputs may move (move blocking): the
    paper's control horizon N_c is (0, 1, ..., N_c - 1); a blocked horizon such as
    (0, 1, 3, 7, 15, 30) holds each move over a block of growing length. ``pressure_steps``
    are the predicted steps (0-based, p_{i+1}) whose soft pressure bounds (31) are imposed.
    """
    inputs: tuple[int, ...]          # indices into u = [pi_c, N_hat, X, s] the MPC commands
    prediction_steps: int
    move_times: tuple[int, ...]
    pressure_steps: tuple[int, ...] = ()

    def __post_init__(self):
        if not self.pressure_steps:
            object.__setattr__(self, "pressure_steps", tuple(range(self.prediction_steps)))
        times = self.move_times
        if times[0] != 0 or any(b <= a for a, b in zip(times, times[1:])) or times[-1] >= self.prediction_steps:
            raise ValueError(f"move times {times} must start at 0, increase and stay inside the horizon")

    @classmethod
    def blocked(cls, inputs, prediction_steps: int, blocks: tuple[int, ...], pressure_every: int = 1):
        """Moves at the starts of consecutive blocks of the given lengths [steps]."""
        times = tuple(int(t) for t in np.cumsum((0,) + tuple(blocks[:-1])))
        checks = tuple(i for i in range(prediction_steps)
                       if (i + 1) % pressure_every == 0 or i == prediction_steps - 1 or i < pressure_every)
        return cls(tuple(inputs), prediction_steps, times, checks)

    @cached_property
    def control_steps(self) -> int:
        return len(self.move_times)

    @cached_property
    def response_index(self) -> np.ndarray:
        """(n_p, moves) index i - t_m (clipped at 0, where S_0 = 0) of the held-move response."""
        steps = np.arange(1, self.prediction_steps + 1)[:, None] - np.asarray(self.move_times)[None, :]
        return np.ascontiguousarray(np.clip(steps, 0, None), dtype=np.int64)

    @cached_property
    def input_array(self) -> np.ndarray:
        """The commanded inputs' indices into u, as an integer array (for compiled kernels)."""
        return np.asarray(self.inputs, dtype=np.int64)

    @cached_property
    def n_moves(self) -> int:
        return len(self.inputs) * self.control_steps

    @cached_property
    def n_z(self) -> int:
        return self.n_moves + 4

    @cached_property
    def slack(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """((condenser low, high), (evaporator low, high)) slack indices."""
        n = self.n_moves
        return (n, n + 1), (n + 2, n + 3)

    @cached_property
    def n_input_rows(self) -> int:
        return self.n_moves

    @cached_property
    def n_rows(self) -> int:
        return self.n_input_rows + 4 * len(self.pressure_steps) + 4

    def pressure_row(self, check: int, which: int, side: int = 0) -> int:
        """Row of the ``check``-th soft pressure bound; which = 0 condenser, 1 evaporator; side
        0 the lower bound (p + s- >= p_min), 1 the upper (p - s+ <= p_max), the next row.

        Each bound is a row of its own, so the shared slacks s- and s+ relax the lowest and the
        highest predicted pressure independently: the QP is feasible for every prediction.
        (One two-sided row p + s- - s+ in [p_min, p_max] per step has no feasible slack once
        the predicted pressures span more than the band; measured: clutch-only sample 47 of the
        default study at t = 432 s.)"""
        return self.n_input_rows + 4 * check + 2 * which + side

    def move_index(self, step: int, input_index: int) -> int:
        return step * len(self.inputs) + self.inputs.index(input_index)

    def cumulative_moves(self) -> np.ndarray:
        """M (n_p, N_INPUTS, n_z): du_i = u_i - u_op as a linear map of z (each move held from
        its move time on)."""
        m = np.zeros((self.prediction_steps, N_INPUTS, self.n_z))
        for i in range(self.prediction_steps):
            for j, t in enumerate(self.move_times):
                if t <= i:
                    for k in self.inputs:
                        m[i, k, self.move_index(j, k)] = 1.0
        return m

    def structural_masks(self) -> tuple[np.ndarray, np.ndarray]:
        """Sparsity of P (upper triangle) and A from structure, never from current values."""
        nm, nz = self.n_moves, self.n_z
        p = np.zeros((nz, nz), dtype=bool)
        p[:nm, :nm] = np.triu(np.ones((nm, nm), dtype=bool))
        for i in range(nm, nz):
            p[i, i] = True
        a = np.zeros((self.n_rows, nz), dtype=bool)
        m = self.cumulative_moves()
        for j, t in enumerate(self.move_times):  # input rows: u at move j = u_op + moves so far
            for k in self.inputs:
                a[self.move_index(j, k), :] = m[t, k] != 0.0
        for i in range(len(self.pressure_steps)):  # pressure rows: all moves + own slack
            for which in range(2):
                for side in range(2):
                    row = self.pressure_row(i, which, side)
                    a[row, :nm] = True
                    a[row, self.slack[which][side]] = True
        for r, col in enumerate(range(nm, nz)):  # slack >= 0
            a[self.n_rows - 4 + r, col] = True
        return p, a
