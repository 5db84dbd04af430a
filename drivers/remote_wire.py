"""python-can-remote's wire format, shared by our two ends of the loopback bridge: the
controller-side batch writer (drivers/batch.py) and the emulator's relay server
(sim/relay.py). A CAN frame travels as a binary websocket message: type byte 1, then
timestamp (float64), arbitration id (uint32), DLC, flags, data — big-endian."""

from __future__ import annotations

import struct
from collections.abc import Sequence

import can

BINARY_MSG = struct.Struct(">dIBB")   # timestamp, arbitration id, DLC, flags
BINARY_ID = struct.Struct(">IBB")     # its tail: arbitration id, DLC, flags
IS_EXT, IS_RTR, IS_ERR, IS_FD, IS_BRS, IS_ESI = 0x1, 0x2, 0x4, 0x8, 0x10, 0x20
OPCODE_BINARY = 0x2
_STAMP = struct.Struct(">Bd")          # the type byte and the timestamp


def binary_payload(msg: can.Message, timestamp: float) -> bytes:
    """The protocol's binary frame message for ``msg``, stamped ``timestamp``."""
    return b"\x01" + BINARY_MSG.pack(timestamp, msg.arbitration_id, msg.dlc,
                                     flags_of(msg)) + bytes(msg.data)


def flags_of(msg: can.Message) -> int:
    """The protocol's flags byte of ``msg``."""
    return ((IS_EXT if msg.is_extended_id else 0) | (IS_RTR if msg.is_remote_frame else 0)
            | (IS_ERR if msg.is_error_frame else 0) | (IS_FD if msg.is_fd else 0)
            | (IS_BRS if msg.bitrate_switch else 0)
            | (IS_ESI if msg.error_state_indicator else 0))


def server_frames(msgs: Sequence[can.Message], timestamp: float) -> bytes:
    """The unmasked websocket frames (server -> client) of ``msgs``' binary frame messages,
    in order, each stamped ``timestamp``: one buffer for one socket write. The stamp is packed
    once, each frame's two header bytes are looked up by data length."""
    stamp = _STAMP.pack(1, timestamp)
    pack_id = BINARY_ID.pack
    heads = _SHORT_HEADS
    parts = []
    for msg in msgs:
        data = msg.data
        n = len(data)
        if n + DATA_AT > 125:      # CAN FD's long frames: the general form
            parts.append(websocket_frame(OPCODE_BINARY, binary_payload(msg, timestamp)))
            continue
        flags = (flags_of(msg) if msg.is_extended_id or msg.is_remote_frame
                 or msg.is_error_frame or msg.is_fd or msg.bitrate_switch
                 or msg.error_state_indicator else 0)
        parts += (heads[n], stamp, pack_id(msg.arbitration_id, msg.dlc, flags), data)
    return b"".join(parts)


def websocket_frame(opcode: int, payload: bytes) -> bytes:
    """A server -> client websocket frame (unmasked, FIN set)."""
    n = len(payload)
    if n <= 125:
        head = bytes((0x80 | opcode, n))
    elif n <= 0xFFFF:
        head = bytes((0x80 | opcode, 126)) + struct.pack(">H", n)
    else:
        head = bytes((0x80 | opcode, 127)) + struct.pack(">Q", n)
    return head + payload


def xor_mask(data: bytes, key: bytes) -> bytes:
    """A websocket payload masked (or unmasked) with the 4-byte ``key``."""
    n = len(data)
    if n == 0:
        return b""
    stream = (key * (n // 4 + 1))[:n]
    return (int.from_bytes(data, "little")
            ^ int.from_bytes(stream, "little")).to_bytes(n, "little")


#: where a binary frame message's data starts (after the type byte and `BINARY_MSG`)
DATA_AT = 1 + BINARY_MSG.size
#: a server -> client websocket frame's two header bytes (FIN, binary, unmasked, the short
#: length form) for each data length of a binary frame message that fits it
_SHORT_HEADS = tuple(bytes((0x80 | OPCODE_BINARY, n + DATA_AT)) for n in range(126 - DATA_AT))


def message_of_payload(payload: bytes, **kwargs: object) -> can.Message:
    """The `can.Message` of a binary frame message (``kwargs``: is_rx, channel)."""
    ts, arb, _, flags = BINARY_MSG.unpack_from(payload, 1)
    return message_from_wire(arb, flags, payload[DATA_AT:], ts, **kwargs)


def message_from_wire(frame_id: int, flags: int, data: bytes, timestamp: float = 0.0,
                      **kwargs: object) -> can.Message:
    """The `can.Message` of a binary frame message's fields (``kwargs``: is_rx, channel)."""
    return can.Message(timestamp=timestamp, arbitration_id=frame_id, data=data,
                       is_extended_id=bool(flags & IS_EXT), is_remote_frame=bool(flags & IS_RTR),
                       is_error_frame=bool(flags & IS_ERR), is_fd=bool(flags & IS_FD),
                       bitrate_switch=bool(flags & IS_BRS),
                       error_state_indicator=bool(flags & IS_ESI), **kwargs)  # type: ignore[arg-type]
