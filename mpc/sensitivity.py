"""Each move's effect along a rollout of the structured model (``horizon.move_response =
"rollout"``): the sensitivity of the rollout's states and outputs to each continuous input's
move, integrated beside the rollout's own Euler sub-steps (:func:`mpc.rollout.compiled_rollout`
calls it), and where it enters the QP's prediction.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mpc.structured import INTEGRATOR, N_STATES, output_jacobians_into, state_jacobians_into, state_terms


@njit(cache=True, error_model="numpy")
def lu_factor(m, pivots):
    """In-place LU factorization with partial pivoting of a small square ``m`` (rows swapped as
    ``pivots`` records), the 5 x 5 of each sub-step, in the compiled loop rather than a library call."""
    n = m.shape[0]
    for c in range(n):
        best = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[best, c]):
                best = r
        pivots[c] = best
        if best != c:
            for q in range(n):
                m[c, q], m[best, q] = m[best, q], m[c, q]
        for r in range(c + 1, n):
            m[r, c] /= m[c, c]
            for q in range(c + 1, n):
                m[r, q] -= m[r, c] * m[c, q]


@njit(cache=True, error_model="numpy")
def lu_solve(m, pivots, rhs):
    """Solve in place, every column of ``rhs`` (n, columns) at once, with :func:`lu_factor`'s factors."""
    n, columns = m.shape[0], rhs.shape[1]
    for c in range(n):
        if pivots[c] != c:
            for j in range(columns):
                rhs[c, j], rhs[pivots[c], j] = rhs[pivots[c], j], rhs[c, j]
    for r in range(n):
        for q in range(r):
            factor = m[r, q]
            for j in range(columns):
                rhs[r, j] -= factor * rhs[q, j]
    for r in range(n - 1, -1, -1):
        for q in range(r + 1, n):
            factor = m[r, q]
            for j in range(columns):
                rhs[r, j] -= factor * rhs[q, j]
        inverse = 1.0 / m[r, r]
        for j in range(columns):
            rhs[r, j] *= inverse


@njit(cache=True, error_model="numpy")
def sensitivity_work(moves):
    """The scratch of a rollout's sensitivities to ``moves`` moves, (S (5, moves), I - h A's LU,
    its pivots, A, B, C, D); all empty without moves, so a plain rollout builds nothing of size."""
    size = N_STATES if moves > 0 else 0
    inputs, outputs = (4, 2) if moves > 0 else (0, 0)
    return (np.zeros((N_STATES, moves)), np.empty((size, size)), np.empty(size, dtype=np.int64),
            np.zeros((size, size)), np.zeros((size, inputs)), np.zeros((outputs, size)), np.zeros((outputs, inputs)))


#: Inlined into the rollout's sub-step loop: as calls, the two took about 20 % longer (measured).
@njit(cache=True, error_model="numpy", inline="always")
def sensitivity_substep(p, x, u, theta, held, terms, integrating, h, i, move_inputs, move_times, sens, lu, pivots,
                        a, b):
    """One backward-Euler sub-step of each move's sensitivity at the rollout's state x, before x
    takes its own step: for move j (input ``move_inputs[j]`` raised from step ``move_times[j]``
    on), dS_j/dt = A S_j + B e_k with A, B the model's Jacobians there
    (:func:`mpc.structured.state_jacobians_into`), (I - h A) S_j' = S_j + h B e_k. Backward, not
    forward: the suction-pressure law's loop is stiff enough that forward steps of the sensitivity
    grow without bound where the explicit rollout chatters between the stroke's clamps
    (docs/controllers.md 'Move response')."""
    a[:], b[:] = 0.0, 0.0
    state_jacobians_into(p, x, u, theta, held, terms, integrating, a, b)
    for r in range(N_STATES):   # I - h A, factorized once for every move's column
        for q in range(N_STATES):
            lu[r, q] = (1.0 if r == q else 0.0) - h * a[r, q]
    lu_factor(lu, pivots)
    for j in range(move_inputs.shape[0]):   # (I - h A) S' = S + h B e_k, from the move's step on
        if i >= move_times[j]:
            for r in range(N_STATES):
                sens[r, j] += h * b[r, move_inputs[j]]
    lu_solve(lu, pivots, sens)


@njit(cache=True, error_model="numpy", inline="always")
def sensitivity_outputs(p, fits, x, u, theta, mu, held, isentropic, i, move_inputs, move_times, sens, a, b, c, d,
                        d_states, d_outputs):
    """Step i's end: each move's effect on the pressures, S_j's, and on the outputs g(x_{i+1},
    u_i), C S_j + D e_k, into row i of ``d_states`` and ``d_outputs`` (n, 2, moves)."""
    rates, terms = state_terms(p, fits, x, u, theta, mu, held)
    a[:], b[:], c[:], d[:] = 0.0, 0.0, 0.0, 0.0
    dm_e = state_jacobians_into(p, x, u, theta, held, terms, rates[INTEGRATOR] != 0.0, a, b)
    output_jacobians_into(p, u, theta, held, terms, dm_e, isentropic, c, d)
    for j in range(move_inputs.shape[0]):
        k, active = move_inputs[j], i >= move_times[j]
        for r in range(2):
            d_states[i, r, j] = sens[r, j]
            acc = d[r, k] if active else 0.0
            for q in range(N_STATES):
                acc += c[r, q] * sens[q, j]
            d_outputs[i, r, j] = acc


@njit(cache=True, error_model="numpy")
def place_move_effect(x_out, y_out, state_effect, output_effect, column):
    """One move's column of a prediction X (n_p, n_kept, n_z + 1) and Y (n_p, 2, n_z + 1): its
    effect per unit move ``state_effect`` (n_p, >= n_kept), ``output_effect`` (n_p, 2)."""
    for i in range(x_out.shape[0]):
        for r in range(x_out.shape[1]):
            x_out[i, r, column] = state_effect[i, r]
        for r in range(2):
            y_out[i, r, column] = output_effect[i, r]
