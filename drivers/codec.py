"""Pure encode/decode of every frame of the map with precompiled `struct.Struct`s.

cantools is the source of truth (`FrameMap.load` checks the DBC against the layouts these
structs implement, and the tests prove both agree bit for bit); cantools itself is too slow
for the per-cycle path (tens of µs per frame against ~1-2 µs here; `cdrpr bench can-codec`).

Encoding is strict: every value is range-checked against the DBC and raises `EncodeError`
naming the value, the frame and the valid range. A drive command whose tension
(torque / drum_radius) lies outside the configured [tension_min_i, tension_max_i] cannot be
encoded, except torque 0 with a controlword that is not "enable operation" (a disable frame).

Decoding never yields garbage: an unknown id, a wrong length, a remote/error frame, or a raw
value outside the DBC range (or outside a closed value table, or with reserved bits set)
raises `DecodeError` with its `ErrorKind`. Decoding checks the frame map's ranges only; the
configured tension limits are the controller's rule for what it sends, not a property of a
frame.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Callable
from typing import NamedTuple

import can
import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.frames import FrameInfo, FrameKind, FrameMap, SignalInfo


class ErrorKind(enum.IntEnum):
    """Why a frame was rejected (codec kinds first, then the receiver's per-cycle kinds)."""

    UNKNOWN_ID = 0      # no such id in the map (or an extended id)
    WRONG_LENGTH = 1    # DLC / data length differs from the map
    OUT_OF_RANGE = 2    # a raw value outside the DBC range, value table or reserved bits
    NOT_DATA = 3        # a remote or error frame
    OLDER_CYCLE = 4     # answers a SYNC older than the current cycle
    FUTURE_CYCLE = 5    # answers a SYNC not sent yet
    DUPLICATE = 6       # a second frame of the same device in one cycle
    COUNTER_GAP = 7     # the device skipped cycles (frames lost)
    DEVICE_ERROR = 8    # the device flags its reading invalid (Status bit 0)
    UNEXPECTED = 9      # a valid frame the controller side must never see (SYNC, DRIVE_CMD)


class EncodeError(ValueError):
    """A value cannot be put on the bus (out of range, wrong type, outside tension limits)."""


class DecodeError(ValueError):
    """A frame is invalid; ``kind`` says why, ``info`` names the frame when its id is known."""

    def __init__(self, kind: ErrorKind, frame_id: int, info: FrameInfo | None,
                 detail: str) -> None:
        where = info.name if info is not None else "unknown frame"
        super().__init__(f"{where} (id 0x{frame_id:03X}): {kind.name.lower()}: {detail}")
        self.kind = kind
        self.frame_id = frame_id
        self.info = info


# -- decoded frames (NamedTuples: cheap to build on the hot path) ------------------------------
class SyncFrame(NamedTuple):
    cycle: int
    KIND = FrameKind.SYNC


class EncoderFrame(NamedTuple):
    index: int
    counts: int
    cycle: int
    status: int
    KIND = FrameKind.ENCODER


class TensionFrame(NamedTuple):
    index: int
    tension_n: float
    cycle: int
    status: int
    KIND = FrameKind.TENSION


class DriveCommandFrame(NamedTuple):
    index: int
    torque_nm: float
    control: int
    cycle: int
    KIND = FrameKind.DRIVE_CMD


class DriveStatusFrame(NamedTuple):
    index: int
    state: int
    torque_nm: float
    error_code: int
    cycle: int
    KIND = FrameKind.DRIVE_STATUS


class HeartbeatFrame(NamedTuple):
    node_id: int
    nmt_state: int
    KIND = FrameKind.HEARTBEAT


class EmcyFrame(NamedTuple):
    node_id: int
    error_code: int
    register: int
    data: bytes
    KIND = FrameKind.EMCY


Decoded = (SyncFrame | EncoderFrame | TensionFrame | DriveCommandFrame | DriveStatusFrame
           | HeartbeatFrame | EmcyFrame)

# Struct formats of LAYOUTS in drivers/frames.py (little-endian, byte-aligned fields; the
# controlword and the heartbeat are one byte holding their bit fields).
STRUCTS: dict[FrameKind, struct.Struct] = {
    FrameKind.SYNC: struct.Struct("<B"),
    FrameKind.ENCODER: struct.Struct("<iBB"),
    FrameKind.TENSION: struct.Struct("<hBB"),
    FrameKind.DRIVE_CMD: struct.Struct("<hBB"),
    FrameKind.DRIVE_STATUS: struct.Struct("<BhHB"),
    FrameKind.HEARTBEAT: struct.Struct("<B"),
    FrameKind.EMCY: struct.Struct("<HB5s"),
}

_STATUS_MASK = 0xFF & ~(cia402.STATUS_ERROR | cia402.STATUS_WARNING)


def _is_int(v: object) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _as_int(v: object, what: str, name: str) -> int:
    """An int from a Python or NumPy integer (bool and float refused)."""
    if _is_int(v):
        return int(v)  # type: ignore[call-overload]
    raise EncodeError(f"{what}: {name} must be an integer, got {type(v).__name__} {v!r}")


def _as_float(v: object, what: str, name: str) -> float:
    if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
            v, (bool, np.bool_)):
        return float(v)
    raise EncodeError(f"{what}: {name} must be a number, got {type(v).__name__} {v!r}")


class Codec:
    """Encoders and the decoder for one frame map and one robot's tension limits."""

    def __init__(self, frame_map: FrameMap, tension_min: np.ndarray, tension_max: np.ndarray,
                 drum_radius: float, *, fd: bool = False,
                 tension_tolerance: float = 1e-6) -> None:
        tmin = np.asarray(tension_min, dtype=float)
        tmax = np.asarray(tension_max, dtype=float)
        if tmin.shape != (8,) or tmax.shape != (8,):
            raise ValueError(f"tension_min and tension_max must have shape (8,), got "
                             f"{tmin.shape} and {tmax.shape}")
        if not (np.all(np.isfinite(tmin)) and np.all(np.isfinite(tmax))
                and np.all(tmin <= tmax)):
            raise ValueError(f"tension limits must be finite with min <= max, got "
                             f"{tmin.tolist()} .. {tmax.tolist()}")
        if not (math.isfinite(drum_radius) and drum_radius > 0):
            raise ValueError(f"drum_radius must be a positive number, got {drum_radius}")
        self.frame_map = frame_map
        self.fd = fd
        self.drum_radius = float(drum_radius)
        self.tension_min = tuple(float(v) for v in tmin)
        self.tension_max = tuple(float(v) for v in tmax)
        self._tol = float(tension_tolerance)
        fm = frame_map
        sig = fm.signal
        self._enc_counts = sig(FrameKind.ENCODER, "Counts")
        self._enc_status = sig(FrameKind.ENCODER, "Status")
        self._ten = sig(FrameKind.TENSION, "Tension")
        self._ten_status = sig(FrameKind.TENSION, "Status")
        self._cmd_torque = sig(FrameKind.DRIVE_CMD, "TargetTorque")
        self._st_state = sig(FrameKind.DRIVE_STATUS, "State")
        self._st_torque = sig(FrameKind.DRIVE_STATUS, "ActualTorque")
        self._ten_scale = self._ten.scale
        self._cmd_scale = self._cmd_torque.scale
        self._st_scale = self._st_torque.scale
        self._state_values = frozenset(self._st_state.choices)
        self._nmt_values = frozenset(sig(FrameKind.HEARTBEAT, "NmtState").choices)
        self._s = dict(STRUCTS)
        self._pack_enc = STRUCTS[FrameKind.ENCODER].pack
        self._pack_ten = STRUCTS[FrameKind.TENSION].pack
        self._pack_cmd = STRUCTS[FrameKind.DRIVE_CMD].pack
        self._enc_names = tuple(f"ENCODER_{k + 1}" for k in range(8))
        self._ten_names = tuple(f"TENSION_{k + 1}" for k in range(8))
        self._cmd_names = tuple(f"DRIVE_CMD_{k + 1}" for k in range(8))
        self._torque_windows()
        self._enc_ids = fm.encoder_ids
        self._ten_ids = fm.tension_ids
        self._cmd_ids = fm.drive_cmd_ids
        self._st_ids = fm.drive_status_ids
        self._hb_ids = fm.heartbeat_node_ids
        self._em_ids = fm.emcy_node_ids
        self._decoders: dict[int, Callable[[bytearray | bytes], Decoded]] = {}
        for info in fm.frames:
            self._decoders[info.frame_id] = self._make_decoder(info)

    # -- helpers -------------------------------------------------------------------------
    def _msg(self, frame_id: int, data: bytes) -> can.Message:
        fd = self.fd
        return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False,
                           is_fd=fd, bitrate_switch=fd)

    @staticmethod
    def _index(i: object, what: str) -> int:
        if type(i) is not int:
            i = _as_int(i, what, "device index")
        if not 0 <= i < 8:
            raise EncodeError(f"{what}: device index must be 0..7, got {i}")
        return i

    @staticmethod
    def _cycle(cycle: object, what: str) -> int:
        if type(cycle) is not int:
            cycle = _as_int(cycle, what, "cycle")
        if not 0 <= cycle <= 255:
            raise EncodeError(f"{what}: cycle must be 0..255 (the SYNC counter, cycle & 0xFF), "
                              f"got {cycle}")
        return cycle

    @staticmethod
    def _status(status: object, what: str) -> int:
        if type(status) is not int:
            status = _as_int(status, what, "status")
        if not 0 <= status <= 255 or status & _STATUS_MASK:
            raise EncodeError(f"{what}: status must be 0..3 (bit 0 error, bit 1 warning), "
                              f"got {status}")
        return status

    @staticmethod
    def _raw(value: object, sig: SignalInfo, what: str, unit: str) -> int:
        if type(value) is not float:
            value = _as_float(value, what, sig.name)
        if value != value or value in (math.inf, -math.inf):
            raise EncodeError(f"{what}: {sig.name} must be finite, got {value}")
        raw = round(value / sig.scale)
        if not sig.raw_min <= raw <= sig.raw_max:
            raise EncodeError(f"{what}: {sig.name} {value:g} {unit} outside the frame "
                              f"range [{sig.raw_min * sig.scale:g}, "
                              f"{sig.raw_max * sig.scale:g}] {unit}")
        return raw

    def _node(self, node_id: object, table: dict[int, int], what: str) -> int:
        if not _is_int(node_id) or int(node_id) not in table:  # type: ignore[call-overload]
            known = ", ".join(f"0x{n:02X}" for n in sorted(table))
            raise EncodeError(f"{what}: node id {node_id!r} is not in the frame map "
                              f"(known: {known})")
        return int(node_id)  # type: ignore[call-overload]

    # -- encoders ------------------------------------------------------------------------
    def sync(self, cycle: int) -> can.Message:
        return self._msg(self.frame_map.sync_id, self.sync_data(cycle))

    def encoder(self, i: int, counts: int, cycle: int, status: int = 0) -> can.Message:
        k = self._index(i, "ENCODER")
        what = self._enc_names[k]
        if type(counts) is not int:
            counts = _as_int(counts, what, "counts")
        sig = self._enc_counts
        if not sig.raw_min <= counts <= sig.raw_max:
            raise EncodeError(f"{what}: counts {counts} outside [{sig.raw_min}, {sig.raw_max}]")
        data = self._pack_enc(counts, self._cycle(cycle, what), self._status(status, what))
        return self._msg(self._enc_ids[k], data)

    def tension(self, i: int, tension_n: float, cycle: int, status: int = 0) -> can.Message:
        k = self._index(i, "TENSION")
        what = self._ten_names[k]
        raw = self._raw(tension_n, self._ten, what, "N")
        data = self._pack_ten(raw, self._cycle(cycle, what),
                                               self._status(status, what))
        return self._msg(self._ten_ids[k], data)

    def message(self, frame_id: int, data: bytes) -> can.Message:
        """The `can.Message` this codec sends ``data`` in (standard id; FD flags per map)."""
        return self._msg(frame_id, data)

    def sync_data(self, cycle: int) -> bytes:
        """The data of `sync` (its id: ``frame_map.sync_id``)."""
        return self._s[FrameKind.SYNC].pack(self._cycle(cycle, "SYNC"))

    def drive_command(self, i: int, torque_nm: float, control: int, cycle: int) -> can.Message:
        """Target torque (N·m) and controlword; the wire tension stays inside the limits."""
        data = self.drive_command_data(i, torque_nm, control, cycle)
        return self._msg(self._cmd_ids[i if type(i) is int else self._index(i, "")], data)

    def drive_command_data(self, i: int, torque_nm: float, control: int, cycle: int) -> bytes:
        """The data of `drive_command` (its id: ``frame_map.drive_cmd_ids[i]``), checked the
        same way: what the loop sends through a batching bus (drivers/batch.py)."""
        if (type(i) is int and 0 <= i < 8 and type(control) is int and 0 <= control <= 255
                and not control & cia402.CW_RESERVED and type(cycle) is int
                and 0 <= cycle <= 255 and type(torque_nm) is float):
            # the common case, checked in one go (NaN and inf fail the window test)
            if self._t_lo[i] <= torque_nm / self.drum_radius <= self._t_hi[i]:
                raw = round(torque_nm / self._cmd_scale)
                lo, hi = self._raw_lo[i], self._raw_hi[i]
                raw = lo if raw < lo else hi if raw > hi else raw
                return self._pack_cmd(raw, control, cycle)
            if torque_nm == 0.0 and (control & 0x8F) != cia402.ENABLE_OPERATION:
                return self._pack_cmd(0, control, cycle)
        return self._drive_command_checked(i, torque_nm, control, cycle)

    def _drive_command_checked(self, i: object, torque_nm: object, control: object,
                               cycle: object) -> bytes:
        k = self._index(i, "DRIVE_CMD")
        what = self._cmd_names[k]
        if type(control) is not int:
            control = _as_int(control, what, "controlword")
        if not 0 <= control <= 255 or control & cia402.CW_RESERVED:
            raise EncodeError(f"{what}: controlword must be 0..255 with bits 4-6 clear, "
                              f"got 0x{control:X}")
        raw = self._raw(torque_nm, self._cmd_torque, what, "N·m")
        torque = float(torque_nm)  # type: ignore[arg-type]
        if not (raw == 0 and torque == 0 and (control & 0x8F) != cia402.ENABLE_OPERATION):
            raw = self._inside_limits(k, torque, raw, what, control)
        return self._pack_cmd(raw, control, self._cycle(cycle, what))

    def _inside_limits(self, k: int, torque: float, raw: int, what: str, ctl: int) -> int:
        r = self.drum_radius
        lo, hi = self.tension_min[k], self.tension_max[k]
        t = torque / r
        if not self._t_lo[k] <= t <= self._t_hi[k]:
            extra = "" if not torque == 0.0 else (
                " (torque 0 is allowed only with a controlword that is not enable operation)")
            raise EncodeError(f"{what}: tension {t:g} N (torque {torque:g} N·m / drum radius "
                              f"{r:g} m) outside the cable limits [{lo:g}, {hi:g}] N, "
                              f"controlword 0x{ctl:02X}{extra}")
        # Quantisation must not push the wire value outside the limits: step inwards.
        return min(max(raw, self._raw_lo[k]), self._raw_hi[k])

    def _torque_windows(self) -> None:
        """Per drive: the requested-tension window (limits ± tolerance) and the raw torques
        whose wire tension lies inside it (so rounding can step inwards)."""
        r, s, tol = self.drum_radius, self._cmd_scale, self._tol
        sig = self._cmd_torque
        self._t_lo = tuple(lo - tol for lo in self.tension_min)
        self._t_hi = tuple(hi + tol for hi in self.tension_max)
        raw_lo, raw_hi = [], []
        for k in range(8):
            lo_t, hi_t = self._t_lo[k], self._t_hi[k]
            a = math.ceil(lo_t * r / s)
            while a * s / r < lo_t:
                a += 1
            while (a - 1) * s / r >= lo_t:
                a -= 1
            b = math.floor(hi_t * r / s)
            while b * s / r > hi_t:
                b -= 1
            while (b + 1) * s / r <= hi_t:
                b += 1
            a, b = max(a, sig.raw_min), min(b, sig.raw_max)
            if a > b:
                raise ValueError(f"drive {k + 1}: the tension window [{self.tension_min[k]:g}, "
                                 f"{self.tension_max[k]:g}] N holds no torque step of {s:g} N·m "
                                 f"within the frame range (drum radius {r:g} m)")
            raw_lo.append(a)
            raw_hi.append(b)
        self._raw_lo, self._raw_hi = tuple(raw_lo), tuple(raw_hi)

    def drive_status(self, i: int, state: int, torque_nm: float, error_code: int,
                     cycle: int = 0) -> can.Message:
        k = self._index(i, "DRIVE_STATUS")
        what = f"DRIVE_STATUS_{k + 1}"
        if not _is_int(state) or int(state) not in self._state_values:
            raise EncodeError(f"{what}: state must be a CiA 402 state "
                              f"{sorted(self._state_values)}, got {state!r}")
        raw = self._raw(torque_nm, self._st_torque, what, "N·m")
        if not _is_int(error_code) or not 0 <= int(error_code) <= 0xFFFF:
            raise EncodeError(f"{what}: error code must be 0..0xFFFF, got {error_code!r}")
        data = self._s[FrameKind.DRIVE_STATUS].pack(int(state), raw, int(error_code),
                                                    self._cycle(cycle, what))
        return self._msg(self._st_ids[k], data)

    def heartbeat(self, node_id: int, nmt_state: int) -> can.Message:
        n = self._node(node_id, self._hb_ids, "HEARTBEAT")
        if not _is_int(nmt_state) or int(nmt_state) not in self._nmt_values:
            raise EncodeError(f"HEARTBEAT of node 0x{n:02X}: NMT state must be one of "
                              f"{sorted(self._nmt_values)}, got {nmt_state!r}")
        return self._msg(self._hb_ids[n], self._s[FrameKind.HEARTBEAT].pack(int(nmt_state)))

    def emcy(self, node_id: int, error_code: int, register: int = 0,
             data: bytes = b"") -> can.Message:
        n = self._node(node_id, self._em_ids, "EMCY")
        what = f"EMCY of node 0x{n:02X}"
        if not _is_int(error_code) or not 0 <= int(error_code) <= 0xFFFF:
            raise EncodeError(f"{what}: error code must be 0..0xFFFF, got {error_code!r}")
        if not _is_int(register) or not 0 <= int(register) <= 0xFF:
            raise EncodeError(f"{what}: error register must be 0..0xFF, got {register!r}")
        if not isinstance(data, (bytes, bytearray)) or len(data) > 5:
            raise EncodeError(f"{what}: manufacturer data must be at most 5 bytes, "
                              f"got {data!r}")
        payload = self._s[FrameKind.EMCY].pack(int(error_code), int(register), bytes(data))
        return self._msg(self._em_ids[n], payload)

    # -- decoder -------------------------------------------------------------------------
    def decode(self, msg: can.Message) -> Decoded:
        """Decode one frame or raise `DecodeError` (never a value outside the map)."""
        return self.decode_data(msg.arbitration_id, msg.data, msg.is_extended_id,
                                msg.is_remote_frame or msg.is_error_frame)

    def decode_data(self, fid: int, data: bytes | bytearray, extended: bool = False,
                    not_data: bool = False) -> Decoded:
        """`decode` of a frame given by its fields: id, data, extended id, remote or error
        frame (a frame read straight from the wire, without a `can.Message`)."""
        if extended:
            raise DecodeError(ErrorKind.UNKNOWN_ID, fid, None, "extended (29-bit) id")
        dec = self._decoders.get(fid)
        if dec is None:
            raise DecodeError(ErrorKind.UNKNOWN_ID, fid, None, "id not in the frame map")
        if not_data:
            raise DecodeError(ErrorKind.NOT_DATA, fid, self.frame_map.by_id[fid],
                              "remote or error frame")
        return dec(data)

    def info(self, frame_id: int) -> FrameInfo | None:
        return self.frame_map.by_id.get(frame_id)

    def _make_decoder(self, info: FrameInfo) -> Callable[[bytearray | bytes], Decoded]:
        st = self._s[info.kind]
        n = st.size
        fid = info.frame_id
        unpack = st.unpack

        def bad(kind: ErrorKind, detail: str) -> DecodeError:
            return DecodeError(kind, fid, info, detail)

        def check_len(data: bytearray | bytes) -> None:
            if len(data) != n:
                raise bad(ErrorKind.WRONG_LENGTH, f"{len(data)} bytes, expected {n}")

        kind = info.kind
        index = info.index
        node = info.node_id
        if kind is FrameKind.SYNC:
            def dec_sync(data: bytearray | bytes) -> Decoded:
                check_len(data)
                return SyncFrame(data[0])
            return dec_sync
        if kind is FrameKind.ENCODER:
            lo, hi = self._enc_counts.raw_min, self._enc_counts.raw_max

            def dec_enc(data: bytearray | bytes) -> Decoded:
                if len(data) != n:
                    raise bad(ErrorKind.WRONG_LENGTH, f"{len(data)} bytes, expected {n}")
                counts, cycle, status = unpack(data)
                if not lo <= counts <= hi:
                    raise bad(ErrorKind.OUT_OF_RANGE, f"counts {counts} outside [{lo}, {hi}]")
                if status & _STATUS_MASK:
                    raise bad(ErrorKind.OUT_OF_RANGE, f"status 0x{status:02X} has reserved "
                                                      "bits set")
                return EncoderFrame(index, counts, cycle, status)
            return dec_enc
        if kind is FrameKind.TENSION:
            lo, hi = self._ten.raw_min, self._ten.raw_max
            scale = self._ten_scale

            def dec_ten(data: bytearray | bytes) -> Decoded:
                if len(data) != n:
                    raise bad(ErrorKind.WRONG_LENGTH, f"{len(data)} bytes, expected {n}")
                raw, cycle, status = unpack(data)
                if not lo <= raw <= hi:
                    raise bad(ErrorKind.OUT_OF_RANGE, f"raw tension {raw} outside [{lo}, {hi}]")
                if status & _STATUS_MASK:
                    raise bad(ErrorKind.OUT_OF_RANGE, f"status 0x{status:02X} has reserved "
                                                      "bits set")
                return TensionFrame(index, raw * scale, cycle, status)
            return dec_ten
        if kind is FrameKind.DRIVE_CMD:
            lo, hi = self._cmd_torque.raw_min, self._cmd_torque.raw_max
            scale = self._cmd_scale

            def dec_cmd(data: bytearray | bytes) -> Decoded:
                check_len(data)
                raw, ctl, cycle = unpack(data)
                if not lo <= raw <= hi:
                    raise bad(ErrorKind.OUT_OF_RANGE, f"raw torque {raw} outside [{lo}, {hi}]")
                if ctl & cia402.CW_RESERVED:
                    raise bad(ErrorKind.OUT_OF_RANGE, f"controlword 0x{ctl:02X} has reserved "
                                                      "bits 4-6 set")
                return DriveCommandFrame(index, raw * scale, ctl, cycle)
            return dec_cmd
        if kind is FrameKind.DRIVE_STATUS:
            lo, hi = self._st_torque.raw_min, self._st_torque.raw_max
            scale = self._st_scale
            states = self._state_values

            def dec_st(data: bytearray | bytes) -> Decoded:
                check_len(data)
                state, raw, err, cycle = unpack(data)
                if state not in states:
                    raise bad(ErrorKind.OUT_OF_RANGE, f"state {state} is not a CiA 402 state")
                if not lo <= raw <= hi:
                    raise bad(ErrorKind.OUT_OF_RANGE, f"raw torque {raw} outside [{lo}, {hi}]")
                return DriveStatusFrame(index, state, raw * scale, err, cycle)
            return dec_st
        if kind is FrameKind.HEARTBEAT:
            nmt = self._nmt_values

            def dec_hb(data: bytearray | bytes) -> Decoded:
                check_len(data)
                b = data[0]
                if b not in nmt:
                    raise bad(ErrorKind.OUT_OF_RANGE, f"NMT state byte 0x{b:02X} is not "
                                                      f"one of {sorted(nmt)}")
                return HeartbeatFrame(node, b)
            return dec_hb

        def dec_emcy(data: bytearray | bytes) -> Decoded:
            check_len(data)
            code, reg, mfr = unpack(data)
            return EmcyFrame(node, code, reg, mfr)
        return dec_emcy
