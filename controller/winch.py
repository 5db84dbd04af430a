"""Drive torques from cable tensions: τ = r·u (the wrench distribution's tensions at the drum),
plus, optionally, a feed-forward of the winch's own friction and rotor inertia along the
reference, so the cable — not the motor — carries the commanded tension.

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
from cdrpr.controller.config import RobotConfig


class WinchTorques:
    """Tensions → drive torques, with the feed-forward along the reference when enabled."""

    def __init__(self, robot: RobotConfig, dt: float) -> None:
        self.radius = robot.drum_radius
        f = robot.winch_friction
        self.enabled = f.feedforward
        self._viscous = f.viscous_friction / self.radius
        self._coulomb = f.coulomb_friction
        self._inertia = f.rotor_inertia / self.radius
        self._inv_band = 1.0 / (self.radius * f.friction_velocity_band)
        self._dt = dt
        self._tau_min = np.asarray(robot.tension_min) * self.radius
        self._tau_max = np.asarray(robot.tension_max) * self.radius
        self._prev_rate: list[float] | None = None   # −L̇_d of the previous call
        self._twist = np.zeros(6)
        self.feedforward = np.zeros(len(robot.tension_min))

    def reset(self) -> None:
        self._prev_rate = None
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
        v = desired_rate.tolist()
        cy, sy = math.cos(desired[4]), math.sin(desired[4])
        cz, sz = math.cos(desired[5]), math.sin(desired[5])
        twist = self._twist
        twist[:3] = desired_rate[:3]
        twist[3] = cz * cy * v[3] - sz * v[4]          # ω = T(θ)·θ̇, rotation.euler_rate_matrix
        twist[4] = sz * cy * v[3] + cz * v[4]
        twist[5] = -sy * v[3] + v[5]
        rate = (twist @ at).tolist()                     # −L̇_d
        prev = self._prev_rate
        dt = self._dt if steps == 1 else steps * self._dt
        self._prev_rate = rate
        c, inv_band = self._coulomb, self._inv_band
        viscous, inertia, tanh = self._viscous, self._inertia, math.tanh
        if prev is None:
            self.feedforward[:] = [viscous * r + c * tanh(r * inv_band) for r in rate]
            return
        self.feedforward[:] = [viscous * r + c * tanh(r * inv_band) + inertia * (r - p) / dt
                               for r, p in zip(rate, prev, strict=True)]

    def torques(self, tensions: np.ndarray, out: np.ndarray) -> np.ndarray:
        """τ = r·u + feed-forward, kept within r·[u_min, u_max] (the drives' torque window
        that the codec enforces)."""
        np.multiply(tensions, self.radius, out=out)
        if self.enabled:
            out += self.feedforward
            np.minimum(np.maximum(out, self._tau_min, out=out), self._tau_max, out=out)
        return out
