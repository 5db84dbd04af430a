"""Rotations for the pose convention X = [x, y, z, rx, ry, rz]: fixed axes x_B, y_B, z_B,
R = Rz(rz) · Ry(ry) · Rx(rx) (eq. 12). Pure functions."""

from __future__ import annotations

import math

import numpy as np


def rotation_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    """R = Rz(rz) Ry(ry) Rx(rx) (eq. 12)."""
    cx, sx = math.cos(rx), math.sin(rx)
    cy, sy = math.cos(ry), math.sin(ry)
    cz, sz = math.cos(rz), math.sin(rz)
    return np.array([
        [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
        [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
        [-sy, cy * sx, cy * cx],
    ])


def angles_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """(rx, ry, rz) from R (eq. 13, as the OCR should read):
    rx = atan2(R32, R33), ry = atan2(-R31, sqrt(R11² + R21²)), rz = atan2(R21, R11)."""
    rx = math.atan2(r[2, 1], r[2, 2])
    ry = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    rz = math.atan2(r[1, 0], r[0, 0])
    return rx, ry, rz


def euler_rate_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    """T(angles) with ω = T · [ṙx, ṙy, ṙz] (ω in frame B).

    For R = Rz Ry Rx: ω = ṙz e_z + Rz(ṙy e_y) + Rz Ry(ṙx e_x), so the columns of T are
    Rz Ry e_x, Rz e_y, e_z. Singular at |ry| = π/2, far outside the workspace.
    """
    cy, sy = math.cos(ry), math.sin(ry)
    cz, sz = math.cos(rz), math.sin(rz)
    return np.array([
        [cz * cy, -sz, 0.0],
        [sz * cy, cz, 0.0],
        [-sy, 0.0, 1.0],
    ])


def euler_rate_matrix_dot(angles: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """dT/dt for the given angles and angle rates (for ω̇ = T·α̈ + Ṫ·α̇)."""
    _, ry, rz = angles
    _, dry, drz = rates
    cy, sy = math.cos(ry), math.sin(ry)
    cz, sz = math.cos(rz), math.sin(rz)
    return np.array([
        [-sz * drz * cy - cz * sy * dry, -cz * drz, 0.0],
        [cz * drz * cy - sz * sy * dry, -sz * drz, 0.0],
        [-cy * dry, 0.0, 0.0],
    ])


def skew(v: np.ndarray) -> np.ndarray:
    """[v×], the cross-product matrix."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_error(r_desired: np.ndarray, r_actual: np.ndarray) -> np.ndarray:
    """Orientation error as a rotation vector in frame B: log(R_d R_a^T) (rad)."""
    r = r_desired @ r_actual.T
    cos_angle = max(-1.0, min(1.0, 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)))
    angle = math.acos(cos_angle)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle < 1e-8:
        return 0.5 * v
    return v * (angle / (2.0 * math.sin(angle)))
