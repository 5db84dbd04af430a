"""The kinematics kernels against independent NumPy formulas (elementary rotations, np.cross,
finite differences)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from cdrpr.config.robot import RobotConfig
from cdrpr.controller import kinematics as kin


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _reference_rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    return _rz(rz) @ _ry(ry) @ _rx(rx)


def _poses(robot: RobotConfig, n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.asarray(robot.home_pose, dtype=float), (n, 1))
    poses[:, :3] += rng.uniform(-0.1, 0.1, (n, 3))
    poses[:, 3:] += rng.uniform(-0.3, 0.3, (n, 3))
    return poses


def _geometry(robot: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    return np.array(robot.base_anchors, dtype=float), np.array(robot.cable_points, dtype=float)


def test_rotation_is_rz_ry_rx_and_angles_come_back() -> None:
    rng = np.random.default_rng(0)
    out = np.empty((3, 3))
    for a in rng.uniform(-1.2, 1.2, (50, 3)):
        r = kin.rotation_into(a[0], a[1], a[2], out)
        np.testing.assert_allclose(r, _reference_rotation(*a), atol=1e-15)
        np.testing.assert_allclose(kin.angles_from_rotation(r), a, atol=1e-13)
    np.testing.assert_array_equal(kin.rotation(0.1, -0.2, 0.3), kin.rotation_into(
        0.1, -0.2, 0.3, out))


def test_euler_rate_matrix_and_its_derivative_by_finite_differences() -> None:
    rng = np.random.default_rng(1)
    h = 1e-6
    t_out, tdot_out = np.empty((3, 3)), np.empty((3, 3))
    for _ in range(20):
        a, da = rng.uniform(-0.8, 0.8, 3), rng.uniform(-1.0, 1.0, 3)
        # ω from R: [ω×] = Ṙ Rᵀ, Ṙ by central differences along a + s·da
        rdot = (_reference_rotation(*(a + h * da)) - _reference_rotation(*(a - h * da))) / (2 * h)
        w = rdot @ _reference_rotation(*a).T
        omega = np.array([w[2, 1], w[0, 2], w[1, 0]])
        t = kin.euler_rate_into(a[1], a[2], t_out)
        np.testing.assert_allclose(t @ da, omega, atol=1e-8)
        t_plus = kin.euler_rate_into(a[1] + h * da[1], a[2] + h * da[2], np.empty((3, 3)))
        t_minus = kin.euler_rate_into(a[1] - h * da[1], a[2] - h * da[2], np.empty((3, 3)))
        tdot = kin.euler_rate_dot_into(a[1], a[2], da[1], da[2], tdot_out)
        np.testing.assert_allclose(tdot, (t_plus - t_minus) / (2 * h), atol=1e-8)


def test_skew_is_the_cross_product() -> None:
    rng = np.random.default_rng(2)
    v, a = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(kin.skew_into(v, np.empty((3, 3))) @ a, np.cross(v, a),
                               atol=1e-15)


def test_quaternion_rotation_is_rodrigues_and_scale_free() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(-3.0, 3.0)
        q = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])
        k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                      [-axis[1], axis[0], 0.0]])
        ref = np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * k @ k
        out = kin.rotation_from_quaternion_into(*q, np.empty((3, 3)))
        np.testing.assert_allclose(out, ref, atol=1e-14)
        np.testing.assert_allclose(kin.rotation_from_quaternion_into(*(2.5 * q), np.empty((3, 3))),
                                   ref, atol=1e-14)


def test_cable_geometry_at_a_given_rotation_is_the_pose_ik(robot: RobotConfig) -> None:
    anchors, points = _geometry(robot)
    m = anchors.shape[0]
    a = [np.empty((3, 3)), np.empty((m, 3)), np.empty((m, 3)), np.empty(m)]
    b = [np.empty((3, 3)), np.empty((m, 3)), np.empty((m, 3)), np.empty(m)]
    for pose in _poses(robot, 5):
        kin.cable_state_into(anchors, points, pose, *a)
        b[0][:] = _reference_rotation(*pose[3:])
        kin.cable_geometry_into(anchors, points, pose[0], pose[1], pose[2], *b)
        for x, y in zip(a[1:], b[1:], strict=True):
            np.testing.assert_allclose(x, y, atol=1e-14)


def test_ik_and_structure_matrix_against_numpy(robot: RobotConfig) -> None:
    anchors, points = _geometry(robot)
    m = anchors.shape[0]
    r, arms, units, lengths, at = (np.empty((3, 3)), np.empty((m, 3)), np.empty((m, 3)),
                                   np.empty(m), np.empty((6, m)))
    for pose in _poses(robot, 20):
        kin.structure_at_pose_into(anchors, points, pose, r, arms, units, lengths, at)
        rot = _reference_rotation(*pose[3:])
        vec = anchors - pose[:3] - points @ rot.T
        ref_len = np.linalg.norm(vec, axis=1)
        ref_units = vec / ref_len[:, None]
        np.testing.assert_allclose(lengths, ref_len, rtol=1e-14)
        np.testing.assert_allclose(units, ref_units, atol=1e-14)
        np.testing.assert_allclose(arms, points @ rot.T, atol=1e-15)
        np.testing.assert_allclose(at[:3], ref_units.T, atol=1e-14)
        np.testing.assert_allclose(at[3:], np.cross(points @ rot.T, ref_units).T, atol=1e-14)


def test_pose_jacobian_by_finite_differences(robot: RobotConfig) -> None:
    anchors, points = _geometry(robot)
    m = anchors.shape[0]
    bufs = (np.empty((3, 3)), np.empty((m, 3)), np.empty((m, 3)), np.empty(m))
    at, jx = np.empty((6, m)), np.empty((m, 6))
    h = 1e-7
    for pose in _poses(robot, 5, seed=4):
        kin.structure_at_pose_into(anchors, points, pose, *bufs, at)
        kin.pose_jacobian_into(at, pose[4], pose[5], jx)
        for k in range(6):
            step = np.zeros(6)
            step[k] = h
            plus = kin.cable_state_into(anchors, points, pose + step, *
                                        (np.empty((3, 3)), np.empty((m, 3)), np.empty((m, 3)),
                                         np.empty(m)))
            minus = kin.cable_state_into(anchors, points, pose - step, *
                                         (np.empty((3, 3)), np.empty((m, 3)), np.empty((m, 3)),
                                          np.empty(m)))
            np.testing.assert_allclose(jx[:, k], (plus - minus) / (2 * h), atol=1e-7)


def test_batched_forms_match_the_single_pose_kernels(robot: RobotConfig) -> None:
    anchors, points = _geometry(robot)
    m = anchors.shape[0]
    poses = _poses(robot, 7, seed=5)
    ats = kin.structure_matrices_into(anchors, points, poses, np.empty((7, 6, m)))
    ends = kin.attachments_into(points, poses, np.empty((7, m, 3)))
    for k, pose in enumerate(poses):
        rot = _reference_rotation(*pose[3:])
        at = np.empty((6, m))
        kin.structure_at_pose_into(anchors, points, pose, np.empty((3, 3)), np.empty((m, 3)),
                                   np.empty((m, 3)), np.empty(m), at)
        np.testing.assert_array_equal(ats[k], at)
        np.testing.assert_allclose(ends[k], pose[:3] + points @ rot.T, atol=1e-15)


@pytest.mark.parametrize("kernel", ["rotation_into", "structure_at_pose_into",
                                    "structure_matrices_into"])
def test_one_specialisation_per_kernel(robot: RobotConfig, kernel: str) -> None:
    """Callers pass writable float64 C arrays (the config's arrays are read-only, a type of
    their own to numba: copy them): each kernel has one compiled signature."""
    anchors, points = _geometry(robot)
    m = anchors.shape[0]
    pose = np.array(robot.home_pose, dtype=float)
    kin.structure_at_pose_into(anchors, points, pose, np.empty((3, 3)), np.empty((m, 3)),
                               np.empty((m, 3)), np.empty(m), np.empty((6, m)))
    kin.structure_matrices_into(anchors, points, pose[None], np.empty((1, 6, m)))
    kin.rotation_into(float(pose[3]), float(pose[4]), float(pose[5]), np.empty((3, 3)))
    assert len(getattr(kin, kernel).signatures) == 1

