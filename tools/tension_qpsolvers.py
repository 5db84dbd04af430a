"""The tension QP through qpsolvers' ``solve_qp``: the benchmark's comparison methods.

``qpsolvers-osqp``, ``daqp``, ``quadprog`` answer the QP of controller/tension.py (the same
penalty form min ‖u − u_ref‖² + ρ‖s‖² s.t. Aᵀu − s = w, lo ≤ u ≤ hi) with a fresh problem per
call: the price of a generic interface that `cdrpr bench tension` sets against the runtime's
own calls (daqp direct, OSQP set up once, the closed form). Not for a control loop; qpsolvers
and quadprog come with the ``bench`` extra (``pip install 'cdrpr[bench]'``).
"""

from __future__ import annotations

import numpy as np
import qpsolvers
import scipy.sparse as sp
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.tension import METHODS, N_DOF, TensionDistributor
from cdrpr.tools.bench_tension import QPSOLVERS_LABELS as QPSOLVERS_METHODS


class QpsolversDistributor(TensionDistributor):
    """`TensionDistributor` with the qpsolvers methods besides the runtime's."""

    methods = (*METHODS, *QPSOLVERS_METHODS)

    def __init__(self, robot: RobotConfig, method: str = "auto", **kwargs: object) -> None:
        super().__init__(robot, method, **kwargs)  # type: ignore[arg-type]
        if method not in QPSOLVERS_METHODS:
            return
        n = self.n
        self._qp_solver = "osqp" if method == "qpsolvers-osqp" else method
        self._p_dense = np.diag(self._p_diag)
        self._a_eq = np.zeros((N_DOF, n + N_DOF))
        self._a_eq[:, n:] = -np.eye(N_DOF)
        inf = 1.0e9 if method == "quadprog" else np.inf
        self._qp_lb = np.concatenate([self.u_min, np.full(N_DOF, -inf)])
        self._qp_ub = np.concatenate([self.u_max, np.full(N_DOF, inf)])
        max_iter = kwargs.get("max_iter", 4000)
        self._qp_kwargs: dict = (
            {"eps_abs": self.eps, "eps_rel": self.eps, "polishing": True,
             "max_iter": max_iter} if method == "qpsolvers-osqp" else {})

    def _solve_bounded(self, solver: str, at: np.ndarray, w: np.ndarray, lo: np.ndarray,
                       hi: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, int, str]:
        if solver not in QPSOLVERS_METHODS:
            return super()._solve_bounded(solver, at, w, lo, hi, ref)
        n = self.n
        self._a_eq[:, :n] = at
        self._q[:n] = -2.0 * ref
        self._qp_lb[:n] = lo
        self._qp_ub[:n] = hi
        p = sp.csc_matrix(self._p_dense) if self._qp_solver == "osqp" else self._p_dense
        a = sp.csc_matrix(self._a_eq) if self._qp_solver == "osqp" else self._a_eq
        x = qpsolvers.solve_qp(p, self._q, A=a, b=w, lb=self._qp_lb, ub=self._qp_ub,
                               solver=self._qp_solver, **self._qp_kwargs)
        if x is None or not np.all(np.isfinite(x[:n])):
            return np.clip(ref, lo, hi), 0, "failed"
        return np.array(x[:n]), 0, "solved"
