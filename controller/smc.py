"""Task-space sliding-mode control (eqs. 26–35) with an integral disturbance estimate.

The law, in the pose coordinates X = [x, y, z, rx, ry, rz] (Euler rates, docs/conventions.md):

    e  = Xd − X̂            (angles: the Euler-angle difference wrapped to (−π, π])
    S  = ė + φ(e)           (eq. 26, ė = Ẋd − X̂̇; φ(e) = Ce·e as the paper, or below)
    Ṡ  = −K·sat(S/Δ) − Q·S  (the exponential reaching law, eq. 28 with eq. 35's boundary layer)
    w  = M(X̂)·(Ẍd + φ′(e)·ė + K·sat(S/Δ) + Q·S) + C(X̂, X̂̇)·X̂̇ − G − Dc (eq. 30 solved for w)
    Dc = D2 − D1·sat(S/Δ),  D1 = (D_U − D_L)/2,  D2 = (D_U + D_L)/2        (eqs. 32–34)

Substituting w into the plant M·Ẍ + C·Ẋ − G − D = w (eq. 25) gives
Ṡ = −K·sat − Q·S − M⁻¹(D − Dc); with D_L ≤ D ≤ D_U every component of D − Dc has the sign of
S outside the boundary layer, so V = ½SᵀS decreases (eq. 31; the paper's printed signs are
garbled in the OCR, these are the ones that make V̇ < 0).

sat: the OCR of eq. 35 reads "1 if s > Δ, s/Δ if |s| ≤ Δ, −1 if s < −Δ", i.e. sat(s/Δ) with the
unit saturation: continuous at ±Δ and bounded by 1 so K keeps its meaning of a maximal
reaching acceleration. That is what is implemented (also for Dc's switching term).

Approach to a large error (``approach_acc`` a, ``approach_speed`` v; 0 turns each off): on
S = 0 the paper's surface asks for the speed Ce·|e|, which bounded cables cannot brake in
time for a large error (a 0.15 m heave step at Ce = 30: 4.5 m/s, against ≈ 5 m/s² of
braking). φ(e) = sign(e)·ψ(|e|) with ψ = Ce·|e| up to |e| = a/Ce², then the braking curve
ψ = √(2a(|e| − a/(2Ce²))) (C¹ at the join), and ψ ≤ v; φ′ = dψ/d|e| (0 where capped). On
S = 0 the platform then closes a large error at most at v and decelerates at most at a;
inside |e| ≤ a/Ce² (4.4 mm for the default's translations) the law is the paper's.

Orientation error: the plain Euler-angle difference. The whole law lives in Euler coordinates
(M and C carry T and Ṫ), so e, ė = Ẋd − X̂̇ and S are consistent: S = 0 means every Euler-angle
error decays as e^(−Ce·t), exactly. The rotation-vector error T⁻¹·log(Rd·R̂ᵀ) agrees to first
order but is not the derivative partner of ė. The workspace keeps |ry| ≤ 0.45 rad, far from
T's singularity at |ry| = π/2.

Disturbance estimate (payload uncertainty): with the estimate on, the centre D2 is replaced by
an online estimate D̂ of the disturbance wrench, the integral of S scaled to a wrench,

    D̂ ← clip(D̂ − dt·λ·g·S, D_L, D_U),   g = M₀·(Q + K/Δ) + D1/Δ,   Dc = D̂ − D1·sat(S/Δ)

with λ = ``estimator_gain`` (1/s) and M₀ = [m, m, m, Ixx, Iyy, Izz] of the model. g is the
wrench the law returns per unit of S inside the boundary layer, so the estimate is a PI action
on S whose integral zero sits at λ whatever the gains: per axis the closed loop is
M₀·Ṡ = −g·S + (D − D̂), D̂̇ = −λ·g·S, i.e. s² + (g/M₀)·s + λ·g/M₀, and a constant disturbance
decays with a time constant ≈ 1/λ. The clip keeps Dc within eqs.
32–34's bounds; `freeze_integrator` holds D̂ (the supervisor does so during faults).

Saturation (anti-windup by conditional integration): when the tension distribution cannot
produce w (bounded cables; the closest feasible wrench is commanded instead), the loop passes
the shortfall r = w − Aᵀu to `note_saturation`. The next cycle's D̂ step on axis i is skipped
when it would grow that axis's shortfall (r_i·S_i > 0: the step adds λ·g·S_i·dt to w_i);
steps that reduce it still run, so the estimate neither winds up during a saturated reaching
phase nor sticks. Likewise D̂ holds while an axis approaches a large error on the braking
curve or at the speed cap below (|e| > a/Ce², or ψ capped): the reaching transient of a
step is no disturbance (the default's 150 mm heave step drove D̂_z to its −60 N bound in
0.1 s before). Nothing is lost in steady
state: a disturbance D̂ can cancel (|D| ≤ D_U) leaves, without D̂, a sag of at most
D_U/(g·Ce), inside a/Ce² when D_U ≤ g·a/Ce (z of the default: 60 N against 69 N). D̂ is the
only integrator of the law. Without
the estimate a payload 20 % heavier than the model leaves S = 0.2·m·g/g_z and a sag e = S/Ce
in steady state (8.6 mm with the paper's heave-step gains); with it the sag goes to zero.
Off, the law is the paper's (D̂ ≡ D2).
"""

from __future__ import annotations

import math

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.control_config import SmcGains
from cdrpr.controller.dynamics import TaskSpaceDynamics, terms_into
from numba import njit

_TWO_PI = 2.0 * math.pi


@njit(cache=True)
def _law_into(desired: np.ndarray, desired_rate: np.ndarray, desired_acc: np.ndarray,
              pose: np.ndarray, pose_rate: np.ndarray, axes: np.ndarray, estimate: bool,
              integrate: bool, excess: np.ndarray, disturbance: np.ndarray, error: np.ndarray,
              sliding: np.ndarray, compensation: np.ndarray, acc: np.ndarray) -> None:
    """e, S, D̂ (in place when integrating), Dc and the acceleration term
    Ẍd + φ′(e)·ė + K·sat(S/Δ) + Q·S per axis (the module docstring's law), in that order.
    ``axes`` (6, 12): per axis Ce, K, Q, 1/Δ, D1, D2, the estimate's step, D_L, D_U, the
    braking curve's knee a/Ce², a and the speed cap v; ``excess`` the last cycle's wrench
    shortfall r (conditional integration: D̂ steps only where r_i·S_i ≤ 0)."""
    pi = math.pi
    for i in range(6):
        ce, k, q, inv_d = axes[i, 0], axes[i, 1], axes[i, 2], axes[i, 3]
        d1, d2, step, lo, hi = axes[i, 4], axes[i, 5], axes[i, 6], axes[i, 7], axes[i, 8]
        ei = desired[i] - pose[i]
        if i >= 3 and (ei > pi or ei <= -pi):   # wrap the angle differences to (−π, π]
            ei = ei - _TWO_PI * math.floor((ei + pi) / _TWO_PI)
        knee, a_lim, v_lim = axes[i, 9], axes[i, 10], axes[i, 11]
        edot = desired_rate[i] - pose_rate[i]
        mag = abs(ei)
        linear = mag <= knee
        if linear:                           # the paper's straight surface
            psi, slope = ce * mag, ce
        else:                                # the braking curve
            psi = math.sqrt(2.0 * a_lim * (mag - 0.5 * knee))
            slope = a_lim / psi
        if psi > v_lim:                      # the approach speed cap
            psi, slope, linear = v_lim, 0.0, False
        si = edot + math.copysign(psi, ei)
        ui = si * inv_d
        if ui < -1.0:
            ui = -1.0
        if ui > 1.0:
            ui = 1.0
        if estimate:
            di = disturbance[i]
            # conditional integration: in the linear zone, not winding up a saturation
            if integrate and linear and excess[i] * si <= 0.0:
                di = di - step * si
                if di < lo:
                    di = lo
                if di > hi:
                    di = hi
                disturbance[i] = di
            compensation[i] = di - d1 * ui
        else:
            compensation[i] = d2 - d1 * ui
        error[i] = ei
        sliding[i] = si
        acc[i] = desired_acc[i] + slope * edot + k * ui + q * si


@njit(cache=True)
def _update_into(desired: np.ndarray, desired_rate: np.ndarray, desired_acc: np.ndarray,
                 pose: np.ndarray, pose_rate: np.ndarray, axes: np.ndarray, estimate: bool,
                 integrate: bool, excess: np.ndarray, disturbance: np.ndarray, error: np.ndarray,
                 sliding: np.ndarray, compensation: np.ndarray, acc: np.ndarray, mass: float,
                 inertia_p: np.ndarray, com_p: np.ndarray, weight: np.ndarray, work: np.ndarray,
                 vec: np.ndarray, mm: np.ndarray, c_term: np.ndarray, g_term: np.ndarray,
                 out: np.ndarray) -> None:
    """One cycle of the law: `_law_into`, eq. (25)'s terms at (X̂, X̂̇) (`terms_into`), then
    w = M·acc + C·X̂̇ − G − Dc (eq. 30 solved for w) into ``out``."""
    _law_into(desired, desired_rate, desired_acc, pose, pose_rate, axes, estimate, integrate,
              excess, disturbance, error, sliding, compensation, acc)
    terms_into(mass, inertia_p, com_p, weight, pose, pose_rate, mm, c_term, g_term, work, vec)
    for i in range(6):
        m_acc = 0.0
        for j in range(6):
            m_acc += mm[i, j] * acc[j]
        out[i] = m_acc + c_term[i] - g_term[i] - compensation[i]


class SlidingModeController:
    """The controller of eqs. 26–35 for one robot; call `update` once per cycle."""

    def __init__(self, robot: RobotConfig, gains: SmcGains, dt: float,
                 disturbance_estimate: bool = True, dynamics: TaskSpaceDynamics | None = None
                 ) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt: must be a positive finite period in seconds, got {dt!r}")
        if not isinstance(gains, SmcGains):
            raise TypeError(f"gains: must be SmcGains, got {type(gains).__name__}")
        self.robot = robot
        self.gains = gains
        self.dt = float(dt)
        self.disturbance_estimate = bool(disturbance_estimate)
        self.dynamics = dynamics if dynamics is not None else TaskSpaceDynamics(robot)
        self._c_e = np.array(gains.c_e)
        self._k = np.array(gains.k)
        self._q = np.array(gains.q)
        self._inv_delta = 1.0 / np.array(gains.delta)
        self._d1 = gains.d1
        self._d2 = gains.d2
        self._d_lo = np.array(gains.d_lower)
        self._d_hi = np.array(gains.d_upper)
        m0 = np.array([robot.mass] * 3 + list(np.diag(robot.inertia)))
        slope = m0 * (self._q + self._k * self._inv_delta) + self._d1 * self._inv_delta
        self._est_step = self.dt * np.array(gains.estimator_gain) * slope
        # the law's per-cycle vectors and M, rows of one block (one argument for a compiled
        # caller, controller/control_law.py): r, D̂, e, S, Dc, the acceleration term, C·Ẋ, G,
        # w, then M (6 rows)
        self.block = np.zeros((15, 6))
        (self._excess, self.disturbance, self.error, self.sliding, self.compensation,
         self._acc, self._c_term, self._g_term, self._wrench) = self.block[:9]
        self._mm = self.block[9:]
        self.disturbance[:] = self._d2       # D̂ (the centre D2 when the estimate is off)
        self.compensation[:] = self._d2      # last Dc
        self._frozen = False
        # self._excess: the last cycle's wrench shortfall r = w − Aᵀu (0: met)
        self._saturated = False
        acc_lim = np.array(gains.approach_acc, dtype=float)
        # where the braking curve starts (|e| beyond it), inf when off
        knee = np.where(acc_lim > 0.0, acc_lim / np.maximum(self._c_e, 1e-300) ** 2, np.inf)
        speed = np.where(np.array(gains.approach_speed) > 0.0, gains.approach_speed, np.inf)
        # per axis: Ce, K, Q, 1/Δ, D1, D2, the estimate's step, D_L, D_U, the braking curve's
        # knee a/Ce², a and the speed cap v (`_law_into`)
        self._axes = np.ascontiguousarray(np.column_stack([
            self._c_e, self._k, self._q, self._inv_delta,
            np.broadcast_to(np.asarray(self._d1, dtype=float), (6,)),
            np.broadcast_to(np.asarray(self._d2, dtype=float), (6,)),
            self._est_step, self._d_lo, self._d_hi, knee, acc_lim, speed]))
        dyn = self.dynamics
        #: the task-space dynamics' arguments of `_update_into` (after ``block``'s vectors):
        #: a fused caller passes them with `block` (controller/control_law.py)
        self.dynamics_args = (dyn.mass, dyn.inertia_p, dyn.com_p, dyn.weight, dyn.work, dyn.vec)
        self._buffers = (self._excess, self.disturbance, self.error, self.sliding,
                         self.compensation, self._acc, *self.dynamics_args, self._mm,
                         self._c_term, self._g_term, self._wrench)

    def reset(self, pose: np.ndarray, disturbance: np.ndarray | None = None) -> None:
        """Forget the last cycle; the estimate restarts from ``disturbance`` (default D2)."""
        if np.shape(pose) != (6,):
            raise ValueError(f"pose: must have 6 entries, got shape {np.shape(pose)}")
        self.sliding[:] = 0.0
        self.error[:] = 0.0
        d = self._d2 if disturbance is None else np.asarray(disturbance, dtype=float)
        if d.shape != (6,):
            raise ValueError(f"disturbance: must have 6 entries, got shape {d.shape}")
        self.disturbance[:] = np.minimum(np.maximum(d, self._d_lo), self._d_hi)
        self.compensation[:] = self.disturbance
        self._frozen = False
        self._excess[:] = 0.0
        self._saturated = False

    def freeze_integrator(self, frozen: bool) -> None:
        """Hold (True) or release (False) the disturbance estimate."""
        self._frozen = bool(frozen)

    def note_saturation(self, shortfall: np.ndarray | None) -> None:
        """The wrench the last `update` asked for and the bounded tensions did not deliver,
        r = w − Aᵀu (6,), or None when it was met: the next update integrates D̂ only on the
        axes where that does not grow r (conditional integration, the module docstring)."""
        if shortfall is not None:
            self._excess[:] = shortfall
            self._saturated = True
        elif self._saturated:
            self._excess[:] = 0.0
            self._saturated = False

    @property
    def integrating(self) -> bool:
        """The disturbance estimate steps this cycle (on and not frozen)."""
        return self.disturbance_estimate and not self._frozen

    def update(self, desired: np.ndarray, desired_rate: np.ndarray, desired_acc: np.ndarray,
               pose: np.ndarray, pose_rate: np.ndarray) -> np.ndarray:
        """The wrench w (6,) in frame B, moments about O_P, for this cycle (eq. 30); the
        returned array is reused by the next call. ``sliding``, ``error`` and
        ``compensation`` are updated in place. Compiled kernels, no allocation."""
        estimate = self.disturbance_estimate
        _update_into(desired, desired_rate, desired_acc, pose, pose_rate, self._axes, estimate,
                     estimate and not self._frozen, *self._buffers)
        return self._wrench

    @property
    def wrench(self) -> np.ndarray:
        """The last wrench w (`update`'s result, a row of `block`)."""
        return self._wrench
