"""A lean loopback CAN relay that speaks python-can-remote's protocol, for two processes.

Clients stay stock python-can-remote clients (``interface="remote"``,
``channel="ws://127.0.0.1:PORT/"``); only the server differs. python-can-remote's own server
gives every client a python-can virtual bus and two threads, and turns every frame into a
`can.Message` and back (deep-copied by the virtual bus): ~0.1 ms of Python per frame, so a
16-frame SYNC answer takes ~2 ms through it on a loaded 2-core machine. This relay is one
thread on `selectors`: it takes each binary frame message from one client and writes it to
every other client as it is (the timestamp re-stamped with the relay's `time.time()`, as the
virtual bus would) — a few µs of Python per frame.

What it implements of the protocol (``can.binary+json.v1``, which every python-can-remote
client offers): the websocket handshake, the ``bus_request`` → ``bus_response`` exchange,
binary frame messages, ping/pong, close. A client that offers only the JSON protocol is
refused at the handshake; other JSON events (``periodic_start``: the server-side cyclic
send) are answered with an error event — nothing here uses them.

Like the server: a client does not receive its own frames; frames from one client reach
every other client in order. A client that cannot keep up is dropped (its send buffer over
`MAX_BACKLOG` bytes) rather than stall the others.

    python -m cdrpr.sim.relay [-H 127.0.0.1] [-p PORT]
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import hashlib
import json
import selectors
import signal
import socket
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from types import FrameType

import can
from cdrpr.controller.realtime import freeze_heap
from cdrpr.drivers.remote_wire import (
    DATA_AT,
    message_of_payload,
    server_frames,
    websocket_frame,
    xor_mask,
)

GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
_TS = struct.Struct(">d")
MAX_BACKLOG = 4 << 20
SERVER_HEADER = f"python-can/{can.__version__} cdrpr-relay"


class _Client:
    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.upgraded = False
        self.ready = False        # bus_request answered
        self.closed = False


class Relay:
    """The relay's event loop (see the module docstring)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0,
                 on_frame: Callable[[bytes], None] | None = None) -> None:
        #: called with every binary frame message a client sends (`RelayBus` takes them)
        self.on_frame = on_frame
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((host, port))
        self.listener.listen(16)
        self.listener.setblocking(False)
        self.host = host
        self.port = int(self.listener.getsockname()[1])
        # select(2), not epoll: epoll's timeout has millisecond resolution (Python rounds it
        # up), so the emulator on a `RelayBus` woke for its physics deadlines 0.4 ms late in
        # the median (p99 1 ms); select's is microseconds, and the relay has a few sockets
        self.sel = selectors.SelectSelector()
        self.sel.register(self.listener, selectors.EVENT_READ, None)
        self.clients: list[_Client] = []
        self.frames = 0
        self._running = True
        # While one read's frames are forwarded: the websocket frames held per client, sent
        # with one socket write when the read is done (16 sensor answers: 1 write, not 16)
        self._held: dict[_Client, bytearray] | None = None

    def stop(self) -> None:
        self._running = False

    # -- loop ----------------------------------------------------------------------------
    def poll(self, timeout: float | None) -> None:
        """One round of the event loop: wait up to ``timeout`` s, handle what is ready."""
        for key, events in self.sel.select(timeout=timeout):
            if key.data is None:
                self._accept()
                continue
            client: _Client = key.data
            if events & selectors.EVENT_READ:
                self._read(client)
            if events & selectors.EVENT_WRITE and not client.closed:
                self._flush(client)

    def serve_forever(self) -> None:
        while self._running:
            self.poll(0.5)
        self.close()

    def close(self) -> None:
        for c in list(self.clients):
            self._drop(c)
        with contextlib.suppress(OSError, ValueError, KeyError):
            self.sel.close()
        with contextlib.suppress(OSError):
            self.listener.close()

    def broadcast(self, payload: bytes, sender: _Client | None = None) -> None:
        """A binary frame message to every ready client but ``sender``."""
        self.broadcast_frames(websocket_frame(0x2, payload), sender)

    def broadcast_frames(self, frame: bytes, sender: _Client | None = None) -> None:
        """Websocket frames already framed (`server_frames`) to every ready client but
        ``sender``: one write each, or held with the frames of the read in progress."""
        held = self._held
        for other in self.clients:
            if other is not sender and other.ready:
                if held is None:
                    self._send(other, frame)
                elif other in held:
                    held[other] += frame
                else:
                    held[other] = bytearray(frame)

    def _accept(self) -> None:
        try:
            sock, _ = self.listener.accept()
        except OSError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock)
        self.clients.append(client)
        self.sel.register(sock, selectors.EVENT_READ, client)

    def _drop(self, c: _Client) -> None:
        if c.closed:
            return
        c.closed = True
        with contextlib.suppress(KeyError, ValueError):
            self.sel.unregister(c.sock)
        with contextlib.suppress(OSError):
            c.sock.close()
        with contextlib.suppress(ValueError):
            self.clients.remove(c)

    def _send(self, c: _Client, data: bytes) -> None:
        if c.closed:
            return
        if not c.outbuf:
            try:
                n = c.sock.send(data)
            except BlockingIOError:
                n = 0
            except OSError:
                self._drop(c)
                return
            if n == len(data):
                return
            data = data[n:]
            self.sel.modify(c.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, c)
        c.outbuf += data
        if len(c.outbuf) > MAX_BACKLOG:
            self._drop(c)

    def _flush(self, c: _Client) -> None:
        try:
            n = c.sock.send(c.outbuf)
        except BlockingIOError:
            return
        except OSError:
            self._drop(c)
            return
        del c.outbuf[:n]
        if not c.outbuf:
            self.sel.modify(c.sock, selectors.EVENT_READ, c)

    # -- input ---------------------------------------------------------------------------
    def _read(self, c: _Client) -> None:
        try:
            data = c.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(c)
            return
        c.inbuf += data
        if not c.upgraded:
            self._handshake(c)
            if not c.upgraded:
                return
        self._frames(c)

    def _handshake(self, c: _Client) -> None:
        end = c.inbuf.find(b"\r\n\r\n")
        if end < 0:
            if len(c.inbuf) > 16384:
                self._drop(c)
            return
        head = bytes(c.inbuf[:end]).decode("latin-1")
        del c.inbuf[:end + 4]
        lines = head.split("\r\n")
        headers = {}
        for line in lines[1:]:
            k, _, v = line.partition(":")
            headers[k.strip().lower()] = v.strip()
        key = headers.get("sec-websocket-key")
        if headers.get("upgrade", "").lower() != "websocket" or not key:
            self._refuse(c, "404 Not Found", "cdrpr relay: websocket clients only\n")
            return
        protocols = [p.strip() for p in headers.get("sec-websocket-protocol", "").split(",")]
        if "can.binary+json.v1" not in protocols:
            self._refuse(c, "400 Bad Request", "cdrpr relay: the client must offer the "
                                               "can.binary+json.v1 protocol\n")
            return
        accept = base64.b64encode(hashlib.sha1(key.encode() + GUID).digest()).decode()
        self._send(c, (f"HTTP/1.1 101 Switching Protocols\r\nServer: {SERVER_HEADER}\r\n"
                       "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                       f"Sec-WebSocket-Accept: {accept}\r\n"
                       "Sec-WebSocket-Protocol: can.binary+json.v1\r\n\r\n").encode())
        c.upgraded = True

    def _refuse(self, c: _Client, status: str, text: str) -> None:
        body = text.encode()
        self._send(c, (f"HTTP/1.1 {status}\r\nServer: {SERVER_HEADER}\r\n"
                       f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n"
                       ).encode() + body)
        self._flush(c)
        self._drop(c)

    def _frames(self, c: _Client) -> None:
        """Forward every complete websocket frame of ``c``'s input; the frames for each
        other client go out in one write at the end."""
        self._held = {}
        try:
            self._parse(c)
        finally:
            held, self._held = self._held, None
            for other, data in held.items():
                self._send(other, bytes(data))

    def _parse(self, c: _Client) -> None:
        buf = c.inbuf
        end = len(buf)
        at = 0
        try:
            while not c.closed:
                if end - at < 2:
                    return
                b1, b2 = buf[at], buf[at + 1]
                n = b2 & 0x7F
                pos = at + 2
                if n == 126:
                    if end - at < 4:
                        return
                    n = int.from_bytes(buf[pos:pos + 2], "big")
                    pos += 2
                elif n == 127:
                    if end - at < 10:
                        return
                    n = int.from_bytes(buf[pos:pos + 8], "big")
                    pos += 8
                masked = b2 & 0x80
                if masked:
                    if end < pos + 4:
                        return
                    mask = bytes(buf[pos:pos + 4])
                    pos += 4
                if end < pos + n:
                    return
                payload = bytes(buf[pos:pos + n])
                at = pos + n
                if masked:
                    payload = xor_mask(payload, mask)
                self._message(c, b1 & 0x0F, payload)
        finally:
            if not c.closed:
                del buf[:at]     # the consumed frames, at once (not one memmove per frame)

    def _message(self, c: _Client, opcode: int, payload: bytes) -> None:
        if opcode == 0x2:                                    # binary: a CAN frame
            if payload[:1] == b"\x01" and len(payload) >= DATA_AT:
                self._forward(c, payload)
        elif opcode == 0x1:                                  # text: a JSON event
            self._event(c, payload)
        elif opcode == 0x9:                                  # ping
            self._send(c, websocket_frame(0xA, payload))
        elif opcode == 0x8:                                  # close
            self._send(c, websocket_frame(0x8, payload[:2]))
            self._flush(c)
            self._drop(c)

    def _forward(self, sender: _Client, payload: bytes) -> None:
        data = bytearray(payload)
        _TS.pack_into(data, 1, time.time())
        stamped = bytes(data)
        self.frames += 1
        self.broadcast(stamped, sender)
        if self.on_frame is not None:
            self.on_frame(stamped)

    def _event(self, c: _Client, payload: bytes) -> None:
        try:
            event = json.loads(payload.decode("utf-8"))
            kind = event["type"]
        except (ValueError, KeyError, TypeError):
            self._send(c, websocket_frame(0x1, json.dumps(
                {"type": "error", "payload": "malformed event"}).encode()))
            return
        if kind == "bus_request":
            c.ready = True
            self._send(c, websocket_frame(0x1, json.dumps(
                {"type": "bus_response",
                 "payload": {"channel_info": f"cdrpr relay on 127.0.0.1:{self.port}"}}
            ).encode()))
        else:
            self._send(c, websocket_frame(0x1, json.dumps(
                {"type": "error", "payload": f"cdrpr relay: {kind} is not supported"}
            ).encode()))




class RelayBus(can.BusABC):
    """A python-can bus that is itself the relay: python-can-remote clients connect to it
    (``ws://127.0.0.1:PORT/``), its own frames go straight into their sockets and theirs come
    out of `recv` — one TCP hop between two processes, no server process. Frames between
    clients are relayed too. Single-threaded: the socket work happens inside `recv` (and
    `send`), so the owner must keep calling `recv` (the emulator's loop does).

    ``cdrpr emulate --serve [PORT]`` runs the emulator on one."""

    def __init__(self, channel: str | int | None = None, host: str = "127.0.0.1",
                 port: int = 0, **kwargs: object) -> None:
        self._rx: deque[bytes] = deque()   # binary frame messages received, re-stamped
        self._lock = threading.Lock()     # send from another thread than recv: serialised
        self.relay = Relay(host, port, on_frame=self._rx.append)
        self.host = host
        self.port = self.relay.port
        self.channel_info = f"cdrpr relay bus on {self.url}"
        super().__init__(channel=channel if channel is not None else self.url)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}/"

    @property
    def clients(self) -> int:
        """Connected, ready clients."""
        return sum(1 for c in self.relay.clients if c.ready)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """python-can's ``recv`` without its per-frame log call when no filters are set
        (the emulator's loop calls it for every frame and every wake-up)."""
        if self._filters is not None:
            return super().recv(timeout)
        return self._recv_internal(timeout)[0]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        payload = self.recv_frame(timeout)
        if payload is None:
            return None, False
        return message_of_payload(payload, is_rx=True, channel=self.channel_info), False

    def recv_frame(self, timeout: float | None = None) -> bytes | None:
        """The next frame as its binary frame message (drivers/remote_wire.py's layout),
        without a `can.Message`: the emulator's wall-clock loop decodes it from the bytes."""
        rx = self._rx
        if rx:
            return rx.popleft()
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            with self._lock:
                self.relay.poll(0.05 if left is None else min(left, 0.05))
            if rx:
                return rx.popleft()
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        frames = server_frames((msg,), time.time())
        with self._lock:
            self.relay.broadcast_frames(frames)

    def send_batch(self, msgs: Sequence[can.Message]) -> None:
        """``send`` for each of ``msgs`` in order, framed straight into one buffer and one
        socket write per client (drivers/batch.py uses it); the frames share one stamp."""
        if not msgs:
            return
        frames = server_frames(msgs, time.time())
        with self._lock:
            self.relay.broadcast_frames(frames)

    def shutdown(self) -> None:
        super().shutdown()
        with self._lock:
            self.relay.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser("python -m cdrpr.sim.relay", description=__doc__.splitlines()[0])
    p.add_argument("-H", "--host", default="127.0.0.1", help="address (default 127.0.0.1)")
    p.add_argument("-p", "--port", type=int, default=0, help="TCP port (default: a free one)")
    args = p.parse_args(argv)
    relay = Relay(args.host, args.port)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        relay.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(f"cdrpr relay listening on {relay.host}:{relay.port}", file=sys.stderr, flush=True)
    freeze_heap()   # no 10 ms collection of the start-up objects while frames pass through
    relay.serve_forever()
    return 0


if __name__ == "__main__":
    sys.exit(main())
