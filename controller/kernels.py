"""Every compiled kernel of the controller, compiled (or loaded from numba's cache) before a loop
starts — never inside a cycle.

`compile_kernels` calls each kernel once through the very objects and dtypes the loop uses
(float64 C-contiguous arrays, bool masks, int64 counters), so the loop finds one finished
specialisation per kernel; `warm_up` does that once per process, timed, and says so on stderr
when something had to be compiled (the first run after an install or a change of a kernel's
source; controller/numba_cache.py says where the cache lives).
"""

from __future__ import annotations

import sys
import time
from types import ModuleType
from typing import TextIO

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller import (
    control_law,
    dynamics,
    estimate,
    fault_monitor,
    fk,
    fk_direct,
    gate,
    kinematics,
    numba_cache,
    safety,
    smc,
    stretch,
    tension,
    trajectory_kernels,
    velocity,
    winch,
)
from cdrpr.controller.control_config import SmcGains
from cdrpr.controller.model import RobotModel
from cdrpr.drivers.cia402 import DriveState
from numba.core.registry import CPUDispatcher

KERNEL_MODULES: tuple[ModuleType, ...] = (kinematics, dynamics, smc, winch, gate, tension,
                                          stretch, velocity, fault_monitor, fk_direct, fk,
                                          estimate, safety, control_law,
                                          trajectory_kernels)
_DT = 0.005
_ENABLED = int(DriveState.OPERATION_ENABLED)
_warmed = False


def dispatchers() -> list[CPUDispatcher]:
    """The kernels of `KERNEL_MODULES`."""
    return [v for m in KERNEL_MODULES for v in vars(m).values() if isinstance(v, CPUDispatcher)]


def compiled_count() -> int:
    """Kernel specialisations compiled in this process (not loaded from the cache)."""
    return sum(sum(d.stats.cache_misses.values()) for d in dispatchers())


def compile_kernels(robot: RobotConfig) -> None:
    """Call every kernel once with the loop's dtypes (the results are thrown away)."""
    model = RobotModel(robot)
    n = model.n_cables
    pose = np.array(robot.home_pose, dtype=float)
    rate = np.zeros(6)
    # kinematics: the loop's Aᵀ, the model's IK and Jacobians, the batched forms, eq. (13)
    state = model.cable_state(pose)
    at = model.structure_matrix(state)
    model.pose_jacobian(pose, state)
    kinematics.structure_at_pose_into(model.anchors, model.cable_points, pose, np.empty((3, 3)),
                                      np.empty((n, 3)), np.empty((n, 3)), np.empty(n),
                                      np.empty((6, n)))
    kinematics.angles_from_rotation(kinematics.rotation(0.0, 0.0, 0.0))
    poses = pose[None].copy()
    kinematics.structure_matrices_into(model.anchors, model.cable_points, poses,
                                       np.empty((1, 6, n)))
    kinematics.attachments_into(model.cable_points, poses, np.empty((1, n, 3)))
    # the emulated plant's forms (sim/plant_kernel.py calls them too): R of a quaternion,
    # eq. 2 at a given R, T at the true pose
    r = kinematics.rotation_from_quaternion_into(1.0, 0.0, 0.0, 0.0, np.empty((3, 3)))
    kinematics.cable_geometry_into(np.array(model.anchors), np.array(model.cable_points), 0.0,
                                   0.0, 0.0, r, np.empty((n, 3)), np.empty((n, 3)), np.empty(n))
    kinematics.euler_rate_into(0.0, 0.0, np.empty((3, 3)))
    # SMC (and the task-space dynamics it calls) and the distribution's closed form
    law = smc.SlidingModeController(robot, SmcGains(c_e=1.0, k=1.0, q=1.0, delta=1.0), _DT)
    wrench = law.update(pose, rate, rate, pose, rate)
    law.dynamics.static_wrench(pose)
    tension.TensionDistributor(robot).solve(at, wrench.copy())
    tension.TensionDistributor(robot).solve_inside(at, wrench.copy())
    # winch feed-forward and torques, called directly: a config may have it off
    wt = winch.WinchTorques(robot, _DT)
    ff = np.zeros(n)
    winch._feedforward_into(at, pose, rate, wt._coefficients, _DT, False, np.empty((3, 3)),
                            np.zeros(n), ff)
    # the fused wrench stage (controller/control_law.py): Aᵀ, feed-forward, SMC
    motion = np.zeros((5, 6))
    motion[0] = motion[2] = pose
    control_law._wrench_step(model.anchors, model.cable_points, np.empty((3 + 2 * n, 3)),
                             np.empty(n), np.empty((6, n)), True, motion, True,
                             *wt.call_args(1), law._axes, True, True, law.block,
                             *law.dynamics_args)
    # the reference: the multi-sine motions (their envelope's minimum-jerk profile with them)
    trajectory_kernels.smoothstep5(0.5)
    trajectory_kernels._smoothstep5_many_into(np.full(1, 0.5), np.empty((1, 3)))
    sine = np.array([[0.0, 0.1, 1.0, 0.0]])
    trajectory_kernels._multisine_into(1.0, pose, sine, 2.5, 10.0, np.empty(6), np.empty(6),
                               np.empty(6))
    trajectory_kernels._multisine_many_into(np.ones(1), pose, sine, 2.5, 10.0, np.empty((1, 6)),
                                    np.empty((1, 6)), np.empty((1, 6)))
    safety._tracking_errors(pose, pose, rate, np.full(3, -1.0), np.ones(3))
    ages = np.zeros(2 * n, dtype=np.int64)
    safety._scan(ages, np.full(n, _ENABLED, dtype=np.int16), 8, _ENABLED, ages,
                 np.arange(2, dtype=np.int64))
    gate._tensions_into(np.full(n, 10.0), 10.0, np.zeros(n), np.full(n, 100.0), np.ones(n))
    gate._torques_into(np.full(n, 10.0), np.full(n, 10.0), ff, np.zeros(n), wt.radius, 10.0,
                       True, np.full(n, 0.1), np.full(n, 4.0), np.empty(n))
    # estimation: stretch (directly: a config may have it off), the cable monitor, FK, rate
    fresh = np.ones(n, dtype=bool)
    tensions = np.full(n, 20.0)
    stretch._geometric_into(state.lengths, tensions, fresh, tensions, np.zeros(n), 1.0,
                            np.empty(n), np.empty(n))
    monitor = fault_monitor.CableMonitor(model)
    slack = tensions.copy()
    slack[0] = 0.0
    monitor.check(tensions, slack, fresh, state.lengths, fresh, pose)
    solver = fk.ForwardKinematics(model)
    found = solver.solve(state.lengths)
    solver.solve(state.lengths, found.pose)
    solver.solve(state.lengths, found.pose.tolist(), trace=[])
    rates = velocity.VelocityEstimator(model, _DT)
    rates.reset(pose)
    rates.update(pose, state.lengths)
    # the fused estimate (controller/estimate.py) with the loop's argument types: int16 drive
    # states, the monitor's counters, the FK's warm buffers
    st = stretch.CableStretch(robot.cable_stiffness)
    motion = np.zeros((5, 6))
    motion[0] = found.pose
    estimate._estimate_step(state.lengths.copy(), tensions, fresh, tensions,
                            st.max_deviation_n, True, st.block, True,
                            np.full(n, _ENABLED, dtype=np.int16), _ENABLED, monitor.flags,
                            monitor._limits, monitor.counters, monitor.means, True, True,
                            model.anchors, model.cable_points, motion, *solver.warm_block_args,
                            True, pose.copy(), np.zeros(6), 0.5, 1.0)


def warm_up(robot: RobotConfig, stream: TextIO | None = sys.stderr) -> float:
    """`compile_kernels` once per process; returns the seconds it took (0 when already done).
    When anything had to be compiled, one line on ``stream`` says so."""
    global _warmed
    if _warmed:
        return 0.0
    before = compiled_count()
    start = time.perf_counter()
    compile_kernels(robot)
    seconds = time.perf_counter() - start
    _warmed = True
    if compiled_count() > before:
        numba_cache.announce_compile(seconds, stream)   # once per process, the plant's too
    return seconds
