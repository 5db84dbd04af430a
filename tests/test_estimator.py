"""The estimate stage: the pose from a cycle's lengths (warm-started from the last), its
rate, and what it leaves to the safety monitor — an FK outcome, or nothing when the encoders
are incomplete."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from cdrpr.controller.context import LoopContext
from cdrpr.controller.estimate import Estimator
from cdrpr.controller.fault_monitor import CableMonitor
from cdrpr.controller.fk import ForwardKinematics
from cdrpr.controller.model import RobotModel
from cdrpr.controller.stretch import CableStretch
from cdrpr.controller.supervisor import State
from cdrpr.controller.velocity import VelocityEstimator
from cdrpr.drivers import cia402
from cdrpr.tools.config_loader import load_config

CFG = load_config(None)
DT = 0.005
M = len(CFG.robot.tension_min)


def _estimator() -> tuple[Estimator, LoopContext, RobotModel]:
    robot = CFG.robot
    model = RobotModel(robot)
    ctx = LoopContext(robot, DT)
    est = Estimator(ctx, model, ForwardKinematics(model), VelocityEstimator(model, DT),
                    CableStretch(np.zeros(M)), CableMonitor(model))   # stiffness 0: off
    return est, ctx, model


def _snapshot(lengths: np.ndarray, complete: bool = True) -> SimpleNamespace:
    return SimpleNamespace(lengths=lengths, tensions=np.full(M, 30.0),
                           tension_fresh=np.ones(M, dtype=bool),
                           encoder_fresh=np.full(M, complete),
                           drive_states=np.full(M, int(cia402.DriveState.OPERATION_ENABLED),
                                                dtype=np.int16),
                           encoders_complete=lambda: complete)


def test_the_pose_is_found_then_followed_with_its_rate() -> None:
    est, ctx, model = _estimator()
    pose = np.array(CFG.robot.home_pose, dtype=float) + np.array([0.01, -0.02, 0.015, 0.01,
                                                                 0.0, -0.01])
    est.update(_snapshot(model.cable_state(pose).lengths), State.STARTUP)
    assert est.solved is True and est.finding is None
    assert ctx.pose_ok and ctx.have_pose and ctx.residual < 1e-6
    np.testing.assert_allclose(ctx.pose, pose, atol=1e-7)
    rate = np.array([0.02, 0.0, -0.01, 0.0, 0.05, 0.0])
    for i in range(1, 40):   # moving at a constant rate: the filtered rate converges to it
        ctx.k, ctx.steps = i, 1
        est.update(_snapshot(model.cable_state(pose + i * DT * rate).lengths), State.TRACKING)
        assert est.solved is True
    np.testing.assert_allclose(ctx.pose, pose + 39 * DT * rate, atol=1e-7)
    np.testing.assert_allclose(ctx.pose_rate, rate, atol=2e-3)


def test_incomplete_encoders_leave_no_estimate_and_nothing_to_judge() -> None:
    est, ctx, model = _estimator()
    lengths = model.cable_state(np.array(CFG.robot.home_pose, dtype=float)).lengths
    est.update(_snapshot(lengths), State.STARTUP)
    assert ctx.pose_ok
    est.update(_snapshot(lengths, complete=False), State.STARTUP)
    assert not ctx.pose_ok and est.solved is None and est.finding is None
