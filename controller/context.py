"""What one run's stages share: the loop's per-cycle buffers (Drake's Context to the stages'
Systems). Preallocated once; the stages read and write them in place, in the cycle's order
(controller/loop.py): the estimate writes the pose, the state's handler the reference and the
wanted tensions, the gate the commanded ones, the record copies them."""

from __future__ import annotations

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.trajectory import Trajectory


class LoopContext:
    """The run's state between stages; m = the robot's cable count."""

    def __init__(self, robot: RobotConfig, period_s: float) -> None:
        m = len(robot.tension_min)
        self.period = period_s
        self.k = -1                  # the cycle being run (un-wrapped)
        self.steps = 1               # periods since the cycle run before it (> 1 after a stall)
        self.stall_us = 0.0          # this cycle: how late the wake-up was when it skipped
        # the estimate and the reference: rows of one block (`motion`, one argument for a
        # compiled stage, controller/control_law.py): X̂, X̂̇, X_d, Ẋ_d, Ẍ_d
        self.motion = np.zeros((5, 6))
        self.pose, self.pose_rate, self.desired, self.desired_rate, self.desired_acc = \
            self.motion
        # the estimate (controller/estimate.py)
        self.pose[:] = robot.home_pose
        self.pose_ok = False         # this cycle's pose is trustworthy
        self.have_pose = False       # a pose was ever estimated (the warm start)
        self.residual = 0.0          # FK residual (m, RMS over the cables)
        # the reference (controller/handlers.py)
        self.desired[:] = self.pose
        self.hold_pose = self.pose.copy()
        self.trajectory: Trajectory | None = None
        self.tracking_t0 = 0.0
        # tensions: start and target of a ramp or blend; the gate's output (controller/gate.py)
        self.u_min = np.array(robot.tension_min, dtype=float)
        self.u_max = np.array(robot.tension_max, dtype=float)
        self.u_cmd = np.clip(0.5 * (self.u_min + self.u_max), self.u_min, self.u_max)
        self.u_start = self.u_cmd.copy()
        self.u_target = self.u_cmd.copy()
        # the drives (their controlwords are the hardware's lifecycle, drivers/hardware.py)
        self.commanding = False      # the loop writes commands: from the cycle every node is seen
        self.drives_on = False       # the drives were asked on (torque to them), until stopped
        self.active = np.ones(m, dtype=bool)   # False: a cable found broken (drive off)

    @property
    def n_cables(self) -> int:
        return self.active.shape[0]
