"""Nonlinear rollouts of a prediction model: the model's own multi-step prediction.

A rollout starts from what a controller knows at step k (the measured pressures, the estimated
coil wall and displacement integrator of the structured model), holds theta (eq. 8) at its
measured value as the MPC does, and integrates the model's nonlinear dynamics under a given
command sequence with forward-Euler sub-steps. ``acstudy identify`` scores and fits models by
it (simulation error), and the MPC can take its free response from it
(``horizon.free_response = "nonlinear"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numba import njit

from mpc import kernels
from mpc.layout import CLUTCH
from mpc.linearization import Linearization
from mpc.model import M_AIR_OUT, M_PE, M_POWER, M_THETA, PredictionModel
from mpc.qp_records import step_record
from mpc.fits import FIT_ISENTROPIC_RISE, isentropic_rise_fit
from mpc.sensitivity import place_move_effect, sensitivity_outputs, sensitivity_substep, sensitivity_work
from mpc.structured import (INTEGRATOR, PC, PE, TS, engaged_flow, held_terms, measured_state, state_terms,
                            total_power_w)
from mpc.structured import evaluate as structured_evaluate
from mpc.structured_model import StructuredModel

#: Euler sub-step of a rollout [s]. The structured model's refrigerant-side pressure responds
#: in well under a second; a 0.2-s step stays within 0.1 K of outlet air and 100 W of power of a
#: 0.02-s step over 30 s of UDDS excitation (tests/test_identify.py), and moves the held-out
#: 10- and 30-step RMS errors by under 0.05 K against a 0.05-s step.
ROLLOUT_SUBSTEP_S = 0.2


@dataclass
class RolloutStart:
    """The model's state at step k and how to evaluate it there; ``compiled`` (the structured
    model's parameters, fit table, theta, mu and measured p_e) lets :func:`rollout` integrate in
    one compiled call (:func:`compiled_rollout`), the same arithmetic as the Python loop."""
    x0: np.ndarray
    evaluate: Callable[[np.ndarray, np.ndarray], Linearization]
    output_bias: np.ndarray    # measured minus modelled y at k (zero without bias correction)
    compiled: tuple | None = None
    #: A speed preview (structured model only): step i's vehicle speed [m/s] and factor on the
    #: flow per unit stroke, each (n,) for rollouts of up to n steps; empty: theta and mu held.
    speeds: np.ndarray = field(default_factory=lambda: np.zeros(0))
    flow_scales: np.ndarray = field(default_factory=lambda: np.zeros(0))


#: A rollout whose states or outputs stop being finite is taken again with this many times the
#: sub-steps, at most ``REFINEMENTS`` times. Explicit Euler at 0.2 s is stable at the states the
#: study meets but one: engaging into a warm coil (mechanical preset, p_c 1349 kPa, p_e 348 kPa,
#: wall 21 degC; a full-setpoint sample at K_Tair 1.4) left the model's physics within the first
#: step (the one failed QP of the 536,000 in that study); the same rollout at 0.05 s stays finite.
REFINE_FACTOR = 4
REFINEMENTS = 3
#: theta's vehicle speed entry (eq. 8's v), which a speed preview sets step by step.
SPEED = 5
#: No move's sensitivity: a plain rollout.
_NO_MOVES = np.zeros(0, dtype=np.int64)


@njit(cache=True, error_model="numpy")
def compiled_rollout(p, fits, theta, mu, p_meas, x0, commands, bias, sample_time_s, substeps, speeds, flow_scales,
                     move_inputs, move_times):
    """:func:`rollout` of the structured model (:func:`mpc.structured.evaluate`) in one call:
    at ``substeps`` Euler sub-steps a step, refined (:data:`REFINE_FACTOR`) where it diverges.
    ``speeds`` and ``flow_scales`` (n,), where not empty: step i's vehicle speed [m/s] (theta's)
    and the factor on the flow per unit stroke mu (a speed preview); empty: theta and mu held.
    ``move_inputs`` and ``move_times`` (moves,): continuous inputs raised from those steps on,
    whose effect per unit move along the rollout is taken beside it (:mod:`mpc.sensitivity`,
    ``horizon.move_response = "rollout"``); empty: none. Returns the states (n, 5), the outputs
    (n, 2) and the moves' effects on the pressures and on the outputs (n, 2, moves) each."""
    out = _euler_rollout(p, fits, theta, mu, p_meas, x0, commands, bias, sample_time_s, substeps, speeds,
                         flow_scales, move_inputs, move_times)
    for _ in range(REFINEMENTS):
        if np.isfinite(out[0]).all() and np.isfinite(out[1]).all():
            break
        substeps *= REFINE_FACTOR
        out = _euler_rollout(p, fits, theta, mu, p_meas, x0, commands, bias, sample_time_s, substeps, speeds,
                             flow_scales, move_inputs, move_times)
    return out


@njit(cache=True, error_model="numpy")
def _euler_rollout(p, fits, theta, mu, p_meas, x0, commands, bias, sample_time_s, substeps, speeds, flow_scales,
                   move_inputs, move_times):
    """The arithmetic of :func:`mpc.structured.evaluate`'s f and g, with what depends on the
    inputs and theta alone (:func:`mpc.structured.held_terms`) taken once per command (and per
    previewed speed) and no array built per sub-step; and each move's sensitivity beside it
    (:func:`mpc.sensitivity.sensitivity_substep`, :func:`mpc.sensitivity.sensitivity_outputs`)."""
    n, moves = commands.shape[0], move_inputs.shape[0]
    h = sample_time_s / substeps
    x = x0.copy()
    states = np.empty((n, x.shape[0]))
    outputs = np.empty((n, 2))
    d_states = np.zeros((n, 2, moves))
    d_outputs = np.zeros((n, 2, moves))
    if n == 0:   # no command to hold (and no first row to read)
        return states, outputs, d_states, d_outputs
    sens, lu, pivots, a, b, c, d = sensitivity_work(moves)
    u = np.zeros(4)
    kernels.copy_into(u, commands[0])
    previewed = speeds.shape[0] > 0
    theta_i, mu_i = theta.copy(), mu
    if previewed:
        theta_i[SPEED], mu_i = speeds[0], mu * flow_scales[0]
    held = held_terms(p, fits, u, theta_i, mu_i, p_meas)
    for i in range(n):
        changed = False
        for j in range(commands.shape[1] if i > 0 else 0):   # step 0's are taken above
            changed |= commands[i, j] != commands[i - 1, j]
        if previewed and i > 0 and (speeds[i] != speeds[i - 1] or flow_scales[i] != flow_scales[i - 1]):
            theta_i[SPEED], mu_i = speeds[i], mu * flow_scales[i]
            changed = True
        if changed:
            kernels.copy_into(u, commands[i])
            held = held_terms(p, fits, u, theta_i, mu_i, p_meas)
        for _ in range(substeps):   # x + h f, in place
            rates, terms = state_terms(p, fits, x, u, theta_i, mu_i, held)
            if moves > 0:
                sensitivity_substep(p, x, u, theta_i, held, terms, rates[INTEGRATOR] != 0.0, h, i, move_inputs,
                                    move_times, sens, lu, pivots, a, b)
            f0, f1, f2, f3, f4 = rates
            x[0] += h * f0
            x[1] += h * f1
            x[2] += h * f2
            x[3] += h * f3
            x[4] += h * f4
        kernels.copy_into(states[i], x)
        m_e = engaged_flow(p, fits, x, mu_i, held, math.log(x[PE]))[5]
        outputs[i, 0] = x[TS] + bias[0]
        isentropic = isentropic_rise_fit(fits[FIT_ISENTROPIC_RISE], x[PC], x[PE])
        outputs[i, 1] = total_power_w(p, u[0], m_e, isentropic[0], held) + bias[1]
        if moves > 0:   # the effects at the step's end, g(x_{i+1}, u_i)
            sensitivity_outputs(p, fits, x, u, theta_i, mu_i, held, isentropic, i, move_inputs, move_times, sens, a,
                                b, c, d, d_states, d_outputs)
    return states, outputs, d_states, d_outputs


def rollout_start(model: PredictionModel | StructuredModel, m, integrator: float | None,
                  u_previous, bias_correction: bool) -> RolloutStart:
    """Start from measurement ``m``: ``integrator`` is the displacement-integrator estimate
    (structured model only) and ``u_previous`` the command applied during the last step (for
    the output bias)."""
    theta, p_meas = m.theta, m.evaporator_pressure_kpa
    if isinstance(model, StructuredModel):
        setpoint = float(u_previous[3]) if len(u_previous) > 3 else 0.0
        x0, mu = model.estimate(m, integrator, setpoint)

        def evaluate(x, u):
            return model.evaluate(x, u, theta, mu, p_meas)
        compiled = (model.parameters, model.fit_table, np.asarray(theta, dtype=float), float(mu), float(p_meas))
    else:
        compiled = None
        x0 = np.array([m.condenser_pressure_kpa, m.evaporator_pressure_kpa])

        def evaluate(x, u):
            return model.evaluate(x, u, theta, p_meas)
    bias = np.zeros(2)
    if bias_correction:
        g = evaluate(x0, np.asarray(u_previous, dtype=float)).g
        bias = np.array([m.evaporator_air_out_k - g[0], m.total_power_w - g[1]])
    return RolloutStart(x0, evaluate, bias, compiled)


def _previewed(start: RolloutStart, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The start's previewed speeds and flow scales for a rollout of n steps (empty: none)."""
    if len(start.speeds) == 0:
        return start.speeds, start.flow_scales
    if len(start.speeds) < n:
        raise ValueError(f"a previewed rollout of {n} steps needs {n} speeds, not {len(start.speeds)}")
    return (np.ascontiguousarray(start.speeds[:n], dtype=float),
            np.ascontiguousarray(start.flow_scales[:n], dtype=float))


def rollout_substeps(sample_time_s: float, substep_s: float = ROLLOUT_SUBSTEP_S) -> int:
    """Euler sub-steps of a rollout per sample of ``sample_time_s``, each about ``substep_s``."""
    return max(1, int(round(sample_time_s / substep_s)))


def rollout(start: RolloutStart, commands: np.ndarray, sample_time_s: float,
            substep_s: float = ROLLOUT_SUBSTEP_S) -> tuple[np.ndarray, np.ndarray]:
    """States x_{k+1..k+n} and outputs y_{k+1..k+n} under ``commands`` (n, 3 or 4), u_{k+i} held over
    step i. The output at k+i+1 is g(x_{k+i+1}, u_{k+i}) + bias: what the sensors report at the
    end of the step the command was applied in. A rollout that goes non-finite is taken again at
    :data:`REFINE_FACTOR` times the sub-steps, up to :data:`REFINEMENTS` times."""
    n = len(commands)
    substeps = rollout_substeps(sample_time_s, substep_s)
    if start.compiled is not None:
        return compiled_rollout(*start.compiled, np.asarray(start.x0, dtype=float),
                                np.ascontiguousarray(commands, dtype=float),
                                np.asarray(start.output_bias, dtype=float), float(sample_time_s), substeps,
                                *_previewed(start, n), _NO_MOVES, _NO_MOVES)[:2]
    if len(start.speeds) > 0:
        raise ValueError("a speed-previewed rollout needs the structured model (model.structure = 'plant')")
    for _ in range(REFINEMENTS + 1):
        h = sample_time_s / substeps
        x = np.array(start.x0, dtype=float)
        states = np.empty((n, len(x)))
        outputs = np.empty((n, 2))
        with np.errstate(all="ignore"):   # a diverging rollout is refined, not reported
            for i in range(n):
                u = commands[i]
                for _ in range(substeps):
                    x = x + h * start.evaluate(x, u).f
                states[i] = x
                outputs[i] = start.evaluate(x, u).g + start.output_bias
        if np.isfinite(states).all() and np.isfinite(outputs).all():
            break
        substeps *= REFINE_FACTOR
    return states, outputs


def clutch_switch_effect(start: RolloutStart, held: np.ndarray, free: tuple[np.ndarray, np.ndarray],
                         sample_time_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The effect per unit clutch move of switching the clutch at the first step and holding it:
    a rollout under ``held`` (n, 3 or 4) with the clutch switched, less the free response
    ``free`` (the rollout under ``held``), over the switch's size (+1 engaging, -1 releasing).
    Returns (states, outputs), the shapes of a rollout's (``horizon.clutch_response = "rollout"``)."""
    switched, size = clutch_switched(np.ascontiguousarray(held, dtype=float))
    states, outputs = rollout(start, switched, sample_time_s)
    return (states - free[0]) / size, (outputs - free[1]) / size


@njit(cache=True, error_model="numpy")
def clutch_switched(held):
    """``held`` (n, 3 or 4) with the clutch switched over all n steps, and the switch's size
    (+1 engaging, -1 releasing)."""
    switched = held.copy()
    size = 1.0 - 2.0 * np.round(held[0, CLUTCH])
    for i in range(switched.shape[0]):
        switched[i, CLUTCH] += size
    return switched, size


def move_effects(start: RolloutStart, held: np.ndarray, sample_time_s: float, inputs: np.ndarray,
                 times: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each continuous input's move's effect per unit move along the rollout under ``held``
    (``horizon.move_response = "rollout"``): move j raises input ``inputs[j]`` from step ``times[j]``
    on, and its effect on the pressures (n, 2) and outputs (n, 2) is the model's sensitivity along
    the rollout (:func:`compiled_rollout`; structured model only). Rows before the move are 0."""
    if start.compiled is None:
        raise ValueError("horizon.move_response = 'rollout' needs the structured model (model.structure = 'plant')")
    _, _, d_states, d_outputs = compiled_rollout(
        *start.compiled, np.asarray(start.x0, dtype=float), np.ascontiguousarray(held, dtype=float),
        np.asarray(start.output_bias, dtype=float), float(sample_time_s), rollout_substeps(sample_time_s),
        *_previewed(start, len(held)), np.asarray(inputs, dtype=np.int64), np.asarray(times, dtype=np.int64))
    return [(d_states[:, :, j], d_outputs[:, :, j]) for j in range(len(inputs))]


@njit(cache=True, error_model="numpy")
def rollout_qp_step(p, fits, measured, integrator, u_op, bias_correction, clutch_columns, clutch_times,
                    substeps, move_columns, move_inputs, move_times, speeds, flow_scales, *step):
    """A controller step's QP with the structured model's nonlinear free response in one call
    (``horizon.free_response = "nonlinear"``; ``speeds`` and ``flow_scales`` a speed preview of
    the rollouts, as :func:`compiled_rollout`'s, or empty): the state estimate, the model and its
    Jacobians at (x, u_op), the output bias, the rollout with u_op held, the moves' linear effect
    with the rollout as the constant column, and - where ``clutch_columns`` (the clutch moves'
    columns of z, at move steps ``clutch_times``) is not empty - each clutch move's columns from a
    rollout with the clutch switched (``horizon.clutch_response = "rollout"``), and each column in
    ``move_columns`` (continuous input ``move_inputs``' move at step ``move_times``) from its
    sensitivity along the free rollout (``horizon.move_response = "rollout"``, :func:`move_effects`);
    then the assembly.
    The arithmetic of :func:`rollout_start`, :func:`rollout`, :func:`clutch_switch_effect` and
    :meth:`mpc.qp.QPBuilder.build` one by one, in the same order. ``step`` is a spread
    :class:`mpc.qp_records.QPStep`. Returns the state x_op and the cost constant."""
    x, mu = measured_state(p, fits, measured, integrator, u_op[3])
    theta = measured[M_THETA:M_THETA + 7].copy()
    p_meas = measured[M_PE]
    f, g, a, b, c, d, _e, _f = structured_evaluate(p, fits, x, u_op, theta, mu, p_meas)
    record = step_record(step)
    pred = record.prediction
    bias = np.zeros(2)
    if bias_correction:
        bias[0], bias[1] = measured[M_AIR_OUT] - g[0], measured[M_POWER] - g[1]
    x_buf, y_buf = pred.x_buf, pred.y_buf
    n_p, nz = x_buf.shape[0], x_buf.shape[2] - 1
    held = np.empty((n_p, u_op.shape[0]))
    for i in range(n_p):
        kernels.copy_into(held[i], u_op)
    free_x, free_y, d_states, d_outputs = compiled_rollout(p, fits, theta, mu, p_meas, x, held, bias,
                                                           pred.sample_time_s, substeps, speeds, flow_scales,
                                                           move_inputs, move_times)
    a_d, b_d, _drift = kernels.discretize(a, b, f, pred.sample_time_s, pred.exact)
    kernels.predict(a_d, b_d, np.zeros(f.shape[0]), c, d, g, pred.inputs, pred.response_index, pred.moves,
                    x_buf, y_buf)
    for i in range(n_p):   # the rollout replaces the drift's and g's share of the constant column
        for r in range(2):
            x_buf[i, r, nz] = free_x[i, r] - x[r]
            y_buf[i, r, nz] += free_y[i, r] - g[r]
    if clutch_columns.shape[0] > 0:   # the arithmetic of clutch_switch_effect, then its placing
        switched, size = clutch_switched(held)
        switched_x, switched_y = compiled_rollout(p, fits, theta, mu, p_meas, x, switched, bias,
                                                  pred.sample_time_s, substeps, speeds, flow_scales,
                                                  move_inputs[:0], move_times[:0])[:2]
        kernels.place_clutch_effect(x_buf, y_buf, (switched_x - free_x) / size, (switched_y - free_y) / size,
                                    clutch_columns, clutch_times)
    for j in range(move_columns.shape[0]):   # each move's effect along the rollout (move_effects), placed
        place_move_effect(x_buf, y_buf, d_states[:, :, j], d_outputs[:, :, j], move_columns[j])
    return x, kernels.assemble(x_buf, y_buf, x[:2].copy(), u_op, record.reference_k, record.assembly, record.out)
