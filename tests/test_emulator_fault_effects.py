"""Each injected fault kind has its observable effect on the bus (lockstep, in-process).

Every fault starts at 0.05 s = SYNC 10 at 200 Hz."""

from __future__ import annotations

import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.cia402 import DriveState
from cdrpr.drivers.codec import (
    DriveStatusFrame,
    EmcyFrame,
    EncoderFrame,
    ErrorKind,
    HeartbeatFrame,
    TensionFrame,
)
from cdrpr.sim.bus_client import CycleAnswer
from cdrpr.sim.emulator import Emulator
from cdrpr.sim.faults import TENSION_BIAS_FACTOR, parse_fault
from emu_rig import config, enable_and_hold, expected_counts, of_kind, rig

AT = 10   # the fault's cycle


def _hold(spec: str, cycles: int = 16) -> tuple[Emulator, list[CycleAnswer]]:
    with rig(faults=[parse_fault(spec)]) as (emu, client):
        return emu, enable_and_hold(emu, client, cycles)


def _fall(spec: str, cycles: int = 16) -> tuple[Emulator, list[CycleAnswer]]:
    with rig(cfg=config(brake=False), faults=[parse_fault(spec)]) as (emu, client):
        return emu, [client.cycle([0.0] * 8, cia402.SHUTDOWN) for _ in range(cycles)]


def test_no_fault_baseline_is_complete() -> None:
    _, answers = _hold("tension-dead:1@100")
    assert all(a.complete and not a.bad and not a.stale for a in answers)


def test_drop_silences_one_winch() -> None:
    emu, answers = _hold("drop:3@0.05", cycles=50)
    for a in answers[:AT]:
        assert a.complete
    for a in answers[AT:]:
        assert a.counts[2] is None and a.tensions[2] is None
        assert all(a.counts[i] is not None for i in range(8) if i != 2)
    # the next periodic heartbeats (cycle 40) miss winch 3's three nodes only
    hb = {d.node_id for d in of_kind(answers[40], HeartbeatFrame)}
    assert hb == (set(range(1, 9)) | set(range(0x11, 0x19)) | set(range(0x21, 0x29))) - {
        3, 0x13, 0x23}
    assert emu.devices.stats["dropped"] > 0


def test_delay_makes_frames_one_cycle_late() -> None:
    _, answers = _hold("delay:2@0.05+0.02")     # cycles 10..13
    a = answers[AT]
    assert a.counts[1] is None and a.tensions[1] is None and not a.stale
    for k in range(AT + 1, AT + 4):
        late = answers[k].stale
        assert answers[k].counts[1] is None
        assert sorted((type(d).__name__, d.cycle) for d in late) == [
            ("EncoderFrame", k - 1), ("TensionFrame", k - 1)]
    after = answers[AT + 4]                       # the delay is over: the held frames first
    assert after.complete
    assert [(type(d).__name__, d.cycle) for d in after.stale] == [
        ("EncoderFrame", AT + 3), ("TensionFrame", AT + 3)]


def test_corrupt_gives_wrong_length_and_out_of_range_frames() -> None:
    _, answers = _hold("corrupt:4@0.05")
    for k in range(AT, AT + 4):
        a = answers[k]
        assert a.counts[3] is None and a.tensions[3] is None
        kinds = {e.kind for e in a.bad}
        want = ErrorKind.WRONG_LENGTH if k % 2 == 0 else ErrorKind.OUT_OF_RANGE
        assert kinds == {want}
        assert sorted(e.frame_id for e in a.bad) == [0x194, 0x1A4]


def test_stuck_encoder_repeats_its_counts() -> None:
    emu, answers = _fall("stuck-encoder:5@0.05", cycles=30)
    stuck = [a.counts[4] for a in answers[AT:]]
    assert len(set(stuck)) == 1
    other = [a.counts[0] for a in answers[AT:]]
    assert len(set(other)) > 5                         # the platform is falling
    truth = emu.truth_at(29).truth
    assert stuck[-1] != expected_counts(emu, truth.paid_out)[4]


def test_encoder_jump_is_one_centimetre() -> None:
    emu, answers = _hold("encoder-jump:6@0.05")
    for k in (AT - 1, AT, AT + 5):
        real = expected_counts(emu, emu.truth_at(k).truth.paid_out)
        jump = answers[k].counts[5] - real[5]
        assert jump == (0 if k < AT else round(0.01 / emu.robot.metres_per_count[5]))
        assert answers[k].counts[0] == real[0]


def test_tension_dead_reads_zero() -> None:
    _, answers = _hold("tension-dead:7@0.05")
    assert answers[AT - 1].tensions[6] > 10.0
    assert all(a.tensions[6] == 0.0 for a in answers[AT:])
    assert all(a.tensions[5] > 10.0 for a in answers)


def test_tension_bias_multiplies_the_reading() -> None:
    emu, answers = _hold("tension-bias:8@0.05")
    for k in (AT, AT + 3):
        true = emu.truth_at(k).truth.tensions[7]
        assert abs(answers[k].tensions[7] - TENSION_BIAS_FACTOR * true) < 5.0
    assert abs(answers[AT - 1].tensions[7] - emu.truth_at(AT - 1).truth.tensions[7]) < 1.5


def test_drive_fault_sends_emcy_and_cuts_the_torque() -> None:
    emu, answers = _hold("drive-fault:1@0.05")
    a = answers[AT]
    emcy = of_kind(a, EmcyFrame)
    assert [(e.node_id, e.error_code) for e in emcy] == [(1, cia402.ERROR_HARDWARE)]
    st = [d for d in of_kind(a, DriveStatusFrame) if d.index == 0]
    assert st and st[-1].state == DriveState.FAULT and st[-1].error_code == cia402.ERROR_HARDWARE
    assert emu.truth_at(AT).drive_states[0] == DriveState.FAULT
    assert emu.truth_at(AT + 1).truth.motor_torques[0] == 0.0
    assert emu.truth_at(AT + 1).truth.motor_torques[1] > 0.5
    assert all(not of_kind(a, EmcyFrame) for a in answers[:AT])


def test_cable_break_zeroes_that_tension_for_ever() -> None:
    emu, answers = _hold("cable-break:2@0.05", cycles=30)
    tr = emu.truth_arrays()
    assert tr["tensions"][AT - 1, 1] > 10.0
    assert np.all(tr["tensions"][AT:, 1] == 0.0)
    assert np.all(tr["tensions"][AT:, 0] > 0.0)
    assert answers[-1].tensions[1] < 0.5 + 1.0          # the cell reads ~0 (noise 0.2 N)


def test_bus_silence_stops_every_device() -> None:
    _, answers = _hold("bus-silence@0.05+0.05", cycles=25)   # cycles 10..19
    for a in answers[AT:AT + 10]:
        assert a.counts == [None] * 8 and a.tensions == [None] * 8 and not a.other
    for a in answers[AT + 10:]:
        assert a.complete
    assert not any(isinstance(d, (EncoderFrame, TensionFrame)) for a in answers[AT + 10:]
                   for d in a.stale)
