"""The QP solvers behind one three-call adapter (load, solve, and a status read every step):
DAQP, the default (``[solver] backend = "daqp"``), and OSQP, the checked alternative.

OSQP is set up once on a structural pattern, updated in place and solved. The sparsity of P and A comes from :meth:`mpc.qp.Layout.structural_masks`, so a Jacobian entry
that happens to be zero never changes the pattern; every solve reads the status and never
raises (``raise_error=False``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp

from mpc.kernels import gather
from mpc.parameters import Solver
from mpc.layout import Layout
from mpc.qp import QPData

#: OSQP's status value for a solve that met the tolerances.
OSQP_SOLVED = 1


class Solution(NamedTuple):
    ok: bool
    status: str
    z: np.ndarray
    objective: float  # 1/2 z'Pz + q'z (without the cost constant)
    dual: np.ndarray | None = None  # OSQP's y: P z + q + A' y = 0, y > 0 on active upper bounds


def finite(z: np.ndarray) -> bool:
    """Whether every entry of a solution is finite: the dot product z'z is NaN or infinite if
    any entry is (or if one is beyond 1e154, which no move bounded to [-1, 1] and no pressure
    slack in MPa comes near), at a quarter of ``np.all(np.isfinite(z))``'s cost a step."""
    return math.isfinite(float(z.dot(z)))


def _pattern(mask: np.ndarray):
    """CSC row indices, column pointers and the column of each entry of a boolean mask."""
    m = sp.csc_matrix(mask.astype(float))
    m.sort_indices()
    cols = np.repeat(np.arange(m.shape[1]), np.diff(m.indptr))
    return m.indices.copy(), m.indptr.copy(), cols


class OSQPAdapter:
    """One OSQP workspace for one QP layout, reused every step of a run."""

    def __init__(self, layout: Layout, settings: Solver):
        self.layout = layout
        self.settings = settings
        p_mask, a_mask = layout.structural_masks()
        # CSC row indices double as the rows to gather from the dense matrices.
        self._p_rows, self._p_indptr, self._p_cols = _pattern(p_mask)
        self._a_rows, self._a_indptr, self._a_cols = _pattern(a_mask)
        self._p_shape, self._a_shape = p_mask.shape, a_mask.shape
        self._solver: osqp.OSQP | None = None

    def matrices(self, qp: QPData) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """P (upper triangle) and A of ``qp`` as CSC matrices on the structural pattern; their
        ``data`` is what an in-place update passes as Px and Ax."""
        p = sp.csc_matrix((qp.P[self._p_rows, self._p_cols], self._p_rows, self._p_indptr),
                          shape=self._p_shape)
        a = sp.csc_matrix((qp.A[self._a_rows, self._a_cols], self._a_rows, self._a_indptr),
                          shape=self._a_shape)
        return p, a

    def _setup(self, qp: QPData) -> None:
        s = self.settings
        p, a = self.matrices(qp)
        self._solver = osqp.OSQP()
        self._solver.setup(p, qp.q, a, qp.l, qp.u, verbose=False, warm_starting=True,
                           polishing=s.polishing, eps_abs=s.eps_abs, eps_rel=s.eps_rel,
                           max_iter=s.max_iter)

    def load(self, qp: QPData) -> None:
        """Put this step's QP into the workspace (set up on the first call, then in place)."""
        if self._solver is None:
            self._setup(qp)
            return
        self._solver.update(q=qp.q, l=qp.l, u=qp.u, Px=gather(qp.P, self._p_rows, self._p_cols),
                            Ax=gather(qp.A, self._a_rows, self._a_cols))

    def update_bounds(self, lower: np.ndarray, upper: np.ndarray) -> None:
        self._solver.update(l=lower, u=upper)

    def solve(self) -> Solution:
        res = self._solver.solve(raise_error=False)
        ok = res.info.status_val == OSQP_SOLVED and res.x is not None and finite(res.x)
        z = np.array(res.x) if res.x is not None else np.full(self.layout.n_z, np.nan)
        dual = np.array(res.y) if res.y is not None else None
        return Solution(bool(ok), str(res.info.status), z, float(res.info.obj_val), dual)


class DAQPAdapter:
    """The same three calls on DAQP, a dense dual active-set solver (the default backend).

    The QPs here are dense and small (tens of variables), which is DAQP's ground: on SC03's
    596 full-control QPs it updates and solves in ~0.034 ms a step against OSQP's ~0.33 ms, with
    the same solutions to 1e-14 (``acstudy bench``, tests/test_mpc_qp.py). One ``daqp.Model`` workspace per run:
    set up on the first QP, then updated in place, each solve starting from the last active set.
    Active-set solutions are exact, so ``eps_*``, ``max_iter`` and ``polishing`` (OSQP's) do not
    apply. Infinite bounds become +-1e30, DAQP's "no bound".

    DAQP does not copy the data: its workspace keeps the arrays last passed in (contiguous
    float64 ones as they are) and reads the bounds again at *every* update. The bounds live in
    two buffers of this adapter, so every setup and update here passes both, written just
    before; an update of H, f or A alone would read whatever bounds the buffers last held.
    Its solutions (x and the duals) are fresh copies (daqp 0.11's ``Model.solve``; tested).
    """

    #: DAQP's value for an absent bound.
    NO_BOUND = 1e30
    #: DAQP exit flags that mean an optimal solution (1: optimal, 2: soft-optimal).
    SOLVED = (1, 2)

    def __init__(self, layout: Layout, settings: Solver):
        import daqp  # an installed core dependency; imported here so OSQP-only use never loads it
        self.layout, self.settings = layout, settings
        self._model = daqp.Model()
        self._set_up = False
        # The bounds with +-inf as DAQP's +-NO_BOUND, written in place each step (DAQP reads them
        # at each update; one pair of buffers for the run).
        self._upper, self._lower = np.empty(layout.n_rows), np.empty(layout.n_rows)
        # Negative codes of data DAQP refused (0: none): of the QP :meth:`load` put in (every solve
        # of that QP fails, whatever bounds follow) and of the bounds set since.
        self._load_refused = self._bounds_refused = 0

    def _bounds(self, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        np.maximum(lower, -self.NO_BOUND, out=self._lower)
        np.minimum(upper, self.NO_BOUND, out=self._upper)
        return self._lower, self._upper

    def load(self, qp: QPData) -> None:
        lower, upper = self._bounds(qp.l, qp.u)
        self._bounds_refused = 0
        if self._set_up:
            self._load_refused = min(self._model.update(H=qp.P, f=qp.q, A=qp.A, bupper=upper, blower=lower), 0)
            return
        flag, _setup_time = self._model.setup(qp.P, qp.q, qp.A, upper, lower, np.zeros(len(upper), dtype=np.intc))
        self._set_up = flag >= 0     # a refused first QP (e.g. an indefinite P) sets up again next step
        self._load_refused = 0 if self._set_up else min(flag, -1)

    def update_bounds(self, lower: np.ndarray, upper: np.ndarray) -> None:
        if self._set_up and not self._load_refused:
            lower, upper = self._bounds(lower, upper)
            self._bounds_refused = min(self._model.update(bupper=upper, blower=lower), 0)

    def solve(self) -> Solution:
        """Solve what :meth:`load` put in. Data DAQP refused (crossing bounds, an indefinite P:
        a negative code from setup or update) is a failed solve, as the solve's own failures are:
        the controller holds its last input."""
        refused = self._load_refused or self._bounds_refused
        if refused < 0 or not self._set_up:
            n = self.layout.n_z
            return Solution(False, f"daqp exit flag {refused}", np.full(n, np.nan), float("nan"))
        x, fval, flag, info = self._model.solve()   # x and info["lam"] are DAQP's fresh copies
        ok = flag in self.SOLVED and finite(x)
        return Solution(ok, f"daqp exit flag {flag}", x, float(fval), info["lam"])
