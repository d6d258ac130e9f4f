"""The contract between a prediction model and the QP: a model's evaluation at one operating
point (eq. 10), which both models (:mod:`mpc.model`, :mod:`mpc.structured_model`) return and the QP
(:mod:`mpc.qp`) and rollouts (:mod:`mpc.rollout`) consume."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Linearization:
    """f(x_op, u_op), g(x_op, u_op) and the Jacobians of eq. (10) at one operating point."""
    f: np.ndarray   # (n_x,) state rates; the first two are dp_c/dt, dp_e/dt [kPa/s]
    g: np.ndarray   # (2,) [K, W]
    A: np.ndarray   # (n_x, n_x) d f / d x
    B: np.ndarray   # (n_x, 4) d f / d u, u = [pi_c, N_hat, X, s] (s: set-point offset fraction)
    C: np.ndarray   # (2, n_x) d g / d x
    D: np.ndarray   # (2, 4) d g / d u
    E: np.ndarray | None = None   # (n_x,) d f / d v, for a speed preview
    F: np.ndarray | None = None   # (2,) d g / d v
