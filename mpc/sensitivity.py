"""Each move's effect along a rollout of the structured model (``horizon.move_response =
"rollout"``): the sensitivity of the rollout's states and outputs to each continuous input's
move, integrated beside the rollout's own Euler sub-steps, and where it enters the QP's
prediction. :func:`mpc.rollout.move_effects` and :func:`mpc.rollout.rollout_qp_step` call it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mpc import kernels
from mpc.fits import FIT_ISENTROPIC_RISE, isentropic_rise_fit
from mpc.structured import (INTEGRATOR, N_STATES, PE, PC, TS, engaged_flow, held_terms, output_jacobians_into,
                            state_jacobians_into, state_terms, total_power_w)

#: theta's vehicle speed entry (eq. 8's v), which a speed preview sets step by step.
SPEED = 5


@njit(cache=True, error_model="numpy")
def first_step(p, fits, commands, theta, mu, p_meas, speeds, flow_scales):
    """A rollout's first step: its inputs u, theta and the flow per unit stroke mu (with a
    preview, the first previewed speed and flow scale) and what they fix (:func:`held_terms`)."""
    u = np.zeros(4)
    kernels.copy_into(u, commands[0])
    theta_i, mu_i = theta.copy(), mu
    if speeds.shape[0] > 0:
        theta_i[SPEED], mu_i = speeds[0], mu * flow_scales[0]
    return u, theta_i, mu_i, held_terms(p, fits, u, theta_i, mu_i, p_meas)


@njit(cache=True, error_model="numpy")
def next_step(p, fits, commands, i, u, theta_i, mu, mu_i, p_meas, speeds, flow_scales, held):
    """Step i > 0 of a rollout: ``u`` and ``theta_i`` set in place to its command and previewed
    speed, and its mu and held terms, taken again only where the command or the speed changed."""
    changed = False
    for j in range(commands.shape[1]):
        changed |= commands[i, j] != commands[i - 1, j]
    if speeds.shape[0] > 0 and (speeds[i] != speeds[i - 1] or flow_scales[i] != flow_scales[i - 1]):
        theta_i[SPEED], mu_i = speeds[i], mu * flow_scales[i]
        changed = True
    if changed:
        kernels.copy_into(u, commands[i])
        held = held_terms(p, fits, u, theta_i, mu_i, p_meas)
    return mu_i, held


@njit(cache=True, error_model="numpy")
def advance(x, h, rates):
    """One Euler sub-step in place: x + h f."""
    f0, f1, f2, f3, f4 = rates
    x[0] += h * f0
    x[1] += h * f1
    x[2] += h * f2
    x[3] += h * f3
    x[4] += h * f4


@njit(cache=True, error_model="numpy")
def record_step(p, fits, x, u, mu_i, held, bias, state_row, output_row):
    """A rollout step's end: the state, and the outputs g(x, u) + bias the sensors would report
    then. Returns the isentropic rise and its partials there (:func:`mpc.fits.isentropic_rise_fit`)."""
    kernels.copy_into(state_row, x)
    m_e = engaged_flow(p, fits, x, mu_i, held, math.log(x[PE]))[5]
    output_row[0] = x[TS] + bias[0]
    isentropic = isentropic_rise_fit(fits[FIT_ISENTROPIC_RISE], x[PC], x[PE])
    output_row[1] = total_power_w(p, u[0], m_e, isentropic[0], held) + bias[1]
    return isentropic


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
def tangent_rollout(p, fits, theta, mu, p_meas, x0, commands, bias, sample_time_s, substeps, speeds, flow_scales,
                     move_inputs, move_times):
    """:func:`mpc.rollout._euler_rollout` and, along it, each move's sensitivity: for move j (input
    ``move_inputs[j]`` raised from step ``move_times[j]`` on) dS_j/dt = A S_j + B e_k with A, B the
    model's Jacobians at each sub-step's state (:func:`mpc.structured.state_jacobians_into`),
    taken by backward-Euler sub-steps, (I - h A) S_j' = S_j + h B e_k, and the output's C S_j + D e_k
    at each step's end. Backward, not forward: the suction-pressure law's loop is stiff enough that
    forward steps of the sensitivity grow without bound where the explicit rollout chatters
    between the stroke's clamps (docs/controllers.md 'Move response'). Returns the states,
    outputs, the pressures' effects (n, 2, moves) and the outputs' (n, 2, moves)."""
    n, moves = commands.shape[0], move_inputs.shape[0]
    h = sample_time_s / substeps
    x = x0.copy()
    states = np.empty((n, x.shape[0]))
    outputs = np.empty((n, 2))
    d_states = np.zeros((n, 2, moves))
    d_outputs = np.zeros((n, 2, moves))
    if n == 0:
        return states, outputs, d_states, d_outputs
    sens = np.zeros((N_STATES, moves))
    lu, pivots = np.empty((N_STATES, N_STATES)), np.empty(N_STATES, dtype=np.int64)
    a, b = np.zeros((N_STATES, N_STATES)), np.zeros((N_STATES, 4))
    c, d = np.zeros((2, N_STATES)), np.zeros((2, 4))
    u, theta_i, mu_i, held = first_step(p, fits, commands, theta, mu, p_meas, speeds, flow_scales)
    for i in range(n):
        if i > 0:
            mu_i, held = next_step(p, fits, commands, i, u, theta_i, mu, mu_i, p_meas, speeds, flow_scales, held)
        for _ in range(substeps):
            rates, terms = state_terms(p, fits, x, u, theta_i, mu_i, held)
            a[:], b[:] = 0.0, 0.0
            state_jacobians_into(p, x, u, theta_i, held, terms, rates[INTEGRATOR] != 0.0, a, b)
            for r in range(N_STATES):   # I - h A, factorized once for every move's column
                for q in range(N_STATES):
                    lu[r, q] = (1.0 if r == q else 0.0) - h * a[r, q]
            lu_factor(lu, pivots)
            for j in range(moves):   # (I - h A) S' = S + h B e_k, from the move's step on
                if i >= move_times[j]:
                    for r in range(N_STATES):
                        sens[r, j] += h * b[r, move_inputs[j]]
            lu_solve(lu, pivots, sens)
            advance(x, h, rates)   # as _euler_rollout
        isentropic = record_step(p, fits, x, u, mu_i, held, bias, states[i], outputs[i])
        if moves > 0:   # the outputs' tangent at the step's end, g(x_{i+1}, u_i)
            rates, terms = state_terms(p, fits, x, u, theta_i, mu_i, held)
            a[:], b[:], c[:], d[:] = 0.0, 0.0, 0.0, 0.0
            dm_e = state_jacobians_into(p, x, u, theta_i, held, terms, rates[INTEGRATOR] != 0.0, a, b)
            output_jacobians_into(p, u, theta_i, held, terms, dm_e, isentropic, c, d)
            for j in range(moves):
                k, active = move_inputs[j], i >= move_times[j]
                for r in range(2):
                    d_states[i, r, j] = sens[r, j]
                    acc = d[r, k] if active else 0.0
                    for q in range(N_STATES):
                        acc += c[r, q] * sens[q, j]
                    d_outputs[i, r, j] = acc
    return states, outputs, d_states, d_outputs


@njit(cache=True, error_model="numpy")
def place_move_effect(x_out, y_out, state_effect, output_effect, column):
    """One move's column of a prediction X (n_p, n_kept, n_z + 1) and Y (n_p, 2, n_z + 1): its
    effect per unit move ``state_effect`` (n_p, >= n_kept), ``output_effect`` (n_p, 2)."""
    for i in range(x_out.shape[0]):
        for r in range(x_out.shape[1]):
            x_out[i, r, column] = state_effect[i, r]
        for r in range(2):
            y_out[i, r, column] = output_effect[i, r]
