"""The cyclic PDO codecs: precompiled `struct`s from the layout (`drivers.pdo_layout`), SI
units on the controller's side, the devices' units on the wire.

Built once per run from the layout and what commissioning read from the nodes (`DeviceScales`:
rated torque 0x6076, encoder preset 0x6003, AI decimals 0x6132 and unit 0x6131). No
cantools and no `canopen` PDO objects here: a decoder is a closure over one `Struct.unpack`
and its constants, called with the data the transport gives.

- encoder position 0x6004: counts = (raw − preset) wrapped to the object's width (a U32
  passes 2³² → 0 as one count), L = length_at_zero + metres_per_count · counts (the configured
  length model, `encoder:` of the robot); a length outside the role's ``range`` (m) is out of
  range, not a reading;
- tension 0x9130:n: T = raw · 10^(prefix − decimals) N (0x6131:n must be newtons, 0x21, with
  an SI prefix); a value outside the role's ``range`` is out of range, not a reading;
- drive status: 0x6041 → `cia402.DriveState` by CiA 402's masks (a word matching no state is
  out of range); torque actual 0x6077 ‰ · 0x6076 mN·m → N·m;
- drive command: controlword 0x6040 (bits 4–6 clear: unused in torque mode), target torque
  0x6071 = round(τ · 10⁶ / rated) ‰, within the drive's torque window — the cable's tension
  limits times the drum radius. A torque outside cannot be encoded (`EncodeError` naming
  value, drive and window), except 0 with a controlword that is not "enable operation" (a
  disable frame); rounding steps inwards so the wire value is inside the window too.

A bad frame raises `DecodeError` with its `PdoError` kind and is never decoded into a value.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from cdrpr.drivers import cia402
from cdrpr.drivers.pdo_layout import (
    AI_PROCESS_VALUE,
    CONTROLWORD,
    ENCODER_POSITION,
    STATUSWORD,
    TORQUE_ACTUAL,
    PdoFrame,
    PdoLayout,
)

UNIT_NEWTON = 0x21                  # CiA 303-2 unit code (byte 2 of 0x6131)
_STATES = cia402.STATE_OF_LOW_BITS


class PdoError(enum.IntEnum):
    """Why a frame was not taken (the codec's kinds, then the receive window's)."""

    UNKNOWN_ID = 0      # no configured PDO, EMCY or heartbeat has this id (or extended)
    WRONG_LENGTH = 1    # the data length differs from the mapping
    OUT_OF_RANGE = 2    # a value no device state or reading has (statusword, sensor range)
    NOT_DATA = 3        # a remote or error frame
    LATE = 4            # a sensor PDO that came after its SYNC window closed
    DUPLICATE = 5       # a second sensor PDO of a node in one window (the newest is kept)
    UNEXPECTED = 6      # a frame only a master sends (SYNC, an RPDO, NMT): another master


class EncodeError(ValueError):
    """A command cannot be put on the bus (the message names value, drive and window)."""


class DecodeError(ValueError):
    """A frame is not a valid PDO; ``kind`` says why."""

    def __init__(self, kind: PdoError, frame_id: int, detail: str) -> None:
        super().__init__(f"id 0x{frame_id:03X}: {kind.name.lower()}: {detail}")
        self.kind = kind
        self.frame_id = frame_id


@dataclass(frozen=True)
class DeviceScales:
    """Per winch, what the nodes say about their units (read over SDO at configure)."""

    rated_torque_mnm: tuple[int, ...]        # 0x6076
    encoder_preset: tuple[int, ...]          # 0x6003
    tension_decimals: tuple[int, ...]        # 0x6132:n
    tension_unit: tuple[int, ...]            # 0x6131:n


def tension_scale(unit: int, decimals: int, node: str) -> float:
    """N per raw count of an AI process value with unit 0x6131 ``unit`` and 0x6132
    ``decimals`` (raises ValueError naming ``node`` for a unit that is not newtons)."""
    if (unit >> 16) & 0xFF != UNIT_NEWTON:
        raise ValueError(f"{node}: 0x6131 unit 0x{unit:08X} is not newtons (0x00210000 with "
                         "an SI prefix in the top byte)")
    prefix = (unit >> 24) & 0xFF
    prefix = prefix - 256 if prefix >= 128 else prefix
    return 10.0 ** (prefix - decimals)


def _wrong_length(f: PdoFrame, data: bytes) -> DecodeError:
    return DecodeError(PdoError.WRONG_LENGTH, f.cob_id,
                       f"{f.role} 0x{f.node_id:02X} {f.pdo}: {len(data)} bytes, mapped "
                       f"{f.length}")


def _out_of_range(f: PdoFrame, reading: str, value: float, unit: str,
                  window: tuple[float, float]) -> DecodeError:
    lo, hi = window
    return DecodeError(PdoError.OUT_OF_RANGE, f.cob_id,
                       f"{reading}: {value:g} {unit} outside the range [{lo:g}, {hi:g}] {unit}")


def _window(bounds: tuple[float, float] | None) -> tuple[float, float]:
    """A reading's accepted [lo, hi]: the configured range, or unbounded."""
    return bounds if bounds is not None else (-math.inf, math.inf)


class PdoCodec:
    """The decoders and the command encoder of one run (see the module docstring)."""

    def __init__(self, layout: PdoLayout, scales: DeviceScales, *,
                 metres_per_count: Sequence[float], length_at_zero: Sequence[float],
                 torque_min_nm: Sequence[float], torque_max_nm: Sequence[float],
                 tension_range: tuple[float, float] | None,
                 length_range: tuple[float, float] | None = None) -> None:
        m = layout.n
        for name, v in (("metres_per_count", metres_per_count),
                        ("length_at_zero", length_at_zero), ("torque_min_nm", torque_min_nm),
                        ("torque_max_nm", torque_max_nm),
                        ("rated_torque_mnm", scales.rated_torque_mnm),
                        ("encoder_preset", scales.encoder_preset),
                        ("tension_decimals", scales.tension_decimals)):
            if len(v) != m:
                raise ValueError(f"{name}: {len(v)} values for {m} winches")
        self.layout = layout
        self.scales = scales
        self.tension_range = tension_range
        self.length_range = length_range
        self._mpc = [float(v) for v in metres_per_count]
        self._l0 = [float(v) for v in length_at_zero]
        self._tension_scale = [
            tension_scale(scales.tension_unit[i], scales.tension_decimals[i],
                          f"tension sensor {i + 1}") for i in range(m)]
        self._windows = [self._window(i, float(torque_min_nm[i]), float(torque_max_nm[i]))
                         for i in range(m)]
        self.encoders = tuple(self._encoder(f) for f in layout.encoders)
        self.tensions = tuple(self._tension(f) for f in layout.tensions)
        self.statuses = tuple(self._status(f) for f in layout.statuses)
        self.command_ids = tuple(f.cob_id for f in layout.commands)
        self._commands = tuple(self._command(f) for f in layout.commands)
        overflow = layout.sync_counter_overflow
        self._syncs = (tuple(bytes((c,)) for c in range(1, overflow + 1)) if overflow
                       else (b"",))

    # -- SYNC ------------------------------------------------------------------------------
    def sync_data(self, k: int) -> bytes:
        """SYNC k's data: empty, or the counter 1..overflow (k = 0 carries 1; 0x1019)."""
        s = self._syncs
        return s[k % len(s)]

    # -- decoders: closures over one unpack (raise DecodeError) ----------------------------
    def _encoder(self, f: PdoFrame) -> Callable[[bytes], float]:
        unpack, size = struct.Struct(f.fmt).unpack, f.length
        pos = f.position(ENCODER_POSITION)
        bits = struct.calcsize(f.code(ENCODER_POSITION)) * 8
        mask, half = (1 << bits) - 1, 1 << (bits - 1)
        i = f.winch
        preset, l0, mpc = self.scales.encoder_preset[i], self._l0[i], self._mpc[i]
        window = _window(self.length_range)
        lo, hi = window

        def decode(data: bytes) -> float:
            if len(data) != size:
                raise _wrong_length(f, data)
            length = l0 + mpc * (((unpack(data)[pos] - preset + half) & mask) - half)
            if not lo <= length <= hi:
                raise _out_of_range(f, f"encoder {i + 1}", length, "m", window)
            return length

        return decode

    def _tension(self, f: PdoFrame) -> Callable[[bytes], float]:
        unpack, size = struct.Struct(f.fmt).unpack, f.length
        pos = f.position(AI_PROCESS_VALUE, self.layout.tension_channel)
        scale = self._tension_scale[f.winch]
        window = _window(self.tension_range)
        lo, hi = window

        def decode(data: bytes) -> float:
            if len(data) != size:
                raise _wrong_length(f, data)
            value = unpack(data)[pos] * scale
            if not lo <= value <= hi:
                raise _out_of_range(f, f"tension sensor {f.winch + 1}", value, "N", window)
            return value

        return decode

    def _status(self, f: PdoFrame) -> Callable[[bytes], tuple[int, int, float]]:
        unpack, size = struct.Struct(f.fmt).unpack, f.length
        sw_at, tq_at = f.position(STATUSWORD), f.position(TORQUE_ACTUAL)
        per_mille = self.scales.rated_torque_mnm[f.winch] * 1e-6     # N·m per ‰
        states = _STATES

        def decode(data: bytes) -> tuple[int, int, float]:
            """(DriveState value, statusword, torque actual N·m; NaN when not mapped)."""
            if len(data) != size:
                raise _wrong_length(f, data)
            values = unpack(data)
            word = values[sw_at]
            state = states[word & 0x7F]
            if state < 0:
                raise DecodeError(PdoError.OUT_OF_RANGE, f.cob_id,
                                  f"drive {f.winch + 1}: statusword 0x{word:04X} matches no "
                                  "CiA 402 state")
            return state, word, values[tq_at] * per_mille if tq_at >= 0 else math.nan

        return decode

    # -- the command -----------------------------------------------------------------------
    def _window(self, i: int, lo: float, hi: float) -> tuple[float, float, int, int]:
        """(lowest, highest torque N·m, lowest, highest raw ‰ inside them) of drive i."""
        rated = self.scales.rated_torque_mnm[i]
        if not rated > 0:
            raise ValueError(f"drive {i + 1}: rated torque 0x6076 is {rated} mN·m (must be "
                             "> 0 to scale ‰)")
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"drive {i + 1}: torque window [{lo}, {hi}] N·m")
        step = rated * 1e-6
        raw_lo, raw_hi = math.ceil(lo / step), math.floor(hi / step)
        while raw_lo * step < lo:
            raw_lo += 1
        while (raw_lo - 1) * step >= lo:
            raw_lo -= 1
        while raw_hi * step > hi:
            raw_hi -= 1
        while (raw_hi + 1) * step <= hi:
            raw_hi += 1
        if raw_lo < -32768 or raw_hi > 32767:
            raise ValueError(f"drive {i + 1}: torque window [{lo:g}, {hi:g}] N·m exceeds the "
                             f"±32767 ‰ of 0x6071 at rated torque {rated} mN·m")
        return lo, hi, raw_lo, raw_hi

    def _command(self, f: PdoFrame) -> Callable[[float, int], bytes]:
        pack = struct.Struct(f.fmt).pack
        cw_first = f.position(CONTROLWORD) == 0
        i = f.winch
        lo, hi, raw_lo, raw_hi = self._windows[i]
        per_nm = 1e6 / self.scales.rated_torque_mnm[i]
        enable = cia402.ENABLE_OPERATION
        reserved = cia402.CW_RESERVED

        def encode(torque_nm: float, control: int) -> bytes:
            if not (type(control) is int and 0 <= control <= 0xFFFF
                    and not control & reserved):
                raise EncodeError(f"drive {i + 1}: controlword must be 0..0xFFFF with bits "
                                  f"4-6 clear, got {control!r}")
            if lo <= torque_nm <= hi:          # NaN fails here
                raw = round(torque_nm * per_nm)
                raw = raw_lo if raw < raw_lo else raw_hi if raw > raw_hi else raw
            elif torque_nm == 0.0 and (control & 0x8F) != enable:
                raw = 0
            else:
                extra = (" (torque 0 only with a controlword that is not enable operation)"
                         if torque_nm == 0.0 else "")
                raise EncodeError(f"drive {i + 1}: torque {torque_nm!r} N·m outside its window "
                                  f"[{lo:g}, {hi:g}] N·m, controlword 0x{control:04X}{extra}")
            return pack(control, raw) if cw_first else pack(raw, control)

        return encode

    def command(self, i: int, torque_nm: float, control: int) -> bytes:
        """Drive i's RPDO data (its id: ``command_ids[i]``); raises EncodeError."""
        return self._commands[i](torque_nm, control)

    @property
    def windows_nm(self) -> tuple[tuple[float, float], ...]:
        """Each drive's torque window (N·m)."""
        return tuple((w[0], w[1]) for w in self._windows)

    def command_encoders(self) -> tuple[Callable[[float, int], bytes], ...]:
        """The per-drive encoders `command` calls (the hardware's write loop takes them)."""
        return self._commands


def window_from_tensions(tension_min: Sequence[float], tension_max: Sequence[float],
                         drum_radius: float, tolerance_n: float = 1e-6
                         ) -> tuple[list[float], list[float]]:
    """Each drive's torque window: its cable's tension limits (± ``tolerance_n``, float
    noise only) times the drum radius."""
    r = float(drum_radius)
    return ([(float(t) - tolerance_n) * r for t in tension_min],
            [(float(t) + tolerance_n) * r for t in tension_max])

