"""Forward kinematics: the pose X = [x, y, z, rx, ry, rz] from the eight measured cable lengths.

Two selectable methods, both ending on the least-squares pose of all eight lengths:

- ``"direct"`` (the default): Levenberg–Marquardt on the eight length residuals of eq. (3) in
  the six pose coordinates (`cdrpr.controller.fk_direct`).
- ``"ta"``: the paper's tetrahedron approach (eqs. 4–13) as corrected in
  `cdrpr.controller.fk_tetrahedron` (trilateration per corner, LM on the corner distances
  λ_j with the two diagonals, a Kabsch fit), then the same LM on all eight residuals.

The default is chosen by ``cdrpr bench fk`` (see docs/kinematics.md): on the prototype the
direct method's warm solve (~70 µs, two iterations) takes a fifth of the corrected TA's, which
pays for its 4-D LM and its SVD and still needs the final 6-D refinement to be the
least-squares pose of the lengths; both are far faster than scipy's least_squares.

Warm start: ``solve(lengths, guess)`` iterates from ``guess`` (the previous cycle's pose).
Cold start (``guess=None``): a closed-form estimate, then up to eight LM starts (the estimate,
the home pose, the estimate turned by ± half the workspace's angle bound about each axis);
the first that converges consistently on the hanging branch wins. A warm solve that fails
(no convergence, wrong branch, or a residual over the limit) falls back to the cold start
before it reports a failure.

Never a silently wrong pose: NaN/inf/non-positive lengths, inconsistent lengths, a solution
on the mirror branch, or non-convergence give ``converged=False``, a NaN pose and the reason.

Residual (``FKResult.residual_m``): the RMS of the eight length residuals at the returned
pose, √(Σ r_i²/m), r_i = |B_i − x − R p_j| − L_i (m). Lengths are "inconsistent" when it exceeds
``residual_limit_m``, by default 0.5 mm. With two redundant cables, independent noise of σ per
cable leaves an RMS residual of about σ/2 (√(χ²₂/8)·σ): the encoders' 0.1 mm quantisation
(σ = 0.029 mm) gives ~0.015 mm, and noise up to σ = 0.3 mm per cable crosses the limit with a
probability of ~2e-5 per solve. One cable off by δ leaves an RMS residual of
δ·√(1 − h_ii)/√8, h_ii the cable's leverage (the diagonal of J J⁺): +5 cm on the least observable
cable of a pose leaves 5.3 mm at the median pose of the workspace (x, y ±0.25 m, z in
[−1.3, −0.7] m, angles ±20°) and at least 0.83 mm at 20 000 random poses, so +5 cm is caught
at every one of them. No residual test can
do better where h_ii → 1: near some corners of that box (e.g. x = 0.25, y = −0.25,
z = −0.71 m, rx = ry = 20°) the other seven cables no longer fix the pose, and an error of that
cable is indistinguishable from a motion (docs/kinematics.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from cdrpr.controller.fk_direct import _CONVERGED, DirectLM, LMOutcome, _lm_run
from cdrpr.controller.fk_tetrahedron import Tetrahedron
from cdrpr.controller.kinematics import angles_from_rotation, rotation
from cdrpr.controller.model import RobotModel
from numba import njit

# `_warm_solve`'s outcomes
_SOLVED, _BAD_LENGTHS, _BAD_GUESS, _LM_DONE = range(4)

METHODS: tuple[str, ...] = ("direct", "ta")
DEFAULT_METHOD = "direct"
DEFAULT_TOL = 1e-8
DEFAULT_MAX_ITERATIONS = 30
DEFAULT_RESIDUAL_LIMIT_M = 5e-4
_COLD_DAMPING = 1e-3


@njit(cache=True)
def _warm_solve(anchors: np.ndarray, points: np.ndarray, lengths: np.ndarray,
                guess: np.ndarray, tol: float, max_iterations: int, vec: np.ndarray,
                lens: np.ndarray, mats_n: np.ndarray, mats6: np.ndarray, scratch: np.ndarray,
                arms: np.ndarray, units: np.ndarray, at: np.ndarray, trace: np.ndarray,
                limit_ss: float, side: np.ndarray) -> tuple[int, int, int, float]:
    """The warm solve of `ForwardKinematics.solve` in one call: the input checks, the direct
    LM from ``guess`` (`_lm_run`, its buffers), and the acceptance: converged, cost within
    ``limit_ss``, on the hanging side (``side`` = [c, normal]) with angles that need no
    normalising. Returns (outcome, LM code, iterations, cost): `_SOLVED` (the pose in
    ``vec[0]``), `_BAD_LENGTHS` (not finite or not positive), `_BAD_GUESS` (not finite), or
    `_LM_DONE`: the LM ran and anything else is for `solve` to decide."""
    total = 0.0
    smallest = math.inf
    for i in range(lengths.shape[0]):
        total += lengths[i]
        smallest = min(smallest, lengths[i])
    if not math.isfinite(total) or smallest <= 0.0:
        return _BAD_LENGTHS, 0, 0, 0.0
    total = 0.0
    for k in range(6):
        total += guess[k]
    if not math.isfinite(total):
        return _BAD_GUESS, 0, 0, 0.0
    code, iterations, cost, _ = _lm_run(anchors, points, lengths, guess, 0.0, tol,
                                        max_iterations, vec, lens, mats_n, mats6, scratch,
                                        arms, units, at, trace, False)
    if code != _CONVERGED or not cost <= limit_ss:
        return _LM_DONE, code, iterations, cost
    x = vec[0]
    if x[0] * side[1] + x[1] * side[2] + x[2] * side[3] - side[0] <= 0.0:
        return _LM_DONE, code, iterations, cost
    if abs(x[3]) > math.pi or abs(x[4]) > 0.5 * math.pi or abs(x[5]) > math.pi:
        return _LM_DONE, code, iterations, cost
    return _SOLVED, code, iterations, cost


@dataclass(frozen=True)
class FKResult:
    """One FK solve. ``pose`` is NaN whenever ``converged`` is False."""

    pose: np.ndarray          # (6,) [x, y, z, rx, ry, rz] (m, rad)
    converged: bool
    iterations: int           # LM steps in total (all stages, all starts)
    residual_m: float         # RMS of the m length residuals at the pose (m); best try if failed
    failure: str | None       # None when converged; else why


class ForwardKinematics:
    """FK for one robot (see the module docstring). Not thread-safe: a solver keeps the last
    solution's Jacobian to warm-start the next solve."""

    METHODS: tuple[str, ...] = METHODS

    def __init__(self, model: RobotModel, method: str = DEFAULT_METHOD, *,
                 tol: float = DEFAULT_TOL, max_iterations: int = DEFAULT_MAX_ITERATIONS,
                 residual_limit_m: float = DEFAULT_RESIDUAL_LIMIT_M) -> None:
        if method not in METHODS:
            raise ValueError(f"method: unknown {method!r}, expected one of {', '.join(METHODS)}")
        if not (math.isfinite(tol) and tol > 0.0):
            raise ValueError(f"tol: must be a positive finite number, got {tol!r}")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) \
                or max_iterations < 1:
            raise ValueError(f"max_iterations: must be an integer >= 1, got {max_iterations!r}")
        if not (math.isfinite(residual_limit_m) and residual_limit_m > 0.0):
            raise ValueError("residual_limit_m: must be a positive finite number, "
                             f"got {residual_limit_m!r}")
        cfg = model.config
        self.model = model
        self.method = method
        self.tol = tol
        self.max_iterations = max_iterations
        self.residual_limit_m = residual_limit_m
        self.n_cables = model.n_cables
        self._direct = DirectLM(model.anchors, model.cable_points, tol=tol,
                                max_iterations=max_iterations)
        self._ta = (Tetrahedron(model, self._direct, tol=tol, max_iterations=max_iterations)
                    if method == "ta" else None)
        self._limit_ss = residual_limit_m ** 2 * self.n_cables
        home = np.asarray(cfg.home_pose, dtype=float)
        self._home = home.tolist()
        # The hanging side: the anchors' best-fit plane, its normal pointing towards the home
        # pose's platform. The mirror solution (same lengths) lies on the other side.
        centre = model.anchors.mean(axis=0)
        normal = np.linalg.svd(model.anchors - centre)[2][2]
        if float((home[:3] - centre) @ normal) < 0.0:
            normal = -normal
        if abs(float((home[:3] - centre) @ normal)) < 1e-6:
            raise ValueError("robot.home_pose: the home pose lies in the anchors' plane, so the "
                             "hanging branch is undefined")
        self._side = (float(centre @ normal), *normal.tolist())
        # `_warm_solve`'s arguments after the guess (fixed arrays, built once)
        self._warm_args = (float(tol), int(max_iterations), *self._direct.buffers,
                           np.zeros((1, 10)), float(self._limit_ss), np.array(self._side))
        #: `_warm_args` with the LM's buffers as their one block (`fk_direct.lm_buffers`):
        #: what a fused caller passes (controller/estimate.py)
        self.warm_block_args = (*self._warm_args[:2], self._direct.block,
                                *self._warm_args[-3:])
        self._warm_pose = self._direct.buffers[0][0]   # where `_warm_solve` leaves the pose
        self._init_coarse(model, centre, normal)
        turn = 0.5 * np.asarray(cfg.angle_max, dtype=float)
        self._turns = [tuple(sign * turn[k] if k == axis else 0.0 for k in range(3))
                       for axis in range(3) for sign in (1.0, -1.0)]

    # ------------------------------------------------------------------ public API

    def solve(self, lengths: np.ndarray, guess: np.ndarray | None = None, *,
              trace: list[dict] | None = None) -> FKResult:
        """The pose for ``lengths`` (n,), from ``guess`` (6,) or, when None, a cold start.

        ``trace``: when a list is given, one dict per LM iteration is appended (stage,
        iteration, pose or λ, RMS residual, step, damping) — for convergence plots; leave it
        None on the real-time path.
        """
        lengths = np.asarray(lengths, dtype=float)
        if lengths.shape != (self.n_cables,):
            raise ValueError(f"lengths: expected shape ({self.n_cables},), got {lengths.shape}")
        if guess is not None and trace is None and self._ta is None \
                and type(guess) is np.ndarray and guess.shape == (6,) \
                and guess.dtype == np.float64:
            return self._warm(lengths, guess)
        values = lengths.tolist()          # scalar checks: cheaper than numpy reductions here
        if not math.isfinite(sum(values)) or min(values) <= 0.0:
            return self._failure(0, math.nan, self._bad_input(lengths))
        if guess is None:
            return self._cold(lengths, trace, 0)
        start = guess.tolist() if isinstance(guess, np.ndarray) else [float(v) for v in guess]
        if len(start) != 6:
            raise ValueError(f"guess: expected 6 numbers, got {len(start)}")
        if not math.isfinite(sum(start)):
            return self._cold(lengths, trace, 0)
        out = self._run(lengths, start, 0.0, trace)
        return self._warm_or_cold(lengths, out, trace)

    def lengths(self, pose: np.ndarray) -> np.ndarray:
        """IK (eq. 2) with the solver's own arithmetic (for tests and benchmarks)."""
        return self._direct.lengths(list(pose))

    def coarse_pose(self, lengths: np.ndarray) -> np.ndarray:
        """The closed-form cold-start estimate (see `_init_coarse`)."""
        return np.array(self._coarse(np.asarray(lengths, dtype=float)))

    # ------------------------------------------------------------------ internals

    def _warm(self, lengths: np.ndarray, guess: np.ndarray) -> FKResult:
        """`solve` from a float64 ``guess`` without a trace, direct method: one compiled call
        (`_warm_solve`) on the common path; the rare outcomes continue as `solve` does."""
        code, lm_code, iterations, cost = _warm_solve(self.model.anchors,
                                                      self.model.cable_points, lengths, guess,
                                                      *self._warm_args)
        return self.warm_result(lengths, code, lm_code, iterations, cost)

    def warm_result(self, lengths: np.ndarray, code: int, lm_code: int, iterations: int,
                    cost: float) -> FKResult:
        """The `FKResult` of a `_warm_solve` call on ``lengths`` that returned (``code``,
        ``lm_code``, ``iterations``, ``cost``) with this solver's buffers."""
        if code == _SOLVED:
            return FKResult(self._warm_pose.copy(), True, iterations,
                            math.sqrt(cost / self.n_cables), None)
        if code == _BAD_LENGTHS:
            return self._failure(0, math.nan, self._bad_input(lengths))
        if code == _BAD_GUESS:
            return self._cold(lengths, None, 0)
        out = self._direct.outcome(lm_code, iterations, cost)
        return self._warm_or_cold(lengths, out, None)

    def _warm_or_cold(self, lengths: np.ndarray, out: LMOutcome,
                      trace: list[dict] | None) -> FKResult:
        """The warm start's outcome ``out`` when it converged within the residual limit on the
        right branch; otherwise a cold start (counting the warm start's iterations)."""
        if out.converged and out.cost <= self._limit_ss:
            pose = self._finish(out.pose)
            if pose is not None:
                return FKResult(np.array(pose), True, out.iterations,
                                math.sqrt(out.cost / self.n_cables), None)
        return self._cold(lengths, trace, out.iterations)

    def _run(self, lengths: np.ndarray, start: list[float], damping: float,
             trace: list[dict] | None) -> LMOutcome:
        if self._ta is not None:
            return self._ta.run(lengths, start, damping=damping, trace=trace)
        return self._direct.run(lengths, start, damping=damping, trace=trace)

    def _finish(self, pose: list[float]) -> list[float] | None:
        """Angles into (−π, π] (via R and eq. 13 when |ry| would exceed π/2); None when the
        pose is on the mirror branch (the platform's origin above the anchors' plane)."""
        c, nx, ny, nz = self._side
        if pose[0] * nx + pose[1] * ny + pose[2] * nz - c <= 0.0:
            return None
        rx, ry, rz = pose[3], pose[4], pose[5]
        if abs(rx) > math.pi or abs(ry) > 0.5 * math.pi or abs(rz) > math.pi:
            rx, ry, rz = angles_from_rotation(rotation(rx, ry, rz))
            pose = [pose[0], pose[1], pose[2], rx, ry, rz]
        return pose

    def _cold(self, lengths: np.ndarray, trace: list[dict] | None, iterations: int) -> FKResult:
        coarse = self._coarse(lengths)
        starts = [coarse, self._home]
        starts += [[coarse[0], coarse[1], coarse[2], *t] for t in self._turns]
        best_ss = math.inf
        reasons: list[str] = []
        for start in starts:
            out = self._run(lengths, start, _COLD_DAMPING, trace)
            iterations += out.iterations
            if not out.converged:
                reasons.append(out.reason or "no convergence")
                continue
            pose = self._finish(out.pose)
            if pose is None:
                reasons.append("mirror branch")
                continue
            ss = out.cost
            if ss <= self._limit_ss:
                return FKResult(np.array(pose), True, iterations,
                                math.sqrt(ss / self.n_cables), None)
            best_ss = min(best_ss, ss)
        if best_ss < math.inf:
            rms = math.sqrt(best_ss / self.n_cables)
            return self._failure(
                iterations, rms,
                f"inconsistent lengths: RMS length residual {rms * 1e3:.3f} mm exceeds "
                f"{self.residual_limit_m * 1e3:.3f} mm at the best of {len(starts)} starts")
        return self._failure(iterations, math.nan,
                             f"no convergence from {len(starts)} starts ({reasons[0]})")

    def _failure(self, iterations: int, residual: float, reason: str) -> FKResult:
        self._direct.forget()
        return FKResult(np.full(6, math.nan), False, iterations, residual, reason)

    @staticmethod
    def _bad_input(lengths: np.ndarray) -> str:
        bad = [i + 1 for i, v in enumerate(lengths.tolist()) if not math.isfinite(v)]
        if bad:
            return f"nan input: non-finite length of cable(s) {bad}"
        bad = [i + 1 for i, v in enumerate(lengths.tolist()) if v <= 0.0]
        return f"non-positive length of cable(s) {bad}"

    def _init_coarse(self, model: RobotModel, centre: np.ndarray, normal: np.ndarray) -> None:
        """Precompute the closed-form estimate: with R = I every cable reads
        |x − B'_i| = L_i, B'_i = B_i − p_j(i). Subtracting the mean equation leaves a linear
        system for x's components in the anchors' plane (least squares, pseudo-inverse here);
        the offset along the hanging normal then follows from the mean of the sphere
        equations. Exact for a level platform over coplanar anchors; within a few cm and the
        platform's tilt elsewhere — a start, not an answer."""
        shifted = model.anchors - model.cable_points
        c0 = shifted.mean(axis=0)
        b = shifted - c0
        basis = np.linalg.svd(model.anchors - centre)[2]
        e1, e2 = basis[0], basis[1]
        plane = 2.0 * np.column_stack([b @ e1, b @ e2])
        self._coarse_pinv = np.linalg.pinv(plane)                     # (2, n)
        self._coarse_b2 = (b * b).sum(axis=1)                          # |b_i|²
        self._coarse_frame = (c0, e1, e2, normal)

    def _coarse(self, lengths: np.ndarray) -> list[float]:
        c0, e1, e2, normal = self._coarse_frame
        l2 = lengths * lengths
        rhs = self._coarse_b2 - self._coarse_b2.mean() - l2 + l2.mean()
        a, b = (self._coarse_pinv @ rhs).tolist()
        h2 = float(l2.mean() - self._coarse_b2.mean()) - a * a - b * b
        h = math.sqrt(h2) if h2 > 0.0 else 0.0
        x = c0 + a * e1 + b * e2 + h * normal
        return [*x.tolist(), 0.0, 0.0, 0.0]

