"""Compiled kernels of the controller step: discretization, prediction and QP assembly.

What :mod:`mpc.qp` calls (``discretize``, ``predict``, ``assemble`` for
``QPBuilder.build_from_prediction``), what the controller step's one call (the models'
``qp_step``) runs after the model (``measured_qp``, ``build_qp``), the exact clutch of clutch-only
control (``cheapest_clutch_pattern``) and OSQP's sparse values (``gather``), written as
explicit loops over small matrices and compiled by numba with its on-disk cache (``cache=True``,
plant/__init__.py): compilation is paid once per machine and version (``acstudy bench
--compile-cost`` states it), not once per process. A per-step QP of the default full control is
60 predicted steps x 5 states x 22 decision variables; as numpy array calls its interpreter
overhead was ~0.45 ms for ~0.1 M flops, compiled it is ~0.04 ms.

Floating point: the loops sum in a fixed order where the numpy version they replaced summed in
BLAS order, so closed-loop metrics agree with it to rounding (4e-11 relative), not bit for bit.
Two later changes round differently: the prediction's step-response recursion (the same sums in
another order, half the products) and the assembly's reciprocal scales (a multiply where a
divide was). Against the commit before them, the default study's metrics moved by at most
2.2e-9 relative (AGS travel, one task of 980; energy and comfort by <= 3.4e-11) and the paper
study's by at most 1.2e-7 (fan energy, one task of 601); the largest pressure slacks, where they
are roundoff (< 3e-6 kPa), by up to 1.5e-7 kPa.
tests/test_mpc_qp.py checks the prediction against stepping the model, the cost term by term,
the one-call QP against the staged one and the exact clutch against an enumeration in numpy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Taylor order and the norm each scaled matrix is brought under in :func:`expm_small`: the
#: truncation error is below ||X||^(order+1) / (order+1)! ~ 1e-12 for ||X|| <= 1/2.
EXPM_TAYLOR_ORDER = 10
EXPM_SCALED_NORM = 0.5


@njit(cache=True, error_model="numpy")
def _matmul(a, b, out):
    n, k = a.shape
    m = b.shape[1]
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for r in range(k):
                acc += a[i, r] * b[r, j]
            out[i, j] = acc


@njit(cache=True, error_model="numpy")
def copy_into(destination, source):
    """destination[:] = source (1-D, or a row; unchecked: it must hold source's entries): numba compiles a
    slice assignment with a shape-mismatch message, ~5 s of a cold compile (tests/test_property_cache.py)."""
    for i in range(source.shape[0]):
        destination[i] = source[i]


@njit(cache=True, error_model="numpy")
def copy_matrix(destination, source):
    """destination[:, :] = source for 2-D arrays, as :func:`copy_into`."""
    for i in range(source.shape[0]):
        for j in range(source.shape[1]):
            destination[i, j] = source[i, j]


@njit(cache=True, error_model="numpy")
def expm_top(top):
    """The first rows of expm(M) for the square M whose first rows are ``top`` (k x n) and whose
    other rows are zero, as in the augmented matrix of exact ZOH: scaling and squaring a Taylor
    polynomial (Horner form), on those rows only.

    Below ``top`` every power of M is zero, so every product keeps [0 I] there, and a product's
    first rows are sum_{r<k} a_ir b_rj, plus a_ij itself in the columns j >= k of that identity
    (summed last, as the full n x n product sums them: the same results bit for bit, in a
    quarter of the arithmetic)."""
    k_rows, n = top.shape
    norm = 0.0
    for j in range(n):
        col = 0.0
        for i in range(k_rows):
            col += abs(top[i, j])
        norm = max(norm, col)
    squarings = 0
    if norm > 0.0:
        squarings = max(0, int(math.ceil(math.log2(norm / EXPM_SCALED_NORM))))
    x = top / (2.0 ** squarings)
    e = np.zeros((k_rows, n))
    for i in range(k_rows):
        e[i, i] = 1.0
    tmp = np.empty((k_rows, n))
    for k in range(EXPM_TAYLOR_ORDER, 0, -1):   # I + X/1 (I + X/2 (I + ...))
        _top_product(x, e, tmp)
        for i in range(k_rows):
            for j in range(n):
                e[i, j] = tmp[i, j] / k + (1.0 if i == j else 0.0)
    for _ in range(squarings):
        _top_product(e, e, tmp)
        e, tmp = tmp, e   # swapped, not copied (:func:`copy_into`)
    return e


@njit(cache=True, error_model="numpy")
def _top_product(a, b, out):
    """First rows of [[a], [0 I]] @ [[b], [0 I]] (see :func:`expm_top`)."""
    k_rows, n = a.shape
    for i in range(k_rows):
        for j in range(n):
            acc = 0.0
            for r in range(k_rows):
                acc += a[i, r] * b[r, j]
            if j >= k_rows:
                acc += a[i, j]
            out[i, j] = acc


@njit(cache=True, error_model="numpy")
def discretize(a, b, f, sample_time_s, exact):
    """A_d, B_d and drift d (eqs. 3-5 Euler, or exact ZOH eq. A9 by one augmented exponential,
    expm([[A, B, f], [0, 0, 0]] T) = [[A_d, B_d, d], [0, I, 0]])."""
    nx, nu = b.shape
    if not exact:
        return np.eye(nx) + sample_time_s * a, sample_time_s * b, sample_time_s * f
    top = np.empty((nx, nx + nu + 1))
    for i in range(nx):
        for j in range(nx):
            top[i, j] = a[i, j] * sample_time_s
        for j in range(nu):
            top[i, nx + j] = b[i, j] * sample_time_s
        top[i, nx + nu] = f[i] * sample_time_s
    e = expm_top(top)
    return e[:, :nx].copy(), e[:, nx:nx + nu].copy(), e[:, nx + nu].copy()


@njit(cache=True, error_model="numpy")
def predict(a_d, b_d, drift, c, d, g, inputs, response_index, moves, x_out, y_out):
    """Fill X (n_p, n_kept, n_z + 1) and Y (n_p, 2, n_z + 1) for :func:`mpc.qp.predict`.

    dx_i = sum_m S_{i-t_m} B_d du_m + S_i d with S_k = sum_{j<k} A_d^j, and
    y_i = g + C dx_i + D du_{i-1}; ``moves`` (n_p, 4, n_z) is du_i as a map of z
    (:meth:`mpc.qp.Layout.cumulative_moves`: a move's column moves its own input only). X keeps
    the first n_kept <= n_x states (the QP reads only the two pressures).

    S_k [B_c | d] (B_c: the commanded inputs' columns) accumulates the step responses
    A_d^j [B_c | d], each one product of A_d with the last: n_x (n_a + 1) columns a step instead
    of A_d's powers and then S_k times [B_c | d] (half the arithmetic; the same sums in another
    order, 4e-15 relative on SC03's predictions).
    """
    n_p, n_kept, ncol = x_out.shape
    nx = a_d.shape[0]
    nz = ncol - 1
    na = inputs.shape[0]
    nc = response_index.shape[1]
    width = na + 1                       # the commanded inputs' columns of B_d, then d
    response = np.empty((nx, width))     # A_d^k [B_c | d]
    for i in range(nx):
        for a in range(na):
            response[i, a] = b_d[i, inputs[a]]
        response[i, na] = drift[i]
    following = np.empty((nx, width))
    s = np.zeros((n_p + 1, nx, width))   # S_k [B_c | d], k = 0..n_p (S_0 = 0)
    cs = np.zeros((n_p + 1, 2, width))   # C S_k [B_c | d]
    for k in range(1, n_p + 1):
        for i in range(nx):
            for j in range(width):
                s[k, i, j] = s[k - 1, i, j] + response[i, j]
        for o in range(2):
            for j in range(width):
                acc = 0.0
                for r in range(nx):
                    acc += c[o, r] * s[k, r, j]
                cs[k, o, j] = acc
        _matmul(a_d, response, following)
        response, following = following, response
    # X and Y row by row (contiguous writes); a move's column moves its own input only, so the
    # other inputs' terms of its D du are 0; the slacks' columns are 0.
    for i in range(n_p):
        for r in range(n_kept):
            row = x_out[i, r]
            for m in range(nc):
                response_row = s[response_index[i, m], r]
                for a in range(na):
                    row[m * na + a] = response_row[a]
            for col in range(nc * na, nz):
                row[col] = 0.0
            row[nz] = s[i + 1, r, na]
        held = moves[i]
        for o in range(2):
            row = y_out[i, o]
            for m in range(nc):
                response_row = cs[response_index[i, m], o]
                for a in range(na):
                    k = inputs[a]
                    col = m * na + a
                    row[col] = response_row[a] + d[o, k] * held[k, col]
            for col in range(nc * na, nz):
                row[col] = 0.0
            row[nz] = cs[i + 1, o, na] + g[o]


@njit(cache=True, error_model="numpy")
def assemble(x_pred, y_pred, x_op, u_op, reference_k, asm, out):
    """Fill ``out`` (:class:`mpc.qp_records.QPArrays`: P, q, A, l, u) of the condensed QP from a
    prediction and the run's :class:`mpc.qp_records.Assembly`, as
    :meth:`mpc.qp.QPBuilder.build_from_prediction` needs; returns the cost constant."""
    rows, weights, weighted, pressure_rows = asm.rows, asm.weights, asm.weighted, asm.pressure_rows
    magnitude_start, magnitude_input = asm.magnitude_start, asm.magnitude_input
    input_rows, input_index, checks, n_moves = asm.input_rows, asm.input_index, asm.checks, asm.n_moves
    p_out, q_out, a_out, lo_out, hi_out = out.P, out.q, out.A, out.l, out.u
    n_p = x_pred.shape[0]
    nz = x_pred.shape[2] - 1
    # Scaled residual rows (times the reciprocal scales: a multiply costs a fraction of a
    # divide); the pressure-deviation rows only when their weights (K_pc, K_pe) count.
    per_temperature, per_power = 1.0 / asm.temperature_scale_k, 1.0 / asm.power_scale_w
    per_pressure = 1.0 / asm.pressure_scale_kpa
    pressure_rows_weighted = False
    for r in range(2 * n_p, 4 * n_p):
        pressure_rows_weighted = pressure_rows_weighted or weights[r] != 0.0
    for i in range(n_p):
        for col in range(nz + 1):
            rows[i, col] = y_pred[i, 0, col] * per_temperature
            rows[n_p + i, col] = y_pred[i, 1, col] * per_power
        if pressure_rows_weighted:
            for col in range(nz + 1):
                rows[2 * n_p + i, col] = x_pred[i, 0, col] * per_pressure
                rows[3 * n_p + i, col] = x_pred[i, 1, col] * per_pressure
        rows[i, nz] -= reference_k * per_temperature
    for j in range(magnitude_start.shape[0]):
        for i in range(n_p):
            rows[magnitude_start[j] + i, nz] = u_op[magnitude_input[j]]
    # P = 2 sum_r w_r a_r a_r', q = 2 sum_r w_r b_r a_r + linear slack, constant = sum_r w_r b_r^2
    p_out[:, :] = 0.0
    copy_into(q_out, asm.linear_slack)
    constant = 0.0
    for idx in range(weighted.shape[0]):
        r = weighted[idx]
        w = weights[r]
        b = rows[r, nz]
        constant += w * b * b
        for i in range(nz):
            wa = 2.0 * w * rows[r, i]
            if wa == 0.0:
                continue
            q_out[i] += wa * b
            for j in range(nz):
                p_out[i, j] += wa * rows[r, j]
    linear_energy_weight = asm.linear_energy_weight
    if linear_energy_weight != 0.0:   # economic cost: K_W sum_i W_i / s_W
        for i in range(n_p):
            for col in range(nz):
                q_out[col] += linear_energy_weight * rows[n_p + i, col]
            constant += linear_energy_weight * rows[n_p + i, nz]
    copy_matrix(a_out, asm.a_const)
    lo_out[:] = 0.0
    hi_out[:] = 0.0
    for j in range(input_rows.shape[0]):   # hard input bounds (30)
        r = input_rows[j]
        lo_out[r] = -u_op[input_index[j]]
        hi_out[r] = 1.0 - u_op[input_index[j]]
    for c in range(checks.shape[0]):       # soft pressure bounds (31), MPa: a row per bound
        i = checks[c]
        for which in range(2):
            r = pressure_rows[c, which]
            for col in range(n_moves):
                a_out[r, col] = x_pred[i, which, col] * per_pressure
                a_out[r + 1, col] = a_out[r, col]
            const = (x_pred[i, which, nz] + x_op[which]) * per_pressure
            lo_out[r] = asm.p_min_kpa[which] * per_pressure - const   # p + s- >= p_min
            hi_out[r] = np.inf
            lo_out[r + 1] = -np.inf                                   # p - s+ <= p_max
            hi_out[r + 1] = asm.p_max_kpa[which] * per_pressure - const
    n_rows = lo_out.shape[0]
    for r in range(n_rows - 4, n_rows):
        lo_out[r] = 0.0
        hi_out[r] = np.inf
    return constant


@njit(cache=True, error_model="numpy")
def build_qp(a, b, f, c, d, g, bias, x_op, u_op, step):
    """One controller step's QP from the linearization in one call: :func:`discretize`,
    :func:`predict` into the buffers, the output bias on every predicted output, :func:`assemble`
    (the same arithmetic as calling them one by one); ``step`` is a
    :class:`mpc.qp_records.QPStep`. Returns the cost constant."""
    pred = step.prediction
    a_d, b_d, drift = discretize(a, b, f, pred.sample_time_s, pred.exact)
    x_buf, y_buf = pred.x_buf, pred.y_buf
    predict(a_d, b_d, drift, c, d, g, pred.inputs, pred.response_index, pred.moves, x_buf, y_buf)
    nz = x_buf.shape[2] - 1
    for i in range(y_buf.shape[0]):
        y_buf[i, 0, nz] += bias[0]
        y_buf[i, 1, nz] += bias[1]
    return assemble(x_buf, y_buf, x_op, u_op, step.reference_k, step.assembly, step.out)


@njit(cache=True, error_model="numpy")
def measured_qp(a, b, f, c, d, g, x_op, u_op, measured_air_out_k, measured_power_w, bias_correction, step):
    """:func:`build_qp` with the output bias of this step's measurement (measured minus modelled
    y, when ``bias_correction``): how both models' ``qp_step`` end. ``step`` is the
    :class:`mpc.qp_records.QPStep` of :meth:`mpc.qp.QPBuilder.build_measured`."""
    bias = np.zeros(2)
    if bias_correction:
        bias[0], bias[1] = measured_air_out_k - g[0], measured_power_w - g[1]
    return build_qp(a, b, f, c, d, g, bias, x_op, u_op, step)


@njit(cache=True, error_model="numpy")
def gather(dense, rows, cols):
    """dense[rows, cols] (a sparse pattern's values in its order: OSQP's Px and Ax), without
    numpy's fancy-indexing cost per step."""
    out = np.empty(rows.shape[0])
    for k in range(rows.shape[0]):
        out[k] = dense[rows[k], cols[k]]
    return out


@njit(cache=True, error_model="numpy")
def cheapest_clutch_pattern(p, q, constant, a, lower, upper, pressure_rows, slacks, clutch_moves, clutch_level,
                            patterns):
    """The exact clutch of clutch-only control: with the clutch the only commanded input (its
    moves are all of z's moves), a clutch pattern fixes every move, and each slack's optimum is
    the least its pressure rows need (the slack cost is increasing and separable;
    :func:`mpc.qp.minimal_slack`). Returns the z of the cheapest pattern by
    J(z) = 1/2 z'Pz + q'z + constant (the first of equals) and its cost; the cost is NaN (the
    caller's failed solve) if P, q, the constant or the pressure rows' coefficients are not
    finite, a pressure bound is NaN, or no pattern has a finite cost.

    ``patterns`` (n_patterns, n_moves): the clutch level of each move; ``clutch_level`` the
    applied level before the first; ``pressure_rows`` (checks, 2) and ``slacks`` (2, 2: low,
    high) per pressure (condenser, evaporator)."""
    nz = q.shape[0]
    n_moves = clutch_moves.shape[0]
    best = np.zeros(nz)
    z = np.empty(nz)
    best_cost = np.inf
    # Data the enumeration reads must be numbers: a NaN would be skipped by max() or by a zero
    # move, and some pattern would look finite.
    if not math.isfinite(constant):
        return best, np.nan
    for i in range(nz):
        if not math.isfinite(q[i]):
            return best, np.nan
        for j in range(nz):
            if not math.isfinite(p[i, j]):
                return best, np.nan
    for c in range(pressure_rows.shape[0]):
        for which in range(2):
            r = pressure_rows[c, which]
            if math.isnan(lower[r]) or math.isnan(upper[r + 1]):
                return best, np.nan
            for j in range(n_moves):
                if not math.isfinite(a[r, clutch_moves[j]]):
                    return best, np.nan
    for k in range(patterns.shape[0]):
        z[:] = 0.0
        level = clutch_level
        for j in range(n_moves):
            z[clutch_moves[j]] = patterns[k, j] - level
            level = patterns[k, j]
        for which in range(2):   # p + s- >= l (row r), p - s+ <= u (row r + 1)
            least_low, least_high = 0.0, 0.0
            for c in range(pressure_rows.shape[0]):
                r = pressure_rows[c, which]
                pressure = 0.0
                for j in range(n_moves):
                    pressure += a[r, clutch_moves[j]] * z[clutch_moves[j]]
                least_low = max(least_low, lower[r] - pressure)
                least_high = max(least_high, pressure - upper[r + 1])
            z[slacks[which, 0]] = least_low
            z[slacks[which, 1]] = least_high
        cost = constant
        for i in range(nz):
            if z[i] == 0.0:
                continue
            row = 0.0
            for j in range(nz):
                row += p[i, j] * z[j]
            cost += z[i] * (0.5 * row + q[i])
        if cost < best_cost:
            best_cost = cost
            copy_into(best, z)
    if not math.isfinite(best_cost):
        return best, np.nan
    return best, best_cost


@njit(cache=True, error_model="numpy")
def place_clutch_effect(x_out, y_out, state_effect, output_effect, columns, times):
    """Each clutch move's columns of a prediction X (n_p, n_kept, n_z + 1) and Y (n_p, 2, n_z + 1)
    from the effect per unit move of switching the clutch at step 0, ``state_effect`` (n_p, >=
    n_kept) and ``output_effect`` (n_p, 2), shifted to the move's step: the move in column
    ``columns[j]`` at step ``times[j]`` acts on row i as the effect's row i - times[j], nothing
    before (``horizon.clutch_response = "rollout"``)."""
    n_p, n_kept = x_out.shape[0], x_out.shape[1]
    for j in range(columns.shape[0]):
        col, t = columns[j], times[j]
        for i in range(n_p):
            for r in range(n_kept):
                x_out[i, r, col] = 0.0 if i < t else state_effect[i - t, r]
            for r in range(2):
                y_out[i, r, col] = 0.0 if i < t else output_effect[i - t, r]
