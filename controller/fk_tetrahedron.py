"""The tetrahedron approach (TA) of section 2.3, eqs. (4)–(13), as corrected here.

Corner j carries cables a and b. Its attachment point P_j is the apex of the tetrahedron
(O_j, B_a, B_b, P_j) with edges λ_j = |P_j − O_j|, L_a = |P_j − B_a|, L_b = |P_j − B_b|: for a
given λ_j it follows by trilateration, so the eight lengths reduce the pose to four unknowns
λ_1..λ_4, found by Levenberg–Marquardt on the distances between the corners, which the rigid
platform fixes. Then a rigid-body fit gives the pose, and the same LM as the direct method
polishes it on all eight length residuals (`DirectLM`), so for noisy, redundant lengths the
result is the least-squares pose of the lengths, not of the corner distances.

What differs from the paper as printed, and why (each defect is verified by
tests/test_fk_paper.py; the printed method itself is `cdrpr.controller.fk_paper`):

- Eqs. (4)–(7) express all four apexes in one frame X, Y, Z built from B_1 and B_2. Corners 2–4
  then only work because the prototype's anchors are symmetric (B_3 ∥ Y, B_5 = −B_1,
  B_7 = −B_3), and as printed eq. (5) uses B_3·Y where B_4·Y belongs and eq. (7) has the sign
  of its 2λ_41(B_8·Y) term flipped: both put the apex off its cables. Here every corner gets
  its own frame from its own anchors (generic trilateration): e1 along B_a − O_j, e2 in the
  plane of O_j, B_a, B_b, e3 = e1 × e2; x = (λ² − L_a² + d²)/2d, y = (λ² − L_b² + i² + j² − 2ix)/2j,
  z = ±√(λ² − x² − y²), with d = |B_a − O_j|, (i, j) the coordinates of B_b. O_j is the base
  origin O_B (the paper's choice) unless it is nearly collinear with B_a, B_b; then the
  anchors' centroid (any rig, not only the paper's).
- λ_j > 0 and clamping (the paper is silent): when the three spheres do not meet,
  λ² − x² − y² < 0; z is clamped to 0 (the point of the plane nearest the cables' circle) and
  its derivative dropped; a step that would make λ_j ≤ 0 is cut to half of λ_j.
- The hanging branch: the sign of z per corner is fixed from the home pose, so the mirror
  solution above the base plane, which has identical lengths, is never formed.
- Eq. (9) claims f = G1 λ_i² + G2 λ_j² + G3 λ_i²λ_j² + G4 with constant G's: it cannot hold, since
  P_i·P_j contains z_i z_j = √(λ_i² − …)·√(λ_j² − …). The residuals here are eq. (8) itself,
  as distances |P_i − P_j| − C (metres) rather than squared distances.
- Eq. (8) constrains only the four edges. Four edges do not make a quadrilateral rigid (shear
  and twist are free): the 4×4 system has spurious exact roots, and its Jacobian is singular
  at rz = 0 for single-axis motions. Here both diagonals are added: six residuals, four
  unknowns, least squares.
- Eq. (10) takes the mean of the corners as the position; that is O_P + R·mean(p_j), not O_P
  (mean(p_j) = [0, 0, 0.098] m on the prototype: a 98 mm heave bias).
- Eq. (11) builds R from averaged edge directions, which is not orthonormal once the lengths
  are noisy. Here a Kabsch fit (SVD, reflection-corrected) of the platform's corners p_j to
  the apexes P_j gives R and O_P = mean(P) − R·mean(p); eq. (13) then reads the angles.
- Section 2.4's initial estimate (B_2 ≈ B_3 and so on) is off by decimetres over the
  workspace. Here λ_j starts from a pose: the previous cycle's (warm) or the cold start's.
"""

from __future__ import annotations

import math
from itertools import combinations
from math import sqrt

import numpy as np
from cdrpr.config.schema import ConfigError
from cdrpr.controller.fk_direct import DirectLM, LMOutcome
from cdrpr.controller.kinematics import angles_from_rotation, rotation
from cdrpr.controller.model import RobotModel

_COLLINEAR_RATIO = 0.1
_DAMPING_GROWTH = 10.0
_DAMPING_MIN = 1e-9
_DAMPING_MAX = 1e10
_DAMPING_FIRST = 1e-4


class Tetrahedron:
    """The corrected TA + LM, then the refinement on all lengths (module docstring).

    ``pairs``: the corner pairs whose distances are constrained; all six by default. The four
    edges of eq. (8) alone, ((0, 1), (1, 2), (2, 3), (3, 0)), are kept selectable to show
    that defect.
    """

    def __init__(self, model: RobotModel, refine: DirectLM, *, tol: float,
                 max_iterations: int,
                 pairs: tuple[tuple[int, int], ...] | None = None) -> None:
        cfg = model.config
        if not cfg.pairs_at_corners:
            raise ConfigError(
                "fk method 'ta': the tetrahedron approach trilaterates each platform point from "
                "the two cables it carries, and this robot's "
                f"{cfg.n_cables} cables attach at {len(cfg.platform_points)} distinct platform "
                "points, not two to each: use 'direct'")
        anchors = np.asarray(model.anchors, dtype=float)
        points = np.asarray(cfg.platform_points, dtype=float)
        self.n_corners = points.shape[0]
        self.tol = tol
        self.max_iterations = max_iterations
        self._refine = refine
        home = np.asarray(cfg.home_pose, dtype=float)
        home_corners = home[:3] + points @ rotation(*home[3:]).T
        corners = []
        for j in range(self.n_corners):
            a, b = cfg.corner_cables(j)
            o = _reference_point(anchors[a], anchors[b], anchors)
            d = float(np.linalg.norm(anchors[a] - o))
            e1 = (anchors[a] - o) / d
            w = anchors[b] - o
            i = float(w @ e1)
            v = w - i * e1
            jn = float(np.linalg.norm(v))
            e2 = v / jn
            e3 = np.cross(e1, e2)
            sign = 1.0 if float((home_corners[j] - o) @ e3) >= 0.0 else -1.0
            corners.append((a, b, *o.tolist(), *e1.tolist(), *e2.tolist(),
                            *(sign * e3).tolist(), d, i, jn))
        self._corners = corners
        self._origins = np.array([c[2:5] for c in corners])
        self.pairs = tuple(pairs) if pairs is not None else tuple(
            combinations(range(self.n_corners), 2))
        self._pair_dist = [float(np.linalg.norm(points[j] - points[k])) for j, k in self.pairs]
        self._points = points
        self._p_mean = points.mean(axis=0)
        self._p_centred = points - self._p_mean

    # -------------------------------------------------------------- geometry

    def lambdas(self, pose: list[float] | np.ndarray) -> list[float]:
        """λ_j = |P_j − O_j| at ``pose`` (a warm or cold start for the λ iteration)."""
        p = np.asarray(pose, dtype=float)
        apex = p[:3] + self._points @ rotation(p[3], p[4], p[5]).T
        return np.linalg.norm(apex - self._origins, axis=1).tolist()

    def apexes(self, lams: list[float], lengths: list[float]
               ) -> tuple[list[tuple[float, float, float]], list[tuple[float, float, float]]]:
        """Trilateration: each corner's apex P_j(λ_j) and dP_j/dλ_j (module docstring)."""
        pts = []
        tangents = []
        for (a, b, ox, oy, oz, ax, ay, az, bx, by, bz, cx, cy, cz, d, i, jn), lam \
                in zip(self._corners, lams, strict=True):
            la, lb = lengths[a], lengths[b]
            x = (lam * lam - la * la + d * d) / (2.0 * d)
            dx = lam / d
            y = (lam * lam - lb * lb + i * i + jn * jn - 2.0 * i * x) / (2.0 * jn)
            dy = (lam - i * dx) / jn
            z2 = lam * lam - x * x - y * y
            if z2 > 1e-18:
                z = sqrt(z2)
                dz = (lam - x * dx - y * dy) / z
            else:                       # the spheres do not meet: clamp onto the plane
                z = dz = 0.0
            pts.append((ox + x * ax + y * bx + z * cx, oy + x * ay + y * by + z * cy,
                        oz + x * az + y * bz + z * cz))
            tangents.append((dx * ax + dy * bx + dz * cx, dx * ay + dy * by + dz * cy,
                             dx * az + dy * bz + dz * cz))
        return pts, tangents

    def _residuals(self, lams: list[float], lengths: list[float]
                   ) -> tuple[list[float], list[list[float]], list[float],
                              list[tuple[float, float, float]]]:
        """Corner-distance residuals f = |P_j − P_k| − C_jk, with JᵀJ and Jᵀf accumulated
        straight from the sparse rows (each row has two entries, ∂f/∂λ_j and ∂f/∂λ_k)."""
        pts, tan = self.apexes(lams, lengths)
        n = self.n_corners
        res = []
        h = [[0.0] * n for _ in range(n)]
        g = [0.0] * n
        for (j, k), c in zip(self.pairs, self._pair_dist, strict=True):
            pj, pk = pts[j], pts[k]
            dx, dy, dz = pj[0] - pk[0], pj[1] - pk[1], pj[2] - pk[2]
            dist = sqrt(dx * dx + dy * dy + dz * dz)
            f = dist - c
            res.append(f)
            if dist > 0.0:
                tj, tk = tan[j], tan[k]
                aj = (dx * tj[0] + dy * tj[1] + dz * tj[2]) / dist
                ak = -(dx * tk[0] + dy * tk[1] + dz * tk[2]) / dist
                h[j][j] += aj * aj
                h[k][k] += ak * ak
                h[j][k] += aj * ak
                h[k][j] += aj * ak
                g[j] += aj * f
                g[k] += ak * f
        return res, h, g, pts

    def fit(self, apexes: list[tuple[float, float, float]] | np.ndarray) -> list[float]:
        """Kabsch: the rigid motion taking the corners p_j to ``apexes`` (instead of eqs. 10–11)
        as a pose, angles by eq. (13)."""
        q = np.asarray(apexes, dtype=float)
        q_mean = q.mean(axis=0)
        u, _, vt = np.linalg.svd(self._p_centred.T @ (q - q_mean))
        r = vt.T @ u.T
        if np.linalg.det(r) < 0.0:
            vt[2] = -vt[2]
            r = vt.T @ u.T
        x = q_mean - r @ self._p_mean
        return [*x.tolist(), *angles_from_rotation(r)]

    # -------------------------------------------------------------- solve

    def solve_lambdas(self, lengths: list[float], lams: list[float], *, damping: float = 0.0,
                      trace: list[dict] | None = None
                      ) -> tuple[list[float], bool, int, list[tuple[float, float, float]]]:
        """LM on the corner distances from ``lams``: (λ, converged, iterations, apexes)."""
        lams = list(lams)
        mu = damping
        res, h, g, pts = self._residuals(lams, lengths)
        cost = sum(r * r for r in res)
        previous = 0.0
        iterations = 0
        while iterations < self.max_iterations:
            step = _cholesky_solve(h, g, mu)
            if step is None:
                mu = _DAMPING_FIRST if mu == 0.0 else mu * _DAMPING_GROWTH
                if mu > _DAMPING_MAX:
                    break
                continue
            iterations += 1
            new = []
            for lam, s in zip(lams, step, strict=True):
                v = lam - s
                new.append(v if v > 0.0 else 0.5 * lam)       # keep λ_j > 0
            size = max(abs(a - b) for a, b in zip(new, lams, strict=True))
            if trace is not None:
                trace.append({"stage": "ta", "iteration": iterations, "lambdas": list(lams),
                              "rms_m": sqrt(cost / len(res)), "step": size, "damping": mu})
            res_new, h_new, g_new, pts_new = self._residuals(new, lengths)
            cost_new = sum(r * r for r in res_new)
            if cost_new <= cost * (1.0 + 1e-9) + 1e-30:
                lams, res, h, g, pts, cost = new, res_new, h_new, g_new, pts_new, cost_new
                mu = 0.0 if mu < _DAMPING_MIN else mu / _DAMPING_GROWTH
                if size <= self.tol or size * size <= self.tol * previous:
                    if trace is not None:
                        trace.append({"stage": "ta", "iteration": iterations + 1,
                                      "lambdas": list(lams), "rms_m": sqrt(cost / len(res)),
                                      "step": 0.0, "damping": mu})
                    return lams, True, iterations, pts
                previous = size
            else:
                mu = _DAMPING_FIRST if mu == 0.0 else mu * _DAMPING_GROWTH
                if mu > _DAMPING_MAX:
                    break
        return lams, False, iterations, pts

    def run(self, lengths: np.ndarray, start: list[float], *, damping: float = 0.0,
            trace: list[dict] | None = None) -> LMOutcome:
        """TA from the pose ``start``: λ by LM, Kabsch, then LM on all eight lengths."""
        ell = lengths.tolist()
        _, ok, its, pts = self.solve_lambdas(ell, self.lambdas(start), damping=damping,
                                             trace=trace)
        pose = self.fit(pts)
        out = self._refine.run(lengths, pose, damping=0.0 if ok else damping, trace=trace,
                               stage="refine")
        reason = out.reason
        if not ok and not out.converged:
            reason = f"tetrahedron LM: no convergence in {its} iterations; refine: {reason}"
        return LMOutcome(out.pose, out.converged, its + out.iterations, out.cost, reason)


def _reference_point(ba: np.ndarray, bb: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """O_B, unless it is nearly collinear with B_a and B_b; then the anchors' centroid, or
    failing that the anchor farthest from the line B_a B_b (trilateration needs a triangle)."""
    axis = (bb - ba) / np.linalg.norm(bb - ba)
    span = float(np.linalg.norm(bb - ba))

    def off_line(p: np.ndarray) -> float:
        w = p - ba
        return float(np.linalg.norm(w - (w @ axis) * axis))

    for candidate in (np.zeros(3), anchors.mean(axis=0)):
        if off_line(candidate) >= _COLLINEAR_RATIO * span:
            return candidate
    return anchors[int(np.argmax([off_line(p) for p in anchors]))].copy()


def _cholesky_solve(h: list[list[float]], g: list[float], mu: float) -> list[float] | None:
    """(H + μ·diag H) s = g for a small SPD H (lists); None when not positive definite."""
    n = len(g)
    low = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = h[i][j] * (1.0 + mu) if i == j else h[i][j]
            for k in range(j):
                s -= low[i][k] * low[j][k]
            if i == j:
                if not s > 1e-300:
                    return None
                low[i][i] = math.sqrt(s)
            else:
                low[i][j] = s / low[j][j]
    y = [0.0] * n
    for i in range(n):
        s = g[i]
        for k in range(i):
            s -= low[i][k] * y[k]
        y[i] = s / low[i][i]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= low[k][i] * x[k]
        x[i] = s / low[i][i]
    return x
