"""The paper's FK exactly as printed (section 2.3–2.5): for the comparison of Fig. 6 and for
the tests that verify its defects, not for control (use `cdrpr.controller.fk`).

- λ_init by the approximate tetrahedra of section 2.4, eqs. (14)–(22): corner 1 from B_1, B_2
  and B_3 with |P_1 − B_3| ≈ L_2, corner 2 from B_4, B_3, B_2 with ≈ L_3, corner 3 from B_5,
  B_6, B_7 with ≈ L_6, corner 4 from B_8, B_7, B_6 with ≈ L_7.
- The apexes by eqs. (4)–(7) in the one frame X = B_1/|B_1|, Y ⟂ X in the plane of B_2,
  Z = X × Y, hanging below (−Z), with eq. (5)'s B_3·Y and eq. (7)'s −2λ_41(B_8·Y) as printed
  (``printed=False`` puts B_4·Y and +2λ_41(B_8·Y), the terms trilateration needs).
  A negative λ² − a² − b² (the paper is silent) is clamped to 0.
- LM on the four edge equations of eq. (8), f = |P_j − P_i|² − C_i², forward-difference
  Jacobian, termination threshold 1e-6 on the step, at most 50 iterations (section 2.5).
- The pose by eq. (10) (the mean of the apexes), eq. (11) (R = [u, k, w]) and eq. (13).

Eq. (9) is not used: its form G1λ_i² + G2λ_j² + G3λ_i²λ_j² + G4 does not exist (see
`cdrpr.controller.fk_tetrahedron`). Defined for the paper's numbering only: cables (1, 2),
(3, 4), (5, 6), (7, 8) on corners 1..4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from cdrpr.controller.model import RobotModel

PAPER_CORNERS = (0, 0, 1, 1, 2, 2, 3, 3)
# Section 2.4: (apex base B_f, near anchor B_n, third anchor B_k), |P − B_k| ≈ L_n (0-based).
_INIT_TETRAHEDRA = ((0, 1, 2), (3, 2, 1), (4, 5, 6), (7, 6, 5))
_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0))
TERMINATION = 1e-6
MAX_ITERATIONS = 50


@dataclass(frozen=True)
class PrintedResult:
    """The printed method's answer."""

    pose: np.ndarray            # (6,) by eqs. (10), (11), (13)
    rotation: np.ndarray        # (3, 3) R = [u, k, w] of eq. (11), not orthonormalised
    lambdas: np.ndarray         # (4,) λ at the end
    initial_lambdas: np.ndarray  # (4,) λ_init of eqs. (14)–(22)
    iterations: int
    converged: bool


class PrintedTetrahedron:
    """Sections 2.3–2.4 as printed (module docstring)."""

    def __init__(self, model: RobotModel, *, printed: bool = True) -> None:
        cfg = model.config
        if tuple(cfg.cable_corners) != PAPER_CORNERS:
            raise ValueError("robot.cable_corners: the printed method is defined for the "
                             "paper's pairing [1, 1, 2, 2, 3, 3, 4, 4] only")
        self.printed = printed
        b = np.asarray(model.anchors, dtype=float)
        self._b = b
        x = b[0] / np.linalg.norm(b[0])
        y = b[1] - (b[1] @ x) * x
        y /= np.linalg.norm(y)
        self.frame = (x, y, np.cross(x, y))
        p = np.asarray(cfg.platform_points, dtype=float)
        self._edges = [float(np.linalg.norm(p[j] - p[i])) for i, j in _EDGES]

    def initial_lambdas(self, lengths: np.ndarray) -> np.ndarray:
        """λ_init, eqs. (14)–(22)."""
        out = []
        for f, n, k in _INIT_TETRAHEDRA:
            bf = self._b[f]
            b_n = self._b[n] - bf
            b_k = self._b[k] - bf
            e1 = b_n / np.linalg.norm(b_n)
            e2 = b_k - (b_k @ e1) * e1
            e2 /= np.linalg.norm(e2)
            e3 = np.cross(e1, e2)
            lf, ln = lengths[f], lengths[n]
            l_est = ln
            c1 = (lf ** 2 + b_n @ b_n - ln ** 2) / (2.0 * np.linalg.norm(b_n))
            c2 = (lf ** 2 + b_k @ b_k - l_est ** 2 - 2.0 * c1 * (b_k @ e1)) / (2.0 * (b_k @ e2))
            c3 = math.sqrt(max(lf ** 2 - c1 ** 2 - c2 ** 2, 0.0))
            out.append(float(np.linalg.norm(bf + c1 * e1 + c2 * e2 + c3 * e3)))
        return np.array(out)

    def apexes(self, lams: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        """P_1..P_4 (4×3) by eqs. (4)–(7)."""
        big_x, big_y, big_z = self.frame
        b = self._b
        nb = np.linalg.norm(b, axis=1)
        ell = lengths
        out = np.empty((4, 3))
        for j, lam in enumerate(lams):
            l2 = lam * lam
            if j == 0:      # eq. (4)
                a = (l2 + nb[0] ** 2 - ell[0] ** 2) / (2 * nb[0])
                c = (l2 + nb[1] ** 2 - ell[1] ** 2 - 2 * a * (b[1] @ big_x)) / (2 * (b[1] @ big_y))
                u, v = a * big_x, c * big_y
            elif j == 1:    # eq. (5)
                a = (l2 + nb[2] ** 2 - ell[2] ** 2) / (2 * nb[2])
                dot = b[2] @ big_y if self.printed else b[3] @ big_y
                c = (l2 + nb[3] ** 2 - ell[3] ** 2 - 2 * a * dot) / (-2 * (b[3] @ big_x))
                u, v = a * big_y, -c * big_x
            elif j == 2:    # eq. (6)
                a = (l2 + nb[4] ** 2 - ell[4] ** 2) / (2 * nb[4])
                c = (l2 + nb[5] ** 2 - ell[5] ** 2 + 2 * a * (b[5] @ big_x)) / (-2 * (b[5] @ big_y))
                u, v = -a * big_x, -c * big_y
            else:           # eq. (7)
                a = (l2 + nb[6] ** 2 - ell[6] ** 2) / (2 * nb[6])
                sign = -1.0 if self.printed else 1.0
                c = (l2 + nb[7] ** 2 - ell[7] ** 2 + sign * 2 * a * (b[7] @ big_y)) \
                    / (2 * (b[7] @ big_x))
                u, v = -a * big_y, c * big_x
            h = math.sqrt(max(l2 - a * a - c * c, 0.0))
            out[j] = u + v - h * big_z
        return out

    def edge_residuals(self, lams: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        """Eq. (8): |P_j − P_i|² − C_i² for the four edges."""
        p = self.apexes(lams, lengths)
        return np.array([float((p[j] - p[i]) @ (p[j] - p[i])) - c * c
                         for (i, j), c in zip(_EDGES, self._edges, strict=True)])

    def pose(self, apexes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. (10), (11), (13): (pose, R = [u, k, w])."""
        p = apexes
        c1, c2, c3, c4 = self._edges
        u = ((p[0] - p[1]) / c1 + (p[3] - p[2]) / c3) / 2.0
        k = ((p[1] - p[2]) / c2 + (p[0] - p[3]) / c4) / 2.0
        w = np.cross(u, k)
        r = np.column_stack([u, k, w])
        angles = (math.atan2(r[2, 1], r[2, 2]), math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0])),
                  math.atan2(r[1, 0], r[0, 0]))
        return np.concatenate([p.mean(axis=0), angles]), r

    def solve(self, lengths: np.ndarray, *, initial: np.ndarray | None = None,
              trace: list[dict] | None = None) -> PrintedResult:
        """λ_init (or ``initial``), LM on eq. (8), then eqs. (10), (11), (13)."""
        lengths = np.asarray(lengths, dtype=float)
        lam0 = self.initial_lambdas(lengths) if initial is None else np.asarray(initial, float)
        lam = lam0.copy()
        mu = 1e-3
        f = self.edge_residuals(lam, lengths)
        cost = float(f @ f)
        converged = False
        iterations = 0
        while iterations < MAX_ITERATIONS:
            if trace is not None:
                trace.append({"stage": "printed", "iteration": iterations,
                              "lambdas": lam.tolist(), "cost": cost})
            jac = np.empty((4, 4))
            for q in range(4):
                d = np.zeros(4)
                d[q] = 1e-7
                jac[:, q] = (self.edge_residuals(lam + d, lengths) - f) / 1e-7
            h = jac.T @ jac
            g = jac.T @ f
            iterations += 1
            try:
                step = np.linalg.solve(h + mu * np.diag(np.diag(h)), g)
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            new = lam - step
            f_new = self.edge_residuals(new, lengths)
            cost_new = float(f_new @ f_new)
            if cost_new < cost:
                lam, f, cost = new, f_new, cost_new
                mu = max(mu / 10.0, 1e-12)
                if float(np.max(np.abs(step))) < TERMINATION:
                    converged = True
                    break
            else:
                mu *= 10.0
        if trace is not None:
            trace.append({"stage": "printed", "iteration": iterations,
                          "lambdas": lam.tolist(), "cost": cost})
        pose, r = self.pose(self.apexes(lam, lengths))
        return PrintedResult(pose, r, lam, lam0, iterations, converged)
