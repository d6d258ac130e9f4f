"""The QP of eqs. (12)-(26) in Delta-u form, condensed onto the moves, as pure functions.

Decision vector z = [du_0, ..., du_{Nc-1}, s_c-, s_c+, s_e-, s_e+]: the moves of the
MPC-commanded inputs over the control horizon (Delta u = 0 beyond it), and a slack per pressure
bound (MPa); each checked pressure has a row per bound, p_i + s- >= p_min and p_i - s+ <= p_max,
so the shared slacks relax the lowest and the highest predicted pressure independently and every
prediction is feasible (:meth:`mpc.layout.Layout.pressure_row`; docs/controllers.md, 'The
controller').
Working in deviations from the linearization point (x_op = x_0, u_op = u_{k-1}) the affine
term of eq. (A4) becomes the drift d = T_s f(x_op, u_op) (Euler) or Gamma f (exact ZOH, A9):

    dx_{i+1} = A_d dx_i + B_d du_i + d,      y_i = g(x_op, u_op) + C dx_i + D du_{i-1}

for i = 1..n_p (eq. 14: y_{k+1} = C x_{k+1} + D u_k), with du_i the cumulative move
u_i - u_op. Every quadratic term of eq. (13)/(20) is a weighted residual a.z + b:

    K_Tair ((T_i - T_ref)/s_T)^2, K_W (W_i/s_W)^2, K_p (dp_i/s_p)^2 (state reference = x_op),
    R_u u_{i-1}^2 (input magnitude, reference 0), R_du du_j^2, heavy slack penalties,

so P = 2 A_r' W A_r and q = 2 A_r' W b. Constraints: hard input bounds (30) on u_0..u_{Nc-1},
soft pressure bounds (31) on p_1..p_{n_p}, slack >= 0; outputs unbounded (32).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mpc import kernels
from mpc.layout import CLUTCH, Layout
from mpc.linearization import Linearization
from mpc.parameters import MPCConfig
from mpc.qp_records import Assembly, Prediction, QPArrays
from mpc.rollout import place_move_effect, rollout_qp_step, rollout_substeps

def discretize(lin: Linearization, sample_time_s: float, method: str):
    """A_d, B_d and the drift d per step of the deviation model (eqs. 3-5, or A9).

    Exact ZOH of dx' = A dx + B du + f via one augmented matrix exponential (works for singular
    A too): expm([[A, B, f], [0, 0, 0]] T) = [[A_d, B_d, d], [0, I, 0]] (compiled,
    :func:`mpc.kernels.discretize`)."""
    return kernels.discretize(np.ascontiguousarray(lin.A, dtype=float), np.ascontiguousarray(lin.B, dtype=float),
                              np.ascontiguousarray(lin.f, dtype=float), float(sample_time_s), method != "euler")


def discretize_speed(lin: Linearization, sample_time_s: float, method: str) -> np.ndarray:
    """e_d: the per-step state response to a held speed deviation (a speed preview), the
    same discretization as :func:`discretize` with the speed as one more held input."""
    nx = lin.A.shape[0]
    if method == "euler":
        return sample_time_s * lin.E
    top = np.empty((nx, nx + 1))
    top[:, :nx], top[:, nx] = lin.A, lin.E
    return kernels.expm_top(top * sample_time_s)[:, nx]


def add_speed_preview(X: np.ndarray, Y: np.ndarray, a_d: np.ndarray, e_d: np.ndarray,
                      lin: Linearization, speed_deviation: np.ndarray) -> None:
    """Add a previewed speed deviation dv_i = v_{k+i} - v_k (i = 0..n_p-1) to the predictions'
    constants: dx_{i+1} gains A_d (its share of dx_i) + e_d dv_i, and y_i gains F dv_{i-1}."""
    nz = X.shape[2] - 1
    dx = np.zeros(a_d.shape[0])
    for i, dv in enumerate(speed_deviation):
        dx = a_d @ dx + e_d * dv
        X[i, :, nz] += dx
        Y[i, :, nz] += lin.C @ dx + lin.F * dv


def predict(a_d, b_d, drift, lin: Linearization, layout: Layout, moves: np.ndarray):
    """Affine maps z -> dx_i and z -> y_i for i = 1..n_p, each as (coefficients | constant).

    With moves du_m held from step m on (control horizon), the deviation model gives
    dx_i = sum_m S_{i-t_m} B_d du_m + S_i d with S_k = sum_{j<k} A_d^j (S_0 = 0), and
    y_i = g + C dx_i + D du_{i-1} (eq. 14). Returns X (n_p, n_x, n_z + 1), Y (n_p, 2, n_z + 1),
    computed by the compiled :func:`mpc.kernels.predict`.
    """
    n_p, nz, nx = layout.prediction_steps, layout.n_z, a_d.shape[0]
    X = np.empty((n_p, nx, nz + 1))
    Y = np.empty((n_p, 2, nz + 1))
    kernels.predict(np.ascontiguousarray(a_d), np.ascontiguousarray(b_d), np.ascontiguousarray(drift, dtype=float),
                    np.ascontiguousarray(lin.C, dtype=float), np.ascontiguousarray(lin.D, dtype=float),
                    np.ascontiguousarray(lin.g, dtype=float), layout.input_array, layout.response_index,
                    moves, X, Y)
    return X, Y


#: No speed preview in a compiled rollout step: theta and mu held.
_NO_PREVIEW = np.zeros(0)


class QPData(NamedTuple):
    """Dense QP: minimise 1/2 z'Pz + q'z s.t. l <= A z <= u (plus the constant of the cost).
    A named tuple: one is built every controller step."""
    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    l: np.ndarray
    u: np.ndarray
    constant: float


class QPBuilder:
    """Builds the QP of eqs. (20)-(25) each step; the step-invariant parts (weights, move and
    slack rows, input-bound rows) are laid out once per run."""

    def __init__(self, config: MPCConfig, layout: Layout):
        self.config, self.layout = config, layout
        w, cons = config.weights, config.constraints
        n_p, nz, nc = layout.prediction_steps, layout.n_z, layout.control_steps
        self.moves = layout.cumulative_moves()
        na = len(layout.inputs)
        magnitude = {0: w.k_pic, 1: w.k_fan, 2: w.k_ags, 3: 0.0}
        # The fan's and AGS's move weights count per unit of K_W, the set-point's too or, with
        # weights.setpoint_move_weight_reference_k_tair, per unit of K_Tair
        # (weights.move_weight_scales); the clutch's K_dpic never scales.
        per_k_w, per_k_tair = w.move_weight_scales(w.k_tair, w.k_w)
        rate = {0: w.k_dpic, 1: w.k_dfan * per_k_w, 2: w.k_dags * per_k_w, 3: w.k_dsetpoint * per_k_tair}
        # Stage weights count per reference horizon (the paper's 10 steps), so a weight keeps
        # its meaning against the per-move weights whatever the prediction horizon.
        stage = config.horizon.reference_horizon_steps / n_p
        self.linear_energy = w.energy_cost == "linear"
        n_rows = 4 * n_p + na * n_p + layout.n_moves + 4
        self.rows = np.zeros((n_rows, nz + 1))
        wts = [np.full(n_p, stage * w.k_tair), np.full(n_p, 0.0 if self.linear_energy else stage * w.k_w),
               np.full(n_p, stage * w.k_pc), np.full(n_p, stage * w.k_pe)]
        self.energy_linear_weight = stage * w.k_w if self.linear_energy else 0.0
        r = 4 * n_p
        self.magnitude_rows = []
        for k in layout.inputs:  # R_u on u_{i-1} = u_op + du_{i-1}, i = 1..n_p
            self.rows[r:r + n_p, :nz] = self.moves[:, k, :]
            self.magnitude_rows.append((r, k))
            wts.append(np.full(n_p, stage * magnitude[k]))
            r += n_p
        move_w = np.zeros(layout.n_moves)
        for j in range(nc):  # R_du on the moves
            for k in layout.inputs:
                idx = layout.move_index(j, k)
                self.rows[r + idx, idx] = 1.0
                move_w[idx] = rate[k]
        wts.append(move_w)
        r += layout.n_moves
        slack_cols = [c for pair in layout.slack for c in pair]
        for i, col in enumerate(slack_cols):
            self.rows[r + i, col] = 1.0
        wts.append(np.full(4, cons.slack_weight_quadratic))
        self.weights = np.concatenate(wts)
        self.weighted = np.flatnonzero(self.weights).astype(np.int64)
        self.linear_slack = np.zeros(nz)
        self.linear_slack[slack_cols] = cons.slack_weight_linear
        # Constraint matrix: input-bound rows are constant; pressure rows are filled per step.
        self.A = np.zeros((layout.n_rows, nz))
        for j, t in enumerate(layout.move_times):
            for k in layout.inputs:
                self.A[layout.move_index(j, k)] = self.moves[t, k]
        self.checks = np.asarray(layout.pressure_steps, dtype=np.int64)
        self.pressure_rows = np.array([[layout.pressure_row(i, w) for w in range(2)]
                                       for i in range(len(layout.pressure_steps))], dtype=np.int64).reshape(-1, 2)
        for which, (low, high) in enumerate(layout.slack):
            self.A[self.pressure_rows[:, which], low] = 1.0        # p + s- >= p_min
            self.A[self.pressure_rows[:, which] + 1, high] = -1.0  # p - s+ <= p_max (the next row)
        for r, col in enumerate(slack_cols):
            self.A[layout.n_rows - 4 + r, col] = 1.0
        self.input_rows = [(layout.move_index(j, k), k) for j in range(nc) for k in layout.inputs]
        self.p_min = np.array([cons.condenser_pressure_min_kpa, cons.evaporator_pressure_min_kpa])
        self.p_max = np.array([cons.condenser_pressure_max_kpa, cons.evaporator_pressure_max_kpa])
        # What the compiled assembly reads besides the prediction, the same every step: the
        # scalings, the residual rows and weights, the constraint matrix and its index sets.
        sc = config.scaling
        self._assembly = Assembly(
            sc.temperature_scale_k, sc.power_scale_w, sc.pressure_scale_kpa, self.rows,
            np.array([r for r, _ in self.magnitude_rows], dtype=np.int64),
            np.array([k for _, k in self.magnitude_rows], dtype=np.int64),
            self.weighted, self.weights, self.linear_slack, float(self.energy_linear_weight), self.A,
            np.array([r for r, _ in self.input_rows], dtype=np.int64),
            np.array([k for _, k in self.input_rows], dtype=np.int64),
            self.checks, self.pressure_rows, self.p_min, self.p_max, layout.n_moves)
        # What the one-call step reads besides this step's data, from the sample time to the
        # buffers it predicts the pressures and outputs into (the QP reads two of the states).
        h, shape = config.horizon, (n_p, 2, nz + 1)
        self._prediction = Prediction(float(h.sample_time_s), h.discretization != "euler", layout.input_array,
                                      layout.response_index, self.moves, np.empty(shape), np.empty(shape))
        # The clutch moves' columns of z and their steps (the clutch rollout places its effect
        # there), and a rollout's Euler sub-steps per sample.
        clutch_moves = range(len(layout.move_times)) if CLUTCH in layout.inputs else range(0)
        self._clutch_columns = np.array([layout.move_index(j, CLUTCH) for j in clutch_moves], dtype=np.int64)
        self._clutch_times = np.array([layout.move_times[j] for j in clutch_moves], dtype=np.int64)
        self._no_clutch_moves = np.zeros(0, dtype=np.int64)
        # The continuous inputs' moves whose effect a rollout gives (horizon.move_response):
        # their columns of z, inputs and steps, none with the linear response.
        rolled = [(layout.move_index(j, k), k, layout.move_times[j]) for k in layout.inputs if k != CLUTCH
                  for j in range(len(layout.move_times))] if h.move_response == "rollout" else []
        self.move_columns, self.move_inputs, self.move_times = (
            np.array([entry[i] for entry in rolled], dtype=np.int64) for i in range(3))
        self._rollout_substeps = rollout_substeps(h.sample_time_s)

    def build(self, lin: Linearization, x_op, u_op, reference_k: float, a_d, b_d, drift,
              output_bias=(0.0, 0.0), speed_deviation: np.ndarray | None = None,
              free_response: tuple[np.ndarray, np.ndarray] | None = None,
              clutch_effect: tuple[np.ndarray, np.ndarray] | None = None,
              move_effects: list[tuple[np.ndarray, np.ndarray]] | None = None) -> QPData:
        """This step's QP. ``output_bias`` (measured minus modelled y) is added to every
        predicted output: constant-output-disturbance feedback, offset-free tracking.
        ``speed_deviation`` (n_p,): a previewed v_{k+i} - v_k, or None for speed held.
        ``free_response``: states (n_p, n_x) and outputs (n_p, 2), bias included, of a nonlinear
        rollout with u_op held; it replaces the linearization's drift and g in the constant
        column (the moves keep their linear effect, but the clutch's where ``clutch_effect`` is
        given and each of :attr:`move_columns` from ``move_effects``, :func:`mpc.rollout.move_effects`)."""
        if free_response is None:
            X, Y = predict(a_d, b_d, drift, lin, self.layout, self.moves)
        else:
            X, Y = predict(a_d, b_d, np.zeros_like(drift), lin, self.layout, self.moves)
            nz = self.layout.n_z
            X[:, :, nz] = free_response[0] - np.asarray(x_op, dtype=float)
            Y[:, :, nz] += free_response[1] - lin.g
            output_bias = (0.0, 0.0)
        if clutch_effect is not None:
            self.replace_clutch_columns(X, Y, *clutch_effect)
        for column, (state_effect, output_effect) in zip(self.move_columns, move_effects or ()):
            place_move_effect(X, Y, np.ascontiguousarray(state_effect, dtype=float),
                              np.ascontiguousarray(output_effect, dtype=float), int(column))
        if speed_deviation is not None:
            h = self.config.horizon
            add_speed_preview(X, Y, a_d, discretize_speed(lin, h.sample_time_s, h.discretization),
                              lin, speed_deviation)
        Y[:, :, self.layout.n_z] += np.asarray(output_bias, dtype=float)
        return self.build_from_prediction(X, Y, x_op, u_op, reference_k)

    def replace_clutch_columns(self, X: np.ndarray, Y: np.ndarray, state_effect: np.ndarray,
                               output_effect: np.ndarray) -> None:
        """Each clutch move's columns of X and Y from the effect per unit move of switching the
        clutch at step 0, ``state_effect`` (n_p, n_x) and ``output_effect`` (n_p, 2) (a rollout
        with the clutch switched less the free response, over the switch's size), shifted to the
        move's time: the response of a move at t_m at predicted row i is the effect's row
        i - t_m, nothing before (``horizon.clutch_response = "rollout"``)."""
        kernels.place_clutch_effect(X, Y, np.ascontiguousarray(state_effect, dtype=float),
                                    np.ascontiguousarray(output_effect, dtype=float), self._clutch_columns,
                                    self._clutch_times)

    def build_measured(self, model, measured: np.ndarray, integrator: float, u_op: np.ndarray,
                       reference_k: float, bias_correction: bool) -> tuple[QPData, np.ndarray]:
        """This step's QP and the state estimate x_op straight from the measurement array, with
        the linear free response and no preview (``horizon.free_response = "linear"``): the model's ``step_kernel``
        (:func:`mpc.structured.qp_step`, :func:`mpc.model.qp_step`), one compiled call, the same
        QP as linearizing, :func:`discretize` and then :meth:`build`."""
        out = self._new_qp_arrays()
        x_op, constant = model.step_kernel(model.parameters, model.fit_table, measured, integrator, u_op,
                                           bias_correction, *self._prediction, float(reference_k),
                                           *self._assembly, *out)  # a QPStep, spread (mpc.qp_records)
        return QPData(*out, constant), x_op

    def build_rollout(self, model, measured: np.ndarray, integrator: float, u_op: np.ndarray,
                      reference_k: float, bias_correction: bool, clutch_rollout: bool,
                      speeds_mps: np.ndarray | None = None,
                      flow_scales: np.ndarray | None = None) -> tuple[QPData, np.ndarray]:
        """This step's QP and x_op with the structured model's nonlinear free response
        (``horizon.free_response = "nonlinear"``; ``clutch_rollout``: the clutch's effect from a
        switched rollout, ``horizon.clutch_response = "rollout"``) in one compiled call,
        :func:`mpc.rollout.rollout_qp_step`: the same QP as :func:`mpc.rollout.rollout_start`,
        the rollouts and then :meth:`build`. ``speeds_mps`` and ``flow_scales`` (n_p,): a speed
        preview, each predicted step's vehicle speed and factor on the flow per unit stroke in
        the rollouts (:attr:`mpc.rollout.RolloutStart.speeds`); None: theta and mu held."""
        columns, times = ((self._clutch_columns, self._clutch_times) if clutch_rollout else
                          (self._no_clutch_moves, self._no_clutch_moves))
        if speeds_mps is None:
            speeds_mps = flow_scales = _NO_PREVIEW
        out = self._new_qp_arrays()
        x_op, constant = rollout_qp_step(model.parameters, model.fit_table, measured, float(integrator),
                                         np.asarray(u_op, dtype=float), bias_correction, columns, times,
                                         self._rollout_substeps, self.move_columns, self.move_inputs,
                                         self.move_times, np.ascontiguousarray(speeds_mps, dtype=float),
                                         np.ascontiguousarray(flow_scales, dtype=float),
                                         *self._prediction, float(reference_k), *self._assembly, *out)
        return QPData(*out, constant), x_op

    def build_from_prediction(self, X: np.ndarray, Y: np.ndarray, x_op, u_op,
                              reference_k: float) -> QPData:
        """The QP of any prediction given as affine maps of z: X (n_p, >= 2, n_z + 1) the state
        deviations from ``x_op`` (pressures first), Y (n_p, 2, n_z + 1) the outputs. Only
        weighted rows enter the cost (the default zeroes the pressure-deviation and
        input-magnitude terms): P = 2 A_r' W A_r, q = 2 A_r' W b + linear slack."""
        out = self._new_qp_arrays()
        constant = kernels.assemble(
            np.ascontiguousarray(X, dtype=float), np.ascontiguousarray(Y, dtype=float),
            np.asarray(x_op[:2], dtype=float), np.asarray(u_op, dtype=float), float(reference_k),
            self._assembly, out)
        return QPData(*out, float(constant))

    def _new_qp_arrays(self) -> QPArrays:
        """Fresh P, q, A, l, u for the compiled assembly to fill (a step's QP outlives the step)."""
        nz, rows = self.layout.n_z, self.layout.n_rows
        return QPArrays(np.empty((nz, nz)), np.empty(nz), np.empty((rows, nz)), np.empty(rows), np.empty(rows))


def objective(qp: QPData, z: np.ndarray) -> float:
    """Full cost J(z) = 1/2 z'Pz + q'z + constant (comparable across clutch patterns)."""
    return float(0.5 * z @ qp.P @ z + qp.q @ z + qp.constant)


def minimal_slack(qp: QPData, layout: Layout, z: np.ndarray) -> np.ndarray:
    """Copy of z with every slack set to the least value its pressure rows need (the optimum
    for fixed moves: the slack cost is increasing and separable)."""
    z = z.copy()
    nm = layout.n_moves
    for which, (low, high) in enumerate(layout.slack):
        rows = [layout.pressure_row(i, which) for i in range(len(layout.pressure_steps))]
        p = qp.A[rows, :nm] @ z[:nm]
        z[low] = max(0.0, float(np.max(qp.l[rows] - p)))
        z[high] = max(0.0, float(np.max(p - qp.u[[r + 1 for r in rows]])))
    return z
