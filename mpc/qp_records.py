"""The named records the compiled QP step reads and fills (numba takes named tuples at no cost):
what :class:`mpc.qp.QPBuilder` lays out once per run, and the arrays one step fills."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class Assembly(NamedTuple):
    """What :func:`mpc.kernels.assemble` reads besides the prediction, the same every step."""
    temperature_scale_k: float
    power_scale_w: float
    pressure_scale_kpa: float
    rows: np.ndarray             # residual rows (n_rows, n_z + 1), refilled each step
    magnitude_start: np.ndarray  # first row of each input-magnitude block
    magnitude_input: np.ndarray  # its input
    weighted: np.ndarray         # the rows with a non-zero weight
    weights: np.ndarray          # per residual row
    linear_slack: np.ndarray     # linear cost on the slack columns
    linear_energy_weight: float  # K_W of the economic energy term (0: quadratic)
    a_const: np.ndarray          # constraint matrix, pressure rows refilled each step
    input_rows: np.ndarray       # rows of the input bounds (30)
    input_index: np.ndarray      # their input
    checks: np.ndarray           # prediction steps whose pressures are bounded (31)
    pressure_rows: np.ndarray    # (checks, 2) lower-bound rows of p_c and p_e; the upper follows each
    p_min_kpa: np.ndarray
    p_max_kpa: np.ndarray
    n_moves: int


class Prediction(NamedTuple):
    """What :func:`mpc.kernels.build_qp` reads to discretize and predict, and the buffers it
    predicts into."""
    sample_time_s: float
    exact: bool                  # exact ZOH (else Euler)
    inputs: np.ndarray           # commanded inputs
    response_index: np.ndarray
    moves: np.ndarray            # cumulative move maps (n_p, n_u, n_z)
    x_buf: np.ndarray            # (n_p, 2, n_z + 1) predicted pressures
    y_buf: np.ndarray            # (n_p, 2, n_z + 1) predicted outputs


class QPArrays(NamedTuple):
    """The step's dense QP, filled by :func:`mpc.kernels.assemble`."""
    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    l: np.ndarray
    u: np.ndarray


class QPStep(NamedTuple):
    """Everything of one controller step's QP beyond the model: what a model's ``qp_step``
    passes on to :func:`mpc.kernels.measured_qp`."""
    prediction: Prediction
    reference_k: float
    assembly: Assembly
    out: QPArrays


# Python hands a record to compiled code spread: numba unboxes a named tuple of arrays at
# ~0.13 us a field, a positional argument at ~0.06 us (acstudy bench: +5 us a step for the 31
# fields of QPStep passed whole). So :meth:`mpc.qp.QPBuilder.build_measured` passes the QPStep's
# fields in order, the nested records spread, and the compiled step rebuilds the record at once
# (:func:`step_record`).
# numba slices a tuple of mixed types only by literal bounds: these are Prediction's 7 fields,
# reference_k, Assembly's 18 and QPArrays' 5 (checked at import).
assert (len(Prediction._fields), len(Assembly._fields), len(QPArrays._fields)) == (7, 18, 5)


@njit(cache=True, error_model="numpy")
def step_record(fields):
    """The :class:`QPStep` of its fields spread into ``fields`` (prediction, reference_k,
    assembly, out), inside compiled code (no cost there)."""
    return QPStep(Prediction(*fields[0:7]), fields[7], Assembly(*fields[8:26]), QPArrays(*fields[26:31]))
