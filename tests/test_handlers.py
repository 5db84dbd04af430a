"""The state handlers: what each state commands and when it tells the supervisor the sequence
moved on (the start-up's timeouts named), on a real control law and gate."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from cdrpr.controller.context import LoopContext
from cdrpr.controller.control_law import ControlLaw
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.gate import CommandGate
from cdrpr.controller.handlers import Hold, Parts, Ramp, StartUp, Stop, smoothstep
from cdrpr.controller.model import RobotModel
from cdrpr.controller.safety import SafetyMonitor
from cdrpr.controller.smc import SlidingModeController
from cdrpr.controller.supervisor import Outcome, State, Supervisor
from cdrpr.controller.tension import TensionDistributor
from cdrpr.controller.timing import CycleTimer
from cdrpr.controller.winch import WinchTorques
from cdrpr.drivers import cia402
from cdrpr.drivers.drive_lifecycle import DriveLifecycle, LifecycleState
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.service import control_config

CFG = load_config(None)
DT = 0.005
M = len(CFG.robot.tension_min)
DS = cia402.DriveState
NAMES = {1: "DRIVE_1", 2: "DRIVE_2"}


def _parts() -> Parts:
    robot, cfg = CFG.robot, CFG.safety
    ctx = LoopContext(robot, DT)
    sup = Supervisor(cfg, DT)
    snap = SimpleNamespace(heartbeat_nodes=(1, 2), heartbeat_seen=np.zeros(2, dtype=np.int64),
                           drive_states=np.full(M, int(DS.SWITCH_ON_DISABLED), dtype=np.int16),
                           tensions=np.full(M, 25.0), lengths=np.ones(M))
    timer = CycleTimer()
    timer.set_breakdown(("a", "b", "c", "smc", "dist"))
    monitor = SafetyMonitor(ctx, sup, SimpleNamespace(heartbeat_nodes=(1, 2)), NAMES, timer,
                            cfg, robot, lambda a: None)
    gains = control_config(CFG).gains_for("default", "sway")
    law = ControlLaw(ctx, RobotModel(robot), TaskSpaceDynamics(robot),
                     SlidingModeController(robot, gains, DT), TensionDistributor(robot),
                     monitor, timer)
    gate = CommandGate(ctx, cfg.tension_rate_limit_n_per_cycle, WinchTorques(robot, DT))
    drives = DriveLifecycle(snap, M)   # the hardware's lifecycle on the snapshot's drives
    hw = SimpleNamespace(drives=drives, enable_drives=drives.enable,
                         disable_drives=drives.disable)
    return Parts(ctx, sup, snap, law, gate, cfg, hw)


def test_wait_nodes_aborts_naming_the_silent_node() -> None:
    p = _parts()
    p.snap.heartbeat_seen[0] = 3
    wait = StartUp(p, NAMES, lambda pose: pytest.fail("no trajectory without the nodes"))
    wait.step(0.5)
    assert p.sup.state == State.STARTUP and not p.ctx.commanding
    wait.step(p.cfg.heartbeat_timeout_s)
    assert p.sup.state == State.STOPPING and p.sup.outcome == Outcome.ABORTED
    assert p.sup.fault.detail == f"no heartbeat from DRIVE_2 within {p.cfg.heartbeat_timeout_s} s"


def test_wait_nodes_sets_up_the_ramp_once_every_node_is_there() -> None:
    p = _parts()
    p.snap.heartbeat_seen[:] = 1
    p.ctx.pose_ok = True
    built = []
    wait = StartUp(p, NAMES, lambda pose: built.append(pose) or "trajectory")
    p.snap.tensions[0] = 1e4   # measured over u_max: the ramp starts clipped
    wait.step(0.2)
    assert p.sup.state == State.STARTUP and p.ctx.trajectory == "trajectory"
    assert p.ctx.commanding and not p.ctx.drives_on   # the commands go out, torque 0
    assert p.hw.drives.state == LifecycleState.DISABLED   # enabling from the next cycle
    np.testing.assert_array_equal(built[0], p.ctx.pose)
    assert p.ctx.u_start[0] == p.ctx.u_max[0]
    np.testing.assert_array_equal(p.ctx.u_cmd, p.ctx.u_start)
    assert np.all(p.ctx.u_target >= p.ctx.u_min) and np.all(p.ctx.u_target <= p.ctx.u_max)
    assert wait.resync_at == round(0.2 / DT) + 1


def _started(p: Parts) -> StartUp:
    """A start-up whose nodes were all seen at t = 0 (the set-up done)."""
    p.snap.heartbeat_seen[:] = 1
    p.ctx.pose_ok = True
    start = StartUp(p, NAMES, lambda pose: "trajectory")
    start.step(0.0)
    return start


def test_start_up_asks_the_hardware_to_enable_and_ramps_once_all_are_enabled() -> None:
    p = _parts()
    start = _started(p)
    states = p.snap.drive_states
    states[1], states[2] = int(DS.READY_TO_SWITCH_ON), int(DS.SWITCHED_ON)
    start.step(0.005)
    assert p.ctx.drives_on and p.sup.state == State.STARTUP
    assert p.hw.drives.state == LifecycleState.ENABLING
    # the hardware's write: one CiA 402 step each
    assert p.hw.drives.words()[:3] == [cia402.SHUTDOWN, cia402.SWITCH_ON,
                                                cia402.ENABLE_OPERATION]
    states[:] = int(DS.OPERATION_ENABLED)
    start.step(0.01)
    assert p.sup.state == State.RAMP
    assert [e.kind for e in p.sup.events] == ["nodes", "enabled"]


def test_start_up_aborts_naming_the_stuck_drive() -> None:
    p = _parts()
    start = _started(p)
    p.snap.drive_states[:] = int(DS.OPERATION_ENABLED)
    p.snap.drive_states[4] = int(DS.READY_TO_SWITCH_ON)
    start.step(p.cfg.enable_timeout_s - DT)
    assert p.sup.state == State.STARTUP
    start.step(p.cfg.enable_timeout_s)
    assert p.sup.state == State.STOPPING and p.sup.outcome == Outcome.ABORTED
    assert p.sup.fault.detail == (f"drive 5 did not reach operation enabled within "
                                  f"{p.cfg.enable_timeout_s} s (state ready_to_switch_on)")


def test_ramp_blends_from_the_start_to_the_target_then_tracks() -> None:
    p = _parts()
    ctx = p.ctx
    p.gate.reset(np.full(M, 20.0))
    ctx.u_start[:] = 20.0
    ctx.u_target[:] = 24.0
    ctx.trajectory = SimpleNamespace(sample_into=lambda t, d, r, a: None)
    record = SimpleNamespace(tracking_start_t=np.nan)
    p.sup._enter(State.RAMP, 0.0)
    ramp = Ramp(p, record)
    ramp.step(0.25 * p.cfg.ramp_s)         # no pose: the blend alone, towards u_target
    np.testing.assert_allclose(ctx.u_cmd, 20.0 + smoothstep(0.25) * 4.0)
    ramp.step(p.cfg.ramp_s)
    np.testing.assert_allclose(ctx.u_cmd, 24.0)
    assert p.sup.state == State.TRACKING and record.tracking_start_t == p.cfg.ramp_s
    assert ctx.tracking_t0 == p.cfg.ramp_s


def test_hold_captures_the_pose_on_entry_and_stops_after_hold_s() -> None:
    p = _parts()
    hold = Hold(p)
    p.ctx.pose[:] = [0.01, 0.02, -1.1, 0.0, 0.0, 0.0]
    p.sup._enter(State.HOLD, 1.0)
    hold.enter()
    np.testing.assert_array_equal(p.ctx.hold_pose, p.ctx.pose)
    assert p.law.smc._frozen                # the disturbance estimate holds still
    p.ctx.pose[0] += 0.01                   # the platform moves; the hold pose stays
    hold.step(1.0 + p.cfg.hold_s / 2)
    np.testing.assert_array_equal(p.ctx.desired, p.ctx.hold_pose)
    assert p.sup.state == State.HOLD
    hold.step(1.0 + p.cfg.hold_s)
    assert p.sup.state == State.STOPPING


def test_stop_ramps_then_disables_every_drive() -> None:
    p = _parts()
    ctx = p.ctx
    ctx.drives_on = True
    ctx.pose_ok = True
    p.gate.reset(np.full(M, 30.0))
    p.snap.drive_states[:] = int(DS.OPERATION_ENABLED)
    p.sup._enter(State.STOPPING, 2.0)
    stop = Stop(p)
    stop.step(2.0)
    np.testing.assert_array_equal(ctx.u_start, 30.0)
    target = ctx.u_target.copy()
    np.testing.assert_allclose(target, p.law.static_tensions(ctx.pose))
    k0 = round(2.0 / DT)
    n = round(p.cfg.stop_ramp_s / DT)
    for k in range(k0 + 1, k0 + n + 2):   # the ramp (one cycle more for its rounding)
        t = k * DT
        stop.step(t)
    np.testing.assert_allclose(ctx.u_cmd, target, atol=1e-9)
    assert p.hw.drives.words() == [cia402.DISABLE_OPERATION] * M
    assert p.hw.drives.state == LifecycleState.DISABLING
    assert p.sup.state == State.STOPPING      # a drive still reports operation enabled
    p.snap.drive_states[:] = int(DS.SWITCHED_ON)
    stop.step(t + DT)
    assert p.sup.state == State.STOPPED and not ctx.drives_on


def test_a_stop_after_a_hold_blends_from_the_tensions_of_the_hold() -> None:
    """A hold that ends enters STOPPING inside its own handler: the stop's first cycle is one
    period into the state, and it still takes its blend's ends then — not the start-up
    ramp's stale ones."""
    p = _parts()
    ctx = p.ctx
    ctx.drives_on = True
    ctx.pose_ok = True
    p.gate.reset(np.full(M, 30.0))
    ctx.u_start[:] = 11.0                    # what the start-up ramp left
    ctx.u_target[:] = 99.0
    p.snap.drive_states[:] = int(DS.OPERATION_ENABLED)
    hold, stop = Hold(p), Stop(p)
    p.sup._enter(State.HOLD, 1.0)
    hold.enter()
    t = 1.0 + p.cfg.hold_s
    hold.step(t)
    assert p.sup.state == State.STOPPING
    before = ctx.u_cmd.copy()
    stop.step(t + DT)
    np.testing.assert_array_equal(ctx.u_start, before)
    np.testing.assert_allclose(ctx.u_target, p.law.static_tensions(ctx.pose))
