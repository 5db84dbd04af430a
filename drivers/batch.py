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
from cdrpr.drivers.remote_wire import OPCODE_BINARY, binary_payload, xor_mask

BatchSend = Callable[[Sequence[can.Message]], None]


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


class _RemoteBatch:
    """One ``sendall`` of masked websocket frames for a python-can-remote client."""

    def __init__(self, ws: object) -> None:
        self._ws = ws
        self._bits = random.getrandbits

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
        data = b"".join([self.frame(m) for m in msgs])
        ws = self._ws
        with ws._send_lock:                    # type: ignore[attr-defined]
            if not ws.closed:                  # type: ignore[attr-defined]
                ws.socket.sendall(data)        # type: ignore[attr-defined]
