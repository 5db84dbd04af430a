"""The kinematics kernels: the one implementation of the pose convention's rotation, its rates,
the inverse kinematics and the structure matrix (compiled with numba; docs/kinematics.md).

Conventions (docs/conventions.md): pose X = [x, y, z, rx, ry, rz], R = Rz(rz)·Ry(ry)·Rx(rx)
(eq. 12), angles back by eq. (13); ω = T(θ)·θ̇ in frame B; e_i the unit vector from the
platform point x + R p_i to the base anchor B_i; L_i = |B_i − x − R p_i| (eq. 2); column i of
Aᵀ is [e_i; (R p_i) × e_i], so the cable wrench is w = Aᵀu.

API. Every array is float64 and C-contiguous (one compiled specialisation per kernel);
``m`` is the number of cables, ``n`` a batch of poses.

=========================================================  ======================================
kernel                                                     writes (returns ``out``)
=========================================================  ======================================
``rotation_into(rx, ry, rz, out)``                          R (3, 3), eq. 12
``angles_from_rotation(r)``                                 (rx, ry, rz), eq. 13 (returns a tuple)
``euler_rate_into(ry, rz, out)``                            T (3, 3): ω = T θ̇
``euler_rate_dot_into(ry, rz, dry, drz, out)``              Ṫ (3, 3): ω̇ = T θ̈ + Ṫ θ̇
``skew_into(v, out)``                                       [v×] (3, 3)
``rotation_from_quaternion_into(qw, qx, qy, qz, out)``      R (3, 3) of a quaternion (any scale)
``cable_state_into(anchors, points, pose, r, arms,``        R, arms R p_i (m, 3), units e_i (m, 3),
``units, lengths)``                                         lengths L_i (m,), eq. 2
``cable_geometry_into(anchors, points, x, y, z, r,``        the same for a given R (m, 3), (m, 3),
``arms, units, lengths)``                                   (m,), eq. 2
``structure_into(arms, units, out)``                        Aᵀ (6, m)
``structure_at_pose_into(anchors, points, pose, r,``        the two above in one call
``arms, units, lengths, out)``
``pose_jacobian_into(at, ry, rz, out)``                     J_X (m, 6), L̇ = J_X Ẋ = −A·diag(I, T) Ẋ
``structure_matrices_into(anchors, points, poses, out)``    Aᵀ per pose: (n, 6) → (n, 6, m)
``attachments_into(points, poses, out)``                    x + R p_i per pose: (n, m, 3)
=========================================================  ======================================

The ``*_into`` forms allocate nothing (the hot path passes preallocated outputs); they return
``out`` for convenience. `rotation(rx, ry, rz)` is the one allocating helper, a plain Python
function for code off the hot path.
Compiled (or loaded from the cache, controller/numba_cache.py) once per process before any loop
starts (`controller/kernels.py`); ``fastmath`` is off so results are bit-reproducible.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def rotation_into(rx: float, ry: float, rz: float, out: np.ndarray) -> np.ndarray:
    """R = Rz(rz)·Ry(ry)·Rx(rx) (eq. 12)."""
    cx, sx = math.cos(rx), math.sin(rx)
    cy, sy = math.cos(ry), math.sin(ry)
    cz, sz = math.cos(rz), math.sin(rz)
    out[0, 0] = cz * cy
    out[0, 1] = cz * sy * sx - sz * cx
    out[0, 2] = cz * sy * cx + sz * sx
    out[1, 0] = sz * cy
    out[1, 1] = sz * sy * sx + cz * cx
    out[1, 2] = sz * sy * cx - cz * sx
    out[2, 0] = -sy
    out[2, 1] = cy * sx
    out[2, 2] = cy * cx
    return out


def rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    """R (eq. 12) as a new array, for code off the hot path (any real numbers)."""
    return rotation_into(float(rx), float(ry), float(rz), np.empty((3, 3)))


@njit(cache=True)
def angles_from_rotation(r: np.ndarray) -> tuple[float, float, float]:
    """(rx, ry, rz) from R (eq. 13, as the OCR should read): rx = atan2(R32, R33),
    ry = atan2(−R31, √(R11² + R21²)), rz = atan2(R21, R11)."""
    rx = math.atan2(r[2, 1], r[2, 2])
    ry = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    rz = math.atan2(r[1, 0], r[0, 0])
    return rx, ry, rz


@njit(cache=True)
def euler_rate_into(ry: float, rz: float, out: np.ndarray) -> np.ndarray:
    """T(θ) with ω = T·θ̇ (ω in frame B). For R = Rz Ry Rx, ω = ṙz e_z + Rz(ṙy e_y) +
    Rz Ry(ṙx e_x): T's columns are Rz Ry e_x, Rz e_y, e_z (singular at |ry| = π/2)."""
    cy, sy = math.cos(ry), math.sin(ry)
    cz, sz = math.cos(rz), math.sin(rz)
    out[0, 0] = cz * cy
    out[0, 1] = -sz
    out[0, 2] = 0.0
    out[1, 0] = sz * cy
    out[1, 1] = cz
    out[1, 2] = 0.0
    out[2, 0] = -sy
    out[2, 1] = 0.0
    out[2, 2] = 1.0
    return out


@njit(cache=True)
def euler_rate_dot_into(ry: float, rz: float, dry: float, drz: float,
                        out: np.ndarray) -> np.ndarray:
    """Ṫ = dT/dt at angles (·, ry, rz) moving at rates (·, ṙy, ṙz)."""
    cy, sy = math.cos(ry), math.sin(ry)
    cz, sz = math.cos(rz), math.sin(rz)
    out[0, 0] = -sz * drz * cy - cz * sy * dry
    out[0, 1] = -cz * drz
    out[0, 2] = 0.0
    out[1, 0] = cz * drz * cy - sz * sy * dry
    out[1, 1] = -sz * drz
    out[1, 2] = 0.0
    out[2, 0] = -cy * dry
    out[2, 1] = 0.0
    out[2, 2] = 0.0
    return out


@njit(cache=True)
def skew_into(v: np.ndarray, out: np.ndarray) -> np.ndarray:
    """[v×], the cross-product matrix: [v×]·a = v × a."""
    out[0, 0] = 0.0
    out[0, 1] = -v[2]
    out[0, 2] = v[1]
    out[1, 0] = v[2]
    out[1, 1] = 0.0
    out[1, 2] = -v[0]
    out[2, 0] = -v[1]
    out[2, 1] = v[0]
    out[2, 2] = 0.0
    return out


@njit(cache=True)
def rotation_from_quaternion_into(qw: float, qx: float, qy: float, qz: float,
                                  out: np.ndarray) -> np.ndarray:
    """R of the quaternion [w, x, y, z] (P→B). Scale-free: a quaternion of any non-zero norm
    gives the rotation of its unit direction (an integrator's slowly drifting |q| is harmless)."""
    s = 2.0 / (qw * qw + qx * qx + qy * qy + qz * qz)
    out[0, 0] = 1.0 - s * (qy * qy + qz * qz)
    out[0, 1] = s * (qx * qy - qw * qz)
    out[0, 2] = s * (qx * qz + qw * qy)
    out[1, 0] = s * (qx * qy + qw * qz)
    out[1, 1] = 1.0 - s * (qx * qx + qz * qz)
    out[1, 2] = s * (qy * qz - qw * qx)
    out[2, 0] = s * (qx * qz - qw * qy)
    out[2, 1] = s * (qy * qz + qw * qx)
    out[2, 2] = 1.0 - s * (qx * qx + qy * qy)
    return out


@njit(cache=True)
def cable_state_into(anchors: np.ndarray, points: np.ndarray, pose: np.ndarray, r: np.ndarray,
                     arms: np.ndarray, units: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """IK at ``pose`` (eq. 2): R into ``r``, the moment arms R p_i into ``arms``, the unit
    vectors e_i = (B_i − x − R p_i)/L_i into ``units`` and L_i into ``lengths``."""
    rotation_into(pose[3], pose[4], pose[5], r)
    return cable_geometry_into(anchors, points, pose[0], pose[1], pose[2], r, arms, units,
                               lengths)


@njit(cache=True)
def cable_geometry_into(anchors: np.ndarray, points: np.ndarray, x: float, y: float, z: float,
                        r: np.ndarray, arms: np.ndarray, units: np.ndarray,
                        lengths: np.ndarray) -> np.ndarray:
    """IK (eq. 2) of a platform at position (x, y, z) with rotation ``r``: the arms R p_i into
    ``arms``, e_i = (B_i − x − R p_i)/L_i into ``units``, L_i into ``lengths``."""
    for i in range(anchors.shape[0]):
        p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2]
        a0 = r[0, 0] * p0 + r[0, 1] * p1 + r[0, 2] * p2
        a1 = r[1, 0] * p0 + r[1, 1] * p1 + r[1, 2] * p2
        a2 = r[2, 0] * p0 + r[2, 1] * p1 + r[2, 2] * p2
        arms[i, 0], arms[i, 1], arms[i, 2] = a0, a1, a2
        v0 = anchors[i, 0] - x - a0
        v1 = anchors[i, 1] - y - a1
        v2 = anchors[i, 2] - z - a2
        length = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        lengths[i] = length
        units[i, 0], units[i, 1], units[i, 2] = v0 / length, v1 / length, v2 / length
    return lengths


@njit(cache=True)
def structure_into(arms: np.ndarray, units: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Aᵀ (6, m): column i = [e_i; (R p_i) × e_i], so w = Aᵀu."""
    for i in range(units.shape[0]):
        e0, e1, e2 = units[i, 0], units[i, 1], units[i, 2]
        a0, a1, a2 = arms[i, 0], arms[i, 1], arms[i, 2]
        out[0, i] = e0
        out[1, i] = e1
        out[2, i] = e2
        out[3, i] = a1 * e2 - a2 * e1
        out[4, i] = a2 * e0 - a0 * e2
        out[5, i] = a0 * e1 - a1 * e0
    return out


@njit(cache=True)
def structure_at_pose_into(anchors: np.ndarray, points: np.ndarray, pose: np.ndarray,
                           r: np.ndarray, arms: np.ndarray, units: np.ndarray,
                           lengths: np.ndarray, out: np.ndarray) -> np.ndarray:
    """IK (`cable_state_into`) and Aᵀ (`structure_into`) at ``pose`` in one call."""
    cable_state_into(anchors, points, pose, r, arms, units, lengths)
    return structure_into(arms, units, out)


@njit(cache=True)
def pose_jacobian_into(at: np.ndarray, ry: float, rz: float, out: np.ndarray) -> np.ndarray:
    """J_X (m, 6) with L̇ = J_X·Ẋ: the twist Jacobian J_t = −A (L̇_i = −e_i·ẋ − ((R p_i) × e_i)·ω)
    times diag(I, T(θ)) for the Euler-angle rates."""
    cy, sy = math.cos(ry), math.sin(ry)
    cz, sz = math.cos(rz), math.sin(rz)
    t00, t01 = cz * cy, -sz          # T's non-trivial entries (`euler_rate_into`)
    t10, t11 = sz * cy, cz
    t20 = -sy
    for i in range(at.shape[1]):
        out[i, 0] = -at[0, i]
        out[i, 1] = -at[1, i]
        out[i, 2] = -at[2, i]
        m0, m1, m2 = at[3, i], at[4, i], at[5, i]
        out[i, 3] = -(m0 * t00 + m1 * t10 + m2 * t20)
        out[i, 4] = -(m0 * t01 + m1 * t11)
        out[i, 5] = -m2
    return out


@njit(cache=True)
def structure_matrices_into(anchors: np.ndarray, points: np.ndarray, poses: np.ndarray,
                            out: np.ndarray) -> np.ndarray:
    """Aᵀ at each pose row of ``poses`` (n, 6) into ``out`` (n, 6, m)."""
    m = anchors.shape[0]
    r = np.empty((3, 3))
    arms = np.empty((m, 3))
    units = np.empty((m, 3))
    lengths = np.empty(m)
    for k in range(poses.shape[0]):
        structure_at_pose_into(anchors, points, poses[k], r, arms, units, lengths, out[k])
    return out


@njit(cache=True)
def attachments_into(points: np.ndarray, poses: np.ndarray, out: np.ndarray) -> np.ndarray:
    """The platform points in frame B, x + R p_i, for each pose row (n, 6): ``out`` (n, m, 3)."""
    r = np.empty((3, 3))
    for k in range(poses.shape[0]):
        rotation_into(poses[k, 3], poses[k, 4], poses[k, 5], r)
        for i in range(points.shape[0]):
            for a in range(3):
                out[k, i, a] = poses[k, a] + (r[a, 0] * points[i, 0] + r[a, 1] * points[i, 1]
                                              + r[a, 2] * points[i, 2])
    return out
