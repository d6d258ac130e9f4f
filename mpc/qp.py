"""The QP of eqs. (12)-(26) in Delta-u form, condensed onto the moves, as pure functions.

Decision vector z = [du_0, ..., du_{Nc-1}, s_c, s_e]: the moves of the MPC-commanded inputs
over the control horizon (Delta u = 0 beyond it), and one slack per pressure bound pair (MPa).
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

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from mpc.model import Linearization
from mpc.parameters import MPCConfig

INPUT_NAMES = ("clutch", "fan", "ags")
SCENARIO_INPUTS = {"clutch-only": (0,), "full": (0, 1, 2)}


@dataclass(frozen=True)
class Layout:
    """Sizes and index sets of the condensed QP for one scenario."""
    inputs: tuple[int, ...]          # indices into u = [pi_c, N_hat, X] the MPC commands
    prediction_steps: int
    control_steps: int

    @property
    def n_moves(self) -> int:
        return len(self.inputs) * self.control_steps

    @property
    def n_z(self) -> int:
        return self.n_moves + 2

    @property
    def slack(self) -> tuple[int, int]:
        return self.n_moves, self.n_moves + 1

    @property
    def n_input_rows(self) -> int:
        return self.n_moves

    @property
    def n_rows(self) -> int:
        return self.n_input_rows + 4 * self.prediction_steps + 2

    def move_index(self, step: int, input_index: int) -> int:
        return step * len(self.inputs) + self.inputs.index(input_index)

    def cumulative_moves(self) -> np.ndarray:
        """M (n_p, 3, n_z): du_i = u_i - u_op as a linear map of z, held after Nc."""
        m = np.zeros((self.prediction_steps, 3, self.n_z))
        for i in range(self.prediction_steps):
            for j in range(min(i, self.control_steps - 1) + 1):
                for k in self.inputs:
                    m[i, k, self.move_index(j, k)] = 1.0
        return m

    def structural_masks(self) -> tuple[np.ndarray, np.ndarray]:
        """Sparsity of P (upper triangle) and A from structure, never from current values."""
        nm, nz = self.n_moves, self.n_z
        p = np.zeros((nz, nz), dtype=bool)
        p[:nm, :nm] = np.triu(np.ones((nm, nm), dtype=bool))
        p[nm, nm] = p[nm + 1, nm + 1] = True
        a = np.zeros((self.n_rows, nz), dtype=bool)
        m = self.cumulative_moves()
        for j in range(self.control_steps):  # input rows: u_j = u_op + sum of moves
            for k in self.inputs:
                a[self.move_index(j, k), :] = m[j, k] != 0.0
        r = self.n_input_rows
        for i in range(self.prediction_steps):  # pressure rows: all moves + own slack
            for which, s in ((0, nm), (1, nm + 1)):
                for side in range(2):
                    row = r + 4 * i + 2 * which + side
                    a[row, :nm] = True
                    a[row, s] = True
        a[-2, nm] = a[-1, nm + 1] = True
        return p, a


def discretize(lin: Linearization, sample_time_s: float, method: str):
    """A_d, B_d and the drift d per step of the deviation model (eqs. 3-5, or A9)."""
    if method == "euler":
        a_d = np.eye(2) + sample_time_s * lin.A
        return a_d, sample_time_s * lin.B, sample_time_s * lin.f
    # Exact ZOH of dx' = A dx + B du + f via one augmented matrix exponential (works for
    # singular A too): expm([[A, B, f], [0, 0, 0]] T) = [[A_d, B_d, d], [0, I, 0]].
    n = np.zeros((6, 6))
    n[:2, :2], n[:2, 2:5], n[:2, 5] = lin.A, lin.B, lin.f
    e = expm(n * sample_time_s)
    return e[:2, :2], e[:2, 2:5], e[:2, 5]


def predict(a_d, b_d, drift, lin: Linearization, layout: Layout, moves: np.ndarray):
    """Affine maps z -> dx_i and z -> y_i for i = 1..n_p, each as (coefficients | constant).

    Returns X (n_p, 2, n_z + 1) and Y (n_p, 2, n_z + 1).
    """
    n_p, nz = layout.prediction_steps, layout.n_z
    X = np.zeros((n_p, 2, nz + 1))
    Y = np.zeros((n_p, 2, nz + 1))
    du = np.zeros((3, nz + 1))
    x = np.zeros((2, nz + 1))
    for i in range(n_p):
        du[:, :nz] = moves[i]
        x = a_d @ x + b_d @ du
        x[:, nz] += drift
        X[i] = x
        Y[i] = lin.C @ x + lin.D @ du
        Y[i, :, nz] += lin.g
    return X, Y


@dataclass(frozen=True)
class QPData:
    """Dense QP: minimise 1/2 z'Pz + q'z s.t. l <= A z <= u (plus the constant of the cost)."""
    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    l: np.ndarray
    u: np.ndarray
    constant: float


def build_qp(config: MPCConfig, layout: Layout, lin: Linearization, x_op, u_op, reference_k: float,
             a_d, b_d, drift, moves: np.ndarray, output_bias=(0.0, 0.0)) -> QPData:
    """Cost and constraints of eqs. (20)-(25) for the current operating point.

    ``output_bias`` (measured minus modelled y at the operating point) is added to every
    predicted output: the constant-output-disturbance feedback that makes tracking offset-free.
    """
    w, sc, cons = config.weights, config.scaling, config.constraints
    nz, n_p, nc = layout.n_z, layout.prediction_steps, layout.control_steps
    X, Y = predict(a_d, b_d, drift, lin, layout, moves)
    Y[:, :, nz] += np.asarray(output_bias, dtype=float)
    st, sw, sp = sc.temperature_scale_k, sc.power_scale_w, sc.pressure_scale_kpa

    blocks, weights = [], []
    # Output tracking: temperature to T_ref, power to 0 (eq. 33, Q_y).
    t_res = Y[:, 0, :] / st
    t_res[:, nz] -= reference_k / st
    blocks += [t_res, Y[:, 1, :] / sw]
    weights += [np.full(n_p, w.k_tair), np.full(n_p, w.k_w)]
    # State deviation from the trim point (Q_x), pressures in MPa.
    blocks += [X[:, 0, :] / sp, X[:, 1, :] / sp]
    weights += [np.full(n_p, w.k_pc), np.full(n_p, w.k_pe)]
    # Input magnitudes u_{i-1}, i = 1..n_p (R_u, eq. 17 Q'_x), for the commanded inputs.
    magnitude = {0: w.k_pic, 1: w.k_fan, 2: w.k_ags}
    for k in layout.inputs:
        u_res = moves[:, k, :].copy()
        u_res = np.hstack([u_res, np.full((n_p, 1), float(u_op[k]))])
        blocks.append(u_res)
        weights.append(np.full(n_p, magnitude[k]))
    # Moves (R_du) over the control horizon.
    rate = {0: w.k_dpic, 1: w.k_dfan, 2: w.k_dags}
    move_rows = np.zeros((layout.n_moves, nz + 1))
    move_w = np.zeros(layout.n_moves)
    for j in range(nc):
        for k in layout.inputs:
            idx = layout.move_index(j, k)
            move_rows[idx, idx] = 1.0
            move_w[idx] = rate[k]
    blocks.append(move_rows)
    weights.append(move_w)
    # Slack: heavy quadratic penalty (and a linear one below).
    slack_rows = np.zeros((2, nz + 1))
    s_c, s_e = layout.slack
    slack_rows[0, s_c] = slack_rows[1, s_e] = 1.0
    blocks.append(slack_rows)
    weights.append(np.full(2, cons.slack_weight_quadratic))

    rows = np.vstack(blocks)
    wts = np.concatenate(weights)
    a_r, b_r = rows[:, :nz], rows[:, nz]
    wa = a_r * wts[:, None]
    P = 2.0 * a_r.T @ wa
    q = 2.0 * wa.T @ b_r
    q[s_c] += cons.slack_weight_linear
    q[s_e] += cons.slack_weight_linear
    constant = float(b_r @ (wts * b_r))

    # Constraints.
    A = np.zeros((layout.n_rows, nz))
    lo = np.zeros(layout.n_rows)
    hi = np.zeros(layout.n_rows)
    for j in range(nc):  # hard input bounds (30): 0 <= u_op + cumulative move <= 1
        for k in layout.inputs:
            r = layout.move_index(j, k)
            A[r] = moves[j, k]
            lo[r], hi[r] = -float(u_op[k]), 1.0 - float(u_op[k])
    r0 = layout.n_input_rows
    bounds = ((cons.condenser_pressure_min_kpa, cons.condenser_pressure_max_kpa),
              (cons.evaporator_pressure_min_kpa, cons.evaporator_pressure_max_kpa))
    for i in range(n_p):  # soft pressure bounds (31) on p_{i+1}, in MPa
        for which in range(2):
            coef = X[i, which, :nz] / sp
            const = (X[i, which, nz] + float(x_op[which])) / sp
            slack = layout.slack[which]
            low_row, high_row = r0 + 4 * i + 2 * which, r0 + 4 * i + 2 * which + 1
            A[low_row] = coef
            A[low_row, slack] = 1.0                     # p + s >= p_min
            lo[low_row], hi[low_row] = bounds[which][0] / sp - const, np.inf
            A[high_row] = coef
            A[high_row, slack] = -1.0                   # p - s <= p_max
            lo[high_row], hi[high_row] = -np.inf, bounds[which][1] / sp - const
    A[-2, s_c] = A[-1, s_e] = 1.0
    lo[-2:], hi[-2:] = 0.0, np.inf
    return QPData(P, q, A, lo, hi, constant)


def objective(qp: QPData, z: np.ndarray) -> float:
    """Full cost J(z) = 1/2 z'Pz + q'z + constant (comparable across clutch patterns)."""
    return float(0.5 * z @ qp.P @ z + qp.q @ z + qp.constant)


def minimal_slack(qp: QPData, layout: Layout, z: np.ndarray) -> np.ndarray:
    """Copy of z with each slack set to the least value its pressure rows need."""
    z = z.copy()
    nm = layout.n_moves
    r0 = layout.n_input_rows
    for which, s in enumerate(layout.slack):
        need = 0.0
        for i in range(layout.prediction_steps):
            low, high = r0 + 4 * i + 2 * which, r0 + 4 * i + 2 * which + 1
            p_low = qp.A[low, :nm] @ z[:nm]
            p_high = qp.A[high, :nm] @ z[:nm]
            need = max(need, qp.l[low] - p_low, p_high - qp.u[high])
        z[s] = need
    return z
