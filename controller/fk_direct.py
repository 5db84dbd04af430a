"""Direct forward kinematics: Levenberg–Marquardt on the eight length residuals of eq. (3),
r_i(X) = |B_i − x − R p_j| − L_i (eq. 2), in the six pose coordinates X = [x, y, z, rx, ry, rz].

This is the "six-dimensional" iteration the paper (section 2.2) avoids because it needs a 6×6
linear solve per step. At 8×6 the solve is not the cost, Python's call overhead is: the
Jacobian is built with three small matrix products, the 6×6 normal equations are solved by an
unrolled Cholesky factorisation in scalar arithmetic, and a warm start from the previous
solution reuses that solution's Jacobian and factor for its first step (exact Gauss–Newton
steps from then on, so the fixed point is the true least-squares pose).

Jacobian (used as G = −Jᵀ, 6×8): ∂r_i/∂x = −u_i, ∂r_i/∂θ_k = −u_i · (∂R/∂θ_k) p_j with
u_i = (B_i − x − R p_j)/|…| the unit vector from the attachment towards B_i; for the Euler
angles the three ∂R/∂θ_k come from eq. (12) in closed form, and u_i · (D p_j) =
vec(D) · vec(u_i p_jᵀ), so the whole rotational block is one (3×9)·(9×8) product.

Step: (GGᵀ + μ·diag(GGᵀ)) δ = G r (Marquardt's scaling; μ = 0 gives the Gauss–Newton step,
used whenever it lowers the cost; μ grows ×10 on a rejected step and shrinks ×10 on an
accepted one). Stop when the step's max-norm |δ|∞ ≤ tol, or when the geometric estimate of
what is still to come, |δ_k|²/|δ_{k−1}|, is ≤ tol (quadratic or fast linear convergence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import sqrt

import numpy as np

_DAMPING_GROWTH = 10.0
_DAMPING_MIN = 1e-9
_DAMPING_MAX = 1e10
_DAMPING_FIRST = 1e-4


@dataclass(frozen=True)
class LMOutcome:
    """What one LM run found. ``cost`` = Σ r_i² at ``pose``, predicted from the last
    linearisation when converged (exact to O(|δ|²), the last step being ≤ tol)."""

    pose: list[float]
    converged: bool
    iterations: int
    cost: float
    reason: str | None = None


def _factor6(h: list[list[float]], mu: float) -> tuple[float, ...] | None:
    """Cholesky factor of H + mu·diag(H), H the leading 6×6 block of ``h`` (nested lists,
    only the upper triangle read), unrolled:
    at this size Python call overhead, not flops, is the cost. None when not positive
    definite. Returns the 15 sub-diagonal entries, then the 6 inverse diagonal entries."""
    s = 1.0 + mu
    h0, h1, h2, h3, h4, h5 = h[:6]
    a00 = h0[0] * s
    a01 = h0[1]
    a02 = h0[2]
    a03 = h0[3]
    a04 = h0[4]
    a05 = h0[5]
    a11 = h1[1] * s
    a12 = h1[2]
    a13 = h1[3]
    a14 = h1[4]
    a15 = h1[5]
    a22 = h2[2] * s
    a23 = h2[3]
    a24 = h2[4]
    a25 = h2[5]
    a33 = h3[3] * s
    a34 = h3[4]
    a35 = h3[5]
    a44 = h4[4] * s
    a45 = h4[5]
    a55 = h5[5] * s
    d = a00
    if not d > 0.0:
        return None
    l00 = sqrt(d)
    q = 1.0 / l00
    l10 = a01 * q
    l20 = a02 * q
    l30 = a03 * q
    l40 = a04 * q
    l50 = a05 * q
    i0 = q
    d = a11 - l10 * l10
    if not d > 0.0:
        return None
    l11 = sqrt(d)
    q = 1.0 / l11
    l21 = (a12 - l20 * l10) * q
    l31 = (a13 - l30 * l10) * q
    l41 = (a14 - l40 * l10) * q
    l51 = (a15 - l50 * l10) * q
    i1 = q
    d = a22 - l20 * l20 - l21 * l21
    if not d > 0.0:
        return None
    l22 = sqrt(d)
    q = 1.0 / l22
    l32 = (a23 - l30 * l20 - l31 * l21) * q
    l42 = (a24 - l40 * l20 - l41 * l21) * q
    l52 = (a25 - l50 * l20 - l51 * l21) * q
    i2 = q
    d = a33 - l30 * l30 - l31 * l31 - l32 * l32
    if not d > 0.0:
        return None
    l33 = sqrt(d)
    q = 1.0 / l33
    l43 = (a34 - l40 * l30 - l41 * l31 - l42 * l32) * q
    l53 = (a35 - l50 * l30 - l51 * l31 - l52 * l32) * q
    i3 = q
    d = a44 - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43
    if not d > 0.0:
        return None
    l44 = sqrt(d)
    q = 1.0 / l44
    l54 = (a45 - l50 * l40 - l51 * l41 - l52 * l42 - l53 * l43) * q
    i4 = q
    d = a55 - l50 * l50 - l51 * l51 - l52 * l52 - l53 * l53 - l54 * l54
    if not d > 0.0:
        return None
    l55 = sqrt(d)
    q = 1.0 / l55
    i5 = q
    return (l10, l20, l21, l30, l31, l32, l40, l41, l42, l43, l50, l51, l52, l53, l54,
            i0, i1, i2, i3, i4, i5)


def _solve6(f: tuple[float, ...], b: list[float]) -> list[float]:
    """Solve L Lᵀ x = b with the factor of `_factor6` (forward and back substitution)."""
    (l10, l20, l21, l30, l31, l32, l40, l41, l42, l43, l50, l51, l52, l53, l54,
     i0, i1, i2, i3, i4, i5) = f
    b0, b1, b2, b3, b4, b5 = b
    y0 = b0 * i0
    y1 = (b1 - l10 * y0) * i1
    y2 = (b2 - l20 * y0 - l21 * y1) * i2
    y3 = (b3 - l30 * y0 - l31 * y1 - l32 * y2) * i3
    y4 = (b4 - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3) * i4
    y5 = (b5 - l50 * y0 - l51 * y1 - l52 * y2 - l53 * y3 - l54 * y4) * i5
    x5 = y5 * i5
    x4 = (y4 - l54 * x5) * i4
    x3 = (y3 - l43 * x4 - l53 * x5) * i3
    x2 = (y2 - l32 * x3 - l42 * x4 - l52 * x5) * i2
    x1 = (y1 - l21 * x2 - l31 * x3 - l41 * x4 - l51 * x5) * i1
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3 - l40 * x4 - l50 * x5) * i0
    return [x0, x1, x2, x3, x4, x5]


def _a_index() -> tuple[int, ...]:
    """Flat positions in A (7×17) of the values `DirectLM._fill` writes, in its order."""
    k = lambda a, b: 7 + 3 * a + b  # noqa: E731  (column of vec(B pᵀ)_ab)
    cols: list[tuple[int, int]] = []
    for a in range(3):
        cols += [(a, 3)] + [(a, 4 + b) for b in range(3)]
    cols += [(3, 5), (3, 6)] + [(3, k(a, b)) for a in range(3) for b in (1, 2)]
    cols += [(4, 4 + b) for b in range(3)] + [(4, k(a, b)) for a in range(3) for b in range(3)]
    cols += [(5, 4 + b) for b in range(3)] + [(5, k(a, b)) for a in range(2) for b in range(3)]
    cols += [(6, a) for a in range(3)] + [(6, 3)] + [(6, 4 + b) for b in range(3)]
    cols += [(6, k(a, b)) for a in range(3) for b in range(3)]
    return tuple(row * 17 + col for row, col in cols)


_A_INDEX = _a_index()


class DirectLM:
    """LM on the 8 length residuals (see the module docstring). Geometry precomputed here.

    ``run`` keeps the Jacobian and factor of its last converged solution: a later run that
    starts exactly at that pose takes its first step with them (saving one evaluation) and
    verifies it like any other step; any other start evaluates afresh.
    """

    def __init__(self, anchors: np.ndarray, cable_points: np.ndarray, *, tol: float,
                 max_iterations: int) -> None:
        n = anchors.shape[0]
        b = np.asarray(anchors, dtype=float)
        p = np.asarray(cable_points, dtype=float)
        # Per-cable features Φ (17×n): B (3), 1, p (3), vec(B pᵀ) (9), |B|² + |p|².
        self._phi = np.vstack([b.T, np.ones(n), p.T, np.einsum("ia,ib->abi", b, p).reshape(9, n),
                               (b * b).sum(1) + (p * p).sum(1)])
        # The pose-dependent coefficients A (7×17), N = A Φ: rows 0-2 v_i = B_i − x − R p_j,
        # rows 3-5 v_i · (∂R/∂θ_k) p_j, row 6 |v_i|². Constant entries set once here.
        self._a = np.zeros((7, 17))
        self._a[0, 0] = self._a[1, 1] = self._a[2, 2] = self._a[6, 16] = 1.0
        self._a_flat = self._a.reshape(-1)
        self._a_index = np.array(_A_INDEX)
        self._n = n
        self.tol = tol
        self.max_iterations = max_iterations
        # (pose, predicted lengths there, [G; r] buffer, undamped factor) of the last solution
        self._cache: tuple[list[float], np.ndarray, np.ndarray, tuple[float, ...]] | None = None

    def forget(self) -> None:
        """Drop the kept Jacobian (the next run evaluates afresh)."""
        self._cache = None

    def lengths(self, pose: list[float]) -> np.ndarray:
        """Cable lengths at ``pose`` (eq. 2), the same arithmetic as the iteration."""
        self._fill(pose)
        return np.sqrt(self._a[6] @ self._phi)

    def _fill(self, pose: list[float]) -> None:
        """Write the pose-dependent entries of A: R (eq. 12), its three partial derivatives
        D_k = ∂R/∂θ_k in closed form (D_rx = R[e_x]×, D_ry = Rz (∂Ry) Rx, D_rz = [e_z]× R),
        D_kᵀx, Rᵀx. The term p_jᵀ Rᵀ D_k p_j of v·D_k p_j vanishes: RᵀD_k is skew."""
        x, y, z, rx, ry, rz = pose
        cx, sx = math.cos(rx), math.sin(rx)
        cy, sy = math.cos(ry), math.sin(ry)
        cz, sz = math.cos(rz), math.sin(rz)
        r20, r21, r22 = -sy, cy * sx, cy * cx
        czsy, szsy = cz * sy, sz * sy
        r00, r01, r02 = cz * cy, czsy * sx - sz * cx, czsy * cx + sz * sx
        r10, r11, r12 = sz * cy, szsy * sx + cz * cx, szsy * cx - cz * sx
        # Rᵀx
        t0 = r00 * x + r10 * y + r20 * z
        t1 = r01 * x + r11 * y + r21 * z
        t2 = r02 * x + r12 * y + r22 * z
        # D_ry rows: cz·R_2, sz·R_2, (−cy, −sy sx, −sy cx)
        y20, y21, y22 = -cy, -sy * sx, -sy * cx
        w = cz * x + sz * y
        self._a_flat[self._a_index] = (
            -x, -r00, -r01, -r02,
            -y, -r10, -r11, -r12,
            -z, -r20, -r21, -r22,
            # row 3 (rx): −D_rxᵀx = (0, −t2, t1); D_rx = [0, R col 2, −R col 1]
            -t2, t1, r02, -r01, r12, -r11, r22, -r21,
            # row 4 (ry)
            -(w * r20 + z * y20), -(w * r21 + z * y21), -(w * r22 + z * y22),
            cz * r20, cz * r21, cz * r22, sz * r20, sz * r21, sz * r22, y20, y21, y22,
            # row 5 (rz): D_rz = [−R_1; R_0; 0], D_rzᵀx = −x R_1 + y R_0
            x * r10 - y * r00, x * r11 - y * r01, x * r12 - y * r02,
            -r10, -r11, -r12, r00, r01, r02,
            # row 6: |v|² = |B|² + |p|² + |x|² − 2x·B − 2 vec(R)·vec(B pᵀ) + 2 (Rᵀx)·p
            -2.0 * x, -2.0 * y, -2.0 * z, x * x + y * y + z * z, 2.0 * t0, 2.0 * t1, 2.0 * t2,
            -2.0 * r00, -2.0 * r01, -2.0 * r02, -2.0 * r10, -2.0 * r11, -2.0 * r12,
            -2.0 * r20, -2.0 * r21, -2.0 * r22,
        )

    def _evaluate(self, pose: list[float], lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lengths and the buffer [G; r] (7×n) at ``pose``: G = −Jᵀ (6×n), r = l − L."""
        self._fill(pose)
        gr = self._a @ self._phi
        ell = np.sqrt(gr[6])
        np.divide(gr[:6], ell, out=gr[:6])
        np.subtract(ell, lengths, out=gr[6])
        return ell, gr

    def run(self, lengths: np.ndarray, start: list[float], *, damping: float = 0.0,
            trace: list[dict] | None = None, stage: str = "direct") -> LMOutcome:
        """Iterate from ``start`` (6 floats) with initial damping μ = ``damping``."""
        tol = self.tol
        n = self._n
        x = list(start)
        mu = damping
        iterations = 0
        previous = 0.0       # size of the last accepted step (0: none yet)
        factor = None
        cache = self._cache
        self._cache = None
        stale = cache is not None and mu == 0.0 and cache[0] == x
        if stale:
            _, ell, gr, factor = cache
            r = np.subtract(ell, lengths, out=gr[6])
            *g, cost = (gr @ r).tolist()
        else:
            ell, gr = self._evaluate(x, lengths)
            q = (gr @ gr.T).tolist()
            cost = q[6][6]
        while iterations < self.max_iterations:
            if factor is None:
                factor = _factor6(q, mu)
                if factor is None:       # singular normal matrix: damp it
                    mu = _DAMPING_FIRST if mu == 0.0 else mu * _DAMPING_GROWTH
                    if mu > _DAMPING_MAX:
                        return LMOutcome(x, False, iterations, cost, "singular Jacobian")
                    continue
                g = [q[0][6], q[1][6], q[2][6], q[3][6], q[4][6], q[5][6]]
            step = _solve6(factor, g)
            iterations += 1
            size = max(abs(step[0]), abs(step[1]), abs(step[2]),
                       abs(step[3]), abs(step[4]), abs(step[5]))
            new = [x[0] + step[0], x[1] + step[1], x[2] + step[2],
                   x[3] + step[3], x[4] + step[4], x[5] + step[5]]
            if trace is not None:
                trace.append({"stage": stage, "iteration": iterations, "pose": list(x),
                              "rms_m": sqrt(cost / n), "step": size, "damping": mu})
            if size <= tol or size * size <= tol * previous:
                # |r − Gᵀδ|² with (H + μD)δ = g: cost − δ·g − μ δᵀDδ
                cost_new = cost - (step[0] * g[0] + step[1] * g[1] + step[2] * g[2]
                                   + step[3] * g[3] + step[4] * g[4] + step[5] * g[5])
                if mu != 0.0:
                    cost_new -= mu * sum(q[k][k] * step[k] * step[k] for k in range(6))
                cost_new = max(cost_new, 0.0)
                if mu == 0.0 and not stale:
                    self._cache = (new, ell - np.array(step) @ gr[:6], gr, factor)
                if trace is not None:
                    trace.append({"stage": stage, "iteration": iterations + 1, "pose": new,
                                  "rms_m": sqrt(cost_new / n), "step": 0.0, "damping": mu})
                return LMOutcome(new, True, iterations, cost_new)
            ell_new, gr_new = self._evaluate(new, lengths)
            q_new = (gr_new @ gr_new.T).tolist()
            cost_new = q_new[6][6]
            if cost_new <= cost * (1.0 + 1e-9) + 1e-30:
                x, ell, gr, q, cost = new, ell_new, gr_new, q_new, cost_new
                previous = size
                factor = None
                stale = False
                mu = 0.0 if mu < _DAMPING_MIN else mu / _DAMPING_GROWTH
            elif stale:                  # the kept Jacobian misled: evaluate here afresh
                ell, gr = self._evaluate(x, lengths)
                q = (gr @ gr.T).tolist()
                cost = q[6][6]
                factor = None
                stale = False
            else:
                mu = _DAMPING_FIRST if mu == 0.0 else mu * _DAMPING_GROWTH
                factor = None
                if mu > _DAMPING_MAX:
                    return LMOutcome(x, False, iterations, cost, "no descent direction")
        return LMOutcome(x, False, iterations, cost,
                         f"no convergence in {self.max_iterations} iterations")
