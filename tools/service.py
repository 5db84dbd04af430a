"""Assembling the controller service from a config: the parts of the loop, the bus, the
recording. The same assembly serves the rig and the emulator; only the bus differs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from cdrpr.controller.control_config import ControlConfig, parse_control_config
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.feasibility import check_trajectory
from cdrpr.controller.fk import ForwardKinematics
from cdrpr.controller.kernels import warm_up
from cdrpr.controller.loop import ControlLoop, TelemetrySink
from cdrpr.controller.model import RobotModel
from cdrpr.controller.smc import SlidingModeController
from cdrpr.controller.tension import TensionDistributor
from cdrpr.controller.timing import LockstepClock, WallClock
from cdrpr.controller.trajectory import Trajectory, make_trajectory
from cdrpr.controller.velocity import VelocityEstimator
from cdrpr.drivers.codec import Codec
from cdrpr.drivers.frame_hardware import FrameHardware
from cdrpr.drivers.frames import FrameMap
from cdrpr.drivers.receiver import CycleReceiver
from cdrpr.drivers.recording import BusRecorder
from cdrpr.tools.config_loader import Config


class RecordedBus:
    """A bus whose sent and received frames also go to a `BusRecorder` (``--can-log``)."""

    def __init__(self, bus: can.BusABC, recorder: BusRecorder) -> None:
        self._bus = bus
        self.recorder = recorder

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout)
        self.recorder.tx(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self._bus.recv(timeout)
        if msg is not None:
            self.recorder.rx(msg)
        return msg


@dataclass(frozen=True)
class ControllerChoice:
    """What a run controls with: the gains preset, the estimate, the trajectory."""

    trajectory: str
    preset: str = "default"
    disturbance_estimate: bool | None = None   # None: the config's choice
    rate_hz: float | None = None               # None: loop.rate_hz


def control_config(cfg: Config) -> ControlConfig:
    return getattr(cfg, "control", None) or parse_control_config(cfg.raw)


def trajectory_factory(cfg: Config, name: str) -> Callable[[np.ndarray], Trajectory]:
    """Build the named trajectory from the pose the platform is at, and check it (workspace
    and wrench feasibility along the path); a failing check raises `TrajectoryError`."""
    dynamics = TaskSpaceDynamics(cfg.robot)

    def build(start_pose: np.ndarray) -> Trajectory:
        traj = make_trajectory(name, start_pose, cfg.robot)
        check_trajectory(traj, cfg.robot, dynamics)
        return traj

    return build


def build_loop(cfg: Config, bus: can.BusABC, *, choice: ControllerChoice, lockstep: bool,
               duration_s: float, telemetry: TelemetrySink | None = None,
               truth: Callable[[int], np.ndarray | None] | None = None,
               frame_map: FrameMap | None = None) -> ControlLoop:
    """Every part of the controller for one run on ``bus``; the compiled kernels are made
    ready first (one line on stderr when they had to be compiled)."""
    robot = cfg.robot
    warm_up(robot)
    ctrl = control_config(cfg)
    rate = choice.rate_hz or cfg.loop.rate_hz
    period = 1.0 / rate
    loop_cfg = cfg.loop if rate == cfg.loop.rate_hz else _with_rate(cfg, rate)
    fm = frame_map if frame_map is not None else FrameMap.load(cfg.can.dbc)
    codec = Codec(fm, robot.tension_min, robot.tension_max, robot.drum_radius,
                  fd=bool(cfg.can.fd))
    receiver = CycleReceiver(codec, robot.metres_per_count, robot.length_at_zero)
    model = RobotModel(robot)
    gains = ctrl.gains_for(choice.preset, choice.trajectory)
    estimate = (ctrl.disturbance_estimate if choice.disturbance_estimate is None
                else choice.disturbance_estimate)
    smc = SlidingModeController(robot, gains, period, disturbance_estimate=estimate)
    d = ctrl.distribution
    distributor = TensionDistributor(robot, method=d.method, reference=d.reference,
                                     rate_limit_n=d.rate_limit_n)
    clock = (LockstepClock(period, loop_cfg.lockstep_timeout_s) if lockstep
             else WallClock(period))
    return ControlLoop(
        robot, hardware=FrameHardware(bus, codec, receiver), clock=clock, loop_cfg=loop_cfg,
        safety_cfg=cfg.safety, smc=smc, distributor=distributor,
        fk=ForwardKinematics(model), velocity=VelocityEstimator(model, period),
        trajectory_factory=trajectory_factory(cfg, choice.trajectory),
        duration_s=duration_s, telemetry=telemetry, truth=truth)


def _with_rate(cfg: Config, rate: float):  # type: ignore[no-untyped-def]
    import dataclasses

    return dataclasses.replace(cfg.loop, rate_hz=rate)


def default_report_path(name: str) -> Path:
    return Path.cwd() / name
