"""Tension distribution: cable tensions u with Aᵀ(X̂)·u = w and u_min ≤ u ≤ u_max, closest to a
reference tension.

The problem (the QP every solver here answers):

    min_{u, s}  ‖u − u_ref‖² + ρ‖s‖²   s.t.  Aᵀu − s = w,   lo ≤ u ≤ hi

s is the wrench error; lo/hi are [u_min, u_max], narrowed by the optional per-cycle rate
limit around the last command; a cable marked inactive (`set_active`) gets lo = hi = 0 and
u_ref = 0. u_ref is mid-range or the previous command (``reference``). The QP is always
feasible, so an infeasible wrench still gets bounded tensions.

One cycle (`TensionDistributor.solve`):

1. ``auto`` and ``closed-form`` first try the unconstrained optimum
   u = u_ref + Bᵀ(BBᵀ)⁻¹(w − B·u_ref) (B = Aᵀ on the active cables, one 6×6 Cholesky solve).
   If it lies within [lo, hi] it *is* the QP's exact optimum (s = 0): done. On the paper's
   trajectories with the mid-range reference this is nearly every cycle.
2. Otherwise the method's solver: ``auto`` → its ``fallback`` (``daqp-direct`` by default,
   or ``osqp``); ``osqp`` — OSQP called directly, set up once, per cycle only the dense Aᵀ
   block of the constraint matrix (every entry stored, even zeros: the sparsity pattern never
   changes, or ``update`` would silently mis-index), the bounds and q change; warm-started,
   polished, eps 1e-7; ``daqp-direct`` — daqp's own call on the slack-free form
   min ρ‖Aᵀu − w‖² + ‖u − u_ref‖² with box bounds (dual active set: exact, no tolerance);
   ``closed-form`` — Pott's improved
   closed form: the worst violator is fixed at its bound and removed, the rest recomputed,
   while at least six cables remain (fast, not optimal, its failure no proof of
   infeasibility).
3. The penalty's residue (|s| ~ 1/ρ) is removed on the solver's active set: the free cables
   get the exact optimum for the bounded ones held (`_correct`), so a feasible wrench is met
   to rounding (≤ 1e-6 relative is the flag's threshold; measured ~1e-8).
4. If the wrench is still not met, the minimum-error stage: min ‖Aᵀu − w‖² + 1e-8‖u − u_ref‖²
   on the box by daqp (exact), so the tensions are those that minimise the wrench error;
   ``feasible=False`` and the error are reported.
5. u is clipped to [lo, hi] as the last line: no command ever leaves the box.

`cdrpr bench tension` compares the methods on the same wrenches, and with them the same QP
through qpsolvers (tools/tension_qpsolvers.py, the ``bench`` extra); the default is ``auto``
with the ``daqp-direct`` fallback (docs/control.md has the table and the reasons).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import daqp
import numpy as np
import osqp
import scipy.sparse as sp
from cdrpr.config.robot import RobotConfig
from numba import njit
from scipy.linalg.lapack import dposv as _dposv

METHODS = ("auto", "osqp", "daqp-direct", "closed-form")
FALLBACKS = ("osqp", "daqp-direct")
REFERENCES = ("mid", "previous")
N_DOF = 6


@njit(cache=True)
def _unconstrained_into(at: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                        ref: np.ndarray, weights: np.ndarray, gram: np.ndarray,
                        vec: np.ndarray, u: np.ndarray) -> tuple[int, float, float]:
    """u = u_ref + Bᵀ(BBᵀ)⁻¹(w − B·u_ref), B = Aᵀ·diag(weights) (0 for an inactive cable), by
    a 6×6 Cholesky solve into ``u``. Returns (1 when u lies within [lo, hi], 0 when it does not
    or BBᵀ is not positive definite, −1 when Aᵀ or w has a non-finite entry; then
    `_residual_norms` of u when 1, else zeros). ``gram`` (6, 6) and ``vec`` (2, 6) are
    scratch."""
    n = at.shape[1]
    total = 0.0
    for a in range(6):
        total += w[a]
        for j in range(n):
            total += at[a, j]
    if not math.isfinite(total):
        return -1, 0.0, 0.0
    rhs, y = vec[0], vec[1]
    for a in range(6):
        acc = w[a]
        for j in range(n):
            acc -= at[a, j] * weights[j] * ref[j]
        rhs[a] = acc
        for b in range(a + 1):
            acc = 0.0
            for j in range(n):
                wj = weights[j]
                acc += (at[a, j] * wj) * (at[b, j] * wj)
            gram[a, b] = acc
    for j in range(6):                    # Cholesky, the factor in the lower triangle
        d = gram[j, j]
        for k in range(j):
            d -= gram[j, k] * gram[j, k]
        if not d > 0.0:
            return 0, 0.0, 0.0
        d = math.sqrt(d)
        gram[j, j] = d
        for i in range(j + 1, 6):
            acc = gram[i, j]
            for k in range(j):
                acc -= gram[i, k] * gram[j, k]
            gram[i, j] = acc / d
    for i in range(6):
        acc = rhs[i]
        for k in range(i):
            acc -= gram[i, k] * y[k]
        y[i] = acc / gram[i, i]
    for i in range(5, -1, -1):
        acc = y[i]
        for k in range(i + 1, 6):
            acc -= gram[k, i] * y[k]
        y[i] = acc / gram[i, i]
    inside = 1
    for j in range(n):
        wj = weights[j]
        acc = ref[j]
        for a in range(6):
            acc += at[a, j] * wj * y[a]
        u[j] = acc
        if acc < lo[j] or acc > hi[j]:
            inside = 0
    if inside == 0:
        return 0, 0.0, 0.0
    err, scale = _residual_norms(at, w, u)
    return 1, err, scale


@njit(cache=True)
def _residual_norms(at: np.ndarray, w: np.ndarray, u: np.ndarray) -> tuple[float, float]:
    """(‖w − Aᵀu‖, max(1, ‖w‖))."""
    err = 0.0
    ww = 0.0
    for a in range(6):
        acc = w[a]
        for j in range(at.shape[1]):
            acc -= at[a, j] * u[j]
        err += acc * acc
        ww += w[a] * w[a]
    return math.sqrt(err), max(1.0, math.sqrt(ww))


@dataclass
class Distribution:
    """One cycle's result."""

    tensions: np.ndarray   # (n,) N, within [lo, hi] always
    feasible: bool
    wrench_error: float    # ‖Aᵀu − w‖ (N and N·m together)
    iterations: int        # solver iterations (closed form: cables fixed)
    status: str
    bound_violation: float = 0.0   # N, how far the solver's raw output left [lo, hi] (clipped)


def redundancy_note(n_cables: int) -> str | None:
    """What a user must know about a robot without redundancy (m = 6), else None."""
    if n_cables > N_DOF:
        return None
    return (f"{n_cables} cables for {N_DOF} DOF: no redundancy, the tension distribution is "
            "fully determined (Aᵀ square: u = A⁻ᵀ w); no tension can be steered towards the "
            "reference, a wrench outside the limits is met only approximately")


class TensionDistributor:
    """Per-cycle tension distribution for one robot (see the module docstring). With m = 6
    (`redundancy_note`) the unconstrained optimum is the unique solution of Aᵀu = w."""

    methods: tuple[str, ...] = METHODS

    def __init__(self, robot: RobotConfig, method: str = "auto", reference: str = "mid",
                 rate_limit_n: float | None = None, *, wrench_weight: float = 1.0e4,
                 eps: float = 1.0e-7, feasibility_tol: float = 1.0e-6,
                 max_iter: int = 4000, fallback: str = "daqp-direct") -> None:
        if method not in self.methods:
            raise ValueError(f"method: must be one of {', '.join(self.methods)}, "
                             f"got {method!r}")
        if fallback not in FALLBACKS:
            raise ValueError(f"fallback: must be one of {', '.join(FALLBACKS)}, "
                             f"got {fallback!r}")
        if reference not in REFERENCES:
            raise ValueError(f"reference: must be one of {', '.join(REFERENCES)}, "
                             f"got {reference!r}")
        if rate_limit_n is not None and not (math.isfinite(rate_limit_n) and rate_limit_n > 0):
            raise ValueError(f"rate_limit_n: must be a positive number of newtons or None, "
                             f"got {rate_limit_n!r}")
        for name, value in (("wrench_weight", wrench_weight), ("eps", eps),
                            ("feasibility_tol", feasibility_tol)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
        self.robot = robot
        self.method = method
        self.fallback = fallback
        self.reference = reference
        self.rate_limit_n = rate_limit_n
        self.rho = float(wrench_weight)
        self.eps = float(eps)
        self.feasibility_tol = float(feasibility_tol)
        self.n = robot.base_anchors.shape[0]
        self.u_min = np.array(robot.tension_min, dtype=float)
        self.u_max = np.array(robot.tension_max, dtype=float)
        self.active = np.ones(self.n, dtype=bool)
        self.previous: np.ndarray | None = None
        # A correction larger than this is not the penalty's residue but a real wrench error.
        self._correct_tol = 1.0e4 / self.rho + 1.0e-3
        self._lo = self.u_min.copy()
        self._hi = self.u_max.copy()
        self._mid = 0.5 * (self.u_min + self.u_max)
        self._static_bounds()
        n = self.n
        self._p_diag = np.concatenate([np.full(n, 2.0), np.full(N_DOF, 2.0 * self.rho)])
        self._q = np.zeros(n + N_DOF)
        self._osqp: osqp.OSQP | None = None
        self._gram = np.zeros((N_DOF, N_DOF))   # `_unconstrained_into`'s scratch and result
        self._vec = np.zeros((2, N_DOF))
        self._u_free = np.zeros(self.n)
        self._daqp_a = np.zeros((0, self.n))
        self._daqp_sense = np.zeros(self.n, dtype=ctypes.c_int)
        self._eye2 = 2.0 * np.eye(self.n)
        self._diag = np.diag_indices(self.n)
        if method == "osqp" or (method == "auto" and fallback == "osqp"):
            self._setup_osqp(max_iter)

    # -- set-up -----------------------------------------------------------------------------

    def _setup_osqp(self, max_iter: int) -> None:
        n, m = self.n, N_DOF
        # Constraint matrix [[Aᵀ, −I], [I, 0]]: column j < n holds Aᵀ[:, j] (rows 0..5, all
        # stored) and the identity's 1 (row 6 + j); column n + k holds −1 at row k.
        rows, cols = [], []
        for j in range(n):
            rows += [*range(m), m + j]
            cols += [j] * (m + 1)
        for k in range(m):
            rows.append(k)
            cols.append(n + k)
        data = np.ones(len(rows))
        a = sp.csc_matrix((data, (rows, cols)), shape=(m + n, n + m))
        a.sort_indices()
        assert a.nnz == (m + 1) * n + m
        self._ax = np.array(a.data)
        self._ax[(m + 1) * n:] = -1.0
        self._ax_block = self._ax[:(m + 1) * n].reshape(n, m + 1)   # view: [Aᵀ[:, j], 1]
        self._l = np.concatenate([np.zeros(m), self._lo])
        self._u = np.concatenate([np.zeros(m), self._hi])
        a.data[:] = self._ax
        p = sp.diags(self._p_diag, format="csc")
        self._q[:n] = -2.0 * self._mid
        solver = osqp.OSQP()
        # check_termination=5: along a trajectory the warm-started solve converges in ~30
        # iterations; checking every 25 (the default) would run 50.
        solver.setup(p, self._q, a, self._l, self._u, eps_abs=self.eps, eps_rel=self.eps,
                     polishing=True, warm_starting=True, verbose=False, max_iter=max_iter,
                     check_termination=5)
        self._osqp = solver

    def set_active(self, active: np.ndarray) -> None:
        """Mark cables usable (True) or broken (False): a broken cable's tension is fixed at 0
        and it carries nothing. At least six cables must stay active."""
        a = np.asarray(active)
        if a.shape != (self.n,) or a.dtype != bool:
            raise ValueError(f"active: must be a bool array of {self.n} entries, "
                             f"got {a.dtype} shape {a.shape}")
        if int(a.sum()) < N_DOF:
            raise ValueError(f"active: at least {N_DOF} cables must stay active for a 6-DOF "
                             f"wrench, got {int(a.sum())}")
        self.active = a.copy()
        self._static_bounds()
        if self.previous is not None:
            self.previous = np.where(self.active, self.previous, 0.0)

    def reset(self, tensions: np.ndarray | None = None) -> None:
        """Forget the last command (rate limit and 'previous' reference restart from it)."""
        self.previous = None if tensions is None else np.array(tensions, dtype=float)

    # -- per cycle --------------------------------------------------------------------------

    def _bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """This cycle's lo, hi and u_ref (static unless rate-limited or 'previous')."""
        prev = self.previous
        if prev is None or (self.rate_limit_n is None and self.reference == "mid"):
            return self._lo_static, self._hi_static, self._ref_static
        lo, hi = self._lo, self._hi
        if self.rate_limit_n is not None:
            np.maximum(self._lo_static, prev - self.rate_limit_n, out=lo)
            np.minimum(self._hi_static, prev + self.rate_limit_n, out=hi)
            np.minimum(lo, hi, out=lo)   # a previous command outside the box: hi wins
        else:
            lo[:] = self._lo_static
            hi[:] = self._hi_static
        if self.reference == "previous":
            return lo, hi, np.minimum(np.maximum(prev, lo), hi)
        return lo, hi, np.minimum(np.maximum(self._ref_static, lo), hi)

    def _static_bounds(self) -> None:
        inactive = ~self.active
        self._lo_static = np.where(inactive, 0.0, self.u_min)
        self._hi_static = np.where(inactive, 0.0, self.u_max)
        self._ref_static = np.where(inactive, 0.0, self._mid)
        self._weights = self.active.astype(float)   # B = Aᵀ·diag(weights) in the closed form

    def solve(self, structure_matrix: np.ndarray, wrench: np.ndarray) -> Distribution:
        """Tensions for ``wrench`` (6,) at the pose whose structure matrix Aᵀ is (6, n)."""
        at = structure_matrix
        if at.shape != (N_DOF, self.n):
            raise ValueError(f"structure_matrix: must be ({N_DOF}, {self.n}), got {at.shape}")
        if wrench.shape != (N_DOF,):
            raise ValueError(f"wrench: must have {N_DOF} entries, got shape {wrench.shape}")
        lo, hi, ref = self._bounds()
        method = self.method
        u = None
        if method in ("auto", "closed-form"):
            found, err, scale = _unconstrained_into(at, wrench, lo, hi, ref, self._weights,
                                                    self._gram, self._vec, self._u_free)
            if found > 0:
                u = self._u_free.copy()
            iters, status = 0, "solved (unconstrained optimum inside the bounds)"
        else:
            found = 0 if math.isfinite(float(at.sum()) + float(wrench.sum())) else -1
        if found < 0:
            raise ValueError("structure_matrix/wrench: every entry must be finite")
        inside = u is not None
        if u is None:
            solver = self.fallback if method == "auto" else method
            u, iters, status = self._solve_bounded(solver, at, wrench, lo, hi, ref)
        if inside:   # the unconstrained optimum, accepted because it lies within [lo, hi]
            violation = 0.0
        else:
            violation = max(0.0, float((lo - u).max()), float((u - hi).max()))
            np.minimum(np.maximum(u, lo, out=u), hi, out=u)   # never outside the box
            err, scale = _residual_norms(at, wrench, u)
        if 1e-10 * scale < err <= self._correct_tol:
            fixed = self._correct(at, wrench, u, ref, lo, hi)
            if fixed is not None:
                r2 = wrench - at.dot(fixed)
                err2 = math.sqrt(float(r2.dot(r2)))
                if err2 < err:
                    u, err = fixed, err2
        feasible = err <= self.feasibility_tol * scale
        if not feasible:
            best = self._least_squares(at, wrench, lo, hi, ref)
            if best is not None:
                r2 = wrench - at.dot(best)
                err2 = math.sqrt(float(r2.dot(r2)))
                if err2 < err:
                    u, err = best, err2
                    status += "; minimum-error stage"
                    feasible = err <= self.feasibility_tol * scale
        self.previous = u.copy()
        return Distribution(u, feasible, err, iters, status, violation)

    def solve_inside(self, at: np.ndarray, wrench: np.ndarray) -> np.ndarray | None:
        """`solve`'s tensions (reused by the next call) when step 1's optimum is inside and
        meets the wrench with nothing to correct, else None: then `solve` answers."""
        if self.method not in ("auto", "closed-form"):
            return None
        lo, hi, ref = self._bounds()
        u = self._u_free
        found, err, scale = _unconstrained_into(at, wrench, lo, hi, ref, self._weights,
                                                self._gram, self._vec, u)
        if found <= 0 or 1e-10 * scale < err <= self._correct_tol or \
                not err <= self.feasibility_tol * scale:
            return None
        if self.previous is None:
            self.previous = np.empty_like(u)
        self.previous[:] = u
        return u

    def _solve_bounded(self, solver: str, at: np.ndarray, w: np.ndarray, lo: np.ndarray,
                       hi: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, int, str]:
        """Stage 2 of the module docstring: ``solver``'s answer, its iterations and status."""
        if solver == "osqp":
            return self._solve_osqp(at, w, lo, hi, ref)
        if solver == "daqp-direct":
            return self._solve_daqp(at, w, lo, hi, ref)
        return self._solve_closed_form(at, w, lo, hi, ref)

    def _correct(self, at: np.ndarray, w: np.ndarray, u: np.ndarray, ref: np.ndarray,
                 lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
        """Remove the penalty's residue on the QP's active set.

        The cables the solver put on a bound stay there; the free ones (strictly inside) get
        u_f = ref_f + δ, δ = argmin ‖B·δ − r‖² + ε‖δ‖² with r = w − Aᵀ·(u, free ones at ref_f)
        and B = Aᵀ on the free cables, i.e. δ = (BᵀB + εE)⁻¹Bᵀr (ε = 1e-9·‖B‖²): with six or
        more free cables the exact optimum of ‖u − u_ref‖ for that active set (equality to
        rounding), with fewer the least-squares wrench error, which ρ ≫ 1 only approaches
        (its ‖u − u_ref‖² term still pulls). If the step leaves the box the active set was
        not exact and None is returned (the solver's answer stands)."""
        margin = 1e-9
        free = ((u > lo + margin) & (u < hi - margin)).astype(float)
        if not free.any():
            return None
        b = at * free                      # the fixed cables' columns zeroed
        base = free * ref + (1.0 - free) * u
        r = w - at.dot(base)
        btb = b.T.dot(b)
        btb[self._diag] += 1e-9 * float(btb.trace()) + 1e-12
        delta = _spd_solve(btb, b.T.dot(r))
        if delta is None:
            return None
        out = base + delta * free
        if float((out - lo).min()) < -margin or float((hi - out).min()) < -margin:
            # The active set was not exact: the minimum-norm step from u itself instead.
            delta = _spd_solve(btb, b.T.dot(w - at.dot(u)))
            if delta is None:
                return None
            out = u + delta * free
        return np.minimum(np.maximum(out, lo, out=out), hi, out=out)

    def _least_squares(self, at: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                       ref: np.ndarray) -> np.ndarray | None:
        """The minimum-error stage for a wrench the first stage could not meet:
        min ‖Aᵀu − w‖² + ε‖u − u_ref‖² on the box, ε = 1e-8 (a tie-breaker only), by daqp's
        active set (exact; the penalty QP's ρ = 1e4 would still trade error for ‖u − u_ref‖)."""
        h = at.T.dot(at)
        h[self._diag] += 1e-8
        h *= 2.0
        f = -2.0 * (at.T.dot(w) + 1e-8 * ref)
        x, _, flag, _ = daqp.solve(h, f, self._daqp_a, hi.copy(), lo.copy(), self._daqp_sense)
        if flag < 0:
            return None
        x = np.array(x)
        return np.minimum(np.maximum(x, lo, out=x), hi, out=x)

    def _solve_osqp(self, at: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    ref: np.ndarray) -> tuple[np.ndarray, int, str]:
        solver = self._osqp
        assert solver is not None
        n = self.n
        self._ax_block[:, :N_DOF] = at.T
        self._l[:N_DOF] = w
        self._u[:N_DOF] = w
        self._l[N_DOF:] = lo
        self._u[N_DOF:] = hi
        self._q[:n] = -2.0 * ref
        # The extension's own calls: the Python wrapper's update()/solve() add ~100 µs per
        # cycle (bound clamping, a results namespace) for nothing we need. osqp 1.x API.
        core = solver._solver
        core.update_data_vec(q=self._q, l=self._l, u=self._u)
        core.update_data_mat(P_x=None, P_i=None, A_x=self._ax, A_i=None)
        core.solve()
        info = core.info
        x = np.array(core.solution.x[:n])
        if not math.isfinite(float(x.sum())):
            return np.clip(ref, lo, hi), int(info.iter), str(info.status)
        return x, int(info.iter), str(info.status)

    def _solve_daqp(self, at: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    ref: np.ndarray) -> tuple[np.ndarray, int, str]:
        """daqp's own call (dual active set, exact): the slack eliminated, the same QP reads
        min ρ‖Aᵀu − w‖² + ‖u − u_ref‖², H = 2(ρ·A·Aᵀ + E), f = −2(ρ·A·w + u_ref), box only."""
        h = self._eye2 + (2.0 * self.rho) * at.T.dot(at)
        f = -2.0 * (self.rho * at.T.dot(w) + ref)
        x, _, flag, info = daqp.solve(h, f, self._daqp_a, hi.copy(), lo.copy(),
                                      self._daqp_sense)
        x = np.array(x)
        iters = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        if flag < 0 or not math.isfinite(float(x.sum())):
            return np.minimum(np.maximum(ref, lo), hi), iters, f"daqp exit flag {flag}"
        return x, iters, "solved"

    def _solve_closed_form(self, at: np.ndarray, w: np.ndarray, lo: np.ndarray,
                           hi: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, int, str]:
        u = ref.copy()
        free = self.active.copy()
        fixed_wrench = np.zeros(N_DOF)
        u[~free] = 0.0
        for fixed in range(self.n - N_DOF + 1):
            b = at[:, free]
            rhs = w - fixed_wrench - b.dot(ref[free])
            y = _spd_solve(b.dot(b.T), rhs)
            if y is None:
                break
            uf = ref[free] + b.T.dot(y)
            u[free] = uf
            below = lo[free] - uf
            above = uf - hi[free]
            viol = np.maximum(below, above)
            worst = int(np.argmax(viol))
            if viol[worst] <= 0.0:
                return u, fixed, "solved"
            if int(free.sum()) <= N_DOF:
                break
            idx = np.flatnonzero(free)[worst]
            u[idx] = lo[idx] if below[worst] > 0.0 else hi[idx]
            fixed_wrench += at[:, idx] * u[idx]
            free[idx] = False
        return u, self.n - N_DOF, "no feasible closed-form solution"


def _spd_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """x with a·x = b for a symmetric positive definite a (LAPACK dposv: np.linalg.solve
    costs ~5× more for 6×6); None when a is not positive definite."""
    _, x, info = _dposv(a, b)
    return x if info == 0 else None

