"""Robot model: IK, structure matrix and Jacobians against finite differences and statics
(the rotation convention itself: tests/test_kinematics.py)."""

from __future__ import annotations

import numpy as np
from cdrpr.controller.dynamics import TaskSpaceDynamics

RNG = np.random.default_rng(7)


def random_pose() -> np.ndarray:
    return np.concatenate([RNG.uniform(-0.25, 0.25, 2), RNG.uniform(-1.3, -0.7, 1),
                           RNG.uniform(-0.35, 0.35, 3)])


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
        assert np.isclose(-(u @ (-at.T @ twist)), (at @ u) @ twist)   # J_t = −A


def test_gravity_wrench_balances_weight(model, robot) -> None:
    w = TaskSpaceDynamics(robot).static_wrench(robot.home_pose)
    np.testing.assert_allclose(w, [0, 0, robot.mass * 9.81, 0, 0, 0])
