"""Several received frames in one read: `frame_source(bus)` returns what the per-cycle receive
(`drivers/pdo_receiver.py`, `PdoReceiver.receive`) reads frames from.

For a python-can-remote client (the loopback bridge, sim/bridge.py) the source takes every
complete binary frame message already in the socket with one peek and one read, and hands each
to the receiver as (id, flags, data) — no websocket frame read byte-count by byte-count, no
`can.Message` per frame (the client's own ``recv``: a ``select`` and three or four
``recv_into`` calls and a `can.Message` per frame, ~25 µs each here). Anything that is not a
plain server → client binary frame message (a text event, ping, close, a masked frame) is left
at the head of the stream for the client's own ``recv``, which consumes exactly that one
websocket frame: the source never splits a frame, so the client's reader and this one can take
turns (the client's ``shutdown`` reads to the close).

Any other bus (virtual, socketcan, a wrapper that records frames, the lockstep barrier) gets
``recv`` one frame at a time: python-can's semantics, untouched.
"""

from __future__ import annotations

import select
import socket
import struct
from collections.abc import Callable

import can
from cdrpr.drivers.remote_wire import BINARY_MSG

try:
    from can_remote.client import RemoteBus
except ImportError:   # python-can-remote not installed: no remote clients to read
    RemoteBus = None

#: (frame id, python-can-remote flag bits, data) for each frame read
FeedFrame = Callable[[int, int, bytes], None]
FeedMessage = Callable[[can.Message], None]

_PEEK = 1 << 16
_HEAD = 1 + BINARY_MSG.size          # type byte, timestamp, id, DLC, flags
_unpack_id_flags = struct.Struct(">IxB").unpack_from   # id, (DLC), flags after the timestamp


class BusSource:
    """One ``recv`` per frame (any python-can bus)."""

    def __init__(self, bus: can.BusABC) -> None:
        self._recv = bus.recv
        self._msg: can.Message | None = None

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a frame (received here, fed by `take`)."""
        self._msg = self._recv(timeout)
        return self._msg is not None

    def take(self, feed_frame: FeedFrame, feed: FeedMessage) -> bool:
        """Feed the frame `wait` received; False if there was none."""
        msg, self._msg = self._msg, None
        if msg is None:
            return False
        feed(msg)
        return True


class RemoteSource:
    """Every complete frame message in a python-can-remote client's socket per read."""

    def __init__(self, bus: can.BusABC, sock: socket.socket) -> None:
        self._bus = bus
        self._sock = sock
        self._buf = bytearray(_PEEK)
        self._view = memoryview(self._buf)
        self._wait = [sock]

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for data in the socket."""
        return bool(select.select(self._wait, (), (), max(0.0, timeout))[0])

    def take(self, feed_frame: FeedFrame, feed: FeedMessage) -> bool:
        """Feed every complete binary frame message at the head of the stream — or let the
        client's ``recv`` take one other websocket frame; False if nothing was taken."""
        buf = self._buf
        try:
            n = self._sock.recv_into(buf, _PEEK, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except BlockingIOError:
            return False
        pos = 0
        unpack = _unpack_id_flags
        while pos + 2 <= n:
            length = buf[pos + 1]    # a mask bit or an extended length: > 125, handled below
            end = pos + 2 + length
            if buf[pos] != 0x82 or length > 125 or length < _HEAD or end > n \
                    or buf[pos + 2] != 1:
                break        # not a short unmasked binary frame: the client's reader's turn
            frame_id, flags = unpack(buf, pos + 11)
            feed_frame(frame_id, flags, buf[pos + 2 + _HEAD:end])
            pos = end
        if pos:   # take exactly what was fed (already in the socket's buffer)
            got = 0
            while got < pos:
                got += self._sock.recv_into(self._view[got:pos], pos - got)
            return True
        if n < 2:
            return False
        # one other websocket frame at the head (event, ping, close, long or partial frame)
        msg = self._bus.recv(0.0)
        if isinstance(msg, can.Message):
            feed(msg)
        return True


def frame_source(bus: can.BusABC) -> BusSource | RemoteSource:
    """The batched reader for a python-can-remote client, else one ``recv`` per frame."""
    if RemoteBus is not None and isinstance(bus, RemoteBus):
        sock = getattr(bus, "socket", None)
        protocol = getattr(bus, "remote_protocol", None)
        if isinstance(sock, socket.socket) and getattr(protocol, "_use_binary", False):
            return RemoteSource(bus, sock)
    return BusSource(bus)
