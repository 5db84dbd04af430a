"""The controller side's per-cycle receiver: frames in as they arrive, cable lengths and
tensions out, every bad or late frame counted per device and per kind.

One cycle: ``start_cycle(k)`` (k the loop's own, strictly increasing cycle number; SYNC carries
``k & 0xFF``), then ``feed(msg)`` for each received frame, ``complete()`` once all 8 encoders
and 8 tension sensors answered this SYNC. A frame is applied only when it decodes cleanly,
answers the current SYNC (encoder/tension), is the device's first of the cycle and the device
does not flag it invalid; otherwise it is counted under its `ErrorKind` and dropped — the
previous value stays, the fresh mask says it is not current and the age grows.

Encoder counts become cable lengths: L_i = length_at_zero_i + metres_per_count_i · counts_i.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any, NamedTuple

import can
import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.codec import (
    STRUCTS,
    Codec,
    DecodeError,
    DriveCommandFrame,
    DriveStatusFrame,
    EmcyFrame,
    ErrorKind,
    HeartbeatFrame,
    SyncFrame,
)
from cdrpr.drivers.frames import FrameInfo, FrameKind, FrameMap
from cdrpr.drivers.remote_reader import BusSource, RemoteSource
from cdrpr.drivers.remote_wire import IS_ERR, IS_EXT, IS_RTR, message_from_wire

NEVER = 1 << 60   # ages >= NEVER: the device was never heard from
_MAX_UNKNOWN_IDS = 256                 # distinct unknown ids remembered (the rest summed)
N = 8
# plain ints for list indexing on the hot path
_E_OLDER, _E_FUTURE = int(ErrorKind.OLDER_CYCLE), int(ErrorKind.FUTURE_CYCLE)
_E_DUPLICATE, _E_GAP = int(ErrorKind.DUPLICATE), int(ErrorKind.COUNTER_GAP)
_E_DEVICE, _E_UNEXPECTED = int(ErrorKind.DEVICE_ERROR), int(ErrorKind.UNEXPECTED)
_K_ENC, _K_TEN = int(FrameKind.ENCODER), int(FrameKind.TENSION)
_K_STATUS, _K_HB = int(FrameKind.DRIVE_STATUS), int(FrameKind.HEARTBEAT)
_K_EMCY = int(FrameKind.EMCY)
_STATUS_ERROR = cia402.STATUS_ERROR
_NOT_STANDARD_DATA = IS_EXT | IS_RTR | IS_ERR
_STATUS_RESERVED = 0xFF & ~(cia402.STATUS_ERROR | cia402.STATUS_WARNING)


class EmcyEvent(NamedTuple):
    cycle: int       # the receiver's cycle when it arrived
    node_id: int
    error_code: int
    register: int
    data: bytes


class FrameStats:
    """Frame counters: accepted frames per kind, errors per node and per `ErrorKind`."""

    def __init__(self, frame_map: FrameMap) -> None:
        self._names = dict(frame_map.node_names)
        self._names[0] = "SYNC"
        self.received = [0] * len(FrameKind)                     # accepted, per FrameKind
        self.errors = [[0] * 128 for _ in ErrorKind]             # [ErrorKind][node id]
        self.unknown_node_errors = [0] * len(ErrorKind)          # errors of unknown ids
        self.missed = [0] * 128                                  # cycles lost (counter gaps)
        self.unknown_ids: dict[int, int] = {}
        self.unknown_ids_other = 0

    def count_error(self, kind: ErrorKind, node_id: int | None, frame_id: int) -> None:
        if node_id is None:
            self.unknown_node_errors[kind] += 1
            ids = self.unknown_ids
            if frame_id in ids:
                ids[frame_id] += 1
            elif len(ids) < _MAX_UNKNOWN_IDS:
                ids[frame_id] = 1
            else:
                self.unknown_ids_other += 1
        else:
            self.errors[kind][node_id] += 1

    def total(self, kind: ErrorKind) -> int:
        return sum(self.errors[kind]) + self.unknown_node_errors[kind]

    def node_errors(self, node_id: int) -> dict[str, int]:
        return {k.name.lower(): self.errors[k][node_id] for k in ErrorKind
                if self.errors[k][node_id]}

    def to_dict(self) -> dict[str, object]:
        per_node: dict[str, dict[str, int]] = {}
        for node, name in sorted(self._names.items()):
            errs = self.node_errors(node)
            if self.missed[node]:
                errs["missed_cycles"] = self.missed[node]
            if errs:
                per_node[name] = errs
        return {
            "received": {k.name.lower(): self.received[k] for k in FrameKind},
            "errors": {k.name.lower(): self.total(k) for k in ErrorKind},
            "per_device": per_node,
            "unknown_ids": {f"0x{i:X}": n for i, n in sorted(self.unknown_ids.items())},
            "unknown_ids_other": self.unknown_ids_other,
        }


class CycleReceiver:
    """Per-cycle state of the bus as the controller sees it (all arrays length 8 unless noted).

    Public state (read it, do not write it): ``lengths`` (m), ``tensions`` (N), ``counts``;
    ``encoder_fresh``, ``tension_fresh``, ``status_fresh`` (this cycle); ``encoder_age``,
    ``tension_age``, ``status_age`` (cycles since the last accepted frame, `NEVER` if none);
    ``encoder_status``, ``tension_status`` (last Status bytes); ``drive_states`` (CiA 402,
    -1 = never heard), ``drive_torques`` (N·m), ``drive_errors``; heartbeats per node in
    ``heartbeat_nodes`` order: ``heartbeat_seen``, ``heartbeat_state`` (-1 = never),
    ``heartbeat_age``; ``emcy_events`` (the last 64) and ``emcy_count``; ``stats``.
    """

    def __init__(self, codec: Codec, metres_per_count: np.ndarray,
                 length_at_zero: np.ndarray) -> None:
        mpc = np.asarray(metres_per_count, dtype=float)
        l0 = np.asarray(length_at_zero, dtype=float)
        if mpc.shape != (N,) or l0.shape != (N,):
            raise ValueError(f"metres_per_count and length_at_zero must have shape (8,), got "
                             f"{mpc.shape} and {l0.shape}")
        if not (np.all(np.isfinite(mpc)) and np.all(mpc != 0) and np.all(np.isfinite(l0))):
            raise ValueError("metres_per_count must be finite and non-zero, length_at_zero "
                             "finite")
        self.codec = codec
        fm = codec.frame_map
        self._decode = codec.decode
        self._mpc = tuple(float(v) for v in mpc)
        self._l0 = tuple(float(v) for v in l0)
        self.heartbeat_nodes: tuple[int, ...] = tuple(sorted(fm.heartbeat_node_ids))
        self._hb_slot = {n: s for s, n in enumerate(self.heartbeat_nodes)}
        self.stats = FrameStats(fm)
        self.emcy_events: deque[EmcyEvent] = deque(maxlen=64)
        self.emcy_count = 0
        self._enc_nodes = fm.encoder_node_ids
        self._ten_nodes = fm.tension_node_ids
        self._drv_nodes = fm.drive_node_ids
        self.reset()

    def reset(self) -> None:
        """Forget everything but the counters (a new run on the same bus)."""
        self.lengths = np.full(N, np.nan)
        self.tensions = np.full(N, np.nan)
        self.counts = np.zeros(N, dtype=np.int64)
        self.encoder_status = np.zeros(N, dtype=np.uint8)
        self.tension_status = np.zeros(N, dtype=np.uint8)
        self.drive_states = np.full(N, -1, dtype=np.int16)
        self.drive_torques = np.zeros(N)
        self.drive_errors = np.zeros(N, dtype=np.int64)
        nh = len(self.heartbeat_nodes)
        self.heartbeat_seen = np.zeros(nh, dtype=np.int64)
        self.heartbeat_state = np.full(nh, -1, dtype=np.int16)
        self.heartbeat_boots = np.zeros(nh, dtype=np.int64)   # boot-up heartbeats (NMT 0)
        # One block for the loop cycle of the last accepted frame of every device, so a
        # cycle's ages are one subtraction: [encoders 8 | tensions 8 | drive status 8 | nodes].
        self._last = np.full(3 * N + nh, -NEVER, dtype=np.int64)
        self._age = np.full(3 * N + nh, NEVER, dtype=np.int64)
        self._enc_last, self._ten_last = self._last[:N], self._last[N:2 * N]
        self._st_last, self._hb_last = self._last[2 * N:3 * N], self._last[3 * N:]
        self.encoder_age, self.tension_age = self._age[:N], self._age[N:2 * N]
        self.sensor_age = self._age[:2 * N]                # encoders and tension sensors
        self.status_age, self.heartbeat_age = self._age[2 * N:3 * N], self._age[3 * N:]
        self._fresh = np.zeros(3 * N, dtype=bool)
        self.encoder_fresh, self.tension_fresh = self._fresh[:N], self._fresh[N:2 * N]
        self.status_fresh = self._fresh[2 * N:]
        self._fresh_bits = 0                               # bit i encoder i, bit 8+i tension i
        self._enc_seq = [-1] * N                           # start_cycle sequence numbers
        self._ten_seq = [-1] * N
        self.cycle = -1
        self.complete_ns = 0    # `receive`: when this cycle's 16 sensor frames were in
        self._c8 = -1
        self._seq = -1
        self._build_table()  # the sensor closures hold this run's arrays

    # -- per cycle -----------------------------------------------------------------------
    def start_cycle(self, cycle: int) -> None:
        """Begin cycle ``cycle`` (strictly increasing); its SYNC carries ``cycle & 0xFF``."""
        if cycle <= self.cycle:
            raise ValueError(f"start_cycle: cycle {cycle} must be greater than the previous "
                             f"{self.cycle} (use the loop's own counter, not the 8-bit one)")
        self.cycle = cycle
        self._c8 = cycle & 0xFF
        self._seq += 1
        self._fresh_bits = 0
        self._fresh.fill(False)
        np.subtract(cycle, self._last, out=self._age)

    def complete(self) -> bool:
        """All 8 encoders and all 8 tension sensors answered this cycle's SYNC."""
        return self._fresh_bits == 0xFFFF

    def encoders_complete(self) -> bool:
        """All 8 encoders answered this cycle's SYNC (``encoder_fresh`` all True)."""
        return self._fresh_bits & 0xFF == 0xFF

    def feed(self, msg: can.Message) -> None:
        """Take one received frame (O(1); counts it and drops it if it is bad or late)."""
        entry = self._table.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self._classify(msg)
            return
        self._apply(entry, msg.data)

    def feed_frame(self, frame_id: int, flags: int, data: bytes) -> None:
        """`feed` for a frame given by its fields (``flags``: python-can-remote's flag bits,
        drivers/remote_wire.py), as `drivers/remote_reader.py` reads them: no `can.Message`
        unless the frame is not a standard data frame of the map (then it is classified)."""
        entry = self._table.get(frame_id)
        if entry is None or flags & _NOT_STANDARD_DATA:
            self._classify(message_from_wire(frame_id, flags, bytes(data)))
            return
        dec, handler = entry
        if dec is None:   # a sensor frame (the common case): `_apply` inlined
            handler(data)
            return
        self._apply(entry, data)

    def receive(self, source: BusSource | RemoteSource, deadline_ns: int) -> int:
        """Feed frames from ``source`` (`drivers/remote_reader.py`) until this cycle is
        complete or ``deadline_ns`` (perf_counter_ns) passes; then drain what is already
        queued. Returns the ns spent decoding (taking and applying frames once they are
        there, not the waits). ``complete_ns``: when the cycle became complete
        (perf_counter_ns; 0 if it did not)."""
        clock = time.perf_counter_ns
        wait, take, feed_frame, feed = source.wait, source.take, self.feed_frame, self.feed
        decode_ns = 0
        complete_ns = 0
        while self._fresh_bits != 0xFFFF:
            remaining = deadline_ns - clock()
            if remaining <= 0 or not wait(remaining * 1e-9):
                break
            a = clock()
            take(feed_frame, feed)
            b = clock()
            decode_ns += b - a
            if self._fresh_bits == 0xFFFF:
                complete_ns = b
        a = clock()
        while wait(0.0) and take(feed_frame, feed):
            pass
        b = clock()
        if not complete_ns and self._fresh_bits == 0xFFFF:
            complete_ns = b
        self.complete_ns = complete_ns
        return decode_ns + b - a

    def _classify(self, msg: can.Message) -> None:
        """A frame outside the table or not a data frame: the codec says why; counted."""
        try:
            self._decode(msg)  # classifies the error
        except DecodeError as exc:
            self._count(exc)
            return
        raise AssertionError("unreachable: a frame outside the table decoded")

    def _apply(self, entry: tuple[Callable[..., Any] | None, Callable[[Any], None]],
               data: bytes) -> None:
        dec, handler = entry
        if dec is None:  # encoder / tension: decoded and applied in one closure
            handler(data)
            return
        try:
            d = dec(data)
        except DecodeError as exc:
            self._count(exc)
            return
        handler(d)

    def _count(self, exc: DecodeError) -> None:
        info = exc.info
        self.stats.count_error(exc.kind, info.node_id if info is not None else None,
                               exc.frame_id)

    def _build_table(self) -> None:
        """id -> (codec decoder, handler); for the 16 per-cycle sensor frames (None, a
        closure that unpacks, validates exactly like the codec and applies in one call)."""
        fm = self.codec.frame_map
        decoders = self.codec._decoders
        handlers = {FrameKind.DRIVE_STATUS: self._on_status,
                    FrameKind.HEARTBEAT: self._on_heartbeat, FrameKind.EMCY: self._on_emcy,
                    FrameKind.SYNC: self._on_unexpected, FrameKind.DRIVE_CMD: self._on_unexpected}
        table: dict[int, tuple[Callable[..., Any] | None, Callable[[Any], None]]] = {}
        for f in fm.frames:
            if f.kind is FrameKind.ENCODER or f.kind is FrameKind.TENSION:
                table[f.frame_id] = (None, self._make_sensor(f))
            else:
                table[f.frame_id] = (decoders[f.frame_id], handlers[f.kind])
        self._table = table

    def _reject(self, dec: Callable[[bytes], object], data: bytes) -> None:
        """A sensor frame failed the fast checks: let the codec say why, and count it."""
        try:
            dec(data)
        except DecodeError as exc:
            self._count(exc)
            return
        raise AssertionError("the receiver's checks and the codec's disagree")

    def _make_sensor(self, info: FrameInfo) -> Callable[[bytes], None]:
        enc = info.kind is FrameKind.ENCODER
        i = info.index
        slot = i if enc else N + i
        bit = 1 << slot
        node = info.node_id
        st = STRUCTS[info.kind]
        unpack, size = st.unpack, st.size
        sig = self.codec.frame_map.signal(info.kind, "Counts" if enc else "Tension")
        lo, hi, scale = sig.raw_min, sig.raw_max, sig.scale
        dec = self.codec._decoders[info.frame_id]
        stats = self.stats
        e_old, e_fut = stats.errors[_E_OLDER], stats.errors[_E_FUTURE]
        e_dup, e_dev, e_gap = (stats.errors[_E_DUPLICATE], stats.errors[_E_DEVICE],
                               stats.errors[_E_GAP])
        received, missed = stats.received, stats.missed
        k_idx = _K_ENC if enc else _K_TEN
        seqs = self._enc_seq if enc else self._ten_seq
        l0, mpc = self._l0[i], self._mpc[i]
        reject = self._reject

        def on_frame(data: bytes) -> None:
            if len(data) != size:
                reject(dec, data)
                return
            raw, cycle, status = unpack(data)
            if not lo <= raw <= hi or status & _STATUS_RESERVED:
                reject(dec, data)
                return
            delta = (self._c8 - cycle) & 0xFF
            if delta:
                (e_old if delta < 128 else e_fut)[node] += 1
                return
            if self._fresh_bits & bit:
                e_dup[node] += 1
                return
            status_arr = self.encoder_status if enc else self.tension_status
            if status or status_arr[i]:
                status_arr[i] = status
                if status & _STATUS_ERROR:
                    e_dev[node] += 1
                    return
            seq = self._seq
            last_seq = seqs[i]
            if 0 <= last_seq < seq - 1:
                e_gap[node] += 1
                missed[node] += seq - 1 - last_seq
            seqs[i] = seq
            self._fresh_bits |= bit
            self._last[slot] = self.cycle
            self._age[slot] = 0
            self._fresh[slot] = True
            if enc:
                self.counts[i] = raw
                self.lengths[i] = l0 + mpc * raw
            else:
                self.tensions[i] = raw * scale
            received[k_idx] += 1

        return on_frame

    def _on_status(self, d: DriveStatusFrame) -> None:
        i = d.index
        errors = self.stats.errors
        if self.cycle < 0:  # before the first SYNC: answers no cycle of this run
            errors[_E_OLDER][self._drv_nodes[i]] += 1
            return
        delta = (self._c8 - d.cycle) & 0xFF
        if delta >= 128:
            errors[_E_FUTURE][self._drv_nodes[i]] += 1
            return
        self.drive_states[i] = d.state
        self.drive_torques[i] = d.torque_nm
        self.drive_errors[i] = d.error_code
        self._last[2 * N + i] = self.cycle - delta
        self._age[2 * N + i] = delta
        self._fresh[2 * N + i] = True
        self.stats.received[_K_STATUS] += 1

    def _on_heartbeat(self, d: HeartbeatFrame) -> None:
        s = self._hb_slot[d.node_id]
        self.heartbeat_seen[s] += 1
        self.heartbeat_state[s] = d.nmt_state
        if d.nmt_state == 0:
            self.heartbeat_boots[s] += 1
        self._last[3 * N + s] = self.cycle
        self._age[3 * N + s] = 0
        self.stats.received[_K_HB] += 1

    def _on_emcy(self, d: EmcyFrame) -> None:
        self.emcy_events.append(EmcyEvent(self.cycle, d.node_id, d.error_code, d.register,
                                          d.data))
        self.emcy_count += 1
        self.stats.received[_K_EMCY] += 1

    def _on_unexpected(self, d: SyncFrame | DriveCommandFrame) -> None:
        """SYNC or DRIVE_CMD seen by the controller: another master is on the bus."""
        node = 0 if isinstance(d, SyncFrame) else self._drv_nodes[d.index]
        self.stats.errors[_E_UNEXPECTED][node] += 1

    # -- convenience ---------------------------------------------------------------------
    def missing(self) -> tuple[list[int], list[int]]:
        """Device indices (0..7) whose encoder / tension frame is not in for this cycle."""
        return ([i for i in range(N) if not self.encoder_fresh[i]],
                [i for i in range(N) if not self.tension_fresh[i]])
