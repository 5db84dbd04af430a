"""The safety monitor: every watchdog and fault detector of the loop in one place
(docs/faults.md). Each check turns what it observed into a finding — a kind, a one-line reason,
whether the pose estimate is still trustworthy — and hands it to the supervisor, the only one
who decides what follows (`Supervisor.trip`: hold or stop); a finding that is ridden through
becomes an event. Nothing here commands anything, but a broken cable's drive is isolated at
once (the hardware disables it, the distribution goes on without it: ``isolate``).

Per cycle, in the order the loop has always watched in: the estimate's findings (a cable's
tension sensor or a broken cable, controller/fault_monitor.py; the FK watchdog), then `watch`
(stale sensors, drive fault, EMCY, a node restart, a drive out of operation enabled, overload
and stalls, then tracking, speed and workspace while tracking), and from the control law the
distribution watchdog (saturation is an event; a static wrench that cannot be held, the fault).
A check sees the state its predecessors left, as the supervisor decided it. First of all, in
every state of the run, `watch` takes the CAN bus's change of state (drivers/bus_health.py):
bus off stops, warning, error passive and recovery are events.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.context import LoopContext
from cdrpr.controller.fault_monitor import Finding, NodeWatch, drives_not_enabled
from cdrpr.controller.loop_config import SafetyConfig
from cdrpr.controller.supervisor import State, Supervisor
from cdrpr.controller.timing import CycleTimer
from cdrpr.drivers import cia402
from cdrpr.drivers.pdo_receiver import NEVER
from numba import njit

_ENABLED = int(cia402.DriveState.OPERATION_ENABLED)
_FAULT = int(cia402.DriveState.FAULT)
_STARTUP = State.STARTUP
_STOPPED = (State.STOPPING, State.STOPPED)
_RUNNING = (State.RAMP, State.TRACKING, State.HOLD)
_TRACKING = State.TRACKING


@njit(cache=True)
def _tracking_errors(desired: np.ndarray, pose: np.ndarray, rate: np.ndarray, lo: np.ndarray,
                     hi: np.ndarray) -> tuple[float, float, float, float, int]:
    """(|x_d − x| m, the largest |θ_d − θ| rad, |ẋ| m/s, the largest |θ̇| rad/s, the first
    axis of x outside [lo, hi] or −1)."""
    e0, e1, e2 = desired[0] - pose[0], desired[1] - pose[1], desired[2] - pose[2]
    pos_err = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    ang_err = max(abs(desired[3] - pose[3]), abs(desired[4] - pose[4]),
                  abs(desired[5] - pose[5]))
    speed = math.sqrt(rate[0] * rate[0] + rate[1] * rate[1] + rate[2] * rate[2])
    turn = max(abs(rate[3]), abs(rate[4]), abs(rate[5]))
    outside = -1
    for i in range(3):
        if not lo[i] <= pose[i] <= hi[i]:
            outside = i
            break
    return pos_err, ang_err, speed, turn, outside


@njit(cache=True)
def _scan(sensor_age: np.ndarray, drive_states: np.ndarray, fault: int, enabled: int,
          heartbeat_age: np.ndarray, watched: np.ndarray) -> tuple[int, int, bool, int, int]:
    """The watchdogs' numbers of one cycle in one pass: (the largest sensor age, the first
    drive in ``fault`` or −1, whether every drive is ``enabled``, the largest heartbeat age of
    the ``watched`` slots and the first slot with it, −1 when none is watched)."""
    oldest = 0
    for i in range(sensor_age.shape[0]):
        if sensor_age[i] > oldest or i == 0:
            oldest = sensor_age[i]
    faulted = -1
    all_enabled = True
    for i in range(drive_states.shape[0]):
        s = drive_states[i]
        if s == fault and faulted < 0:
            faulted = i
        if s != enabled:
            all_enabled = False
    silent, worst = 0, -1
    for j in range(watched.shape[0]):
        a = heartbeat_age[watched[j]]
        if worst < 0 or a > silent:
            silent, worst = a, watched[j]
    return oldest, faulted, all_enabled, silent, worst


class FkWatch:
    """FK failing ``fk_failures`` cycles in a row, or its residual jumping (a cable length
    inconsistent with the others)."""

    def __init__(self, cfg: SafetyConfig) -> None:
        self.cfg = cfg
        self._failures = 0
        self._last_residual: float | None = None

    def check(self, converged: bool, residual_m: float, failure: str | None) -> str | None:
        if not converged:
            self._failures += 1
            self._last_residual = None
            if self._failures >= self.cfg.fk_failures:
                return f"FK failed {self._failures} cycles in a row: {failure}"
            return None
        self._failures = 0
        last, self._last_residual = self._last_residual, residual_m
        if last is not None and residual_m - last > self.cfg.fk_residual_jump_m:
            return (f"FK residual jumped from {last * 1e3:.2f} mm to {residual_m * 1e3:.2f} mm "
                    "(a cable length is inconsistent)")
        return None


class DistributionWatch:
    """Saturation or infeasibility (docs/control.md): see `check`."""

    def __init__(self, cfg: SafetyConfig, period_s: float) -> None:
        self.cfg = cfg
        self.period_s = period_s
        self._infeasible = 0     # cycles in a row the static wrench is infeasible
        self._saturated = 0      # cycles of the present saturated spell

    def check(self, met: bool, where: str, miss: tuple[float, float] | None
              ) -> tuple[str | None, str | None]:
        """``met``: the tensions produce the control law's wrench. ``miss``: None when the
        static wrench (gravity and the reference's feed-forward) is feasible at the estimated
        and the reference pose, else by how much (N, N·m) bounded tensions miss it at the
        ``where`` pose. Not met but holdable is saturation: the closest feasible wrench is
        commanded, no fault; a saturated spell of ``infeasible_cycles`` or more becomes one
        event when it ends. Not holdable ``infeasible_cycles`` in a row is the fault.
        Returns (the fault's reason, the saturation event's detail), each or None."""
        if met:
            self._infeasible = 0
            n, self._saturated = self._saturated, 0
            if n >= self.cfg.infeasible_cycles:
                return None, (f"tensions saturated for {n * self.period_s:.3f} s ({n} cycles):"
                              " the closest feasible wrench was commanded")
            return None, None
        self._saturated += 1
        self._infeasible = 0 if miss is None else self._infeasible + 1
        if miss is not None and self._infeasible >= self.cfg.infeasible_cycles:
            return (f"the robot cannot hold itself: the static wrench at the {where} pose "
                    f"(gravity and the reference's feed-forward) is infeasible "
                    f"{self._infeasible} cycles in a row (the closest bounded tensions miss it "
                    f"by {miss[0]:.1f} N and {miss[1]:.2f} N·m)"), None
        return None, None


class SafetyMonitor:
    """The loop's one safety stage (module docstring). ``snapshot``: the hardware's readings;
    ``node_names``: node id → name; ``isolate(active)``: the control law without the cables
    found broken."""

    def __init__(self, ctx: LoopContext, supervisor: Supervisor, snapshot: Any,
                 node_names: dict[int, str], timer: CycleTimer, cfg: SafetyConfig,
                 robot: RobotConfig, isolate: Any) -> None:
        self.ctx, self.sup, self.snap, self.timer, self.cfg = ctx, supervisor, snapshot, timer, cfg
        self.node_names = node_names
        self.fk = FkWatch(cfg)
        self.distribution_watch = DistributionWatch(cfg, ctx.period)
        self.nodes = NodeWatch(len(snapshot.heartbeat_nodes))
        # the heartbeat consumer (CiA 301) on the cycle clock: the nodes the loop waits for
        self._watched = np.array([s for s, n in enumerate(snapshot.heartbeat_nodes)
                                  if n in node_names], dtype=np.int64)
        self._lost_cycles = max(1, round(cfg.node_lost_s / ctx.period))
        self._isolate = isolate
        self._lo = np.array(robot.position_min, dtype=float)
        self._hi = np.array(robot.position_max, dtype=float)
        self._emcy_seen = 0

    # -- the estimate's findings -------------------------------------------------------------
    def estimated(self, t: float, est: Any) -> None:
        """What the estimate stage found this cycle (`Estimator`): the cable monitor's
        finding, then the FK watchdog on the solve, if one ran."""
        found = est.finding
        if found is not None:
            self._cable(t, found)
        if est.solved is None:
            return
        ctx, sup = self.ctx, self.sup
        reason = self.fk.check(est.solved, ctx.residual, est.failure)
        if reason is None:
            return
        ctx.pose_ok = False
        if est.solved or sup.state != _STARTUP or ctx.commanding:
            sup.trip(t, "fk", reason, estimate_ok=False)

    def _cable(self, t: float, found: Finding) -> None:
        if found.kind != "cable_break":
            self.sup.event(t, found.kind, found.detail)   # ride through
            return
        # Seven cables cannot hold the prototype's static wrench within [u_min, u_max] (the
        # cable opposite the broken one would have to go slack; docs/faults.md): the drive
        # of the broken cable goes off at once, the distribution excludes it, controlled stop.
        ctx = self.ctx
        ctx.active[found.index] = False
        self._isolate(ctx.active)
        self.sup.trip(t, "cable_break", found.detail, estimate_ok=False)

    # -- the watchdogs -----------------------------------------------------------------------
    def watch(self, t: float) -> None:
        sup, rec, cfg, ctx = self.sup, self.snap, self.cfg, self.ctx
        if rec.bus_finding is not None:
            self._bus(t, rec.bus_finding)
        st = sup.state
        if st in _STOPPED or (st == _STARTUP and not ctx.commanding):   # before the nodes
            return
        oldest, faulted, all_enabled, silent, silent_slot = _scan(
            rec.sensor_age, rec.drive_states, _FAULT, _ENABLED, rec.heartbeat_age, self._watched)
        # a complete cycle has every sensor age 0 (stale_cycles >= 1): no test needed
        if not rec.complete() and oldest >= cfg.stale_cycles:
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
                         estimate_ok=ctx.pose_ok)
        # the EMCY before the statusword: sent at the fault, it names the node and the error
        # code; the status PDO (on change, its inhibit time) may or may not share its window
        if rec.emcy_count != self._emcy_seen:
            self._emcy_seen = rec.emcy_count
            e = rec.emcy_events[-1]
            sup.trip(t, "emcy", f"EMCY from node 0x{e.node_id:02X}: error code "
                     f"0x{e.error_code:04X}", estimate_ok=ctx.pose_ok)
        if ctx.drives_on and faulted >= 0:
            i = faulted
            sup.trip(t, "drive_fault", f"drive {i + 1} in fault (error code "
                     f"0x{int(rec.drive_errors[i]):04X})", estimate_ok=ctx.pose_ok)
        s = self.nodes.check(rec.heartbeat_boots)
        if s is not None:
            node = rec.heartbeat_nodes[s]
            name = self.node_names.get(node, f"0x{node:02X}")
            sup.trip(t, "node_reset", f"{name} (node 0x{node:02X}) sent a boot-up heartbeat: "
                     "it restarted", estimate_ok=False)
        if sup.state in _RUNNING and silent > self._lost_cycles:
            self._node_lost(t, rec, silent, silent_slot)
        if ctx.drives_on and sup.state in _RUNNING and not all_enabled:
            i = drives_not_enabled(rec.drive_states, ctx.active)
            if i is not None:
                name = cia402.state_name(int(rec.drive_states[i]))
                sup.trip(t, "drive_state", f"drive {i + 1} left operation enabled (state "
                         f"{name})", estimate_ok=False)
        self._timing(t)
        if sup.state == _TRACKING and ctx.pose_ok:
            self._tracking(t)

    def _bus(self, t: float, found: Any) -> None:
        """A change of the CAN bus state (drivers/bus_health.py `HealthFinding`): bus off
        stops (nothing the controller sends reaches the drives); warning, error passive and
        recovery are events. Either is on the record, whatever the state."""
        n = len(self.sup.events)
        if found.trip:
            self.sup.trip(t, found.kind, found.detail, estimate_ok=False)
        if len(self.sup.events) == n:
            self.sup.event(t, found.kind, found.detail)

    def _node_lost(self, t: float, rec: Any, age: int, slot: int) -> None:
        """A node the loop waits for (heartbeat ``slot``) whose last heartbeat, ``age``
        cycles ago, is older than ``node_lost_s``."""
        node = rec.heartbeat_nodes[slot]
        name = self.node_names.get(node, f"0x{node:02X}")
        self.sup.trip(t, "node_lost", f"{name} (node 0x{node:02X}): no heartbeat for "
                      f"{age * self.ctx.period * 1e3:.0f} ms (node_lost_s "
                      f"{self.cfg.node_lost_s * 1e3:.0f} ms)", estimate_ok=False)

    def _timing(self, t: float) -> None:
        """Overload (cycles longer than a period in a row) and stalls (a wake-up that
        skipped cycles: ridden through up to ``max_stall_s``, the drives hold the last
        command meanwhile)."""
        cfg, ctx, sup = self.cfg, self.ctx, self.sup
        n = self.timer.overruns_in_a_row
        reason = (f"{n} cycles in a row took longer than a period"
                  if n >= cfg.overruns_in_a_row else None)
        if reason is None and ctx.stall_us > 0.0:
            late_s, skipped = ctx.stall_us * 1e-6, ctx.steps - 1
            if late_s > cfg.max_stall_s:
                reason = (f"the loop woke up {late_s * 1e3:.1f} ms late ({skipped} cycles "
                          f"skipped), over the {cfg.max_stall_s * 1e3:g} ms stall limit")
            else:   # ridden through: the operator still learns the loop was blind
                sup.event(t, "stall", f"the loop woke up {ctx.stall_us * 1e-3:.1f} ms late: "
                          f"{skipped} cycles skipped, ridden through")
        if reason is not None:
            sup.trip(t, "overrun", reason, estimate_ok=ctx.pose_ok)

    def _late(self) -> str:
        """A note for a stale-sensor reason when the loop itself is behind its deadlines
        (a stall: the frames were there, the loop came too late for them)."""
        n = self.timer.overruns_in_a_row
        return f" (the loop is late: {n} cycles longer than a period in a row)" if n else ""

    def _tracking(self, t: float) -> None:
        cfg, sup, ctx = self.cfg, self.sup, self.ctx
        lo, hi = self._lo, self._hi
        pos_err, ang_err, speed, rate, outside = _tracking_errors(ctx.desired, ctx.pose,
                                                                  ctx.pose_rate, lo, hi)
        traj = ctx.trajectory
        pos_limit = cfg.max_position_error_m + (traj.jump_m if traj is not None else 0.0)
        ang_limit = cfg.max_angle_error_rad + (traj.jump_rad if traj is not None else 0.0)
        if pos_err > pos_limit:
            sup.trip(t, "tracking", f"position error {pos_err * 1e3:.1f} mm over the "
                     f"{pos_limit * 1e3:.1f} mm limit", estimate_ok=True)
            return
        if ang_err > ang_limit:
            sup.trip(t, "tracking", f"angle error {math.degrees(ang_err):.2f}° over the "
                     f"{math.degrees(ang_limit):.2f}° limit", estimate_ok=True)
            return
        if speed > cfg.max_speed_m_s:
            sup.trip(t, "velocity", f"speed {speed:.2f} m/s over the {cfg.max_speed_m_s} m/s "
                     "limit", estimate_ok=True)
        elif rate > cfg.max_angular_rate_rad_s:
            sup.trip(t, "velocity", f"angular rate {rate:.2f} rad/s "
                     f"over the {cfg.max_angular_rate_rad_s} rad/s limit", estimate_ok=True)
        if outside >= 0:
            i, x = outside, float(ctx.pose[outside])
            sup.trip(t, "workspace", f"{'xyz'[i]} = {x:.3f} m outside the workspace "
                     f"[{lo[i]}, {hi[i]}]", estimate_ok=True)

    # -- the control law's finding ----------------------------------------------------------
    def distribution(self, t: float, met: bool, where: str,
                     miss: tuple[float, float] | None) -> None:
        """The distribution watchdog on this cycle's tensions (`DistributionWatch.check`)."""
        reason, saturation = self.distribution_watch.check(met, where, miss)
        if saturation is not None:
            self.sup.event(t, "saturation", saturation)
        if reason is not None:
            self.sup.trip(t, "infeasible", reason, estimate_ok=True)


def _age(age: int) -> str:
    return "all" if age >= NEVER else str(int(age))
