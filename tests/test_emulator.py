"""The emulator on the virtual bus: SYNC answers, the CiA 402 drives, holding and falling,
lockstep determinism."""

from __future__ import annotations

import time

import can
import numpy as np
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.cia402 import DriveState, NmtState
from cdrpr.drivers.codec import DriveStatusFrame, EmcyFrame, HeartbeatFrame
from cdrpr.sim.devices import Drive
from cdrpr.sim.emulator import Emulator
from emu_rig import config, enable_and_hold, expected_counts, of_kind, rig

S = DriveState


# -- the CiA 402 state machine -----------------------------------------------------------------
def _drive() -> Drive:
    return Drive(0, timeout_steps=30)


def test_cia402_enable_sequence_and_back() -> None:
    d = _drive()
    assert d.state == S.SWITCH_ON_DISABLED and not d.enabled
    d.command(0.0, cia402.SHUTDOWN, 0)
    assert d.state == S.READY_TO_SWITCH_ON
    d.command(0.0, cia402.SWITCH_ON, 0)
    assert d.state == S.SWITCHED_ON and not d.enabled
    d.command(0.5, cia402.ENABLE_OPERATION, 0)
    assert d.state == S.OPERATION_ENABLED and d.enabled and d.torque == 0.5
    d.command(0.5, cia402.DISABLE_OPERATION, 0)
    assert d.state == S.SWITCHED_ON and d.torque == 0.0
    d.command(0.0, cia402.SHUTDOWN, 0)
    assert d.state == S.READY_TO_SWITCH_ON
    d.command(0.7, cia402.ENABLE_OPERATION, 0)          # switch on + enable: 3 + 4
    assert d.state == S.OPERATION_ENABLED and d.torque == 0.7
    d.command(0.7, cia402.SHUTDOWN, 0)                  # 8
    assert d.state == S.READY_TO_SWITCH_ON
    d.command(0.0, cia402.DISABLE_VOLTAGE, 0)           # 7
    assert d.state == S.SWITCH_ON_DISABLED


def test_cia402_enable_needs_shutdown_first() -> None:
    d = _drive()
    d.command(0.5, cia402.ENABLE_OPERATION, 0)
    d.command(0.5, cia402.SWITCH_ON, 0)
    assert d.state == S.SWITCH_ON_DISABLED
    assert d.torque == 0.0 and d.ignored == 2


def test_cia402_quick_stop_holds_the_torque() -> None:
    d = _drive()
    for c in (cia402.SHUTDOWN, cia402.ENABLE_OPERATION):
        d.command(0.6, c, 0)
    d.command(0.9, cia402.QUICK_STOP, 0)                # 11: keeps 0.6, ignores 0.9
    assert d.state == S.QUICK_STOP_ACTIVE and d.enabled and d.torque == 0.6
    d.command(0.9, cia402.QUICK_STOP, 0)
    assert d.torque == 0.6
    d.command(0.8, cia402.ENABLE_OPERATION, 0)          # 16
    assert d.state == S.OPERATION_ENABLED and d.torque == 0.8
    d.command(0.8, cia402.QUICK_STOP, 0)
    d.command(0.0, cia402.DISABLE_VOLTAGE, 0)           # 12
    assert d.state == S.SWITCH_ON_DISABLED and d.torque == 0.0
    d.command(0.0, cia402.SHUTDOWN, 0)
    d.command(0.0, cia402.QUICK_STOP, 0)                # 7: quick stop from ready
    assert d.state == S.SWITCH_ON_DISABLED


def test_cia402_fault_and_reset_edge() -> None:
    d = _drive()
    for c in (cia402.SHUTDOWN, cia402.ENABLE_OPERATION):
        d.command(0.6, c, 0)
    d.fault(cia402.ERROR_HARDWARE)
    assert d.state == S.FAULT and not d.enabled and d.error_code == cia402.ERROR_HARDWARE
    d.command(0.6, cia402.ENABLE_OPERATION, 0)          # ignored in FAULT
    assert d.state == S.FAULT
    d.command(0.0, cia402.FAULT_RESET, 0)               # 15 on the rising edge
    assert d.state == S.SWITCH_ON_DISABLED and d.error_code == 0
    d.fault(cia402.ERROR_HARDWARE)
    d.command(0.0, cia402.FAULT_RESET, 0)               # bit still high: no edge
    assert d.state == S.FAULT
    d.command(0.0, cia402.DISABLE_VOLTAGE, 0)
    d.command(0.0, cia402.FAULT_RESET, 0)
    assert d.state == S.SWITCH_ON_DISABLED


def test_cia402_timeout_only_while_enabled() -> None:
    d = _drive()
    assert not d.timed_out(10_000)
    d.command(0.0, cia402.SHUTDOWN, 100)
    d.command(0.5, cia402.ENABLE_OPERATION, 100)
    assert not d.timed_out(130)
    assert d.timed_out(131)


# -- devices on the bus --------------------------------------------------------------------
def test_boot_and_sync_answer() -> None:
    with rig() as (emu, client):
        boot = client.wait_for_heartbeat(5.0)
        deadline = time.monotonic() + 5.0                  # boot-ups + statuses all sent
        while emu.stats.frames_sent < 32 and time.monotonic() < deadline:
            time.sleep(0.01)
        boot += [emu.codec.decode(m) for m in client.drain()]
        heartbeats = [d for d in boot if isinstance(d, HeartbeatFrame)]
        assert {d.node_id for d in heartbeats if d.nmt_state == NmtState.BOOT_UP} == set(
            range(1, 9)) | set(range(0x11, 0x19)) | set(range(0x21, 0x29))
        statuses = [d for d in boot if isinstance(d, DriveStatusFrame)]
        assert sorted(d.index for d in statuses) == list(range(8))
        assert all(d.state == S.SWITCH_ON_DISABLED for d in statuses)

        ans = client.sync()
        assert ans.complete and not ans.bad and not ans.stale
        truth = emu.truth_at(0).truth
        assert ans.counts == expected_counts(emu, truth.paid_out).tolist()
        # sensor noise 0.2 N std, no offset in the shipped config
        assert np.allclose(ans.tensions, truth.tensions, atol=1.5)
        assert all(s == cia402.STATUS_OK for s in ans.status)
        # SYNC 0 also brings the periodic heartbeats (OPERATIONAL) and statuses
        assert {d.nmt_state for d in of_kind(ans, HeartbeatFrame)} == {NmtState.OPERATIONAL}
        assert len(of_kind(ans, HeartbeatFrame)) == 24
        # nothing moves without a SYNC: physics time is 0 until the second one
        assert emu.time == 0.0
        client.sync()
        assert emu.time == pytest.approx(0.005)


def test_commands_ignored_unless_enabled() -> None:
    with rig() as (emu, client):
        torque = 1.0
        client.cycle([torque] * 8, cia402.SHUTDOWN)
        client.cycle([torque] * 8, cia402.SWITCH_ON)      # RTSO -> SO: not enabled
        ans = client.sync()
        st = {d.index: d.state for d in of_kind(ans, DriveStatusFrame)}
        assert st == dict.fromkeys(range(8), S.SWITCHED_ON)
        client.command([torque] * 8, cia402.SWITCH_ON)
        client.sync()
        truth = emu.truth_at(3)
        assert truth.drive_states == (S.SWITCHED_ON,) * 8
        assert np.all(truth.truth.motor_torques == 0.0)
        assert all(d.ignored >= 2 for d in emu.devices.drives)


def test_command_timeout_faults_and_reset_recovers() -> None:
    timeout = 4
    with rig(command_timeout_cycles=timeout) as (emu, client):
        answers = enable_and_hold(emu, client, 3)
        assert answers[-1].counts[0] is not None
        assert emu.devices.states() == (S.OPERATION_ENABLED,) * 8
        # the controller falls silent: SYNCs only
        emcy, status = [], []
        for _ in range(timeout + 2):
            ans = client.sync()
            emcy += of_kind(ans, EmcyFrame)
            status += of_kind(ans, DriveStatusFrame)
        assert sorted(e.node_id for e in emcy) == list(range(1, 9))
        assert {e.error_code for e in emcy} == {cia402.ERROR_COMMAND_TIMEOUT}
        assert {e.register for e in emcy} == {0x11}
        faulted = [s for s in status if s.state == S.FAULT]
        assert {s.error_code for s in faulted} == {cia402.ERROR_COMMAND_TIMEOUT}
        assert emu.devices.states() == (S.FAULT,) * 8
        # fault after exactly `timeout` missed commands: cycle 3 + timeout is the first faulted
        assert emu.truth_at(2 + timeout).drive_states == (S.OPERATION_ENABLED,) * 8
        assert emu.truth_at(3 + timeout).drive_states == (S.FAULT,) * 8
        client.command([0.0] * 8, cia402.FAULT_RESET)
        ans = client.sync()
        cleared = of_kind(ans, EmcyFrame)
        assert len(cleared) == 8 and {e.error_code for e in cleared} == {0}
        assert emu.devices.states() == (S.SWITCH_ON_DISABLED,) * 8


# -- physics through the bus ---------------------------------------------------------------
def test_static_torques_hold_the_platform_for_10_s() -> None:
    with rig() as (emu, client):
        answers = enable_and_hold(emu, client, 2001)
        assert all(a.complete for a in answers)
        tr = emu.truth_arrays()
    home = config().robot.home_pose
    assert len(tr["cycle"]) == 2001 and tr["time"][-1] == pytest.approx(10.0)
    assert np.array_equal(tr["cycle"], np.arange(2001))
    assert np.array_equal(tr["sync"], np.arange(2001) & 0xFF)      # the counter wraps
    err = np.linalg.norm(tr["pose"][:, :3] - home[:3], axis=1)
    assert err.max() < 1e-3
    assert np.abs(tr["pose"][:, 3:] - home[3:]).max() < 1e-3
    assert tr["tensions"].min() > 0.0
    assert np.all(tr["drive_states"][1:] == S.OPERATION_ENABLED)
    measured = np.array([a.tensions for a in answers])
    assert measured.min() >= 0.0


def test_disabled_drives_the_platform_falls_and_cables_go_slack() -> None:
    with rig(cfg=config(brake=False)) as (emu, client):
        answers = [client.cycle([0.0] * 8, cia402.SHUTDOWN) for _ in range(300)]
        tr = emu.truth_arrays()
    z = tr["pose"][:, 2]
    assert z[0] == pytest.approx(-1.19)
    assert z[-1] < z[0] - 0.1                          # it fell (onto the floor at -1.6)
    assert np.all(tr["motor_torques"][1:] == 0.0)
    assert tr["tensions"].min() >= 0.0                 # no negative tension anywhere
    assert np.all(tr["tensions"][-1] < 1.0)            # slack at the end
    assert (tr["tensions"] == 0.0).any(axis=0).all()   # every cable went fully slack
    measured = np.array([a.tensions for a in answers])
    assert measured.min() >= 0.0


def _lockstep_run() -> tuple[dict[str, np.ndarray], list[list[object]]]:
    with rig(faults=[]) as (emu, client):
        base = emu.plant.static_torques()
        for i in range(8):
            client.bus.send(emu.codec.drive_command(i, 0.0, cia402.SHUTDOWN, 0))
        frames = []
        for k in range(150):
            torques = base * (1.0 + 0.2 * np.sin(0.1 * k + np.arange(8)))
            ans = client.cycle(torques, cia402.ENABLE_OPERATION)
            frames.append(ans.counts + ans.tensions)
        return emu.truth_arrays(), frames


def test_lockstep_runs_are_bit_identical() -> None:
    a, fa = _lockstep_run()
    b, fb = _lockstep_run()
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    assert fa == fb
    assert np.ptp(a["pose"][:, 2]) > 1e-4              # something actually moved


# -- wall clock ----------------------------------------------------------------------------
@pytest.mark.xdist_group("wall_clock")   # pyproject.toml: never beside the SCHED_FIFO runs
def test_wall_clock_runs_in_real_time_and_times_out_commands() -> None:
    # a 40-period (200 ms) command timeout: this test thread may be descheduled for tens of
    # ms on a loaded machine, and the emulator must not fault the drives for that
    with rig(lockstep=False, command_timeout_cycles=40) as (emu, client):
        client.answered = None                    # wall clock: wait for the frames themselves
        client.timeout = 1.0
        torques = emu.plant.static_torques()
        for i in range(8):
            client.bus.send(emu.codec.drive_command(i, 0.0, cia402.SHUTDOWN, 0))
        t0 = time.perf_counter()
        answers = []
        while time.perf_counter() - t0 < 0.3:     # ~200 Hz, commands every cycle
            answers.append(client.cycle(torques, cia402.ENABLE_OPERATION))
            time.sleep(0.004)
        assert all(a.complete for a in answers)
        assert emu.devices.states() == (S.OPERATION_ENABLED,) * 8
        wall = time.perf_counter() - t0
        assert emu.time < wall + 0.01             # never ahead of real time
        before = emu.time
        time.sleep(0.2)                           # no SYNC: the physics runs on regardless
        assert emu.time - before > 0.05
        t1 = time.perf_counter()
        while time.perf_counter() - t1 < 0.5:     # SYNC only: no command for > 40 periods
            client.sync()
            time.sleep(0.004)
        assert emu.devices.states() == (S.FAULT,) * 8
        assert emu.devices.stats["command_timeouts"] == 8
        deadline = time.perf_counter() + 1.0
        while emu.plant.motor_torques().any() and time.perf_counter() < deadline:
            time.sleep(0.01)
        assert not emu.plant.motor_torques().any()  # the faulted drives' torque is off


def test_drive_status_reports_the_sync_it_answers() -> None:
    with rig() as (emu, client):
        answers = enable_and_hold(emu, client, 41)
    periodic = [d for d in of_kind(answers[40], DriveStatusFrame)]
    assert len(periodic) == 8 and {d.cycle for d in periodic} == {40}
    assert {d.state for d in periodic} == {S.OPERATION_ENABLED}
    assert all(abs(d.torque_nm - t) < 2e-3 for d, t in zip(
        sorted(periodic), emu.plant.static_torques(config().robot.home_pose), strict=True))


def test_a_dying_emulator_thread_is_reported() -> None:
    bus = can.Bus(interface="virtual", channel="emu-dies")
    emu = Emulator.from_config(config(), bus)
    emu.start()
    bus.shutdown()                                   # the thread's next recv fails
    with pytest.raises(RuntimeError, match="emulator thread failed"):
        emu.wait_for_cycle(0, timeout=5.0)
    emu.stop()


def test_disabled_drives_with_holding_brakes_hold_the_platform() -> None:
    with rig(cfg=config(brake=True)) as (emu, client):
        for _ in range(100):
            client.cycle([0.0] * 8, cia402.SHUTDOWN)
        tr = emu.truth_arrays()
    assert np.all(tr["motor_torques"][1:] == 0.0)
    assert abs(tr["pose"][-1, 2] - tr["pose"][0, 2]) < 2e-3   # the brakes carry it
    assert tr["tensions"][-1].min() > 5.0
