"""Task-space dynamics (eq. 25) against a Newton–Euler reference built by finite differences of
the rotation matrix and the centre-of-mass path (no Euler-rate matrix involved)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.kinematics import rotation
from cdrpr.controller.model import RobotModel


def _path(t: float) -> np.ndarray:
    """A smooth 6-DOF motion inside the workspace."""
    return np.array([
        0.10 * np.sin(1.3 * t), -0.08 * np.cos(0.9 * t), -1.10 + 0.05 * np.sin(2.1 * t),
        0.20 * np.sin(1.7 * t + 0.3), -0.25 * np.sin(1.1 * t), 0.30 * np.cos(0.8 * t),
    ])


def _derivatives(t: float, h: float = 1e-4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x0, xp, xm = _path(t), _path(t + h), _path(t - h)
    return x0, (xp - xm) / (2 * h), (xp - 2 * x0 + xm) / h**2


def _newton_euler(robot: RobotConfig, t: float, h: float = 1e-4) -> np.ndarray:
    """Cable wrench from first principles: ω from Ṙ Rᵀ, COM acceleration from its path."""
    m, ip, cp, g = robot.mass, np.asarray(robot.inertia), np.asarray(robot.center_of_mass), \
        np.asarray(robot.gravity)

    def rot(tt: float) -> np.ndarray:
        p = _path(tt)
        return rotation(p[3], p[4], p[5])

    def omega(tt: float) -> np.ndarray:
        wx = (rot(tt + h) - rot(tt - h)) / (2 * h) @ rot(tt).T
        return np.array([wx[2, 1], wx[0, 2], wx[1, 0]])

    def com(tt: float) -> np.ndarray:
        return _path(tt)[:3] + rot(tt) @ cp

    r = rot(t)
    w = omega(t)
    wdot = (omega(t + h) - omega(t - h)) / (2 * h)
    a_c = (com(t + h) - 2 * com(t) + com(t - h)) / h**2
    ib = r @ ip @ r.T
    c = r @ cp
    f = m * a_c - m * g
    moment = ib @ wdot + np.cross(w, ib @ w) + np.cross(c, f)
    return np.concatenate([f, moment])


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.02, -0.03, 0.05)])
@pytest.mark.parametrize("t", [0.0, 0.7, 1.9, 3.3])
def test_required_wrench_matches_newton_euler(robot: RobotConfig, offset: tuple, t: float
                                              ) -> None:
    cfg = dataclasses.replace(robot, center_of_mass=np.array(offset))
    dyn = TaskSpaceDynamics(cfg)
    x, xd, xdd = _derivatives(t)
    w = dyn.required_wrench(x, xd, xdd)
    ref = _newton_euler(cfg, t)
    np.testing.assert_allclose(w, ref, atol=2e-4 * np.abs(ref).max())


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.02, -0.03, 0.05)])
def test_coriolis_matrix_consistent_with_c_term(robot: RobotConfig, offset: tuple) -> None:
    cfg = dataclasses.replace(robot, center_of_mass=np.array(offset))
    dyn = TaskSpaceDynamics(cfg)
    x, xd, _ = _derivatives(1.2)
    _, c_term, _ = dyn.terms(x, xd)
    np.testing.assert_allclose(dyn.coriolis_matrix(x, xd) @ xd, c_term, atol=1e-12)


def test_static_wrench_is_model_gravity_wrench(robot: RobotConfig) -> None:
    cfg = dataclasses.replace(robot, center_of_mass=np.array([0.01, 0.0, -0.04]))
    pose = np.array([0.05, -0.02, -1.1, 0.1, -0.2, 0.3])
    np.testing.assert_allclose(TaskSpaceDynamics(cfg).static_wrench(pose),
                               RobotModel(cfg).gravity_wrench(pose), atol=1e-12)


def test_paper_form_without_offset(robot: RobotConfig) -> None:
    """c = 0: M = diag(m E3, I_B T), C·Ẋ = [0; I_B Ṫα̇ + ω × I_B ω] (eq. 25 in Euler rates)."""
    dyn = TaskSpaceDynamics(robot)
    x, xd, _ = _derivatives(0.4)
    mm, _, g = dyn.terms(x, xd)
    np.testing.assert_allclose(mm[:3, :3], robot.mass * np.eye(3))
    assert not mm[:3, 3:].any() and not mm[3:, :3].any()
    np.testing.assert_allclose(g, np.concatenate([robot.mass * robot.gravity, np.zeros(3)]))


def test_mass_scale_scales_everything(robot: RobotConfig) -> None:
    x, xd, xdd = _derivatives(2.0)
    w1 = TaskSpaceDynamics(robot).required_wrench(x, xd, xdd)
    w2 = TaskSpaceDynamics(robot, mass_scale=1.2).required_wrench(x, xd, xdd)
    np.testing.assert_allclose(w2, 1.2 * w1, rtol=1e-12)
    with pytest.raises(ValueError, match="mass_scale"):
        TaskSpaceDynamics(robot, mass_scale=0.0)
