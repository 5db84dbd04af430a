"""The emulator on the virtual bus: SYNC answers, the CiA 402 drives, holding and falling,
lockstep determinism."""

from __future__ import annotations

import time
import uuid

import can
import numpy as np
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.cia402 import DriveState, NmtState
from cdrpr.sim.drive import Drive
from cdrpr.sim.emulator import Emulator
from emu_rig import (
    config,
    emcys,
    enable_and_hold,
    expected_counts,
    heartbeats,
    network,
    rig,
    statuses,
)

S = DriveState
DRIVES = network(config()).roles["drive"].nodes
ALL_NODES = {n for n, _ in network(config()).nodes()}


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
def test_boot_then_no_pdo_until_mapped() -> None:
    channel = f"emu-boot-{uuid.uuid4().hex}"
    a, b = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual",
                                                                   channel=channel)
    try:
        emu = Emulator.from_config(config(), a)
        with emu:
            boot: dict[int, int] = {}
            deadline = time.monotonic() + 5.0
            while len(boot) < len(ALL_NODES) and time.monotonic() < deadline:
                msg = b.recv(0.1)
                if msg is not None and 0x700 < msg.arbitration_id < 0x780:
                    boot.setdefault(msg.arbitration_id - 0x700, msg.data[0])
            assert boot == dict.fromkeys(ALL_NODES, NmtState.BOOT_UP)
            # no master mapped a PDO: a SYNC is answered by nothing but heartbeats
            b.send(can.Message(arbitration_id=0x080, data=bytes((1,)), is_extended_id=False))
            assert emu.wait_for_cycle(0, 5.0)
            while (msg := b.recv(0.05)) is not None:
                assert 0x700 < msg.arbitration_id < 0x780, hex(msg.arbitration_id)
    finally:
        a.shutdown()
        b.shutdown()


def test_sync_answer_after_commissioning() -> None:
    with rig() as (emu, client):
        ans = client.sync()
        assert ans.complete
        truth = emu.truth_at(0).truth
        assert ans.counts == expected_counts(emu, truth.paid_out).tolist()
        # sensor noise 0.2 N std, no offset in the shipped config
        assert np.allclose(ans.tensions, truth.tensions, atol=1.5)
        # SYNC 0 also brings the periodic heartbeats (OPERATIONAL) and the drives' status
        assert heartbeats(ans) == dict.fromkeys(ALL_NODES, NmtState.OPERATIONAL)
        st = statuses(ans, DRIVES)
        assert {w: sw & 0x4F for w, (sw, _) in st.items()} == dict.fromkeys(range(8), 0x40)
        # nothing moves without a SYNC: physics time is 0 until the second one
        assert emu.time == 0.0
        client.sync()
        assert emu.time == pytest.approx(0.005)


def test_commands_ignored_unless_enabled() -> None:
    with rig() as (emu, client):
        torque = 1.0
        client.cycle([torque] * 8, cia402.SHUTDOWN)
        ans = client.cycle([torque] * 8, cia402.SWITCH_ON)      # RTSO -> SO: not enabled
        ans = client.sync()
        st = {w: sw & 0x6F for w, (sw, _) in statuses(ans, DRIVES).items()}
        assert st == dict.fromkeys(range(8), 0x23)              # switched on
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
            emcy += emcys(ans)
            status += list(statuses(ans, DRIVES).values())
        assert sorted(n for n, _, _ in emcy) == list(DRIVES)
        assert {c for _, c, _ in emcy} == {cia402.ERROR_COMMAND_TIMEOUT}
        assert {r for _, _, r in emcy} == {0x11}
        assert any(sw & 0x4F == 0x08 for sw, _ in status)       # fault in the statusword
        assert emu.devices.states() == (S.FAULT,) * 8
        # fault after exactly `timeout` missed commands: cycle 3 + timeout is the first faulted
        assert emu.truth_at(2 + timeout).drive_states == (S.OPERATION_ENABLED,) * 8
        assert emu.truth_at(3 + timeout).drive_states == (S.FAULT,) * 8
        client.command([0.0] * 8, cia402.FAULT_RESET)
        ans = client.sync()
        cleared = emcys(ans)
        assert len(cleared) == 8 and {c for _, c, _ in cleared} == {0}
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
    assert np.array_equal(tr["sync"], np.arange(2001) % 240 + 1)   # the counter wraps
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
        client.command([0.0] * 8, cia402.SHUTDOWN)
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
        client.command([0.0] * 8, cia402.SHUTDOWN)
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


def test_drive_status_reports_the_torque_it_holds() -> None:
    with rig() as (emu, client):
        answers = enable_and_hold(emu, client, 41)
    # the drive's TPDO1 goes out on change (inhibit 10 ms) and at least every 100 ms
    seen = [statuses(a, DRIVES) for a in answers[20:]]
    last = {w: v for st in seen for w, v in st.items()}
    assert sorted(last) == list(range(8))
    assert {sw & 0x6F for sw, _ in last.values()} == {0x27}          # operation enabled
    rated = 4.0                                        # N·m, 0x6076 of the shipped EDS
    hold = emu.plant.static_torques(config().robot.home_pose)
    assert all(abs(last[w][1] * rated / 1000 - hold[w]) < 2 * rated / 1000 for w in range(8))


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
