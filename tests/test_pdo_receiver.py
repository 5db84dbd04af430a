"""The per-cycle PDO receiver (drivers/pdo_receiver.py): frames belong to the SYNC window
they arrive in; late, duplicate, bad and foreign frames are counted, never applied."""

from __future__ import annotations

import struct
import time
import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.pdo_codec import DeviceScales, PdoCodec, window_from_tensions
from cdrpr.drivers.pdo_layout import build_layout
from cdrpr.drivers.pdo_receiver import NEVER, PdoReceiver
from cdrpr.drivers.remote_reader import BusSource
from cdrpr.drivers.remote_wire import IS_RTR

LAYOUT = build_layout(canopen_config_of({}))
M = LAYOUT.n



def heartbeat_of(rx, node_id: int) -> tuple[int, int, int]:  # type: ignore[no-untyped-def]
    """(frames seen, last NMT state or -1, age in cycles) of ``node_id`` from the snapshot."""
    s = rx.heartbeat_nodes.index(node_id)
    return (int(rx.heartbeat_seen[s]), int(rx.heartbeat_state[s]), int(rx.heartbeat_age[s]))

def _receiver() -> PdoReceiver:
    lo, hi = window_from_tensions([5.0] * M, [200.0] * M, 0.03)
    codec = PdoCodec(LAYOUT, DeviceScales((4000,) * M, (0,) * M, (2,) * M, (0x00210000,) * M),
                     metres_per_count=[1e-4] * M, length_at_zero=[0.0] * M,
                     torque_min_nm=lo, torque_max_nm=hi, tension_range=(-50.0, 500.0))
    return PdoReceiver(codec)


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = f"pdo-rx-{uuid.uuid4().hex}"
    a, b = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual",
                                                                   channel=channel)
    yield a, b
    a.shutdown()
    b.shutdown()


def _msg(fid: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


def _answers(counts: int = 1000, tension_raw: int = 5000) -> list[can.Message]:
    return ([_msg(f.cob_id, struct.pack("<I", counts + f.winch)) for f in LAYOUT.encoders]
            + [_msg(f.cob_id, struct.pack("<i", tension_raw + f.winch))
               for f in LAYOUT.tensions])


def _cycle(rx: PdoReceiver, k: int, src: BusSource, dev: can.BusABC,
           before: list[can.Message] = (), after: list[can.Message] = ()) -> None:
    rx.start_cycle(k)
    for m in before:        # queued before the SYNC: after the last window closed
        dev.send(m)
    rx.drain(src)
    rx.open_window()
    for m in after:
        dev.send(m)
    rx.receive(src, time.perf_counter_ns() + 50_000_000)


def test_a_complete_window_gives_lengths_and_tensions(buses) -> None:
    ctrl, dev = buses
    rx, src = _receiver(), BusSource(ctrl)
    _cycle(rx, 0, src, dev, after=_answers())
    assert rx.complete() and rx.encoders_complete() and rx.complete_ns > 0
    assert rx.lengths == pytest.approx(0.1 + 1e-4 * np.arange(M))
    assert rx.tensions == pytest.approx(50.0 + 0.01 * np.arange(M))
    assert rx.sensor_age.max() == 0 and rx.missing() == ([], [])
    assert rx.stats.to_dict()["received"]["encoder"] == M


def test_late_frames_are_counted_and_dropped_and_the_age_grows(buses) -> None:
    ctrl, dev = buses
    rx, src = _receiver(), BusSource(ctrl)
    _cycle(rx, 0, src, dev, after=_answers(1000))
    answers = _answers(2000)
    late_enc = answers[2]                        # encoder 3 answers SYNC 1 after its window
    _cycle(rx, 1, src, dev, after=answers[:2] + answers[3:])
    assert not rx.complete() and rx.missing() == ([2], [])
    _cycle(rx, 2, src, dev, before=[late_enc], after=[m for m in answers if m is not late_enc])
    assert rx.stats.errors[4][0x13] == 1           # LATE, encoder 3's node
    assert rx.lengths[2] == pytest.approx(0.1002)  # the late value is not applied
    assert rx.encoder_age[2] == 2 and not rx.encoder_fresh[2]
    assert rx.stats.to_dict()["per_device"] == {"encoder 3": {"late": 1}}


def test_duplicate_in_a_window_keeps_the_newest(buses) -> None:
    ctrl, dev = buses
    rx, src = _receiver(), BusSource(ctrl)
    f = LAYOUT.tensions[4]
    _cycle(rx, 0, src, dev, after=[_msg(f.cob_id, struct.pack("<i", 100)), *_answers()])
    assert rx.tensions[4] == pytest.approx(50.04)
    assert rx.stats.to_dict()["errors"]["duplicate"] == 1
    assert rx.stats.received[1] == M                 # counted once as received


def test_bad_frames_are_counted_never_decoded(buses) -> None:
    ctrl, dev = buses
    rx, src = _receiver(), BusSource(ctrl)
    _cycle(rx, 0, src, dev, after=_answers())
    enc, ten, st = LAYOUT.encoders[0], LAYOUT.tensions[1], LAYOUT.statuses[2]
    bad = [_msg(enc.cob_id, b"\x01\x02\x03\x04\x05\x06"),          # wrong length
           _msg(ten.cob_id, struct.pack("<i", 10 ** 6)),           # 10 kN: out of range
           _msg(st.cob_id, struct.pack("<Hh", 0x0001, 0)),         # no CiA 402 state
           _msg(0x3FF, b"\x00"),                                   # unknown id
           can.Message(arbitration_id=enc.cob_id, is_extended_id=True, data=b"\0" * 4),
           can.Message(arbitration_id=enc.cob_id, is_remote_frame=True, dlc=4,
                       is_extended_id=False),
           _msg(0x080, b"\x05"),                                   # another master's SYNC
           _msg(LAYOUT.commands[0].cob_id, b"\x0f\x00\x10\x00")]   # ... and command
    _cycle(rx, 1, src, dev, after=bad)
    e = rx.stats.to_dict()["errors"]
    assert (e["wrong_length"], e["out_of_range"], e["unknown_id"], e["not_data"],
            e["unexpected"]) == (1, 2, 2, 1, 2)
    assert rx.lengths[0] == pytest.approx(0.1) and rx.tensions[1] == pytest.approx(50.01)
    assert rx.drive_states[2] == -1
    assert not rx.encoder_fresh[0] and rx.encoder_age[0] == 1
    assert rx.stats.to_dict()["unknown_ids"] == {"0x3FF": 1, "0x191": 1}


def test_drive_status_heartbeat_and_emcy(buses) -> None:
    ctrl, dev = buses
    rx, src = _receiver(), BusSource(ctrl)
    st = LAYOUT.statuses[5]
    word = cia402.statusword(cia402.DriveState.FAULT)
    frames = [_msg(st.cob_id, struct.pack("<Hh", word, -250)),
              _msg(0x700 + 0x06, b"\x05"), _msg(0x700 + 0x16, b"\x00"),
              _msg(0x080 + 0x06, struct.pack("<HB5s", 0x2310, 0x01, b"\0" * 5))]
    _cycle(rx, 0, src, dev, before=frames)       # not cycle-bound: taken before the SYNC too
    assert rx.drive_states[5] == cia402.DriveState.FAULT and rx.statuswords[5] == word
    assert rx.drive_torque_actual[5] == pytest.approx(-1.0)
    assert rx.drive_errors[5] == 0x2310 and rx.emcy_count == 1
    assert rx.emcy_events[-1].node_id == 6 and rx.emcy_events[-1].error_code == 0x2310
    assert heartbeat_of(rx, 0x06) == (1, 5, 0) and heartbeat_of(rx, 0x16)[1] == 0
    assert rx.heartbeat_boots[rx.heartbeat_nodes.index(0x16)] == 1
    # heartbeat ages on the cycle clock (what the safety monitor's node_lost judges)
    for k in range(1, 5):
        _cycle(rx, k, src, dev, after=[_msg(0x700 + 0x06, b"\x05")])
    age = {n: int(rx.heartbeat_age[s]) for s, n in enumerate(rx.heartbeat_nodes)}
    assert age[0x06] == 0 and age[0x16] >= 4
    # EMCY "no error" clears the drive's error code and is no emergency
    _cycle(rx, 5, src, dev, before=[_msg(0x086, b"\0" * 8)])
    assert rx.drive_errors[5] == 0 and rx.emcy_count == 1


def test_feed_frame_equals_feed() -> None:
    a, b = _receiver(), _receiver()
    for rx in (a, b):
        rx.start_cycle(0)
        rx.open_window()
    stream = [*_answers(), _msg(0x3FF, b"\x01"), _msg(LAYOUT.encoders[1].cob_id, b"\x00")]
    for m in stream:
        a.feed(m)
        b.feed_frame(m.arbitration_id, 0, bytes(m.data))
    b.feed_frame(LAYOUT.encoders[0].cob_id, IS_RTR, b"")
    a.feed(can.Message(arbitration_id=LAYOUT.encoders[0].cob_id, is_remote_frame=True,
                       is_extended_id=False))
    assert a.stats.to_dict() == b.stats.to_dict()
    assert np.array_equal(a.lengths, b.lengths) and np.array_equal(a.tensions, b.tensions)


def test_never_heard_is_never_and_cycles_must_increase() -> None:
    rx = _receiver()
    rx.start_cycle(3)
    assert rx.encoder_age[0] >= NEVER and np.isnan(rx.lengths).all()
    with pytest.raises(ValueError, match="cycle 3 must be greater than the previous 3"):
        rx.start_cycle(3)


def test_error_frames_go_to_the_bus_health_not_the_frame_statistics(buses) -> None:
    """An error frame (SocketCAN's layout: bus off in the class bits) by either receive path
    reaches ``bus_health``; data frames on the same ids are untouched."""
    from cdrpr.drivers.bus_health import BusErrorState, BusHealth
    from cdrpr.drivers.remote_wire import IS_ERR

    rx = _receiver()
    rx.bus_health = BusHealth(None, "socketcan")
    dev, ctrl = buses
    src = BusSource(ctrl)
    passive = can.Message(arbitration_id=0x004, is_error_frame=True, is_extended_id=False,
                          data=bytes([0, 0x20, 0, 0, 0, 0, 0, 0]))
    _cycle(rx, 0, src, dev, after=[passive, *_answers()])
    assert rx.complete() and rx.bus_health.error_frames == 1
    assert rx.bus_state == BusErrorState.ERROR_PASSIVE
    rx.feed_frame(0x080 | 0x040, IS_ERR, bytes(8))     # bus_error | bus_off, on SYNC's id
    assert rx.bus_state == BusErrorState.BUS_OFF and rx.bus_health.error_frames == 2
    errors = rx.stats.to_dict()["errors"]
    assert errors["unknown_id"] == errors["not_data"] == 0
