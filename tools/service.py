"""Assembling the controller service from a config: the parts of the loop, the bus, the
recording. The same assembly serves the rig and the emulator; only the bus differs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
from cdrpr.controller.control_config import ControlConfig, parse_control_config
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.feasibility import check_trajectory
from cdrpr.controller.fk import ForwardKinematics
from cdrpr.controller.kernels import warm_up
from cdrpr.controller.loop import Controller, ControlLoop, TelemetrySink
from cdrpr.controller.model import RobotModel
from cdrpr.controller.smc import SlidingModeController
from cdrpr.controller.tension import TensionDistributor
from cdrpr.controller.timing import LockstepClock, WallClock
from cdrpr.controller.trajectory import Trajectory, make_trajectory
from cdrpr.controller.velocity import VelocityEstimator
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.canopen_hardware import CanopenHardware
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

    @property
    def inner(self) -> Any:
        """The bus wrapped (the bus health looks under wrappers: drivers/bus_health.py)."""
        return self._bus

    def __getattr__(self, name: str) -> Any:   # channel_info, state, ...: the bus's own
        return getattr(self._bus, name)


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


def canopen_hardware(cfg: Config, bus: can.BusABC, period_s: float, *,
                     commissioned: bool = False) -> CanopenHardware:
    """The configured CANopen network on ``bus`` (drivers/canopen_hardware.py): the rig's
    and the emulated prototype's alike; ``commissioned``: the bus needs no commissioning."""
    r = cfg.robot
    return CanopenHardware(bus, canopen_config_of(cfg.raw, cfg.path.parent),
                           period_s=period_s, drum_radius=r.drum_radius,
                           tension_min=r.tension_min, tension_max=r.tension_max,
                           metres_per_count=r.metres_per_count,
                           length_at_zero=r.length_at_zero, commissioned=commissioned)


def build_loop(cfg: Config, bus: can.BusABC, *, choice: ControllerChoice, lockstep: bool,
               duration_s: float, telemetry: TelemetrySink | None = None,
               truth: Callable[[int], np.ndarray | None] | None = None,
               commissioned: bool = False) -> ControlLoop:
    """Every part of the controller for one run on ``bus`` (the CANopen network, commissioned
    when the run starts unless ``commissioned``); the compiled kernels are made ready first
    (one line on stderr when they had to be compiled)."""
    robot = cfg.robot
    warm_up(robot)
    ctrl = control_config(cfg)
    rate = choice.rate_hz or cfg.loop.rate_hz
    period = 1.0 / rate
    loop_cfg = cfg.loop if rate == cfg.loop.rate_hz else _with_rate(cfg, rate)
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
    controller = Controller(robot, loop_cfg, cfg.safety, smc, distributor,
                            ForwardKinematics(model), VelocityEstimator(model, period),
                            trajectory_factory(cfg, choice.trajectory))
    hardware = canopen_hardware(cfg, bus, period, commissioned=commissioned)
    return ControlLoop(controller, hardware, clock, duration_s=duration_s, telemetry=telemetry,
                       truth=truth)


def _with_rate(cfg: Config, rate: float):  # type: ignore[no-untyped-def]
    import dataclasses

    return dataclasses.replace(cfg.loop, rate_hz=rate)

