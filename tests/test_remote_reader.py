"""Frames read in batches from a bridge client's socket (drivers/remote_reader.py) leave the
receiver exactly where one `feed` per `can.Message` leaves it: good frames applied, every bad
or late frame counted under the same kind and never decoded into a value; the receive shared
by the loop and the I/O-only baseline (`CycleReceiver.receive`)."""

from __future__ import annotations

import time

import can
import numpy as np
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.codec import Codec
from cdrpr.drivers.frames import FrameMap
from cdrpr.drivers.receiver import CycleReceiver
from cdrpr.drivers.remote_reader import BusSource, RemoteSource, frame_source
from cdrpr.drivers.remote_wire import IS_ERR, IS_EXT, IS_RTR
from cdrpr.sim.bridge import Bridge

MPC = np.full(8, 1e-4)
L0 = np.linspace(1.0, 1.7, 8)
K = 5   # the cycle of the stream


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec(FrameMap.load(), np.full(8, 5.0), np.full(8, 120.0), 0.03)


def _raw(frame_id: int, data: bytes, **kw: bool) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=kw.pop("ext", False),
                       **kw)


def stream(codec: Codec) -> list[can.Message]:
    """Cycle K's 16 sensor frames among every kind of bad, late and other frame."""
    fm = codec.frame_map
    enc_id = {i: codec.encoder(i, 0, 0).arbitration_id for i in range(8)}
    ten_id = {i: codec.tension(i, 10.0, 0).arbitration_id for i in range(8)}
    good = codec.encoder(3, 1234, K).data
    out = [codec.heartbeat(n, 5) for n in sorted(fm.heartbeat_node_ids)[:3]]
    out += [codec.encoder(i, 100 * i - 300, K) for i in range(8)]
    out += [codec.tension(i, 10.0 + i, K, status=cia402.STATUS_WARNING if i == 2 else 0)
            for i in range(7)]
    out += [
        codec.encoder(0, 999, K),                               # duplicate
        codec.encoder(1, 999, K - 1),                           # older cycle
        codec.tension(7, 50.0, K + 1),                          # future cycle
        _raw(enc_id[2], bytes(good[:3])),                       # wrong length
        _raw(enc_id[4], bytes(good[:-1]) + b"\xf0"),            # reserved status bits
        _raw(ten_id[5], bytes(8)),                              # wrong length (tension)
        _raw(enc_id[6], bytes(good), ext=True),                 # extended id
        _raw(enc_id[6], b"", is_remote_frame=True),             # remote frame
        _raw(0x7F0, b"\x01\x02"),                               # unknown id
        _raw(0x7F0 | 0x1000, b"\x01", ext=True),                # unknown extended id
        codec.sync(K),                                          # another master
        codec.drive_status(1, int(cia402.DriveState.OPERATION_ENABLED), 0.5, 0, K),
        codec.drive_status(2, int(cia402.DriveState.FAULT), 0.0, 0x2310, K),
        codec.emcy(sorted(fm.heartbeat_node_ids)[1], 0x2310, 1, b"\x01\x02"),
        codec.drive_command(0, 0.0, cia402.SHUTDOWN, K),          # another master
        codec.tension(7, 77.0, K),                              # the 16th: complete
        codec.heartbeat(sorted(fm.heartbeat_node_ids)[0], 0),     # drained after it
    ]
    return out


def state(rx: CycleReceiver) -> dict[str, object]:
    arrays = ("lengths", "tensions", "counts", "encoder_fresh", "tension_fresh",
              "status_fresh", "encoder_age", "tension_age", "status_age", "encoder_status",
              "tension_status", "drive_states", "drive_torques", "drive_errors",
              "heartbeat_seen", "heartbeat_state", "heartbeat_boots", "heartbeat_age")
    out: dict[str, object] = {a: getattr(rx, a).tolist() for a in arrays}
    out["complete"] = rx.complete()
    out["emcy"] = [tuple(e) for e in rx.emcy_events]
    out["stats"] = rx.stats.to_dict()
    return out


def test_feed_frame_is_feed_for_every_kind_of_frame(codec: Codec) -> None:
    a, b = CycleReceiver(codec, MPC, L0), CycleReceiver(codec, MPC, L0)
    a.start_cycle(K)
    b.start_cycle(K)
    for msg in stream(codec):
        a.feed(msg)
        flags = ((IS_EXT if msg.is_extended_id else 0) | (IS_RTR if msg.is_remote_frame else 0)
                 | (IS_ERR if msg.is_error_frame else 0))
        b.feed_frame(msg.arbitration_id, flags, bytes(msg.data))
    sa = state(a)
    assert sa == state(b)
    errors = sa["stats"]["errors"]  # type: ignore[index]
    assert errors["duplicate"] == 1 and errors["older_cycle"] == 1
    assert errors["future_cycle"] == 1 and errors["wrong_length"] == 2
    assert errors["unknown_id"] == 3 and errors["not_data"] == 1 and errors["unexpected"] == 2
    assert sa["lengths"][4] == pytest.approx(L0[4] + MPC[4] * 100)  # type: ignore[index]
    assert sa["complete"]


def test_batched_reads_from_a_bridge_client_equal_one_feed_per_message(codec: Codec) -> None:
    with Bridge(server="relay") as bridge:
        tx, rxbus = bridge.connect(), bridge.connect()
        try:
            source = frame_source(rxbus)
            assert isinstance(source, RemoteSource)
            # an event answer at the head of the stream is the client's own reader's turn
            rxbus.remote_protocol.send("bus_request", {"bitrate": None})
            msgs = stream(codec)
            for m in msgs:
                tx.send(m)
            time.sleep(0.3)            # everything in the reader's socket
            direct, batched = CycleReceiver(codec, MPC, L0), CycleReceiver(codec, MPC, L0)
            direct.start_cycle(K)
            for m in msgs:
                direct.feed(m)
            batched.start_cycle(K)
            t0 = time.perf_counter_ns()
            decode_ns = batched.receive(source, t0 + 1_000_000_000)
            assert state(batched) == state(direct)
            assert 0 < decode_ns < 1_000_000_000
            assert t0 < batched.complete_ns <= time.perf_counter_ns()
            # nothing left half-read: the client's own recv still sees whole frames
            tx.send(codec.heartbeat(sorted(codec.frame_map.heartbeat_node_ids)[0], 5))
            m = rxbus.recv(2.0)
            assert m is not None and len(m.data) == 1
        finally:
            tx.shutdown()
            rxbus.shutdown()


def test_an_incomplete_cycle_waits_to_its_deadline_and_says_so(codec: Codec) -> None:
    with Bridge(server="relay") as bridge:
        tx, rxbus = bridge.connect(), bridge.connect()
        try:
            rx = CycleReceiver(codec, MPC, L0)
            rx.start_cycle(K)
            for i in range(8):
                tx.send(codec.encoder(i, 0, K))
            t0 = time.perf_counter_ns()
            rx.receive(frame_source(rxbus), t0 + 200_000_000)
            assert time.perf_counter_ns() - t0 >= 200_000_000
            assert rx.encoders_complete() and not rx.complete() and rx.complete_ns == 0
        finally:
            tx.shutdown()
            rxbus.shutdown()


def test_other_buses_are_read_one_frame_at_a_time(codec: Codec) -> None:
    a = can.Bus(interface="virtual", channel="reader-virtual")
    b = can.Bus(interface="virtual", channel="reader-virtual")
    try:
        source = frame_source(b)
        assert isinstance(source, BusSource)
        rx = CycleReceiver(codec, MPC, L0)
        rx.start_cycle(K)
        for m in stream(codec):
            a.send(m)
        rx.receive(source, time.perf_counter_ns() + 1_000_000_000)
        ref = CycleReceiver(codec, MPC, L0)
        ref.start_cycle(K)
        for m in stream(codec):
            ref.feed(m)
        assert state(rx) == state(ref) and rx.complete_ns > 0
    finally:
        a.shutdown()
        b.shutdown()
