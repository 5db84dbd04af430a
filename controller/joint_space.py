"""Joint-space control of the cable lengths: a PID on each cable's length error with a model
feed-forward — the alternative to the paper's task-space SMC that needs no forward kinematics.

Per cable i, with the desired lengths L_d = IK(X_d) (eq. 2) and their rates
L̇_d = J_X(X_d)·Ẋ_d (the pose Jacobian of `RobotModel.pose_jacobian`):

    e_i  = L_i − L_d,i                       (a cable longer than wanted must pull harder)
    u_i  = u_ff,i + kp·e_i + kd·(L̇_i − L̇_d,i) + ki·∫e_i dt,   clipped to [u_min, u_max]
    u_ff = the tension distribution (controller/tension.py) of the wrench the reference needs,
           M(X_d)·Ẍ_d + C(X_d, Ẋ_d)·Ẋ_d − G(X_d) (eq. 25 at the reference, D = 0), or of the
           gravity wrench alone with ``inertial=False``

L̇ is the filtered difference of the measured lengths (the dirty derivative s/(τs + 1) of
controller/velocity.py, τ = 1/(2π·cutoff_hz)). The integral is clamped so that its tension
stays within ±``integral_limit_n`` (anti-windup: with eight cables for six degrees of freedom
the measured lengths are never exactly consistent, and unbounded integrators would pull the
cables against each other to their limits).

In task space the PD part acts as the stiffness Jᵀ·kp·J and the damping Jᵀ·kd·J; for the
prototype at home Σ e_z,i² ≈ 3.6, so kp = 3000 N/m gives ~1.1e4 N/m of heave stiffness,
about the paper's SMC gains at Ce = 25, Q = 20 (M·Ce·(Q + K/Δ) ≈ 1.0e4 N/m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.model import RobotModel
from cdrpr.controller.tension import TensionDistributor


@dataclass(frozen=True)
class JointGains:
    """PID gains on each cable's length error (the same for every cable)."""

    kp: float = 3000.0               # N/m
    kd: float = 250.0                # N·s/m
    ki: float = 6000.0               # N/(m·s)
    integral_limit_n: float = 15.0   # |ki·∫e| bound per cable (N)
    cutoff_hz: float = 20.0          # the length-rate filter's cut-off (Hz)
    inertial: bool = True            # feed-forward M·Ẍ_d + C·Ẋ_d besides gravity

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "ki", "integral_limit_n", "cutoff_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"JointGains.{name}: must be a finite number >= 0, got {v!r}")
        if self.cutoff_hz <= 0.0:
            raise ValueError(f"JointGains.cutoff_hz: must be > 0 Hz, got {self.cutoff_hz!r}")


class JointSpaceController:
    """The length PID of the module docstring; a `TensionLaw` of controller/loop.py."""

    def __init__(self, robot: RobotConfig, gains: JointGains, dt: float,
                 distributor: TensionDistributor, *,
                 dynamics: TaskSpaceDynamics | None = None) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt: must be a positive finite period in seconds, got {dt!r}")
        if not gains.cutoff_hz < 0.5 / dt:
            raise ValueError(f"JointGains.cutoff_hz: must be below Nyquist {0.5 / dt:g} Hz, "
                             f"got {gains.cutoff_hz!r}")
        self.robot = robot
        self.gains = gains
        self.dt = float(dt)
        self.model = RobotModel(robot)
        self.dynamics = dynamics if dynamics is not None else TaskSpaceDynamics(robot)
        self.distributor = distributor
        self.u_min = np.array(robot.tension_min, dtype=float)
        self.u_max = np.array(robot.tension_max, dtype=float)
        n = self.model.n_cables
        self._alpha = math.exp(-2.0 * math.pi * gains.cutoff_hz * dt)
        self._rate_gain = (1.0 - self._alpha) / dt
        self._i_limit = (gains.integral_limit_n / gains.ki) if gains.ki > 0.0 else 0.0
        self._previous = np.zeros(n)
        self._rate = np.zeros(n)
        self.integral = np.zeros(n)       # ∫e dt (m·s)
        self.error = np.zeros(n)          # e = L − L_d (m), last cycle
        self.feedforward = np.zeros(n)    # u_ff (N), last cycle
        self._u = np.zeros(n)
        self._started = False

    def reset(self, lengths: np.ndarray) -> None:
        """Start at rest at ``lengths``: no rate, no integral."""
        self._previous[:] = lengths
        self._rate[:] = 0.0
        self.integral[:] = 0.0
        self._started = True

    def update(self, desired: np.ndarray, desired_rate: np.ndarray, desired_acc: np.ndarray,
               lengths: np.ndarray) -> np.ndarray:
        """The bounded tensions (n,) for this cycle's reference and measured ``lengths``."""
        g = self.gains
        if not self._started:
            self.reset(lengths)
        state = self.model.cable_state(desired)
        jx = self.model.pose_jacobian(desired, state)
        rate_d = jx @ desired_rate
        self._rate *= self._alpha
        self._rate += self._rate_gain * (lengths - self._previous)
        self._previous[:] = lengths
        e = lengths - state.lengths
        self.error[:] = e
        if g.ki > 0.0:
            self.integral += self.dt * e
            np.clip(self.integral, -self._i_limit, self._i_limit, out=self.integral)
        if g.inertial:
            mm, c_term, g_term = self.dynamics.terms(desired, desired_rate)
            wrench = mm @ desired_acc + c_term - g_term
        else:
            wrench = self.dynamics.static_wrench(desired)
        at = self.model.structure_matrix(state)
        self.feedforward[:] = self.distributor.solve(at, wrench).tensions
        u = self._u
        u[:] = self.feedforward + g.kp * e + g.kd * (self._rate - rate_d) + g.ki * self.integral
        np.clip(u, self.u_min, self.u_max, out=u)
        return u
