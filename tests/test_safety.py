"""The safety monitor: each watchdog's finding reaches the supervisor, which alone decides —
hold while the estimate is trustworthy, stop otherwise; a ridden-through finding is an event;
a broken cable is isolated at once. The FK and distribution watchdogs on their own."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
from cdrpr.controller.context import LoopContext
from cdrpr.controller.fault_monitor import Finding
from cdrpr.controller.safety import DistributionWatch, FkWatch, SafetyMonitor, _scan
from cdrpr.controller.supervisor import Outcome, State, Supervisor
from cdrpr.controller.timing import CycleTimer
from cdrpr.drivers import cia402
from cdrpr.drivers.bus_health import (
    EVENT_ERROR_ACTIVE,
    EVENT_ERROR_PASSIVE,
    TRIP_BUS_OFF,
    HealthFinding,
)
from cdrpr.tools.config_loader import load_config

CFG = load_config(None)
DT = 0.005
M = len(CFG.robot.tension_min)
ENABLED = int(cia402.DriveState.OPERATION_ENABLED)


def _snapshot() -> SimpleNamespace:
    nodes = (1, 2, 0x11)
    return SimpleNamespace(
        complete=lambda: True, sensor_age=np.zeros(2 * M, dtype=np.int64),
        encoder_age=np.zeros(M, dtype=np.int64), tension_age=np.zeros(M, dtype=np.int64),
        drive_states=np.full(M, ENABLED, dtype=np.int16), drive_errors=np.zeros(M, np.int64),
        emcy_count=0, emcy_events=[], heartbeat_nodes=nodes,
        heartbeat_boots=np.zeros(len(nodes), dtype=np.int64),
        heartbeat_age=np.zeros(len(nodes), dtype=np.int64), bus_finding=None)


def _tracking(**safety: float):  # type: ignore[no-untyped-def]
    cfg = dataclasses.replace(CFG.safety, **safety)
    ctx = LoopContext(CFG.robot, DT)
    sup = Supervisor(cfg, DT)
    for step in (sup.nodes_ready, sup.drives_enabled, sup.ramp_done):
        step(0.0)
    ctx.drives_on = True
    ctx.pose_ok = True
    isolated: list[np.ndarray] = []
    snap = _snapshot()
    mon = SafetyMonitor(ctx, sup, snap, {1: "DRIVE_1", 2: "DRIVE_2", 0x11: "ENC_1"},
                        CycleTimer(), cfg, CFG.robot, lambda a: isolated.append(a.copy()))
    mon.watch(0.0)    # arms the node watch; nothing to find
    assert sup.state == State.TRACKING
    return mon, sup, ctx, snap, isolated


def test_a_clean_cycle_finds_nothing() -> None:
    mon, sup, _, _, _ = _tracking()
    mon.watch(0.1)
    assert sup.state == State.TRACKING and sup.fault is None


def test_a_stale_encoder_stops_naming_it() -> None:
    mon, sup, _, snap, _ = _tracking()
    snap.complete = lambda: False
    snap.encoder_age[4] = 3
    snap.sensor_age[4] = 3
    mon.watch(0.2)
    assert sup.state == State.STOPPING and sup.outcome == Outcome.SAFE_STOP
    assert sup.fault.kind == "sensor_stale"
    assert sup.fault.detail == "encoder 5: no fresh frame for 3 cycles"


def test_a_drive_fault_with_a_good_estimate_holds() -> None:
    mon, sup, _, snap, _ = _tracking()
    snap.drive_states[2] = int(cia402.DriveState.FAULT)
    snap.drive_errors[2] = 0x2310
    mon.watch(0.3)
    assert sup.state == State.HOLD
    assert sup.fault.detail == "drive 3 in fault (error code 0x2310)"


def test_a_node_restart_stops_and_names_the_node() -> None:
    mon, sup, _, snap, _ = _tracking()
    snap.heartbeat_boots[2] = 1
    mon.watch(0.3)
    assert sup.state == State.STOPPING
    assert sup.fault.detail == "ENC_1 (node 0x11) sent a boot-up heartbeat: it restarted"


def test_a_silent_node_is_lost_after_node_lost_s_and_named() -> None:
    """The heartbeat consumer on the cycle clock: ages up to node_lost_s ride through, one
    cycle more stops the run naming the node and the time."""
    mon, sup, _, snap, _ = _tracking(node_lost_s=0.5)
    limit = round(0.5 / DT)
    snap.heartbeat_age[1] = limit
    mon.watch(0.3)
    assert sup.state == State.TRACKING
    snap.heartbeat_age[1] = limit + 1
    mon.watch(0.305)
    assert sup.state == State.STOPPING and sup.fault.kind == "node_lost"
    assert sup.fault.detail == "DRIVE_2 (node 0x02): no heartbeat for 505 ms (node_lost_s 500 ms)"


def test_bus_error_passive_is_an_event_bus_off_stops_naming_the_bus_state() -> None:
    mon, sup, _, snap, _ = _tracking()
    snap.bus_finding = HealthFinding(60, EVENT_ERROR_PASSIVE, "CAN bus error passive", False)
    mon.watch(0.3)
    assert sup.state == State.TRACKING and sup.fault is None
    assert (sup.events[-1].kind, sup.events[-1].detail) == ("bus_error_passive",
                                                            "CAN bus error passive")
    snap.bus_finding = None
    mon.watch(0.305)
    assert sup.events[-1].kind == "bus_error_passive"       # one event per change
    snap.bus_finding = HealthFinding(62, TRIP_BUS_OFF, "CAN bus bus off (TEC 256)", True)
    mon.watch(0.31)
    assert sup.state == State.STOPPING and sup.outcome == Outcome.SAFE_STOP
    assert (sup.fault.kind, sup.fault.detail) == ("bus_off", "CAN bus bus off (TEC 256)")
    # already stopping: a later change of the bus state is still on the record
    snap.bus_finding = HealthFinding(70, EVENT_ERROR_ACTIVE, "CAN bus back to error active",
                                     False)
    mon.watch(0.35)
    assert sup.events[-1].kind == "bus_error_active" and sup.fault.kind == "bus_off"


def test_bus_off_before_the_nodes_are_there_aborts_the_start() -> None:
    cfg = CFG.safety
    ctx = LoopContext(CFG.robot, DT)
    sup = Supervisor(cfg, DT)
    snap = _snapshot()
    mon = SafetyMonitor(ctx, sup, snap, {1: "DRIVE_1"}, CycleTimer(), cfg, CFG.robot,
                        lambda a: None)
    snap.bus_finding = HealthFinding(3, TRIP_BUS_OFF, "CAN bus bus off", True)
    mon.watch(0.015)
    assert sup.state == State.STOPPING and sup.outcome == Outcome.ABORTED
    assert sup.fault.kind == "bus_off"


def test_a_tracking_error_holds_then_a_second_finding_stops() -> None:
    mon, sup, ctx, snap, _ = _tracking()
    ctx.desired[0] = ctx.pose[0] + 0.2
    mon.watch(0.4)
    assert sup.state == State.HOLD and sup.fault.kind == "tracking"
    snap.drive_states[0] = int(cia402.DriveState.SWITCHED_ON)   # left operation enabled
    mon.watch(0.41)
    assert sup.state == State.STOPPING
    assert sup.events[-1].detail.endswith("(during hold: stopping)")


def test_a_stall_within_the_limit_is_an_event_not_a_fault() -> None:
    mon, sup, ctx, _, _ = _tracking(max_stall_s=0.05)
    ctx.stall_us, ctx.steps = 20_000.0, 5
    mon.watch(0.5)
    assert sup.state == State.TRACKING and sup.events[-1].kind == "stall"
    ctx.stall_us = 80_000.0
    mon.watch(0.6)
    assert sup.state == State.HOLD and sup.fault.kind == "overrun"


def test_a_broken_cable_is_isolated_and_stops() -> None:
    mon, sup, ctx, _, isolated = _tracking()
    est = SimpleNamespace(finding=Finding("cable_break", 2, "cable 3 broken"), solved=None,
                          failure=None)
    mon.estimated(0.7, est)
    assert sup.state == State.STOPPING and sup.fault.kind == "cable_break"
    assert not ctx.active[2] and ctx.active.sum() == M - 1
    assert len(isolated) == 1 and not isolated[0][2]


def test_a_dead_sensor_finding_is_ridden_through() -> None:
    mon, sup, _, _, _ = _tracking()
    est = SimpleNamespace(finding=Finding("tension_sensor", 1, "sensor 2 dead"), solved=None,
                          failure=None)
    mon.estimated(0.7, est)
    assert sup.state == State.TRACKING and sup.events[-1].kind == "tension_sensor"


def test_fk_failing_withdraws_the_estimate_and_stops() -> None:
    mon, sup, ctx, _, _ = _tracking(fk_failures=2)
    est = SimpleNamespace(finding=None, solved=False, failure="no convergence")
    mon.estimated(0.8, est)
    assert sup.state == State.TRACKING
    mon.estimated(0.805, est)
    assert not ctx.pose_ok and sup.state == State.STOPPING
    assert sup.fault.detail == "FK failed 2 cycles in a row: no convergence"


def test_fk_watch_residual_jump() -> None:
    w = FkWatch(dataclasses.replace(CFG.safety, fk_residual_jump_m=0.005))
    assert w.check(True, 1e-4, None) is None
    assert w.check(True, 2e-3, None) is None
    reason = w.check(True, 9e-3, None)
    assert reason is not None and "jumped from 2.00 mm to 9.00 mm" in reason


def test_distribution_watch_saturation_spell_and_infeasibility() -> None:
    w = DistributionWatch(dataclasses.replace(CFG.safety, infeasible_cycles=3), DT)
    for _ in range(4):
        assert w.check(False, "estimated", None) == (None, None)   # saturated, holdable
    reason, event = w.check(True, "estimated", None)
    assert reason is None and event is not None and "(4 cycles)" in event
    assert w.check(False, "reference", (5.0, 0.1))[0] is None
    assert w.check(False, "reference", (5.0, 0.1))[0] is None
    reason, _ = w.check(False, "reference", (5.0, 0.1))
    assert reason is not None and "at the reference pose" in reason and "3 cycles" in reason


def test_scan_finds_what_the_watchdogs_test() -> None:
    """The compiled scan: the largest sensor age, the first drive in fault, whether all are
    enabled, the silent-most watched heartbeat slot (the first of equals)."""
    ages = np.array([0, 2, 5, 1], dtype=np.int64)
    states = np.array([ENABLED, 8, ENABLED, 8], dtype=np.int16)
    hb = np.array([4, 9, 9, 30], dtype=np.int64)
    assert _scan(ages, states, 8, ENABLED, hb, np.array([0, 1, 2], dtype=np.int64)) == (
        5, 1, False, 9, 1)
    calm = np.full(4, ENABLED, dtype=np.int16)
    assert _scan(ages, calm, 8, ENABLED, hb, np.zeros(0, dtype=np.int64)) == (
        5, -1, True, 0, -1)


def test_the_start_up_is_watched_once_the_nodes_are_there() -> None:
    """Before every node is seen nothing is watched; during the drives' enabling (still the
    start-up state, ``ctx.commanding``) a fault aborts the start-up."""
    ctx = LoopContext(CFG.robot, DT)
    sup = Supervisor(CFG.safety, DT)
    snap = _snapshot()
    snap.emcy_count = 1            # a drive's EMCY
    snap.emcy_events = [SimpleNamespace(node_id=1, error_code=0x2310)]
    mon = SafetyMonitor(ctx, sup, snap, {1: "DRIVE_1"}, CycleTimer(), CFG.safety, CFG.robot,
                        lambda a: None)
    mon.watch(0.0)
    assert sup.state == State.STARTUP and sup.fault is None
    ctx.commanding = True          # the nodes were seen: enabling
    mon.watch(0.1)
    assert sup.state == State.STOPPING and sup.outcome == Outcome.ABORTED
    assert sup.fault.detail == "EMCY from node 0x01: error code 0x2310"
