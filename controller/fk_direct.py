"""Direct forward kinematics: Levenberg–Marquardt on the eight length residuals of eq. (3),
r_i(X) = |B_i − x − R p_j| − L_i (eq. 2), in the six pose coordinates X = [x, y, z, rx, ry, rz].

This is the "six-dimensional" iteration the paper (section 2.2) avoids because it needs a 6×6
linear solve per step. At m×6 (m ≤ 16) neither the solve nor the Jacobian is the cost once compiled:
the whole iteration is one numba kernel (`_lm_run`) on the kinematics kernels
(controller/kinematics.py), with the 6×6 normal equations solved by a Cholesky factorisation,
and a warm start from the previous solution reuses that solution's Jacobian and factor for its
first step (exact Gauss–Newton steps from then on, so the fixed point is the true
least-squares pose).

Jacobian (used as G = −Jᵀ, 6×n): ∂r_i/∂x = −e_i, and since ∂(R p)/∂θ_k = T_k × (R p) (T_k the
k-th column of T, ω = T·θ̇), ∂r_i/∂θ_k = −T_k · ((R p_j) × e_i): G = diag(E3, Tᵀ)·Aᵀ, the
structure matrix itself mapped to the Euler angles (−G is `RobotModel.pose_jacobian`'s J_Xᵀ).

Step: (GGᵀ + μ·diag(GGᵀ)) δ = G r (Marquardt's scaling; μ = 0 gives the Gauss–Newton step,
used whenever it lowers the cost; μ grows ×10 on a rejected step and shrinks ×10 on an
accepted one). Stop when the step's max-norm |δ|∞ ≤ tol, or when the geometric estimate of
what is still to come, |δ_k|²/|δ_{k−1}|, is ≤ tol (quadratic or fast linear convergence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from cdrpr.controller import kinematics as kin
from numba import njit

_DAMPING_GROWTH = 10.0
_DAMPING_MIN = 1e-9
_DAMPING_MAX = 1e10
_DAMPING_FIRST = 1e-4

# `_lm_run`'s outcome codes
_CONVERGED, _SINGULAR, _NO_DESCENT, _NO_CONVERGENCE = range(4)
_TRACE_COLUMNS = 10   # iteration, pose (6), RMS residual, step, damping


@dataclass(frozen=True)
class LMOutcome:
    """What one LM run found. ``cost`` = Σ r_i² at ``pose``, predicted from the last
    linearisation when converged (exact to O(|δ|²), the last step being ≤ tol)."""

    pose: list[float]
    converged: bool
    iterations: int
    cost: float
    reason: str | None = None


@njit(cache=True)
def _evaluate(anchors: np.ndarray, points: np.ndarray, lengths: np.ndarray, pose: np.ndarray,
              scratch: np.ndarray, arms: np.ndarray, units: np.ndarray, at: np.ndarray,
              ell: np.ndarray, g: np.ndarray, resid: np.ndarray, h: np.ndarray,
              grad: np.ndarray) -> float:
    """At ``pose``: lengths ``ell`` (eq. 2), G = diag(E3, Tᵀ)·Aᵀ into ``g``, r = ell − L into
    ``resid``, H = G·Gᵀ into ``h`` and G·r into ``grad``; returns the cost r·r. ``scratch``
    (2, 3, 3) holds R and T."""
    kin.structure_at_pose_into(anchors, points, pose, scratch[0], arms, units, ell, at)
    t = kin.euler_rate_into(pose[4], pose[5], scratch[1])
    n = ell.shape[0]
    for i in range(n):
        g[0, i] = at[0, i]
        g[1, i] = at[1, i]
        g[2, i] = at[2, i]
        for k in range(3):
            g[3 + k, i] = t[0, k] * at[3, i] + t[1, k] * at[4, i] + t[2, k] * at[5, i]
        resid[i] = ell[i] - lengths[i]
    cost = 0.0
    for i in range(n):
        cost += resid[i] * resid[i]
    _gradient_into(g, resid, grad)
    for a in range(6):
        for b in range(a, 6):
            acc = 0.0
            for i in range(n):
                acc += g[a, i] * g[b, i]
            h[a, b] = acc
            h[b, a] = acc
    return cost


@njit(cache=True)
def _gradient_into(g: np.ndarray, resid: np.ndarray, grad: np.ndarray) -> None:
    """G·r into ``grad`` (the normal equations' right-hand side)."""
    n = resid.shape[0]
    for a in range(6):
        acc = 0.0
        for i in range(n):
            acc += g[a, i] * resid[i]
        grad[a] = acc


@njit(cache=True)
def _copy(src: np.ndarray, dst: np.ndarray) -> None:
    """dst = src for 1-D arrays (an explicit loop compiles far faster than slice assignment)."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(cache=True)
def _copy2(src: np.ndarray, dst: np.ndarray) -> None:
    """dst = src for 2-D arrays."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@njit(cache=True)
def _factor(h: np.ndarray, mu: float, low: np.ndarray, inv: np.ndarray) -> bool:
    """Cholesky factor L (lower, ``low``) and 1/L_jj (``inv``) of H + μ·diag(H); False when
    not positive definite."""
    s = 1.0 + mu
    for j in range(6):
        d = h[j, j] * s
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if not d > 0.0:
            return False
        q = 1.0 / math.sqrt(d)
        inv[j] = q
        for i in range(j + 1, 6):
            acc = h[j, i]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            low[i, j] = acc * q
    return True


@njit(cache=True)
def _solve(low: np.ndarray, inv: np.ndarray, b: np.ndarray, y: np.ndarray,
           out: np.ndarray) -> None:
    """L Lᵀ x = b with the factor of `_factor` (forward and back substitution)."""
    for i in range(6):
        acc = b[i]
        for k in range(i):
            acc -= low[i, k] * y[k]
        y[i] = acc * inv[i]
    for i in range(5, -1, -1):
        acc = y[i]
        for k in range(i + 1, 6):
            acc -= low[k, i] * out[k]
        out[i] = acc * inv[i]


_LM_FIXED, _LM_PER_CABLE = 222, 35   # `lm_buffers`' block: 222 + 35·n floats


@njit(cache=True)
def lm_buffers(block: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                   np.ndarray, np.ndarray, np.ndarray,
                                                   np.ndarray, np.ndarray]:
    """`_lm_run`'s buffers for n cables as views of one flat block (`DirectLM.block`, one
    argument for a compiled caller): vec (10, 6), lens (5, n), mats_n (3, 6, n), mats6
    (4, 6, 6), scratch (2, 3, 3), arms (n, 3), units (n, 3), at (6, n)."""
    a, b = 0, 60
    vec = block[a:b].reshape((10, 6))
    a, b = b, b + 5 * n
    lens = block[a:b].reshape((5, n))
    a, b = b, b + 18 * n
    mats_n = block[a:b].reshape((3, 6, n))
    a, b = b, b + 144
    mats6 = block[a:b].reshape((4, 6, 6))
    a, b = b, b + 18
    scratch = block[a:b].reshape((2, 3, 3))
    a, b = b, b + 3 * n
    arms = block[a:b].reshape((n, 3))
    a, b = b, b + 3 * n
    units = block[a:b].reshape((n, 3))
    a, b = b, b + 6 * n
    at = block[a:b].reshape((6, n))
    return vec, lens, mats_n, mats6, scratch, arms, units, at


@njit(cache=True)
def _lm_run(anchors: np.ndarray, points: np.ndarray, lengths: np.ndarray, start: np.ndarray,
            damping: float, tol: float, max_iterations: int, vec: np.ndarray,
            lens: np.ndarray, mats_n: np.ndarray, mats6: np.ndarray, scratch: np.ndarray,
            arms: np.ndarray, units: np.ndarray, at: np.ndarray, trace: np.ndarray,
            want_trace: bool) -> tuple[int, int, float, int]:
    """One LM run from ``start`` (module docstring): returns (outcome code, iterations, cost,
    trace rows written); the pose lands in ``vec[0]``.

    Buffers (`DirectLM` allocates them): ``vec`` (10, 6) rows x, new, δ, y, G·r, G·r there,
    the kept pose, 1/L_jj, the kept 1/L_jj, [kept valid]; ``lens`` (5, n) lengths, r, lengths and r
    there, the kept predicted lengths; ``mats_n`` (3, 6, n) G, G there, the kept G; ``mats6``
    (4, 6, 6) H, H there, the factor L, the kept L; ``scratch`` (2, 3, 3), ``arms``,
    ``units`` (n, 3), ``at`` (6, n) the kinematics kernels' outputs. A run that starts exactly
    at the kept pose with μ = 0 takes its first step with the kept G and factor."""
    n = lengths.shape[0]
    x, new, step, y, grad, grad_new = vec[0], vec[1], vec[2], vec[3], vec[4], vec[5]
    k_pose, inv, k_inv, flags = vec[6], vec[7], vec[8], vec[9]
    ell, resid, ell_new, resid_new, k_ell = lens[0], lens[1], lens[2], lens[3], lens[4]
    g, g_new, k_g = mats_n[0], mats_n[1], mats_n[2]
    h, h_new, low, k_low = mats6[0], mats6[1], mats6[2], mats6[3]
    _copy(start, x)
    mu = damping
    iterations = 0
    rows = 0
    previous = 0.0       # size of the last accepted step (0: none yet)
    stale = flags[0] != 0.0 and mu == 0.0
    if stale:
        for k in range(6):
            if k_pose[k] != x[k]:
                stale = False
    flags[0] = 0.0
    have_factor = False
    if stale:
        _copy2(k_g, g)
        _copy2(k_low, low)
        _copy(k_inv, inv)
        have_factor = True
        cost = 0.0
        for i in range(n):
            ell[i] = k_ell[i]
            resid[i] = ell[i] - lengths[i]
            cost += resid[i] * resid[i]
        _gradient_into(g, resid, grad)
    else:
        cost = _evaluate(anchors, points, lengths, x, scratch, arms, units, at, ell, g, resid,
                         h, grad)
    while iterations < max_iterations:
        if not have_factor:
            if not _factor(h, mu, low, inv):      # singular normal matrix: damp it
                mu = _DAMPING_FIRST if mu == 0.0 else mu * _DAMPING_GROWTH
                if mu > _DAMPING_MAX:
                    return _SINGULAR, iterations, cost, rows
                continue
            have_factor = True
        _solve(low, inv, grad, y, step)
        iterations += 1
        size = 0.0
        for k in range(6):
            new[k] = x[k] + step[k]
            if abs(step[k]) > size:
                size = abs(step[k])
        if want_trace:
            if rows < trace.shape[0]:
                trace[rows, 0] = iterations
                for k in range(6):
                    trace[rows, 1 + k] = x[k]
                trace[rows, 7] = math.sqrt(cost / n)
                trace[rows, 8] = size
                trace[rows, 9] = mu
            rows += 1
        if size <= tol or size * size <= tol * previous:
            # |r − Gᵀδ|² with (H + μD)δ = g: cost − δ·g − μ δᵀDδ
            cost_new = cost
            for k in range(6):
                cost_new -= step[k] * grad[k]
            if mu != 0.0:
                damped = 0.0
                for k in range(6):
                    damped += h[k, k] * step[k] * step[k]
                cost_new -= mu * damped
            if cost_new < 0.0:
                cost_new = 0.0
            if mu == 0.0 and not stale:
                flags[0] = 1.0
                _copy(new, k_pose)
                for i in range(n):
                    acc = ell[i]
                    for k in range(6):
                        acc -= step[k] * g[k, i]
                    k_ell[i] = acc
                _copy2(g, k_g)
                _copy2(low, k_low)
                _copy(inv, k_inv)
            if want_trace:
                if rows < trace.shape[0]:
                    trace[rows, 0] = iterations + 1
                    for k in range(6):
                        trace[rows, 1 + k] = new[k]
                    trace[rows, 7] = math.sqrt(cost_new / n)
                    trace[rows, 8] = 0.0
                    trace[rows, 9] = mu
                rows += 1
            _copy(new, x)
            return _CONVERGED, iterations, cost_new, rows
        cost_new = _evaluate(anchors, points, lengths, new, scratch, arms, units, at, ell_new,
                             g_new, resid_new, h_new, grad_new)
        if cost_new <= cost * (1.0 + 1e-9) + 1e-30:
            _copy(new, x)
            _copy(ell_new, ell)
            _copy(resid_new, resid)
            _copy2(g_new, g)
            _copy2(h_new, h)
            _copy(grad_new, grad)
            cost = cost_new
            previous = size
            have_factor = False
            stale = False
            mu = 0.0 if mu < _DAMPING_MIN else mu / _DAMPING_GROWTH
        elif stale:                  # the kept Jacobian misled: evaluate here afresh
            cost = _evaluate(anchors, points, lengths, x, scratch, arms, units, at, ell, g,
                             resid, h, grad)
            have_factor = False
            stale = False
        else:
            mu = _DAMPING_FIRST if mu == 0.0 else mu * _DAMPING_GROWTH
            have_factor = False
            if mu > _DAMPING_MAX:
                return _NO_DESCENT, iterations, cost, rows
    return _NO_CONVERGENCE, iterations, cost, rows


class DirectLM:
    """LM on the n length residuals (see the module docstring). Geometry copied here.

    ``run`` keeps the Jacobian and factor of its last converged solution: a later run that
    starts exactly at that pose takes its first step with them (saving one evaluation) and
    verifies it like any other step; any other start evaluates afresh.
    """

    def __init__(self, anchors: np.ndarray, cable_points: np.ndarray, *, tol: float,
                 max_iterations: int) -> None:
        self._anchors = np.array(anchors, dtype=float)
        self._points = np.array(cable_points, dtype=float)
        n = self._anchors.shape[0]
        self._n = n
        self.tol = float(tol)
        self.max_iterations = int(max_iterations)
        # `_lm_run`'s buffers (its docstring), views of one block (`lm_buffers`)
        self.block = np.zeros(_LM_FIXED + _LM_PER_CABLE * n)
        (self._vec, self._lens, self._mats_n, self._mats6, self._scratch, self._arms,
         self._units, self._at) = lm_buffers(self.block, n)
        self._start = np.zeros(6)
        self._trace = np.zeros((self.max_iterations + 1, _TRACE_COLUMNS))
        self._ik = (np.zeros((3, 3)), np.zeros((n, 3)), np.zeros((n, 3)))

    def forget(self) -> None:
        """Drop the kept Jacobian (the next run evaluates afresh)."""
        self._vec[9, 0] = 0.0

    def lengths(self, pose: list[float] | np.ndarray) -> np.ndarray:
        """Cable lengths at ``pose`` (eq. 2), the kinematics kernel the iteration uses."""
        out = np.empty(self._n)
        kin.cable_state_into(self._anchors, self._points, np.array(pose, dtype=float),
                             *self._ik, out)
        return out

    def run(self, lengths: np.ndarray, start: list[float] | np.ndarray, *,
            damping: float = 0.0, trace: list[dict] | None = None,
            stage: str = "direct") -> LMOutcome:
        """Iterate from ``start`` (6 numbers) with initial damping μ = ``damping``;
        ``lengths`` a float64 array (n,)."""
        self._start[:] = start
        code, iterations, cost, rows = _lm_run(
            self._anchors, self._points, lengths, self._start, float(damping), self.tol,
            self.max_iterations, *self.buffers, self._trace, trace is not None)
        if trace is not None:
            for row in self._trace[:rows].tolist():
                trace.append({"stage": stage, "iteration": int(row[0]), "pose": row[1:7],
                              "rms_m": row[7], "step": row[8], "damping": row[9]})
        return self.outcome(code, iterations, cost)

    @property
    def buffers(self) -> tuple[np.ndarray, ...]:
        """`_lm_run`'s buffers, in its argument order (``vec`` … ``at``)."""
        return (self._vec, self._lens, self._mats_n, self._mats6, self._scratch, self._arms,
                self._units, self._at)

    def outcome(self, code: int, iterations: int, cost: float) -> LMOutcome:
        """The `LMOutcome` of the last `_lm_run` (its pose is in the buffers)."""
        pose = self._vec[0].tolist()
        if code == _CONVERGED:
            return LMOutcome(pose, True, iterations, cost)
        if code == _SINGULAR:
            reason = "singular Jacobian"
        elif code == _NO_DESCENT:
            reason = "no descent direction"
        else:
            reason = f"no convergence in {self.max_iterations} iterations"
        return LMOutcome(pose, False, iterations, cost, reason)
