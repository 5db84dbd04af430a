"""The real-time loop: one cycle is a short pipeline of stages at the configured rate,

    hardware.read → estimate → safety monitor → the state's handler → command gate
    → hardware.write → record and telemetry,

each stage its own module: drivers/hardware.py (the boundary; the loop knows no frame),
controller/estimate.py, controller/safety.py (every watchdog; the supervisor, alone, decides
transitions), controller/handlers.py (start-up, ramp, track, hold, stop) with
controller/control_law.py (SMC + distribution), controller/gate.py (every tension and drive
torque, the winch feed-forward included, within the limits and the rate limit: the last thing
before the wire). They share the run's buffers (controller/context.py). Drive enabling is
the hardware's lifecycle: the handlers ask the hardware to enable or disable the drives, and
the hardware's write gives each drive its controlword; the loop knows no CiA 402.

The loop owns time (`controller/timing.py`): wall clock with absolute deadlines, or lockstep with
the emulator; the code path is the same. Nothing heavy on the hot path: arrays are
preallocated, the OS policy (controller/realtime.py) is set once around the run, telemetry is a
copy into a ring buffer, and nothing is logged per cycle.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.context import LoopContext
from cdrpr.controller.control_law import ControlLaw, TensionLaw
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.estimate import Estimator
from cdrpr.controller.fault_monitor import CableMonitor
from cdrpr.controller.fk import ForwardKinematics
from cdrpr.controller.gate import CommandGate
from cdrpr.controller.handlers import Hold, Parts, Ramp, StartUp, Stop, Track
from cdrpr.controller.kernels import warm_up
from cdrpr.controller.loop_config import LoopConfig, SafetyConfig
from cdrpr.controller.model import RobotModel
from cdrpr.controller.realtime import loop_policy
from cdrpr.controller.record import RunRecord, TelemetryFeed, TelemetrySink
from cdrpr.controller.safety import SafetyMonitor
from cdrpr.controller.smc import SlidingModeController
from cdrpr.controller.stretch import CableStretch
from cdrpr.controller.supervisor import State, Supervisor
from cdrpr.controller.tension import TensionDistributor
from cdrpr.controller.timing import (
    DECODE,
    DIST,
    ENCODE,
    FK,
    SMC,
    STAGES,
    SUPERVISOR,
    TELEMETRY,
    Clock,
    CycleTimer,
)
from cdrpr.controller.trajectory import Trajectory
from cdrpr.controller.velocity import VelocityEstimator
from cdrpr.controller.winch import WinchTorques
from cdrpr.drivers.hardware import Hardware

__all__ = ["STAGES", "ControlLoop", "Controller", "RunRecord", "TelemetrySink", "TensionLaw"]

# the states the cycle tests, looked up once (an enum member's class lookup costs ~0.15 µs)
_STARTUP, _TRACKING = State.STARTUP, State.TRACKING


# (cycle) -> (pose, pose rate) replacing the FK estimate, or None to keep it: an evaluation
# hook (the emulator's truth as an oracle); a rig has no such source.
PoseSource = Callable[[int], "tuple[np.ndarray, np.ndarray] | None"]


@dataclass
class Controller:
    """The built parts of one controller (tools/service.py assembles them from a config)."""

    robot: RobotConfig
    loop_cfg: LoopConfig
    safety_cfg: SafetyConfig
    smc: SlidingModeController
    distributor: TensionDistributor
    fk: ForwardKinematics
    velocity: VelocityEstimator
    trajectory_factory: Callable[[np.ndarray], Trajectory]
    tension_law: TensionLaw | None = None


class ControlLoop:
    """One controller instance on one piece of hardware."""

    def __init__(self, controller: Controller, hardware: Hardware, clock: Clock, *,
                 duration_s: float, telemetry: TelemetrySink | None = None,
                 truth: Callable[[int], np.ndarray | None] | None = None,
                 max_cycles: int | None = None) -> None:
        c = controller
        self.robot, self.loop_cfg, self.safety_cfg = c.robot, c.loop_cfg, c.safety_cfg
        self.hardware, self.clock = hardware, clock
        self.duration_s = duration_s
        self.pose_source: PoseSource | None = None
        self.period = c.loop_cfg.period_s
        self.distributor, self.smc = c.distributor, c.smc
        model = RobotModel(c.robot)
        snap = hardware.snapshot
        self.ctx = ctx = LoopContext(c.robot, self.period)
        self.active = ctx.active
        self.timer = CycleTimer()
        self.timer.set_breakdown(STAGES)
        n = max_cycles if max_cycles is not None else self._cycles_for(duration_s)
        self.record = RunRecord.allocate(n, ctx.n_cables, len(snap.heartbeat_nodes))
        self.supervisor = sup = Supervisor(c.safety_cfg, self.period, on_enter=self._entered)
        self.estimator = Estimator(ctx, model, c.fk, c.velocity,
                                   CableStretch(c.robot.cable_stiffness,
                                                max_deviation_n=c.robot.stretch_max_deviation_n),
                                   CableMonitor(model))
        self.monitor = SafetyMonitor(ctx, sup, snap, hardware.node_names, self.timer,
                                     c.safety_cfg, c.robot,
                                     self._isolate)
        self.law = law = ControlLaw(ctx, model, TaskSpaceDynamics(c.robot), c.smc,
                                    c.distributor, self.monitor, self.timer, c.tension_law)
        self.winch = WinchTorques(c.robot, self.period)
        self.gate = CommandGate(ctx, c.safety_cfg.tension_rate_limit_n_per_cycle, self.winch)
        parts = Parts(ctx, sup, snap, law, self.gate, c.safety_cfg, hardware)
        self.wait = StartUp(parts, hardware.node_names, c.trajectory_factory)
        self.hold = Hold(parts)
        # indexed by State: STARTUP, (1: unused), RAMP, TRACKING, HOLD, STOPPING, STOPPED
        self._handlers = (self.wait, None, Ramp(parts, self.record),
                          Track(parts, self.winch), self.hold, Stop(parts), None)
        self.telemetry = (TelemetryFeed(telemetry, sup, truth) if telemetry is not None
                          else None)
        self._stop_request: str | None = None
        self._paused = False

    def _cycles_for(self, duration_s: float) -> int:
        # start-up, tracking for the duration, the stop sequence, and margin
        c = self.safety_cfg
        extra = (c.heartbeat_timeout_s + c.enable_timeout_s + c.ramp_s + c.hold_s
                 + c.stop_ramp_s + 1.0)
        return math.ceil((duration_s + extra) / self.period) + 16

    # -- parts an experiment swaps before the run ------------------------------------------
    @property
    def tension_law(self) -> TensionLaw | None:
        return self.law.tension_law

    @tension_law.setter
    def tension_law(self, law: TensionLaw | None) -> None:
        self.law.tension_law = law

    @property
    def trajectory_factory(self) -> Callable[[np.ndarray], Trajectory]:
        return self.wait.trajectory_factory  # type: ignore[no-any-return]

    @trajectory_factory.setter
    def trajectory_factory(self, factory: Callable[[np.ndarray], Trajectory]) -> None:
        self.wait.trajectory_factory = factory

    @property
    def trajectory(self) -> Trajectory | None:
        return self.ctx.trajectory

    # -- control from outside (signal handlers) ----------------------------------------
    def request_stop(self, why: str) -> None:
        """Ask for a controlled shutdown (safe from a signal handler: one attribute write)."""
        self._stop_request = why

    def _isolate(self, active: np.ndarray) -> None:
        """A broken cable's drive off (the hardware) and out of the distribution."""
        self.hardware.isolate_drives(active)
        self.law.set_active(active)

    def _entered(self, state: State, t: float) -> None:
        if state == State.HOLD:
            self.hold.enter()

    # -- the loop ------------------------------------------------------------------------
    def run(self) -> RunRecord:
        """Run until the supervisor reaches STOPPED (or the record is full)."""
        warm_up(self.robot, stream=None)   # compiled before the first cycle (done once)
        hw, sup, record = self.hardware, self.supervisor, self.record
        with loop_policy(self.loop_cfg.realtime_priority, not self.clock.lockstep,
                         self.loop_cfg.gc_freeze,
                         lambda warning: sup.event(0.0, "scheduling", warning)):
            hw.configure()
            hw.activate()
            self.clock.start()
            k = 0
            while sup.state != State.STOPPED and record.cycles < record.capacity:
                k = self._cycle(k) + 1
            if sup.state != State.STOPPED:
                hw.deactivate(k)
                sup.event(k * self.period, "record_full",
                          "the run record is full: drives disabled")
        return record

    def _cycle(self, k: int) -> int:
        """Run cycle ``k`` — or, after a wake-up more than a period late (a stall), the next
        cycle on the schedule, on time: the ones in between are skipped. One late cycle
        with its full receive window, not a burst of late cycles that find no sensor frames
        (what made a 20 ms host stall a stale-sensor trip). Returns the cycle run."""
        clock, sup, ctx, timer = self.clock, self.supervisor, self.ctx, self.timer
        snap = self.hardware.snapshot
        wake = clock.wait_until(k)
        ctx.stall_us = 0.0
        resume = clock.resume_after(k, wake)
        if resume != k:
            ctx.stall_us = (wake - clock.deadline_ns(k)) * 1e-3
            timer.record_skip(resume - k, ctx.stall_us)
            k = resume
            wake = clock.wait_until(k)
        ctx.steps = k - ctx.k if ctx.k >= 0 else 1
        ctx.k = k
        jitter_us = 0.0 if clock.lockstep else (wake - clock.deadline_ns(k)) * 1e-3
        t = k * self.period
        # hardware.read: SYNC k, this cycle's frames into the snapshot
        sync_ns = time.perf_counter_ns()
        decode_ns = self.hardware.read(
            k, clock.receive_deadline_ns(k, self.loop_cfg.receive_fraction))
        t0 = time.perf_counter_ns()
        if self._stop_request is not None:
            sup.interrupt(t, self._stop_request)
            self._stop_request = None
        if sup.state == _TRACKING and t >= self.duration_s + ctx.tracking_t0:
            sup.complete(t)
        # estimate
        self.estimator.update(snap, sup.state)
        if self.pose_source is not None:
            self._override_pose(k)
        t1 = time.perf_counter_ns()
        # safety monitor, then the state's handler (its SMC and distribution timed inside)
        timer.record_stage(SMC, 0.0)
        timer.record_stage(DIST, 0.0)
        self.monitor.estimated(t, self.estimator)
        self.monitor.watch(t)
        st = sup.state
        if st != _TRACKING:
            self.winch.reset()  # the feed-forward follows the reference only while tracking
        handler = self._handlers[st]
        if handler is not None:
            handler.step(t)
        if self.wait.resync_at is not None:
            clock.resync(self.wait.resync_at)
            self.wait.resync_at = None
            self._paused = True   # the start-up's set-up is not a cycle's work: not timed
        t3 = time.perf_counter_ns()
        # command gate, hardware.write (nothing before the nodes are there)
        if ctx.commanding or sup.state != _STARTUP:
            ctx.commanding = True
            self.hardware.write(k, self.gate.torques())
        t4 = time.perf_counter_ns()
        # the breakdown, once the commands are out (instrumentation, not the cycle's work)
        if snap.complete_ns:
            timer.record_sync_to_last_frame((snap.complete_ns - sync_ns) * 1e-3)
        timer.record_stage(DECODE, decode_ns * 1e-3)
        timer.record_stage(FK, (t1 - t0) * 1e-3)
        timer.record_stage(SUPERVISOR, (t3 - t1) * 1e-3 - timer.stage_us(SMC)
                           - timer.stage_us(DIST))
        timer.record_stage(ENCODE, (t4 - t3) * 1e-3)
        compute_us = (t4 - t0 + decode_ns) * 1e-3
        if clock.lockstep:
            missed = False
        else:   # a cycle run after skipping others is late by definition
            missed = ctx.stall_us > 0.0 or time.perf_counter_ns() > clock.deadline_ns(k + 1)
        if self._paused:
            self._paused = False
        else:
            timer.record(compute_us, jitter_us, missed)
        # record and telemetry
        self.record.store(k, t, int(sup.state), ctx, snap)
        if self.telemetry is not None:
            self.telemetry.send(k, t, ctx, snap, self.smc.sliding, compute_us, jitter_us)
        end = time.perf_counter_ns()
        timer.record_stage(TELEMETRY, (end - t4) * 1e-3)
        if not clock.lockstep:   # the cycle's work: all but the wait for its sensor frames
            timer.record_overrun(end - t0 + decode_ns > clock.period_ns)
        return k

    def _override_pose(self, k: int) -> None:
        """Replace the FK estimate by ``pose_source``'s pose and rate for cycle ``k``."""
        got = self.pose_source(k) if self.pose_source is not None else None
        if got is not None:
            self.ctx.pose[:] = got[0]
            self.ctx.pose_rate[:] = got[1]
