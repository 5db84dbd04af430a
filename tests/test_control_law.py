"""The control law's fused wrench stage against its kernels called one by one: the same Aᵀ,
feed-forward, SMC wrench and SMC state, to the bit, over a few cycles of a moving
reference."""

from __future__ import annotations

import numpy as np
from cdrpr.controller.control_law import _wrench_step
from cdrpr.controller.kinematics import structure_at_pose_into
from cdrpr.controller.model import RobotModel
from cdrpr.controller.smc import SlidingModeController
from cdrpr.controller.winch import WinchTorques
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.service import control_config

CFG = load_config(None)
DT = 0.005


def test_fused_wrench_step_is_the_kernels_in_order() -> None:
    robot = CFG.robot
    model = RobotModel(robot)
    m = model.n_cables
    gains = control_config(CFG).gains
    one, fused = (SlidingModeController(robot, gains, DT) for _ in range(2))
    w_one, w_fused = WinchTorques(robot, DT), WinchTorques(robot, DT)
    assert w_fused.enabled
    pose = np.array(robot.home_pose, dtype=float)
    one.reset(pose)
    fused.reset(pose)
    ik_block = np.zeros((3 + 2 * m, 3))
    ik = (ik_block[:3], ik_block[3:3 + m], ik_block[3 + m:], np.zeros(m))
    at_one, at_fused = np.zeros((6, m)), np.zeros((6, m))
    rate = np.zeros(6)
    motion = np.zeros((5, 6))
    for k in range(5):
        desired = pose + np.array([0.002 * k, -0.001 * k, 0.003, 0.001 * k, 0.0, -0.002])
        desired_rate = np.array([0.4, -0.2, 0.1, 0.2, 0.05, -0.3])
        desired_acc = np.array([1.0, 0.5, -0.2, 0.3, 0.1, 0.0])
        structure_at_pose_into(model.anchors, model.cable_points, pose, *ik, at_one)
        w_one.update_reference(at_one, desired, desired_rate)
        w = one.update(desired, desired_rate, desired_acc, pose, rate)
        motion[:] = pose, rate, desired, desired_rate, desired_acc
        _wrench_step(model.anchors, model.cable_points, ik_block, ik[3], at_fused, True,
                     motion, True, *w_fused.call_args(1), fused._axes, True, fused.integrating,
                     fused.block, *fused.dynamics_args)
        assert at_fused.tobytes() == at_one.tobytes()
        assert w_fused.feedforward.tobytes() == w_one.feedforward.tobytes()
        assert fused.wrench.tobytes() == w.tobytes()
        for name in ("sliding", "error", "disturbance", "compensation"):
            assert getattr(fused, name).tobytes() == getattr(one, name).tobytes(), name
        pose = pose + np.array([0.001, 0.0005, -0.0002, 0.0003, -0.0001, 0.0002])
        rate = rate + 0.01
