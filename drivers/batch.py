"""Several frames in one go: `batch_sender(bus)` returns a callable that sends a sequence of
frames on ``bus`` in order.

For a python-can-remote client (the loopback bridge, sim/bridge.py) the frames are framed
exactly as the client's own ``send`` would frame them — the protocol's binary frame message in
a masked websocket frame, a fresh random mask per frame — and written with one ``sendall``:
one system call and one wake-up of the peer instead of one per frame (the client's ``send``
also masks byte by byte in Python: ~15 µs per frame with the call, ~2 µs here). A bus with its
own ``send_batch(msgs)`` (the emulator's `sim.relay.RelayBus`) uses that. Any other bus
(socketcan, virtual, a wrapper that records or counts frames) gets one ordinary ``send`` per
frame: its semantics are python-can's, untouched.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence

import can
from cdrpr.drivers.remote_wire import BINARY_ID, OPCODE_BINARY, binary_payload, xor_mask

BatchSend = Callable[[Sequence[can.Message]], None]
#: (frame ids, their data) → one write: frames given by their fields (`raw_batch_sender`)
RawSend = Callable[[Sequence[int], Sequence[bytes]], None]


def _remote_websocket(bus: object) -> object | None:
    """The websocket of a python-can-remote client speaking the binary protocol, else None."""
    protocol = getattr(bus, "remote_protocol", None)
    ws = getattr(protocol, "_ws", None)
    if (ws is None or not getattr(protocol, "_use_binary", False)
            or not getattr(ws, "mask", False) or not hasattr(ws, "_send_lock")
            or not hasattr(ws, "socket")):
        return None
    return ws


def is_batching(bus: can.BusABC) -> bool:
    """True when `batch_sender` writes ``bus``'s frames in one go (a bridge client, or a bus
    with its own ``send_batch``: sim/relay.py's RelayBus)."""
    return callable(getattr(bus, "send_batch", None)) or _remote_websocket(bus) is not None


def batch_sender(bus: can.BusABC) -> BatchSend:
    """A callable sending frames on ``bus`` in order (module docstring)."""
    own = getattr(bus, "send_batch", None)
    if callable(own):
        return own
    ws = _remote_websocket(bus)
    if ws is None:
        send = bus.send

        def send_each(msgs: Sequence[can.Message]) -> None:
            for msg in msgs:
                send(msg)
        return send_each
    return _RemoteBatch(ws)


def raw_batch_sender(bus: can.BusABC, message: Callable[[int, bytes], can.Message]
                     ) -> RawSend:
    """A callable sending frames given by id and data on ``bus`` in order, as `batch_sender`
    would send ``message(id, data)`` of each (``message``: the codec's, `Codec.message`).
    A python-can-remote client's frames are framed straight from the fields — no
    `can.Message` per frame; any other bus gets the messages."""
    ws = _remote_websocket(bus) if not callable(getattr(bus, "send_batch", None)) else None
    if ws is not None:
        return _RemoteBatch(ws).raw(message(0, b""))
    send = batch_sender(bus)

    def send_messages(ids: Sequence[int], datas: Sequence[bytes]) -> None:
        send([message(f, d) for f, d in zip(ids, datas, strict=True)])
    return send_messages


class _RemoteBatch:
    """One ``sendall`` of masked websocket frames for a python-can-remote client."""

    def __init__(self, ws: object) -> None:
        self._ws = ws
        self._bits = random.getrandbits

    def raw(self, like: can.Message) -> RawSend:
        """Frames given by id and data, each framed as `frame` frames a message with
        ``like``'s timestamp and flags (binary_payload's layout, drivers/remote_wire.py)."""
        payload = binary_payload(like, like.timestamp)
        head, flags = payload[:1 + 8], payload[14]     # type byte + timestamp; flags byte
        bits, pack_id, write = self._bits, BINARY_ID.pack, self._write
        rep = sum(1 << (32 * j) for j in range(80 // 4))   # key · rep: the key repeated

        def send_raw(ids: Sequence[int], datas: Sequence[bytes]) -> None:
            parts = []
            for fid, data in zip(ids, datas, strict=True):
                p = head + pack_id(fid, len(data), flags) + data
                n = len(p)
                key = bits(32)
                masked = ((int.from_bytes(p, "little") ^ key * rep) & ((1 << 8 * n) - 1))
                parts.append(bytes((0x80 | OPCODE_BINARY, 0x80 | n)) + key.to_bytes(4, "little")
                             + masked.to_bytes(n, "little"))
            write(b"".join(parts))
        return send_raw

    def frame(self, msg: can.Message) -> bytes:
        """The websocket frame the client's ``send(msg)`` would write (another mask)."""
        payload = binary_payload(msg, msg.timestamp)
        n = len(payload)
        key = self._bits(32).to_bytes(4, "little")
        masked = xor_mask(payload, key)
        if n <= 125:
            head = bytes((0x80 | OPCODE_BINARY, 0x80 | n))
        else:   # CAN FD: at most 15 + 64 bytes, so never past the 16-bit length form
            head = bytes((0x80 | OPCODE_BINARY, 0x80 | 126)) + n.to_bytes(2, "big")
        return head + key + masked

    def __call__(self, msgs: Sequence[can.Message]) -> None:
        if not msgs:
            return
        self._write(b"".join([self.frame(m) for m in msgs]))

    def _write(self, data: bytes) -> None:
        ws = self._ws
        with ws._send_lock:                    # type: ignore[attr-defined]
            if not ws.closed:                  # type: ignore[attr-defined]
                ws.socket.sendall(data)        # type: ignore[attr-defined]
