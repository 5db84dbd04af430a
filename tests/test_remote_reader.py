"""Frames read in batches from a bridge client's socket (drivers/remote_reader.py) leave the
receiver exactly where one `feed` per `can.Message` leaves it: good frames applied, every bad
or late frame counted under the same kind and never decoded into a value; the receive shared
by the loop and the I/O-only baseline (`PdoReceiver.receive`)."""

from __future__ import annotations

import struct
import time

import can
import pytest
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.pdo_codec import DeviceScales, PdoCodec, window_from_tensions
from cdrpr.drivers.pdo_layout import build_layout
from cdrpr.drivers.pdo_receiver import PdoReceiver
from cdrpr.drivers.remote_reader import BusSource, RemoteSource, frame_source
from cdrpr.drivers.remote_wire import IS_ERR, IS_EXT, IS_RTR
from cdrpr.sim.bridge import Bridge

LAYOUT = build_layout(canopen_config_of({}))
M = LAYOUT.n
K = 5   # the cycle of the stream


def _receiver() -> PdoReceiver:
    lo, hi = window_from_tensions([5.0] * M, [200.0] * M, 0.03)
    codec = PdoCodec(LAYOUT, DeviceScales((4000,) * M, (0,) * M, (2,) * M, (0x00210000,) * M),
                     metres_per_count=[1e-4] * M, length_at_zero=[1.0] * M,
                     torque_min_nm=lo, torque_max_nm=hi, tension_range=(-50.0, 500.0))
    rx = PdoReceiver(codec)
    rx.start_cycle(K)
    rx.open_window()
    return rx


def _raw(frame_id: int, data: bytes, **kw: bool) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=kw.pop("ext", False),
                       **kw)


def stream() -> list[can.Message]:
    """One window of every kind of frame: heartbeats, the sensor TPDOs (one duplicate), drive
    status, EMCY, bad frames of every kind, another master's SYNC; the last tension last."""
    hb = LAYOUT.heartbeat_nodes
    enc, ten, st = LAYOUT.encoders, LAYOUT.tensions, LAYOUT.statuses
    out = [_raw(0x700 + n, bytes((5,))) for n in hb[:3]]
    out += [_raw(f.cob_id, struct.pack("<I", 1000 + 100 * f.winch)) for f in enc]
    out += [_raw(f.cob_id, struct.pack("<i", 1000 + f.winch)) for f in ten[:-1]]
    out += [
        _raw(enc[0].cob_id, struct.pack("<I", 999)),              # duplicate: the newest wins
        _raw(enc[1].cob_id, b"\x01\x02\x03"),                     # wrong length
        _raw(ten[2].cob_id, b"\x01\x02\x03\x04\x05"),             # wrong length
        _raw(0x123, b"\x00"),                                     # unknown id
        _raw(0x7FF, b""),                                         # unknown id
        _raw(enc[3].cob_id, struct.pack("<I", 1), ext=True),      # extended: unknown
        _raw(enc[4].cob_id, b"", is_remote_frame=True),           # not data
        _raw(0x080, bytes((6,))),                                 # another master's SYNC
        _raw(st[1].cob_id, struct.pack("<Hh", 0x0627, 100)),      # operation enabled
        _raw(st[2].cob_id, struct.pack("<Hh", 0x0608, 0)),        # fault
        _raw(0x080 + hb[1], bytes((0x10, 0x23, 0x01, 1, 2, 0, 0, 0))),   # EMCY
        _raw(ten[-1].cob_id, struct.pack("<i", 7700)),            # the last: complete
        _raw(0x700 + hb[0], bytes((0,))),                         # drained after it
    ]
    return out


def state(rx: PdoReceiver) -> dict[str, object]:
    arrays = ("lengths", "tensions", "encoder_fresh", "tension_fresh", "status_fresh",
              "encoder_age", "tension_age", "status_age", "drive_states", "statuswords",
              "drive_torque_actual", "drive_errors", "heartbeat_seen", "heartbeat_state",
              "heartbeat_boots", "heartbeat_age")
    out: dict[str, object] = {a: [x if x == x else "nan" for x in getattr(rx, a).tolist()]
                              for a in arrays}
    out["complete"] = rx.complete()
    out["emcy"] = [tuple(e) for e in rx.emcy_events]
    out["stats"] = rx.stats.to_dict()
    return out


def test_feed_frame_is_feed_for_every_kind_of_frame() -> None:
    a, b = _receiver(), _receiver()
    for msg in stream():
        a.feed(msg)
        flags = ((IS_EXT if msg.is_extended_id else 0) | (IS_RTR if msg.is_remote_frame else 0)
                 | (IS_ERR if msg.is_error_frame else 0))
        b.feed_frame(msg.arbitration_id, flags, bytes(msg.data))
    sa = state(a)
    assert sa == state(b)
    assert sa["complete"]
    assert sa["lengths"][4] == pytest.approx(1.0 + 1e-4 * 1400)  # type: ignore[index]
    assert sa["stats"] != state(_receiver())["stats"]              # the bad ones counted


def test_batched_reads_from_a_bridge_client_equal_one_feed_per_message() -> None:
    with Bridge(server="relay") as bridge:
        tx, rxbus = bridge.connect(), bridge.connect()
        try:
            source = frame_source(rxbus)
            assert isinstance(source, RemoteSource)
            # an event answer at the head of the stream is the client's own reader's turn
            rxbus.remote_protocol.send("bus_request", {"bitrate": None})
            msgs = stream()
            for m in msgs:
                tx.send(m)
            time.sleep(0.3)            # everything in the reader's socket
            direct, batched = _receiver(), _receiver()
            for m in msgs:
                direct.feed(m)
            t0 = time.perf_counter_ns()
            decode_ns = batched.receive(source, t0 + 1_000_000_000)
            assert state(batched) == state(direct)
            assert 0 < decode_ns < 1_000_000_000
            assert t0 < batched.complete_ns <= time.perf_counter_ns()
            # nothing left half-read: the client's own recv still sees whole frames
            tx.send(_raw(0x700 + LAYOUT.heartbeat_nodes[0], bytes((5,))))
            m = rxbus.recv(2.0)
            assert m is not None and len(m.data) == 1
        finally:
            tx.shutdown()
            rxbus.shutdown()


def test_an_incomplete_cycle_waits_to_its_deadline_and_says_so() -> None:
    with Bridge(server="relay") as bridge:
        tx, rxbus = bridge.connect(), bridge.connect()
        try:
            rx = _receiver()
            for f in LAYOUT.encoders:
                tx.send(_raw(f.cob_id, struct.pack("<I", 0)))
            t0 = time.perf_counter_ns()
            rx.receive(frame_source(rxbus), t0 + 200_000_000)
            assert time.perf_counter_ns() - t0 >= 200_000_000
            assert rx.encoders_complete() and not rx.complete() and rx.complete_ns == 0
        finally:
            tx.shutdown()
            rxbus.shutdown()


def test_other_buses_are_read_one_frame_at_a_time() -> None:
    a = can.Bus(interface="virtual", channel="reader-virtual")
    b = can.Bus(interface="virtual", channel="reader-virtual")
    try:
        source = frame_source(b)
        assert isinstance(source, BusSource)
        rx = _receiver()
        for m in stream():
            a.send(m)
        rx.receive(source, time.perf_counter_ns() + 1_000_000_000)
        ref = _receiver()
        for m in stream():
            ref.feed(m)
        assert state(rx) == state(ref) and rx.complete_ns > 0
    finally:
        a.shutdown()
        b.shutdown()
