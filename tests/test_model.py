"""Robot model: rotation convention, IK, structure matrix and Jacobians against finite
differences and statics."""

from __future__ import annotations

import numpy as np
from cdrpr.controller.rotation import (
    angles_from_matrix,
    euler_rate_matrix,
    rotation_error,
    rotation_matrix,
    skew,
)

RNG = np.random.default_rng(7)


def random_pose() -> np.ndarray:
    return np.concatenate([RNG.uniform(-0.25, 0.25, 2), RNG.uniform(-1.3, -0.7, 1),
                           RNG.uniform(-0.35, 0.35, 3)])


def test_rotation_round_trip_and_convention() -> None:
    for _ in range(200):
        a = RNG.uniform(-1.2, 1.2, 3)
        r = rotation_matrix(*a)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(angles_from_matrix(r), a, atol=1e-12)
    # R = Rz Ry Rx: a pure rz turns x_B towards y_B.
    np.testing.assert_allclose(rotation_matrix(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-15)


def test_euler_rate_matrix_matches_numerical_angular_velocity() -> None:
    for _ in range(50):
        a, da = RNG.uniform(-0.6, 0.6, 3), RNG.uniform(-1, 1, 3)
        h = 1e-6
        rdot = (rotation_matrix(*(a + h * da)) - rotation_matrix(*(a - h * da))) / (2 * h)
        w_skew = rdot @ rotation_matrix(*a).T
        omega = np.array([w_skew[2, 1], w_skew[0, 2], w_skew[1, 0]])
        np.testing.assert_allclose(euler_rate_matrix(*a) @ da, omega, atol=1e-8)


def test_rotation_error_is_the_rotation_vector() -> None:
    v = np.array([0.1, -0.2, 0.05])
    angle = np.linalg.norm(v)
    k = skew(v / angle)
    r_delta = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    r_a = rotation_matrix(0.2, -0.1, 0.3)
    np.testing.assert_allclose(rotation_error(r_delta @ r_a, r_a), v, atol=1e-12)


def test_home_pose_lengths_are_symmetric(model, robot) -> None:
    lengths = model.lengths(robot.home_pose)
    np.testing.assert_allclose(lengths[[0, 3, 4, 7]], lengths[0], atol=1e-12)
    np.testing.assert_allclose(lengths[[1, 2, 5, 6]], lengths[1], atol=1e-12)
    # Eq. (2) by hand for cable 1: B1 − (x + p1).
    by_hand = np.linalg.norm(np.array([0.888, 0.053, 0]) - np.array([0.09, 0.24, -1.19 + 0.098]))
    assert abs(lengths[0] - by_hand) < 1e-12


def test_pose_jacobian_matches_finite_differences(model) -> None:
    for _ in range(100):
        x, d = random_pose(), RNG.normal(size=6)
        h = 1e-6
        numeric = (model.lengths(x + h * d) - model.lengths(x - h * d)) / (2 * h)
        np.testing.assert_allclose(model.pose_jacobian(x) @ d, numeric, atol=1e-8)


def test_structure_matrix_is_the_virtual_work_dual(model) -> None:
    """Power balance: cable tensions u do work −uᵀL̇ = wᵀ[ẋ; ω] with w = Aᵀu."""
    for _ in range(50):
        x = random_pose()
        state = model.cable_state(x)
        at = model.structure_matrix(state)
        u, twist = RNG.uniform(5, 50, 8), RNG.normal(size=6)
        assert np.isclose(-(u @ (model.twist_jacobian(state) @ twist)), (at @ u) @ twist)


def test_gravity_wrench_balances_weight(model, robot) -> None:
    w = model.gravity_wrench(robot.home_pose)
    np.testing.assert_allclose(w, [0, 0, robot.mass * 9.81, 0, 0, 0])
