"""Task-space dynamics of the end-effector in the pose coordinates X = [x, y, z, rx, ry, rz]
(eq. 25): w = M(X)·Ẍ + C(X, Ẋ)·Ẋ − G − D, with w = Aᵀu the cable wrench in frame B.

The model (eqs. 23–24, Newton–Euler of a rigid body; the cables are massless):

* Euler rates → angular velocity (frame B): ω = T(α)·α̇ with α = [rx, ry, rz] and T's columns
  Rz Ry e_x, Rz e_y, e_z (docs/conventions.md), hence ω̇ = T·α̈ + Ṫ·α̇. With the twist
  ν = [ẋ; ω] = H·Ẋ, H = diag(E3, T), the acceleration is ν̇ = H·Ẍ + Ḣ·Ẋ.
* The inertia about the centre of mass, rotated to frame B: I_B = R·I_P·Rᵀ.
* The wrench stays in frame B with moments about O_P (the structure matrix's convention); it is
  *not* mapped to Euler-angle "generalised forces" by Tᵀ, so M is not symmetric:

      M(X)    = M_ν · H,                      M_ν = [[m E3, −m[c×]], [m[c×], I_B − m[c×][c×]]]
      C(X,Ẋ)  = M_ν · Ḣ + B(ω) · H,           B(ω) = [[0, −m[ω×][c×]], [0, [ω×]I_B − m[c×][ω×][c×]]]
      G       = [m g; m c × g]

  with c = R·c_P the centre-of-mass offset from O_P in frame B (``robot.center_of_mass``). With
  c = 0 these reduce to the paper's M = diag(m E3, I·T) and C = [[0, 0], [0, I·Ṫ + [ω×]I·T]]
  (eq. 25 as printed, M = diag(mE, I), C = diag(0, [ω×]I), is the same law written in ν; the
  T and Ṫ factors appear because X holds Euler angles).
* D (external wrench, the disturbance of eq. 25) is not modelled here: `required_wrench`
  returns the wrench for D = 0.

The arithmetic is one numba kernel (`terms_into`) on the kinematics kernels' R, T and Ṫ
(controller/kinematics.py), with preallocated outputs and scratch: the controller calls it once
per cycle without allocating.
"""

from __future__ import annotations

import math

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller import kinematics as kin
from numba import njit


@njit(cache=True)
def _mat3_vec(a: np.ndarray, v0: float, v1: float, v2: float, out: np.ndarray) -> None:
    for i in range(3):
        out[i] = a[i, 0] * v0 + a[i, 1] * v1 + a[i, 2] * v2


@njit(cache=True)
def _mat3_mul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@njit(cache=True)
def _cross_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    a0, a1, a2, b0, b1, b2 = a[0], a[1], a[2], b[0], b[1], b[2]
    out[0] = a1 * b2 - a2 * b1
    out[1] = a2 * b0 - a0 * b2
    out[2] = a0 * b1 - a1 * b0


@njit(cache=True)
def terms_into(mass: float, inertia_p: np.ndarray, com_p: np.ndarray, weight: np.ndarray,
               pose: np.ndarray, rate: np.ndarray, mm: np.ndarray, c_term: np.ndarray,
               g_term: np.ndarray, work: np.ndarray, vec: np.ndarray) -> None:
    """M (6, 6), C·Ẋ (6,) and G (6,) of eq. (25) at (X, Ẋ) into ``mm``, ``c_term``,
    ``g_term`` (module docstring); ``work`` (7, 3, 3) and ``vec`` (8, 3) are scratch."""
    r, t, tdot, ib, cx, rot_block, tmp = (work[0], work[1], work[2], work[3], work[4],
                                          work[5], work[6])
    tdot_rate, omega, c, iw, wxc, centripetal, cross, weight_moment = (
        vec[0], vec[1], vec[2], vec[3], vec[4], vec[5], vec[6], vec[7])
    kin.rotation_into(pose[3], pose[4], pose[5], r)
    kin.euler_rate_into(pose[4], pose[5], t)
    kin.euler_rate_dot_into(pose[4], pose[5], rate[4], rate[5], tdot)
    drx, dry, drz = rate[3], rate[4], rate[5]
    _mat3_vec(tdot, drx, dry, drz, tdot_rate)        # Ṫ·α̇
    _mat3_vec(t, drx, dry, drz, omega)               # ω = T·α̇
    _mat3_mul(r, inertia_p, tmp)                     # I_B = R·I_P·Rᵀ
    for i in range(3):
        for j in range(3):
            ib[i, j] = tmp[i, 0] * r[j, 0] + tmp[i, 1] * r[j, 1] + tmp[i, 2] * r[j, 2]
    _mat3_vec(r, com_p[0], com_p[1], com_p[2], c)    # c = R·c_P
    kin.skew_into(c, cx)
    _mat3_mul(cx, cx, tmp)
    for i in range(3):
        for j in range(3):
            rot_block[i, j] = ib[i, j] - mass * tmp[i, j]
    _mat3_mul(cx, t, tmp)
    for i in range(3):
        for j in range(3):
            mm[i, j] = mass if i == j else 0.0
            mm[i, 3 + j] = -mass * tmp[i, j]
            mm[3 + i, j] = mass * cx[i, j]
    _mat3_mul(rot_block, t, tmp)
    for i in range(3):
        for j in range(3):
            mm[3 + i, 3 + j] = tmp[i, j]
    _mat3_vec(ib, omega[0], omega[1], omega[2], iw)
    _cross_into(omega, c, wxc)
    _cross_into(omega, wxc, centripetal)
    for i in range(3):
        centripetal[i] *= mass                         # m ω×(ω×c)
    _cross_into(c, tdot_rate, cross)
    for i in range(3):
        c_term[i] = -mass * cross[i] + centripetal[i]
    _mat3_vec(rot_block, tdot_rate[0], tdot_rate[1], tdot_rate[2], tmp[0])
    _cross_into(omega, iw, tmp[1])
    _cross_into(c, centripetal, tmp[2])
    for i in range(3):
        c_term[3 + i] = tmp[0, i] + tmp[1, i] + tmp[2, i]
    _cross_into(c, weight, weight_moment)
    for i in range(3):
        g_term[i] = weight[i]
        g_term[3 + i] = weight_moment[i]


class TaskSpaceDynamics:
    """M, C·Ẋ and G of eq. (25) for one robot; ``mass_scale`` scales mass and inertia together
    (a payload heavier than the model, for plants and robustness tests)."""

    def __init__(self, robot: RobotConfig, mass_scale: float = 1.0) -> None:
        if not (math.isfinite(mass_scale) and mass_scale > 0.0):
            raise ValueError(f"mass_scale: must be a positive finite number, got {mass_scale!r}")
        self.robot = robot
        self.mass = float(robot.mass) * mass_scale
        self.inertia_p = np.array(robot.inertia, dtype=float) * mass_scale
        self.com_p = np.array(robot.center_of_mass, dtype=float)
        self.gravity = np.array(robot.gravity, dtype=float)
        self.weight = self.mass * self.gravity
        self.work = np.empty((7, 3, 3))   # `terms_into`'s scratch
        self.vec = np.empty((8, 3))

    def terms_into(self, pose: np.ndarray, pose_rate: np.ndarray, mm: np.ndarray,
                   c_term: np.ndarray, g_term: np.ndarray) -> None:
        """M, C·Ẋ and G of eq. (25) at (X, Ẋ) into preallocated float64 arrays (6, 6), (6,),
        (6,): the hot path's form."""
        terms_into(self.mass, self.inertia_p, self.com_p, self.weight, pose, pose_rate, mm,
                   c_term, g_term, self.work, self.vec)

    def terms(self, pose: np.ndarray, pose_rate: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M (6, 6), c_term = C·Ẋ (6,), g_term = G (6,)) of eq. (25) at (X, Ẋ)."""
        mm, c_term, g_term = np.empty((6, 6)), np.empty(6), np.empty(6)
        self.terms_into(np.array(pose, dtype=float), np.array(pose_rate, dtype=float), mm,
                        c_term, g_term)
        return mm, c_term, g_term

    def required_wrench(self, pose: np.ndarray, pose_rate: np.ndarray,
                        pose_acc: np.ndarray) -> np.ndarray:
        """w = M·Ẍ + C·Ẋ − G (eq. 25 with D = 0): the cable wrench Aᵀu the motion needs."""
        mm, c_term, g_term = self.terms(pose, pose_rate)
        return mm.dot(pose_acc) + c_term - g_term

    def coriolis_matrix(self, pose: np.ndarray, pose_rate: np.ndarray) -> np.ndarray:
        """C(X, Ẋ) (6, 6) itself, for analysis (the hot path uses C·Ẋ from `terms`)."""
        rx, ry, rz = (float(v) for v in pose[3:6])
        r = kin.rotation(rx, ry, rz)
        t = kin.euler_rate_into(ry, rz, np.empty((3, 3)))
        tdot = kin.euler_rate_dot_into(ry, rz, float(pose_rate[4]), float(pose_rate[5]),
                                       np.empty((3, 3)))
        omega = t @ pose_rate[3:6]
        ib = r @ self.inertia_p @ r.T
        m = self.mass
        cxm = kin.skew_into(r @ self.com_p, np.empty((3, 3)))
        wx = kin.skew_into(omega, np.empty((3, 3)))
        rot_block = ib - m * (cxm @ cxm)
        out = np.zeros((6, 6))
        out[:3, 3:] = (-m * cxm) @ tdot - m * (wx @ cxm) @ t
        out[3:, 3:] = rot_block @ tdot + (wx @ ib - m * (cxm @ wx @ cxm)) @ t
        return out

    def static_wrench(self, pose: np.ndarray) -> np.ndarray:
        """−G: the wrench that holds the platform still at ``pose``."""
        return self.required_wrench(pose, np.zeros(6), np.zeros(6))
