"""The real-time loop: one cycle is SYNC → sensor frames → FK → SMC → distribution → safety →
drive commands, at the configured rate, with the supervisor deciding what is commanded.

The loop owns time (`controller/timing.py`): wall clock with absolute deadlines, or lockstep with
the emulator; the code path is the same. The hardware (drivers/hardware.py: read, write, a
lifecycle) is passed in and the loop knows no frame, so the rig and the emulator differ by
configuration only. Nothing heavy
on the hot path: arrays are preallocated, the garbage collector is frozen while the loop runs,
telemetry is a copy into a ring buffer, and nothing is logged per cycle.

Safety: every commanded tension passes `_command` — clipped to [u_min, u_max], its change per
cycle limited — and the codec refuses to encode anything outside the limits besides.
"""

from __future__ import annotations

import gc
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.estimate import (
    ESTIMATED,
    ESTIMATED_NO_RATE,
    FK_DONE,
    INCOMPLETE,
    SCREENED,
    _estimate_step,
)
from cdrpr.controller.fault_monitor import CableMonitor, Finding, NodeWatch, drives_not_enabled
from cdrpr.controller.fk import ForwardKinematics
from cdrpr.controller.kernels import warm_up
from cdrpr.controller.kinematics import structure_at_pose_into
from cdrpr.controller.loop_config import LoopConfig, SafetyConfig
from cdrpr.controller.model import RobotModel
from cdrpr.controller.realtime import set_fifo, set_fifo_threads, set_normal
from cdrpr.controller.smc import SlidingModeController
from cdrpr.controller.stretch import CableStretch
from cdrpr.controller.supervisor import State, Supervisor
from cdrpr.controller.tension import TensionDistributor
from cdrpr.controller.timing import Clock, CycleTimer
from cdrpr.controller.trajectory import Trajectory
from cdrpr.controller.velocity import VelocityEstimator
from cdrpr.controller.winch import WinchTorques
from cdrpr.drivers import cia402
from cdrpr.drivers.hardware import Hardware
from cdrpr.drivers.receiver import NEVER

# The GIL switch interval while a wall-clock loop runs: another thread of the process (the
# telemetry sender) holds the GIL at most this long when the loop wants it (Python's default,
# 5 ms, is a whole period at 200 Hz).
SWITCH_INTERVAL_S = 2e-4

STAGES = ("decode", "fk", "supervisor", "smc", "distribution", "encode", "telemetry")
_DECODE, _FK, _SUPERVISOR, _SMC, _DIST, _ENCODE, _TELEMETRY = range(len(STAGES))


class TelemetrySink:
    """What the loop needs of telemetry (controller/telemetry.py's Telemetry is one)."""

    def log_cycle(self, t: float, desired: np.ndarray, estimate: np.ndarray,
                  truth: np.ndarray | None, tensions_cmd: np.ndarray,
                  tensions_meas: np.ndarray, lengths: np.ndarray, sliding: np.ndarray,
                  compute_us: float, jitter_us: float, state: int) -> None: ...

    def log_event(self, t: float, kind: str, detail: str) -> None: ...


class TensionLaw(Protocol):
    """A control law that maps the reference and the measured cable lengths straight to
    tensions, in place of SMC + distribution (e.g. controller/joint_space.py). The loop still
    runs FK for its watchdogs, and every tension it returns passes `ControlLoop._command`."""

    def reset(self, lengths: np.ndarray) -> None: ...

    def update(self, desired: np.ndarray, desired_rate: np.ndarray, desired_acc: np.ndarray,
               lengths: np.ndarray) -> np.ndarray: ...


# (cycle) -> (pose, pose rate) replacing the FK estimate, or None to keep it: an evaluation
# hook (the emulator's truth as an oracle); a rig has no such source.
PoseSource = Callable[[int], "tuple[np.ndarray, np.ndarray] | None"]


@dataclass
class RunRecord:
    """Per-cycle history of a run (preallocated; rows 0..cycles-1 are valid)."""

    t: np.ndarray            # (n,) s
    cycle: np.ndarray        # (n,) the loop's un-wrapped cycle number (a stall skips some)
    state: np.ndarray        # (n,) supervisor state
    desired: np.ndarray      # (n, 6)
    estimate: np.ndarray     # (n, 6)
    tensions_cmd: np.ndarray  # (n, m)
    tensions_meas: np.ndarray  # (n, m)
    lengths: np.ndarray      # (n, m)
    cycles: int = 0
    tracking_start_t: float = math.nan

    @classmethod
    def allocate(cls, n: int, m: int) -> RunRecord:
        return cls(np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int8),
                   np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, m)), np.zeros((n, m)),
                   np.zeros((n, m)))

    @property
    def capacity(self) -> int:
        return self.t.shape[0]


class ControlLoop:
    """One controller instance on one bus."""

    def __init__(self, robot: RobotConfig, *, hardware: Hardware, clock: Clock,
                 loop_cfg: LoopConfig,
                 safety_cfg: SafetyConfig, smc: SlidingModeController,
                 distributor: TensionDistributor, fk: ForwardKinematics,
                 velocity: VelocityEstimator,
                 trajectory_factory: Callable[[np.ndarray], Trajectory],
                 duration_s: float,
                 telemetry: TelemetrySink | None = None,
                 truth: Callable[[int], np.ndarray | None] | None = None,
                 max_cycles: int | None = None,
                 pose_source: PoseSource | None = None,
                 tension_law: TensionLaw | None = None) -> None:
        self.robot = robot
        self.model = RobotModel(robot)
        self.dynamics = TaskSpaceDynamics(robot)
        self.hardware, self.receiver, self.clock = hardware, hardware.snapshot, clock
        self.loop_cfg, self.safety_cfg = loop_cfg, safety_cfg
        self.smc, self.distributor, self.fk, self.velocity = smc, distributor, fk, velocity
        self.trajectory_factory = trajectory_factory
        self.duration_s = duration_s
        self.telemetry = telemetry
        self.truth = truth
        self.pose_source = pose_source
        self.tension_law = tension_law
        self.period = loop_cfg.period_s
        self.supervisor = Supervisor(safety_cfg, self.period)
        self.timer = CycleTimer()
        self.timer.set_breakdown(STAGES)
        n = max_cycles if max_cycles is not None else self._cycles_for(duration_s)
        m = self.model.n_cables
        self.record = RunRecord.allocate(n, m)
        self._stop_request: str | None = None
        self._smc_ns = 0
        self._dist_ns = 0
        self._paused = False
        self._last_k = -1        # the cycle run before this one
        self._steps = 1          # periods since the cycle run before this one
        self._stall_us = 0.0     # this cycle: how late the wake-up was when it skipped cycles
        self._at = np.zeros((6, m))  # Aᵀ at the pose estimate of cycle `_at_k`
        self._at_k = -1
        self._ik = (np.zeros((3, 3)), np.zeros((m, 3)), np.zeros((m, 3)), np.zeros(m))  # scratch

        self.winch = WinchTorques(robot, self.period)
        self._torques = np.zeros(len(robot.tension_min))
        self.u_min = np.array(robot.tension_min)
        self.u_max = np.array(robot.tension_max)
        self.u_cmd = np.clip(0.5 * (self.u_min + self.u_max), self.u_min, self.u_max)
        self.u_start = self.u_cmd.copy()
        self.u_target = self.u_cmd.copy()
        self.controlword = np.full(m, cia402.SHUTDOWN, dtype=np.int64)
        self.drives_on = False
        self.pose = np.array(robot.home_pose, dtype=float)
        self.pose_rate = np.zeros(6)
        self.pose_ok = False
        self.hold_pose = self.pose.copy()
        self.desired = self.pose.copy()
        self.desired_rate = np.zeros(6)
        self.desired_acc = np.zeros(6)
        self.trajectory: Trajectory | None = None
        self.tracking_t0 = 0.0
        self.residual = 0.0
        self._have_pose = False
        self._emcy_seen = 0
        receiver = self.receiver
        self._required_nodes = np.array([s for s, n in enumerate(receiver.heartbeat_nodes)
                                         if n in hardware.node_names])
        # fault detectors beside the watchdogs (controller/fault_monitor.py, docs/faults.md)
        self.cables = CableMonitor(self.model)
        self.stretch = CableStretch(robot.cable_stiffness)   # FK on L_drum + T/k
        st, cm = self.stretch, self.cables
        # `_estimate_step`'s fixed arguments (controller/estimate.py)
        self._est_stretch = (st.compliance, st.max_deviation_n, st.enabled, st.tensions,
                             st.lengths)
        self._est_monitor = (np.zeros(self.model.n_cables, dtype=bool), cm.sensor_bad,
                             cm._limits, cm.collapsed, cm.dead, cm.implausible, cm._mean_meas,
                             cm._mean_cmd, cm._low)
        self._est_fk = (self.model.anchors, self.model.cable_points, self.pose,
                        *fk._warm_args)
        self.nodes = NodeWatch(len(receiver.heartbeat_nodes))
        self.active = np.ones(m, dtype=bool)   # False: a cable found broken (drive off)
        # the infeasibility watchdog's own distribution of the static wrench (full limits)
        self._holding = TensionDistributor(robot)
        self._events_sent = 0

    def _cycles_for(self, duration_s: float) -> int:
        # start-up, tracking for the duration, the stop sequence, and margin
        c = self.safety_cfg
        extra = (c.heartbeat_timeout_s + c.enable_timeout_s + c.ramp_s + c.hold_s
                 + c.stop_ramp_s + 1.0)
        return math.ceil((duration_s + extra) / self.period) + 16

    # -- control from outside (signal handlers) ----------------------------------------
    def request_stop(self, why: str) -> None:
        """Ask for a controlled shutdown (safe from a signal handler: one attribute write)."""
        self._stop_request = why

    # -- the loop ------------------------------------------------------------------------
    def run(self) -> RunRecord:
        """Run until the supervisor reaches STOPPED (or the record is full)."""
        warm_up(self.robot, stream=None)   # compiled before the first cycle (done once)
        gc_was_enabled = gc.isenabled()
        wall = not self.clock.lockstep
        priority = self.loop_cfg.realtime_priority
        realtime = wall and priority > 0
        helpers: list[int] = []
        if realtime:
            warning = set_fifo(priority)
            if warning is not None:
                self.supervisor.event(0.0, "scheduling", warning)
                realtime = False
            else:   # the process's other threads below the loop, above ordinary jobs
                helpers = set_fifo_threads(max(1, priority - 1))
        switch_interval = sys.getswitchinterval()
        if wall:
            sys.setswitchinterval(min(switch_interval, SWITCH_INTERVAL_S))
        if self.loop_cfg.gc_freeze:
            gc.collect()
            gc.freeze()
            gc.disable()
        try:
            self.hardware.configure()
            self.hardware.activate()
            self.clock.start()
            k = 0
            record = self.record
            while self.supervisor.state != State.STOPPED and record.cycles < record.capacity:
                k = self._cycle(k) + 1
            if self.supervisor.state != State.STOPPED:
                self.hardware.deactivate(k)
                self.supervisor.event(k * self.period, "record_full",
                                      "the run record is full: drives disabled")
        finally:
            sys.setswitchinterval(switch_interval)
            for tid in helpers:
                set_normal(tid)
            if realtime:
                set_normal()
            if self.loop_cfg.gc_freeze:
                gc.unfreeze()
                if gc_was_enabled:
                    gc.enable()
        return self.record

    def _cycle(self, k: int) -> int:
        """Run cycle ``k`` — or, after a wake-up more than a period late (a stall), the next
        cycle on the schedule, on time: the ones in between are skipped. One late cycle
        with its full receive window, not a burst of late cycles that find no sensor frames
        (what made a 20 ms host stall a stale-sensor trip). Returns the cycle run."""
        clock, sup, rec = self.clock, self.supervisor, self.receiver
        wake = clock.wait_until(k)
        self._stall_us = 0.0
        resume = clock.resume_after(k, wake)
        if resume != k:
            self._stall_us = (wake - clock.deadline_ns(k)) * 1e-3
            self.timer.record_skip(resume - k, self._stall_us)
            k = resume
            wake = clock.wait_until(k)
        self._steps = k - self._last_k if self._last_k >= 0 else 1
        self._last_k = k
        jitter_us = 0.0 if clock.lockstep else (wake - clock.deadline_ns(k)) * 1e-3
        t = k * self.period
        sync_ns = time.perf_counter_ns()
        decode_ns = self.hardware.read(
            k, clock.receive_deadline_ns(k, self.loop_cfg.receive_fraction))
        t0 = time.perf_counter_ns()
        if rec.complete_ns:
            self.timer.record_sync_to_last_frame((rec.complete_ns - sync_ns) * 1e-3)
        self.timer.record_stage(_DECODE, decode_ns * 1e-3)

        if self._stop_request is not None:
            sup.interrupt(t, self._stop_request)
            self._stop_request = None
        if t >= self.duration_s + self._tracking_offset() and sup.state == State.TRACKING:
            sup.complete(t)

        self._estimate(t)
        if self.pose_source is not None:
            self._override_pose(k)
        t1 = time.perf_counter_ns()
        self.timer.record_stage(_FK, (t1 - t0) * 1e-3)
        self._smc_ns = self._dist_ns = 0
        self._watch(t)
        self._decide(t)
        t3 = time.perf_counter_ns()
        self.timer.record_stage(_SMC, self._smc_ns * 1e-3)
        self.timer.record_stage(_DIST, self._dist_ns * 1e-3)
        self.timer.record_stage(_SUPERVISOR, (t3 - t1 - self._smc_ns - self._dist_ns) * 1e-3)
        self._send_commands(k)
        t4 = time.perf_counter_ns()
        self.timer.record_stage(_ENCODE, (t4 - t3) * 1e-3)

        compute_us = (t4 - t0 + decode_ns) * 1e-3
        if clock.lockstep:
            missed = False
        else:   # a cycle run after skipping others is late by definition
            missed = self._stall_us > 0.0 or time.perf_counter_ns() > clock.deadline_ns(k + 1)
        if self._paused:
            self._paused = False
        else:
            self.timer.record(compute_us, jitter_us, missed)
        self._store(k, t)
        if self.telemetry is not None:
            truth = self.truth(k) if self.truth is not None else None
            self.telemetry.log_cycle(t, self.desired, self.pose, truth, self.u_cmd,
                                     rec.tensions, rec.lengths, self.smc.sliding, compute_us,
                                     jitter_us, int(sup.state))
            if len(sup.events) != self._events_sent:
                for e in sup.events[self._events_sent:]:
                    self.telemetry.log_event(e.t, e.kind, e.detail)
                self._events_sent = len(sup.events)
        end = time.perf_counter_ns()
        self.timer.record_stage(_TELEMETRY, (end - t4) * 1e-3)
        if not clock.lockstep:   # the cycle's work: all but the wait for its sensor frames
            self.timer.record_overrun(end - t0 + decode_ns > clock.period_ns)
        return k

    def _tracking_offset(self) -> float:
        return self.tracking_t0 if self.supervisor.state == State.TRACKING else math.inf

    # -- estimation -----------------------------------------------------------------------
    def _estimate(self, t: float) -> None:
        """FK on this cycle's lengths (drum lengths + stretch, controller/stretch.py),
        warm-started from the last pose; velocity from it. The common cycle is one compiled
        call (controller/estimate.py); what it leaves to Python continues here."""
        rec, sup, vel = self.receiver, self.supervisor, self.velocity
        monitor = self.drives_on and sup.state in _MONITORED and self.cables.broken is None
        warm = self._have_pose and self.fk._ta is None
        rate_on = self.pose_ok and vel.source == "pose" and vel._previous is not None
        alpha, gain = vel._coefficients(self._steps) if rate_on else (0.0, 0.0)
        stage, n_low, high, code, lm_code, iterations, cost = _estimate_step(
            rec.lengths, rec.tensions, rec.tension_fresh, self.u_cmd, *self._est_stretch,
            monitor, rec.drive_states, _ENABLED, *self._est_monitor, rec.encoders_complete(),
            warm, *self._est_fk, rate_on, vel._previous if rate_on else self.pose, vel._rate,
            alpha, gain, self.pose_rate)
        lengths = self.stretch.lengths if self.stretch.enabled else rec.lengths
        if stage >= ESTIMATED:
            self.residual = math.sqrt(cost / self.model.n_cables)
            reason = sup.watch_fk(True, self.residual, None)
            if reason is not None:
                sup.trip(t, "fk", reason, estimate_ok=False)
            if stage == ESTIMATED_NO_RATE:
                if not self.pose_ok:
                    vel.reset(self.pose)
                self.pose_rate[:] = vel.update(self.pose, lengths, self._steps)
            self._have_pose = True
            self.pose_ok = reason is None
            return
        if stage == SCREENED:
            found = self.cables.conclude(n_low, high, self.u_cmd, rec.tensions, lengths,
                                         rec.encoder_fresh,
                                         self.pose if self._have_pose else None)
            if found is not None and self._on_finding(t, found):
                return
            if not rec.encoders_complete():
                stage = INCOMPLETE
        if stage == INCOMPLETE:
            self.pose_ok = False
            return
        if stage == FK_DONE:
            result = self.fk.warm_result(lengths, code, lm_code, iterations, cost)
        else:
            result = self.fk.solve(lengths, self.pose if self._have_pose else None)
        self.residual = result.residual_m
        reason = sup.watch_fk(result.converged, result.residual_m, result.failure)
        if not result.converged:
            self.pose_ok = False
            if reason is not None and sup.state not in (State.WAIT_NODES,):
                sup.trip(t, "fk", reason, estimate_ok=False)
            return
        if reason is not None:
            sup.trip(t, "fk", reason, estimate_ok=False)
        if not self.pose_ok:
            self.velocity.reset(result.pose)
        self._have_pose = True
        self.pose[:] = result.pose
        self.pose_rate[:] = self.velocity.update(self.pose, lengths, self._steps)
        self.pose_ok = reason is None

    def _on_finding(self, t: float, found: Finding) -> bool:
        """A fault detector's finding; True when the estimate of this cycle is not to be made
        (a cable broke: the last pose stays the trustworthy one)."""
        if found.kind != "cable_break":
            self.supervisor.event(t, found.kind, found.detail)   # ride through
            return False
        i = found.index
        # Seven cables cannot hold the prototype's static wrench within [u_min, u_max] (the
        # cable opposite the broken one would have to go slack; docs/faults.md): the drive
        # of the broken cable goes off at once, the distribution excludes it, controlled stop.
        self.active[i] = False
        self.distributor.set_active(self.active)
        self._holding.set_active(self.active)
        self.controlword[i] = cia402.DISABLE_OPERATION
        self.supervisor.trip(t, "cable_break", found.detail, estimate_ok=False)
        return True

    def _override_pose(self, k: int) -> None:
        """Replace the FK estimate by ``pose_source``'s pose and rate for cycle ``k``."""
        got = self.pose_source(k) if self.pose_source is not None else None
        if got is not None:
            self.pose[:] = got[0]
            self.pose_rate[:] = got[1]

    # -- watchdogs ------------------------------------------------------------------------
    def _watch(self, t: float) -> None:
        sup, rec, cfg = self.supervisor, self.receiver, self.safety_cfg
        if sup.state in (State.WAIT_NODES, State.STOPPING, State.STOPPED):
            return
        # a complete cycle has every sensor age 0 (stale_cycles >= 1): no test needed
        if not rec.complete() and int(rec.sensor_age.max()) >= cfg.stale_cycles:
            worst = int(np.argmax(rec.encoder_age))
            if rec.encoder_age[worst] >= cfg.stale_cycles:
                sup.trip(t, "sensor_stale", f"encoder {worst + 1}: no fresh frame for "
                         f"{_age(rec.encoder_age[worst])} cycles{self._late()}",
                         estimate_ok=False)
                return
            worst = int(np.argmax(rec.tension_age))
            if rec.tension_age[worst] >= cfg.stale_cycles:
                sup.trip(t, "sensor_stale", f"tension sensor {worst + 1}: no fresh frame for "
                         f"{_age(rec.tension_age[worst])} cycles{self._late()}",
                         estimate_ok=self.pose_ok)
        states = rec.drive_states.tolist()
        if self.drives_on and _FAULT in states:
            i = states.index(_FAULT)
            sup.trip(t, "drive_fault", f"drive {i + 1} in fault (error code "
                     f"0x{int(rec.drive_errors[i]):04X})", estimate_ok=self.pose_ok)
        if rec.emcy_count != self._emcy_seen:
            self._emcy_seen = rec.emcy_count
            e = rec.emcy_events[-1]
            sup.trip(t, "emcy", f"EMCY from node 0x{e.node_id:02X}: error code "
                     f"0x{e.error_code:04X}", estimate_ok=self.pose_ok)
        s = self.nodes.check(rec.heartbeat_boots)
        if s is not None:
            node = rec.heartbeat_nodes[s]
            name = self.hardware.node_names.get(node, f"0x{node:02X}")
            sup.trip(t, "node_reset", f"{name} (node 0x{node:02X}) sent a boot-up heartbeat: "
                     "it restarted", estimate_ok=False)
        if self.drives_on and sup.state in (State.RAMP, State.TRACKING, State.HOLD) \
                and states.count(_ENABLED) != len(states):
            i = drives_not_enabled(rec.drive_states, self.active)
            if i is not None:
                name = cia402.DriveState(int(rec.drive_states[i])).name.lower()
                sup.trip(t, "drive_state", f"drive {i + 1} left operation enabled (state "
                         f"{name})", estimate_ok=False)
        reason = sup.watch_overruns(self.timer.overruns_in_a_row)
        if reason is None and self._stall_us > 0.0:
            reason = sup.watch_stall(self._stall_us * 1e-6, self._steps - 1)
            if reason is None:   # ridden through: the operator still learns the loop was blind
                sup.event(t, "stall", f"the loop woke up {self._stall_us * 1e-3:.1f} ms late: "
                          f"{self._steps - 1} cycles skipped, ridden through")
        if reason is not None:
            sup.trip(t, "overrun", reason, estimate_ok=self.pose_ok)
        if sup.state == State.TRACKING and self.pose_ok:
            self._watch_tracking(t)

    def _late(self) -> str:
        """A note for a stale-sensor reason when the loop itself is behind its deadlines
        (a stall: the frames were there, the loop came too late for them)."""
        n = self.timer.overruns_in_a_row
        return f" (the loop is late: {n} cycles longer than a period in a row)" if n else ""

    def _watch_tracking(self, t: float) -> None:
        cfg, sup = self.safety_cfg, self.supervisor
        d, pose = self.desired.tolist(), self.pose.tolist()
        e0, e1, e2 = d[0] - pose[0], d[1] - pose[1], d[2] - pose[2]
        traj = self.trajectory
        pos_limit = cfg.max_position_error_m + (traj.jump_m if traj is not None else 0.0)
        ang_limit = cfg.max_angle_error_rad + (traj.jump_rad if traj is not None else 0.0)
        pos_err = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if pos_err > pos_limit:
            sup.trip(t, "tracking", f"position error {pos_err * 1e3:.1f} mm over the "
                     f"{pos_limit * 1e3:.1f} mm limit", estimate_ok=True)
            return
        ang_err = max(abs(d[3] - pose[3]), abs(d[4] - pose[4]), abs(d[5] - pose[5]))
        if ang_err > ang_limit:
            sup.trip(t, "tracking", f"angle error {math.degrees(ang_err):.2f}° over the "
                     f"{math.degrees(ang_limit):.2f}° limit", estimate_ok=True)
            return
        v = self.pose_rate.tolist()
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        rate = max(abs(v[3]), abs(v[4]), abs(v[5]))
        if speed > cfg.max_speed_m_s:
            sup.trip(t, "velocity", f"speed {speed:.2f} m/s over the {cfg.max_speed_m_s} m/s "
                     "limit", estimate_ok=True)
        elif rate > cfg.max_angular_rate_rad_s:
            sup.trip(t, "velocity", f"angular rate {rate:.2f} rad/s "
                     f"over the {cfg.max_angular_rate_rad_s} rad/s limit", estimate_ok=True)
        lo, hi = self.robot.position_min, self.robot.position_max
        for i in range(3):
            if not lo[i] <= pose[i] <= hi[i]:
                sup.trip(t, "workspace", f"{'xyz'[i]} = {pose[i]:.3f} m outside the workspace "
                         f"[{lo[i]}, {hi[i]}]", estimate_ok=True)
                return

    # -- what to command --------------------------------------------------------------------
    def _static_tensions(self, pose: np.ndarray) -> np.ndarray:
        state = self.model.cable_state(pose)
        at = self.model.structure_matrix(state)
        return self.distributor.solve(at, self.dynamics.static_wrench(pose)).tensions

    def _decide(self, t: float) -> None:
        sup = self.supervisor
        st = sup.state
        if st != State.TRACKING:
            self.winch.reset()  # the feed-forward follows the reference only while tracking
        if st == State.WAIT_NODES:
            self._wait_nodes(t)
        elif st == State.ENABLING:
            self._enabling(t)
        elif st == State.RAMP:
            # Closed loop from the first cycle: the regulator holds the start pose while its
            # share of the command grows from 0 to 1 (torque-controlled winches do not hold
            # position by themselves: an open-loop ramp lets the platform drift).
            s = 1.0 if self.safety_cfg.ramp_s <= 0 else min(
                1.0, sup.time_in_state(t) / self.safety_cfg.ramp_s)
            self.desired[:] = self.hold_pose
            self.desired_rate[:] = 0.0
            self.desired_acc[:] = 0.0
            u = self._control_tensions(t) if self.pose_ok else self.u_target
            self._command(self.u_start + _smoothstep(s) * (u - self.u_start))
            if s >= 1.0:
                self._start_tracking(t)
        elif st == State.TRACKING:
            assert self.trajectory is not None
            self.trajectory.sample_into(t - self.tracking_t0, self.desired, self.desired_rate,
                                        self.desired_acc)
            self.winch.update_reference(self._structure(), self.desired, self.desired_rate,
                                        self._steps)
            self._regulate(t)
        elif st == State.HOLD:
            if sup.time_in_state(t) < self.period * 0.5:
                self.hold_pose[:] = self.pose
                self.smc.freeze_integrator(True)
            self.desired[:] = self.hold_pose
            self.desired_rate[:] = 0.0
            self.desired_acc[:] = 0.0
            if self.pose_ok:
                self._regulate(t)
            if sup.time_in_state(t) >= self.safety_cfg.hold_s:
                sup.hold_done(t)
        elif st == State.STOPPING:
            self._stopping(t)

    def _wait_nodes(self, t: float) -> None:
        sup, rec = self.supervisor, self.receiver
        seen = rec.heartbeat_seen[self._required_nodes]
        missing = [rec.heartbeat_nodes[s] for s, c in zip(self._required_nodes, seen,
                                                          strict=True) if c == 0]
        if not missing and self.pose_ok:
            sup.nodes_ready(t)
            try:  # build and check the trajectory from the pose the platform is at
                self.trajectory = self.trajectory_factory(self.pose.copy())
            except ValueError as exc:
                sup.abort_startup(t, "trajectory", str(exc))
                return
            finally:
                self.clock.resync(round(t / self.period) + 1)
                self._paused = True  # a deliberate pause before the drives are on: not timed
            self.hold_pose[:] = self.pose
            self.u_start[:] = np.clip(rec.tensions, self.u_min, self.u_max)
            self.u_cmd[:] = self.u_start
            self.u_target[:] = self._static_tensions(self.pose)
            return
        if t >= self.safety_cfg.heartbeat_timeout_s:
            if missing:
                names = ", ".join(self.hardware.node_names.get(n, f"0x{n:02X}")
                                  for n in missing[:4])
                more = f" and {len(missing) - 4} more" if len(missing) > 4 else ""
                sup.abort_startup(t, "startup", f"no heartbeat from {names}{more} within "
                                  f"{self.safety_cfg.heartbeat_timeout_s} s")
            else:
                sup.abort_startup(t, "startup", "FK did not converge on the first lengths "
                                  f"(residual {self.residual * 1e3:.2f} mm)")

    def _enabling(self, t: float) -> None:
        sup, rec = self.supervisor, self.receiver
        states = rec.drive_states
        for i in range(len(states)):
            self.controlword[i] = cia402.command_towards_enabled(int(states[i]))
        self.drives_on = True
        if bool(np.all(states == cia402.DriveState.OPERATION_ENABLED)):
            self._start_ramp(t)
        elif sup.time_in_state(t) >= self.safety_cfg.enable_timeout_s:
            stuck = int(np.flatnonzero(states != cia402.DriveState.OPERATION_ENABLED)[0])
            name = cia402.DriveState(int(states[stuck])).name.lower()
            sup.abort_startup(t, "startup", f"drive {stuck + 1} did not reach operation "
                              f"enabled within {self.safety_cfg.enable_timeout_s} s "
                              f"(state {name})")

    def _start_ramp(self, t: float) -> None:
        self.supervisor.drives_enabled(t)
        self.smc.reset(self.pose)
        if self.tension_law is not None:
            self.tension_law.reset(self.receiver.lengths)

    def _start_tracking(self, t: float) -> None:
        self.supervisor.ramp_done(t)
        self.tracking_t0 = t
        self.record.tracking_start_t = t
        assert self.trajectory is not None
        self.trajectory.sample_into(0.0, self.desired, self.desired_rate, self.desired_acc)

    def _regulate(self, t: float) -> None:
        self._command(self._control_tensions(t))

    def _control_tensions(self, t: float) -> np.ndarray:
        """This cycle's tensions from the control law (SMC + distribution, or a tension law)."""
        if self.tension_law is not None:
            return self.tension_law.update(self.desired, self.desired_rate, self.desired_acc,
                                           self.receiver.lengths)
        a = time.perf_counter_ns()
        at = self._structure()
        w = self.smc.update(self.desired, self.desired_rate, self.desired_acc, self.pose,
                            self.pose_rate)
        b = time.perf_counter_ns()
        dist = self.distributor.solve(at, w)
        self._smc_ns = b - a
        self._dist_ns = time.perf_counter_ns() - b
        if dist.feasible:
            self.smc.note_saturation(None)
            self.supervisor.watch_distribution(t, True, "estimated", None)
        else:   # saturated: the SMC learns the shortfall; a fault only if it cannot hold itself
            self.smc.note_saturation(w - at.dot(dist.tensions))
            where, miss = "estimated", self._static_miss(self.pose, at)
            if miss is None:
                where, miss = "reference", self._static_miss(self.desired, None)
            sup = self.supervisor
            reason = sup.watch_distribution(t, False, where, miss)
            if reason is not None:
                sup.trip(t, "infeasible", reason, estimate_ok=True)
                if sup.state == State.HOLD and sup.state_since == t:
                    # entered now, after this cycle's HOLD handler: capture the hold here
                    self.hold_pose[:] = self.pose
                    self.smc.freeze_integrator(True)
        return dist.tensions

    def _static_miss(self, pose: np.ndarray, at: np.ndarray | None
                     ) -> tuple[float, float] | None:
        """The static wrench at ``pose`` — gravity and the reference's feed-forward,
        M·Ẍ_d + C·Ẋ_d − G (eq. 25, no feedback) — against the full tension limits: by how much
        (N, N·m) the closest bounded tensions miss it, None when they meet it."""
        if at is None:
            at = self.model.structure_matrix(self.model.cable_state(pose))
        mm, c_term, g_term = self.dynamics.terms(pose, self.desired_rate)
        static = mm.dot(self.desired_acc) + c_term - g_term
        held = self._holding.solve(at, static)
        if held.feasible:
            return None
        r = static - at.dot(held.tensions)
        return math.sqrt(float(r[:3].dot(r[:3]))), math.sqrt(float(r[3:].dot(r[3:])))

    def _structure(self) -> np.ndarray:
        """Aᵀ at this cycle's pose estimate, computed once per cycle (the winch feed-forward
        and the distribution share it)."""
        if self._at_k != self._last_k:
            structure_at_pose_into(self.model.anchors, self.model.cable_points, self.pose,
                                   *self._ik, self._at)
            self._at_k = self._last_k
        return self._at

    def _stopping(self, t: float) -> None:
        sup = self.supervisor
        if sup.time_in_state(t) < self.period * 0.5:
            self.u_start[:] = self.u_cmd
            pose = self.pose if self.pose_ok else self.hold_pose
            self.u_target[:] = self._static_tensions(pose) if self.drives_on else self.u_cmd
        ramp = self.safety_cfg.stop_ramp_s
        s = 1.0 if ramp <= 0 else min(1.0, sup.time_in_state(t) / ramp)
        self._blend(_smoothstep(s))
        if s >= 1.0:
            self.controlword[:] = cia402.DISABLE_OPERATION
            if not self.drives_on or not bool(np.any(
                    self.receiver.drive_states == cia402.DriveState.OPERATION_ENABLED)):
                self.drives_on = False
                sup.stopped(t)
            elif sup.time_in_state(t) >= ramp + 0.2:
                self.drives_on = False
                sup.stopped(t)

    def _blend(self, s: float) -> None:
        self._command(self.u_start + s * (self.u_target - self.u_start))

    def _command(self, u: np.ndarray) -> None:
        """The one gate every commanded tension passes: rate limit, then the hard limits."""
        # np.minimum(np.maximum(...)) is np.clip's arithmetic without its Python-level wrapper
        step = self.safety_cfg.tension_rate_limit_n_per_cycle
        cmd = self.u_cmd
        np.minimum(np.maximum(u, cmd - step), cmd + step, out=cmd)
        np.minimum(np.maximum(cmd, self.u_min, out=cmd), self.u_max, out=cmd)

    # -- bus output -----------------------------------------------------------------------
    def _send_commands(self, k: int) -> None:
        if self.supervisor.state == State.WAIT_NODES:
            return
        torques = self.winch.torques(self.u_cmd, self._torques)
        if not self.drives_on:
            for i, cw in enumerate(self.controlword.tolist()):
                if not cia402.is_enable_operation(cw):
                    torques[i] = 0.0
        self.hardware.write(k, torques, self.controlword)

    def _store(self, k: int, t: float) -> None:
        """The record's next row (``cycles``): cycle ``k`` (rows are the cycles run, so rows and
        cycle numbers part after a skip)."""
        rec, r = self.record, self.receiver
        i = rec.cycles
        if i >= rec.capacity:
            return
        rec.t[i] = t
        rec.cycle[i] = k
        rec.state[i] = int(self.supervisor.state)
        rec.desired[i] = self.desired
        rec.estimate[i] = self.pose
        rec.tensions_cmd[i] = self.u_cmd
        rec.tensions_meas[i] = r.tensions
        rec.lengths[i] = r.lengths
        rec.cycles = i + 1


_ENABLED = int(cia402.DriveState.OPERATION_ENABLED)
_FAULT = int(cia402.DriveState.FAULT)
_MONITORED = (State.RAMP, State.TRACKING, State.HOLD)   # the cable monitor watches these


def _age(age: int) -> str:
    return "all" if age >= NEVER else str(int(age))


def _smoothstep(s: float) -> float:
    """C¹ ramp 0 → 1."""
    return s * s * (3.0 - 2.0 * s)
