"""drivers/batch.py: frames written in one go reach the other client of the bridge exactly as
if sent one by one; other buses get ordinary sends."""

from __future__ import annotations

import threading
import time

import can
import pytest
from cdrpr.drivers.batch import batch_sender, is_batching
from cdrpr.sim.bridge import Bridge


def _frames() -> list[can.Message]:
    out = [can.Message(arbitration_id=0x200 + i, data=bytes(range(i, i + 4)),
                       is_extended_id=False) for i in range(8)]
    out.append(can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True))
    out.append(can.Message(arbitration_id=0x123, data=bytes(range(64)), is_fd=True,
                           bitrate_switch=True))
    return out


def _collect(bus: can.BusABC, n: int) -> list[can.Message]:
    got = []
    while len(got) < n:
        msg = bus.recv(5.0)
        assert msg is not None, f"only {len(got)} of {n} frames arrived"
        got.append(msg)
    return got


def _same(a: can.Message, b: can.Message) -> bool:
    return (a.arbitration_id == b.arbitration_id and bytes(a.data) == bytes(b.data)
            and a.is_extended_id == b.is_extended_id and a.is_fd == b.is_fd
            and a.bitrate_switch == b.bitrate_switch and a.dlc == b.dlc)


@pytest.mark.parametrize("server", ["relay", "remote"])
def test_a_batch_arrives_like_single_sends(server: str) -> None:
    with Bridge(server=server) as bridge:
        tx, rx = bridge.connect(), bridge.connect()
        try:
            assert is_batching(tx)
            send = batch_sender(tx)
            frames = _frames()
            for _ in range(50):
                send(frames)
                tx.send(frames[0])
            got = _collect(rx, 50 * (len(frames) + 1))
            expected = [m for _ in range(50) for m in [*frames, frames[0]]]
            assert all(_same(a, b) for a, b in zip(got, expected, strict=True))
            assert rx.recv(0.2) is None
        finally:
            tx.shutdown()
            rx.shutdown()


def test_other_buses_get_one_send_per_frame() -> None:
    class Counting(can.BusABC):
        def __init__(self) -> None:
            self.sent: list[can.Message] = []
            super().__init__(channel="count")

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            self.sent.append(msg)

        def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
            return None, False

    bus = Counting()
    assert not is_batching(bus)
    frames = _frames()
    batch_sender(bus)(frames)
    assert bus.sent == frames


def test_the_emulators_own_server_sends_a_batch_in_order() -> None:
    from cdrpr.sim.bridge import tune_remote_bus
    from cdrpr.sim.relay import RelayBus

    server = RelayBus()
    # The server is single-threaded: its owner's recv() answers the client's websocket
    # handshake, so the client connects from another thread while this one pumps recv().
    connected: list[can.BusABC] = []
    connector = threading.Thread(
        target=lambda: connected.append(can.Bus(interface="remote", channel=server.url)),
        daemon=True)
    connector.start()
    deadline = time.monotonic() + 10.0
    while (connector.is_alive() or server.clients == 0) and time.monotonic() < deadline:
        server.recv(0.01)
    assert connected and server.clients == 1, "the client did not connect within 10 s"
    client = connected[0]
    tune_remote_bus(client)
    try:
        assert is_batching(server)
        frames = _frames()
        batch_sender(server)(frames)
        batch_sender(client)(frames)
        got = _collect(client, len(frames))
        assert all(_same(a, b) for a, b in zip(got, frames, strict=True))
        back = _collect(server, len(frames))
        assert all(_same(a, b) for a, b in zip(back, frames, strict=True))
    finally:
        # the client's shutdown waits for the server's close reply, which the server sends
        # from its owner's recv(): keep pumping it meanwhile
        stop = threading.Event()

        def pump() -> None:
            while not stop.is_set():
                server.recv(0.01)

        pumping = threading.Thread(target=pump, daemon=True)
        pumping.start()
        client.shutdown()
        stop.set()
        pumping.join(5.0)
        server.shutdown()


@pytest.mark.parametrize("fd", [False, True])
def test_frames_given_by_id_and_data_arrive_as_the_given_messages(fd: bool) -> None:
    from cdrpr.drivers import cia402
    from cdrpr.drivers.batch import raw_batch_sender

    def message(frame_id: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False,
                           is_fd=fd, bitrate_switch=fd)

    ids = [0x080, *(0x201 + i for i in range(8))]
    datas = [bytes((7,))] + [cia402.ENABLE_OPERATION.to_bytes(2, "little")
                             + (75 + i).to_bytes(2, "little", signed=True) for i in range(8)]
    want = [message(f, d) for f, d in zip(ids, datas, strict=True)]
    codec_message = message
    with Bridge(server="relay") as bridge:
        tx, rx = bridge.connect(), bridge.connect()
        try:
            send = raw_batch_sender(tx, codec_message)
            for _ in range(20):
                send(ids, datas)
            got = _collect(rx, 20 * len(want))
            assert all(_same(g, w) for g, w in zip(got, want * 20, strict=True))
        finally:
            tx.shutdown()
            rx.shutdown()
    sent: list[can.Message] = []

    class Recording:   # any other bus: the messages, one send each
        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            sent.append(msg)
    raw_batch_sender(Recording(), codec_message)(ids, datas)  # type: ignore[arg-type]
    assert len(sent) == len(want) and all(_same(s, w) for s, w in zip(sent, want, strict=True))
