"""The winch's own friction and rotor inertia along the reference, as a drive-torque
feed-forward (τ = r·u + it, formed and limited by the command gate, controller/gate.py), so the
cable — not the motor — carries the commanded tension.

The winch, in cable units (L_w paid out, positive torque reels in):
    (J/r)·L̈_w = r·T − τ − (b/r)·L̇_w − τ_c·tanh(L̇_w / (r·v_band))
so the torque that leaves tension T = u in the cable is
    τ = r·u − (b/r)·L̇ − τ_c·tanh(L̇ / (r·v_band)) − (J/r)·L̈.
L̇ and L̈ are the reference's cable rates (from the desired pose), not the measured ones:
the 0.1 mm encoder quantum at 200 Hz is 2 cm/s of length-rate noise, which would flip the
Coulomb term at rest. Without the feed-forward a reeling-in winch (L̇ < 0) with 0.1 N·m of
Coulomb friction leaves 3.3 N less in the cable than commanded: near u_min a cable goes
slack and the platform loses a constraint (the paper blames friction for its worst errors).
"""

from __future__ import annotations

import math

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller import kinematics as kin
from numba import njit


@njit(cache=True)
def _feedforward_into(at: np.ndarray, desired: np.ndarray, desired_rate: np.ndarray,
                      coefficients: np.ndarray, dt: float, have_previous: bool,
                      t_scratch: np.ndarray, rate: np.ndarray, out: np.ndarray) -> None:
    """−L̇_d = (Aᵀ)ᵀ·[ẋ_d; T(θ_d)·θ̇_d] into ``rate`` (holding the previous call's on entry)
    and the friction and inertia feed-forward into ``out``; ``coefficients`` = [b/r, τ_c,
    J/r, 1/(r·v_band)]."""
    viscous, coulomb, inertia, inv_band = (coefficients[0], coefficients[1], coefficients[2],
                                           coefficients[3])
    t = kin.euler_rate_into(desired[4], desired[5], t_scratch)
    v3, v4, v5 = desired_rate[3], desired_rate[4], desired_rate[5]
    w3 = t[0, 0] * v3 + t[0, 1] * v4 + t[0, 2] * v5
    w4 = t[1, 0] * v3 + t[1, 1] * v4 + t[1, 2] * v5
    w5 = t[2, 0] * v3 + t[2, 1] * v4 + t[2, 2] * v5
    for i in range(at.shape[1]):
        r = (desired_rate[0] * at[0, i] + desired_rate[1] * at[1, i] + desired_rate[2] * at[2, i]
             + w3 * at[3, i] + w4 * at[4, i] + w5 * at[5, i])
        ff = viscous * r + coulomb * math.tanh(r * inv_band)
        if have_previous:
            ff += inertia * (r - rate[i]) / dt
        out[i] = ff
        rate[i] = r


class WinchTorques:
    """The feed-forward (``feedforward``, N·m per drive) along the reference when enabled."""

    def __init__(self, robot: RobotConfig, dt: float) -> None:
        self.radius = float(robot.drum_radius)
        f = robot.winch_friction
        self.enabled = bool(f.feedforward)
        # b/r, τ_c, J/r, 1/(r·v_band) (`_feedforward_into`)
        self._coefficients = np.array([f.viscous_friction / self.radius, f.coulomb_friction,
                                       f.rotor_inertia / self.radius,
                                       1.0 / (self.radius * f.friction_velocity_band)])
        self._dt = float(dt)
        n = len(robot.tension_min)
        self._rate = np.zeros(n)        # −L̇_d of the previous call
        self._have_rate = False
        self._t = np.zeros((3, 3))      # T(θ_d), scratch
        self.feedforward = np.zeros(n)

    def reset(self) -> None:
        self._have_rate = False
        self.feedforward[:] = 0.0

    def update_reference(self, at: np.ndarray, desired: np.ndarray, desired_rate: np.ndarray,
                         steps: int = 1) -> None:
        """The feed-forward for this cycle's reference (call once per cycle while tracking),
        ``steps`` periods after the previous call (more than 1 after a stall skipped cycles).

        L̇_d = J_X·Ẋ_d = J_t·[ẋ_d; ω_d] = −(Aᵀ)ᵀ·[ẋ_d; ω_d] with ω_d = T(θ_d)·θ̇_d (eq. 2's
        J_X = J_t·diag(I, T), `RobotModel.pose_jacobian`). ``at`` is this cycle's structure
        matrix at the estimated pose — the one the distribution uses — not at the reference:
        while tracking the two poses are within a millimetre, which moves the unit vectors by
        ~10⁻³ relative, far below what a friction feed-forward can feel, and it spares the
        reference pose its own IK and Jacobian every cycle."""
        if not self.enabled:
            return
        _feedforward_into(at, desired, desired_rate, *self.call_args(steps))

    def call_args(self, steps: int) -> tuple[np.ndarray, float, bool, np.ndarray, np.ndarray,
                                             np.ndarray]:
        """`_feedforward_into`'s arguments after the reference, for this cycle's call
        ``steps`` periods after the previous one — `update_reference`'s, or a fused caller's
        (controller/control_law.py) when `enabled`: the call counts as made."""
        dt = self._dt if steps == 1 else steps * self._dt
        have = self._have_rate
        self._have_rate = True
        return self._coefficients, dt, have, self._t, self._rate, self.feedforward
