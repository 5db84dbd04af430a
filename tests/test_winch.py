"""Winch feed-forward: its cable rates through the structure matrix equal eq. 2's pose
Jacobian times the reference rate; a stall's longer interval (the torque window: test_gate)."""

from __future__ import annotations

import dataclasses

import numpy as np
from cdrpr.controller.model import RobotModel
from cdrpr.controller.winch import WinchTorques
from cdrpr.tools.config_loader import load_config

CFG = load_config(None)
DT = 0.005
POSE = np.array([0.02, -0.03, -1.15, 0.04, -0.03, 0.05])
RATE = np.array([0.05, -0.02, 0.03, 0.2, -0.1, 0.15])


def _winch(**friction: float) -> tuple[WinchTorques, RobotModel]:
    robot = CFG.robot
    f = dataclasses.replace(robot.winch_friction, feedforward=True, **friction)
    robot = dataclasses.replace(robot, winch_friction=f)
    return WinchTorques(robot, DT), RobotModel(robot)


def test_cable_rates_through_the_structure_matrix_are_the_pose_jacobians() -> None:
    # viscous friction only: feed-forward = −(b/r)·L̇, so it reads L̇ back exactly
    winch, model = _winch(coulomb_friction=0.0, rotor_inertia=0.0, viscous_friction=0.02)
    at = model.structure_matrix(model.cable_state(POSE))
    winch.update_reference(at, POSE, RATE)
    expected = model.pose_jacobian(POSE) @ RATE
    np.testing.assert_allclose(winch.feedforward / (-0.02 / CFG.robot.drum_radius), expected,
                               rtol=1e-12, atol=1e-15)


def test_the_inertia_term_uses_the_interval_since_the_last_call() -> None:
    winch, model = _winch(coulomb_friction=0.0, viscous_friction=0.0, rotor_inertia=1e-3)
    at = model.structure_matrix(model.cable_state(POSE))
    jx = model.pose_jacobian(POSE)
    winch.update_reference(at, POSE, RATE)
    assert np.all(winch.feedforward == 0.0)         # no previous rate: no acceleration yet
    winch.update_reference(at, POSE, 2.0 * RATE, steps=3)   # after a stall of 2 cycles
    acc = jx @ RATE / (3 * DT)
    np.testing.assert_allclose(winch.feedforward, -(1e-3 / CFG.robot.drum_radius) * acc,
                               rtol=1e-9)

