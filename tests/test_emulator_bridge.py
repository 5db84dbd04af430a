"""The loopback bridge (both servers): loopback only, a free port, ready when it returns,
frame order kept, no echo of a client's own frames, clean stop, and a clear error when it
cannot start; the relay's refusals."""

from __future__ import annotations

import socket
import time

import can
import pytest
from cdrpr.sim.bridge import Bridge, BridgeError, free_port, tune_remote_bus


@pytest.mark.parametrize("server", ["relay", "remote"])
def test_bridge_order_no_echo_and_stop(server: str) -> None:
    with Bridge(channel="bridge-test", server=server) as bridge:
        assert bridge.running and bridge.host == "127.0.0.1"
        assert bridge.url == f"ws://127.0.0.1:{bridge.port}/"
        a, b = bridge.connect(), bridge.connect()
        try:
            assert tune_remote_bus(a)
            assert a.socket.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
            for i in range(300):
                a.send(can.Message(arbitration_id=0x100 + i % 16, data=i.to_bytes(2, "little"),
                                   is_extended_id=False))
            got = []
            while len(got) < 300 and (m := b.recv(2.0)) is not None:
                got.append(int.from_bytes(m.data, "little"))
            assert got == list(range(300))
            assert a.recv(0.2) is None            # a client does not hear itself
        finally:
            a.shutdown()
            b.shutdown()
        pid = bridge.pid
    assert not bridge.running and pid is not None
    with pytest.raises(OSError):                   # the port is closed again
        socket.create_connection(("127.0.0.1", bridge.port), timeout=0.5).close()


def test_bridge_port_taken_is_a_clear_error() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        bridge = Bridge(port=port)
        with pytest.raises(BridgeError, match=f"127.0.0.1:{port}"):
            bridge.start(timeout=5.0)
        assert not bridge.running
        bridge.stop()


def test_bridge_arguments() -> None:
    with pytest.raises(ValueError, match="port"):
        Bridge(port=70000)
    with pytest.raises(ValueError, match="server must be one of relay, remote"):
        Bridge(server="udp")
    with pytest.raises(BridgeError, match="not started"):
        _ = Bridge().url
    assert 0 < free_port() < 65536
    assert not tune_remote_bus(can.Bus(interface="virtual", channel="bridge-none"))


def test_relay_refuses_plain_http_and_json_only_clients() -> None:
    with Bridge(server="relay") as bridge:
        with socket.create_connection(("127.0.0.1", bridge.port), timeout=2.0) as s:
            s.sendall(b"GET / HTTP/1.0\r\n\r\n")
            assert s.recv(4096).startswith(b"HTTP/1.1 404")
        with socket.create_connection(("127.0.0.1", bridge.port), timeout=2.0) as s:
            s.sendall(b"GET / HTTP/1.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                      b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                      b"Sec-WebSocket-Protocol: can.json.v1\r\n\r\n")
            reply = s.recv(4096)
            assert reply.startswith(b"HTTP/1.1 400") and b"can.binary+json.v1" in reply
        bus = bridge.connect()                 # the relay keeps serving real clients
        assert "cdrpr relay" in bus.channel_info
        bus.shutdown()


def test_relay_bus_is_a_server_and_a_bus() -> None:
    import threading

    from cdrpr.sim.relay import RelayBus

    server = RelayBus()
    stop = threading.Event()
    got: list[can.Message] = []

    def serve() -> None:                       # the owner keeps calling recv
        while not stop.is_set():
            m = server.recv(0.01)
            if m is not None:
                got.append(m)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    a = can.Bus(interface="remote", channel=server.url)
    b = can.Bus(interface="remote", channel=server.url)
    try:
        assert "cdrpr relay" in a.channel_info
        a.send(can.Message(arbitration_id=0x80, data=b"\x07", is_extended_id=False))
        m = b.recv(2.0)                        # relayed to the other client
        assert m is not None and m.arbitration_id == 0x80 and bytes(m.data) == b"\x07"
        deadline = time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [(g.arbitration_id, bytes(g.data)) for g in got] == [(0x80, b"\x07")]
        assert a.recv(0.1) is None             # no echo to the sender
        server.send(can.Message(arbitration_id=0x191, data=bytes(6), is_extended_id=False))
        for client in (a, b):
            m = client.recv(2.0)
            assert m is not None and m.arbitration_id == 0x191 and len(m.data) == 6
    finally:
        a.shutdown()
        b.shutdown()
        stop.set()
        t.join(2.0)
        server.shutdown()
