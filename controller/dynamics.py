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

Pure: no state between calls. Hot-path code uses ``ndarray.dot`` and a scalar cross product:
for 3-vectors ``np.cross`` and ``@`` cost several times more.
"""

from __future__ import annotations

import math

import numpy as np
from cdrpr.controller.config import RobotConfig
from cdrpr.controller.rotation import euler_rate_matrix_dot


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors (np.cross costs ~40 µs per call; this ~1 µs)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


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
        self.has_offset = bool(np.any(self.com_p != 0.0))
        self._weight = self.mass * self.gravity

    # -- pieces ---------------------------------------------------------------------------

    @staticmethod
    def _trig(pose: np.ndarray) -> tuple[float, float, float, float, float, float]:
        rx, ry, rz = pose[3:6].tolist()
        return math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)

    def _frames(self, pose: np.ndarray, rate: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """R, T, Ṫ·α̇, ω and I_B at (pose, rate)."""
        cx, sx, cy, sy, cz, sz = self._trig(pose)
        r = np.array([
            [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
            [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
            [-sy, cy * sx, cy * cx],
        ])
        t = np.array([[cz * cy, -sz, 0.0], [sz * cy, cz, 0.0], [-sy, 0.0, 1.0]])
        drx, dry, drz = rate[3:6].tolist()
        # Ṫ·α̇ (controller/rotation.py's euler_rate_matrix_dot applied to α̇), written out.
        tdot_rate = np.array([
            (-sz * drz * cy - cz * sy * dry) * drx - cz * drz * dry,
            (cz * drz * cy - sz * sy * dry) * drx - sz * drz * dry,
            -cy * dry * drx,
        ])
        omega = t.dot(rate[3:6])
        inertia_b = r.dot(self.inertia_p).dot(r.T)
        return r, t, tdot_rate, omega, inertia_b

    def terms(self, pose: np.ndarray, pose_rate: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M (6, 6), c_term = C·Ẋ (6,), g_term = G (6,)) of eq. (25) at (X, Ẋ)."""
        r, t, tdot_rate, omega, ib = self._frames(pose, pose_rate)
        m = self.mass
        mm = np.zeros((6, 6))
        mm[0, 0] = mm[1, 1] = mm[2, 2] = m
        c_term = np.empty(6)
        g_term = np.empty(6)
        g_term[:3] = self._weight
        iw = ib.dot(omega)
        if not self.has_offset:
            mm[3:, 3:] = ib.dot(t)
            c_term[:3] = 0.0
            c_term[3:] = ib.dot(tdot_rate) + _cross(omega, iw)
            g_term[3:] = 0.0
            return mm, c_term, g_term
        c = r.dot(self.com_p)
        cx = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
        rot_block = ib - m * cx.dot(cx)
        mm[:3, 3:] = -m * cx.dot(t)
        mm[3:, :3] = m * cx
        mm[3:, 3:] = rot_block.dot(t)
        wxc = _cross(omega, c)
        centripetal = m * _cross(omega, wxc)          # m ω×(ω×c)
        c_term[:3] = -m * _cross(c, tdot_rate) + centripetal
        c_term[3:] = rot_block.dot(tdot_rate) + _cross(omega, iw) + _cross(c, centripetal)
        g_term[3:] = _cross(c, self._weight)
        return mm, c_term, g_term

    def required_wrench(self, pose: np.ndarray, pose_rate: np.ndarray,
                        pose_acc: np.ndarray) -> np.ndarray:
        """w = M·Ẍ + C·Ẋ − G (eq. 25 with D = 0): the cable wrench Aᵀu the motion needs."""
        mm, c_term, g_term = self.terms(pose, pose_rate)
        return mm.dot(pose_acc) + c_term - g_term

    def coriolis_matrix(self, pose: np.ndarray, pose_rate: np.ndarray) -> np.ndarray:
        """C(X, Ẋ) (6, 6) itself, for analysis (the hot path uses C·Ẋ from `terms`)."""
        r, t, _, omega, ib = self._frames(pose, pose_rate)
        tdot = euler_rate_matrix_dot(pose[3:6], pose_rate[3:6])
        m = self.mass
        c = r @ self.com_p
        cxm = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
        wx = np.array([[0.0, -omega[2], omega[1]], [omega[2], 0.0, -omega[0]],
                       [-omega[1], omega[0], 0.0]])
        rot_block = ib - m * (cxm @ cxm)
        out = np.zeros((6, 6))
        out[:3, 3:] = (-m * cxm) @ tdot - m * (wx @ cxm) @ t
        out[3:, 3:] = rot_block @ tdot + (wx @ ib - m * (cxm @ wx @ cxm)) @ t
        return out

    def static_wrench(self, pose: np.ndarray) -> np.ndarray:
        """−G: the wrench that holds the platform still at ``pose``."""
        return self.required_wrench(pose, np.zeros(6), np.zeros(6))
