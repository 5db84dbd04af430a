"""The controller's per-cycle view of a CANopen network: PDOs in by SYNC window, cable
lengths, tensions and drive states out, every bad or late frame counted per node and kind.

No PDO carries a cycle counter, so a frame belongs to the cycle whose SYNC window it arrives
in. One cycle (the hardware's ``read``, drivers/canopen_hardware.py):

1. ``start_cycle(k)``: the ages grow, nothing is fresh; the window is closed;
2. ``drain(source)``: what is queued already came after the last window closed: a sensor
   PDO there is LATE (it answered an earlier SYNC after that cycle was decided: counted,
   dropped); heartbeats, EMCY and drive status are not cycle-bound and are taken;
3. the SYNC goes out and ``open_window()``;
4. ``receive(source, deadline_ns)``: frames until every encoder and tension PDO is in or the
   deadline passes, then what is already queued.

A second sensor PDO of one node in one window is a DUPLICATE: counted, and the newest value
kept (a node's frames arrive in the order it sent them, so the newer one is the answer to
this SYNC if either is). The SYNC counter (0x1019) does not help here: the devices do not echo
it; docs/can.md says why it is sent anyway. A rejected frame leaves the previous value, the
fresh mask says so and the age grows — the stale-sensor watchdog works on these ages as before.

An error frame (the CAN controller's state and error counters, drivers/bus_health.py) goes to
``bus_health`` from the branch that already sorts out what is not a standard data frame:
nothing more per data frame. The hardware read sets ``bus_finding`` once per cycle.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import NamedTuple

import can
import numpy as np
from cdrpr.drivers.bus_health import BusErrorState, BusHealth, HealthFinding
from cdrpr.drivers.pdo_codec import DecodeError, PdoCodec, PdoError
from cdrpr.drivers.remote_reader import BusSource, RemoteSource
from cdrpr.drivers.remote_wire import IS_ERR, IS_EXT, IS_RTR

NEVER = 1 << 60        # ages >= NEVER: the device was never heard from
EMCY_BASE, HEARTBEAT_BASE, SYNC_ID, NMT_ID = 0x080, 0x700, 0x080, 0x000
_MAX_UNKNOWN_IDS = 256
_NOT_STANDARD_DATA = IS_EXT | IS_RTR | IS_ERR
_RECEIVED = ("encoder", "tension", "drive_status", "heartbeat", "emcy", "other_pdo")
_R_ENC, _R_TEN, _R_STATUS, _R_HB, _R_EMCY, _R_OTHER = range(6)
_LATE, _DUPLICATE = int(PdoError.LATE), int(PdoError.DUPLICATE)


class EmcyEvent(NamedTuple):
    cycle: int       # the receiver's cycle when it arrived
    node_id: int
    error_code: int
    register: int
    data: bytes


class PdoStats:
    """Accepted frames per kind; rejected ones per node and `PdoError`."""

    def __init__(self, node_names: dict[int, str]) -> None:
        self._names = dict(node_names)
        self._names.setdefault(0, "SYNC/NMT")
        self.received = [0] * len(_RECEIVED)
        self.errors = [[0] * 128 for _ in PdoError]          # [PdoError][node id]
        self.unknown_node_errors = [0] * len(PdoError)
        self.unknown_ids: dict[int, int] = {}
        self.unknown_ids_other = 0

    def count(self, kind: int, node_id: int | None, frame_id: int) -> None:
        if node_id is not None:
            self.errors[kind][node_id] += 1
            return
        self.unknown_node_errors[kind] += 1
        ids = self.unknown_ids
        if frame_id in ids:
            ids[frame_id] += 1
        elif len(ids) < _MAX_UNKNOWN_IDS:
            ids[frame_id] = 1
        else:
            self.unknown_ids_other += 1

    def total(self, kind: PdoError) -> int:
        return sum(self.errors[kind]) + self.unknown_node_errors[kind]

    def node_errors(self, node_id: int) -> dict[str, int]:
        return {k.name.lower(): self.errors[k][node_id] for k in PdoError
                if self.errors[k][node_id]}

    def to_dict(self) -> dict[str, object]:
        per = {}
        for node in sorted(self._names):
            errs = self.node_errors(node)
            if errs:
                per[self._names[node]] = errs
        return {"received": dict(zip(_RECEIVED, self.received, strict=True)),
                "errors": {k.name.lower(): self.total(k) for k in PdoError},
                "per_device": per,
                "unknown_ids": {f"0x{i:X}": n for i, n in sorted(self.unknown_ids.items())},
                "unknown_ids_other": self.unknown_ids_other}


class PdoReceiver:
    """The snapshot the loop reads (`Hardware.snapshot`; arrays of length m unless noted).

    ``lengths`` (m), ``tensions`` (N); ``encoder_fresh``, ``tension_fresh``, ``status_fresh``
    (this window); ``encoder_age``, ``tension_age``, ``sensor_age`` (both), ``status_age``
    (cycles since the last accepted frame, `NEVER` if none); ``drive_states`` (CiA 402, -1 =
    never heard), ``statuswords``, ``drive_torque_actual`` (N·m, NaN when 0x6077 is not
    mapped or never heard), ``drive_errors`` (the last EMCY error code of each drive);
    heartbeats per node in ``heartbeat_nodes`` order: ``heartbeat_seen``,
    ``heartbeat_state`` (-1 = never), ``heartbeat_boots``, ``heartbeat_age``; ``emcy_events``
    (the last 64), ``emcy_count``; ``stats``; the bus: ``bus_health`` (`BusHealth`, the
    hardware's), ``bus_state`` (its `BusErrorState`), ``bus_finding`` (this cycle's change of
    the bus state, or None).
    """

    def __init__(self, codec: PdoCodec) -> None:
        self.codec = codec
        lay = codec.layout
        self.n = m = lay.n
        self.node_names = lay.node_names
        self.heartbeat_nodes: tuple[int, ...] = lay.heartbeat_nodes
        self._hb_slot = {n: s for s, n in enumerate(self.heartbeat_nodes)}
        self._drive_of = {f.node_id: f.winch for f in lay.statuses}
        self.stats = PdoStats(lay.node_names)
        self.emcy_events: deque[EmcyEvent] = deque(maxlen=64)
        self.emcy_count = 0
        self.bus_health = BusHealth(None, "unknown")
        self._all = (1 << 2 * m) - 1
        self._encoders = (1 << m) - 1
        self.reset()

    def reset(self) -> None:
        """Forget everything but the counters (a new run on the same bus)."""
        m, nh = self.n, len(self.heartbeat_nodes)
        self.lengths = np.full(m, np.nan)
        self.tensions = np.full(m, np.nan)
        self.drive_states = np.full(m, -1, dtype=np.int16)
        self.statuswords = np.zeros(m, dtype=np.int64)
        self.drive_torque_actual = np.full(m, np.nan)
        self.drive_errors = np.zeros(m, dtype=np.int64)
        self.heartbeat_seen = np.zeros(nh, dtype=np.int64)
        self.heartbeat_state = np.full(nh, -1, dtype=np.int16)
        self.heartbeat_boots = np.zeros(nh, dtype=np.int64)
        # the cycle of the last accepted frame of every device in one block, so a cycle's
        # ages are one subtraction: [encoders m | tensions m | drive status m | nodes]
        self._last = np.full(3 * m + nh, -NEVER, dtype=np.int64)
        self._age = np.full(3 * m + nh, NEVER, dtype=np.int64)
        self.encoder_age, self.tension_age = self._age[:m], self._age[m:2 * m]
        self.sensor_age = self._age[:2 * m]
        self.status_age, self.heartbeat_age = self._age[2 * m:3 * m], self._age[3 * m:]
        self._fresh = np.zeros(3 * m, dtype=bool)
        self.encoder_fresh, self.tension_fresh = self._fresh[:m], self._fresh[m:2 * m]
        self.status_fresh = self._fresh[2 * m:]
        self._bits = 0                       # bit i encoder i, bit m + i tension i
        self._open = False
        self.cycle = -1
        self.complete_ns = 0
        self.bus_finding: HealthFinding | None = None
        self._build_table()

    @property
    def bus_state(self) -> BusErrorState:
        """The CAN controller's state as last seen (error active … bus off)."""
        return self.bus_health.state

    def use(self, codec: PdoCodec) -> None:
        """Decode with ``codec`` from now on (the same layout, the units the nodes reported
        at configure); the arrays the loop holds stay the same objects."""
        if codec.layout != self.codec.layout:
            raise ValueError("use: a codec of another layout")
        self.codec = codec
        self._build_table()

    # -- the window --------------------------------------------------------------------------
    def start_cycle(self, cycle: int) -> None:
        """Begin cycle ``cycle`` (strictly increasing); the window stays closed until the
        SYNC is out (`open_window`)."""
        if cycle <= self.cycle:
            raise ValueError(f"start_cycle: cycle {cycle} must be greater than the previous "
                             f"{self.cycle}")
        self.cycle = cycle
        self._open = False
        self._bits = 0
        self._fresh.fill(False)
        np.subtract(cycle, self._last, out=self._age)

    def open_window(self) -> None:
        """SYNC k is out: sensor PDOs from now on answer it."""
        self._open = True

    def complete(self) -> bool:
        """Every encoder and tension sensor answered this cycle's SYNC."""
        return self._bits == self._all

    def encoders_complete(self) -> bool:
        return self._bits & self._encoders == self._encoders

    def drain(self, source: BusSource | RemoteSource) -> int:
        """Take every frame already queued (before the SYNC: see the module docstring);
        returns the ns spent."""
        a = time.perf_counter_ns()
        wait, take, feed_frame, feed = source.wait, source.take, self.feed_frame, self.feed
        while wait(0.0) and take(feed_frame, feed):
            pass
        return time.perf_counter_ns() - a

    def receive(self, source: BusSource | RemoteSource, deadline_ns: int) -> int:
        """Frames from ``source`` until the cycle is complete or ``deadline_ns``
        (perf_counter_ns) passes, then what is already queued; returns the ns spent taking
        and applying frames (not the waits). ``complete_ns``: when the cycle became complete
        (0 if it did not)."""
        clock = time.perf_counter_ns
        wait, take, feed_frame, feed = source.wait, source.take, self.feed_frame, self.feed
        full = self._all
        decode_ns = complete_ns = 0
        while self._bits != full:
            remaining = deadline_ns - clock()
            if remaining <= 0 or not wait(remaining * 1e-9):
                break
            a = clock()
            take(feed_frame, feed)
            b = clock()
            decode_ns += b - a
            if self._bits == full:
                complete_ns = b
        a = clock()
        while wait(0.0) and take(feed_frame, feed):
            pass
        b = clock()
        if not complete_ns and self._bits == full:
            complete_ns = b
        self.complete_ns = complete_ns
        return decode_ns + b - a

    # -- frames in ---------------------------------------------------------------------------
    def feed(self, msg: can.Message) -> None:
        """One received frame (O(1); counted and dropped if bad or late)."""
        handler = self._table.get(msg.arbitration_id)
        if handler is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            if msg.is_error_frame:
                self.bus_health.on_error(msg.arbitration_id, msg.data)
                return
            self._foreign(msg.arbitration_id, handler is not None and not msg.is_extended_id)
            return
        handler(msg.data)

    def feed_frame(self, frame_id: int, flags: int, data: bytes) -> None:
        """`feed` for a frame given by its fields (``flags``: python-can-remote's bits,
        drivers/remote_wire.py), as drivers/remote_reader.py reads them."""
        handler = self._table.get(frame_id)
        if handler is None or flags & _NOT_STANDARD_DATA:
            if flags & IS_ERR:
                self.bus_health.on_error(frame_id, data)
                return
            self._foreign(frame_id, handler is not None and not flags & IS_EXT)
            return
        handler(data)

    def _foreign(self, frame_id: int, known: bool) -> None:
        """An id nobody configured, an extended id, or a remote/error frame on a known id."""
        node = self._node_of.get(frame_id) if known else None
        kind = PdoError.NOT_DATA if known else PdoError.UNKNOWN_ID
        self.stats.count(kind, node, frame_id)

    def _build_table(self) -> None:
        lay, codec = self.codec.layout, self.codec
        m = self.n
        table: dict[int, Callable[[bytes], None]] = {}
        node_of: dict[int, int] = {}
        for f, dec in zip(lay.encoders, codec.encoders, strict=True):
            table[f.cob_id] = self._sensor(f.winch, f.node_id, dec, self.lengths, _R_ENC)
            node_of[f.cob_id] = f.node_id
        for f, dec in zip(lay.tensions, codec.tensions, strict=True):
            table[f.cob_id] = self._sensor(m + f.winch, f.node_id, dec, self.tensions, _R_TEN)
            node_of[f.cob_id] = f.node_id
        for f, dec in zip(lay.statuses, codec.statuses, strict=True):
            table[f.cob_id] = self._status(f.winch, f.node_id, dec)
            node_of[f.cob_id] = f.node_id
        for f in lay.others:
            table[f.cob_id] = self._other(f.node_id, f.length)
            node_of[f.cob_id] = f.node_id
        for node in self.heartbeat_nodes:
            table[HEARTBEAT_BASE + node] = self._heartbeat(node)
            table[EMCY_BASE + node] = self._emcy(node)
            node_of[HEARTBEAT_BASE + node] = node_of[EMCY_BASE + node] = node
        for f in lay.commands:       # only a master sends these
            table[f.cob_id] = self._unexpected(f.node_id)
            node_of[f.cob_id] = f.node_id
        table[SYNC_ID] = table[NMT_ID] = self._unexpected(0)
        node_of[SYNC_ID] = node_of[NMT_ID] = 0
        self._table = table
        self._node_of = node_of

    def _sensor(self, slot: int, node: int, decode: Callable[[bytes], float],
                values: np.ndarray, counter: int) -> Callable[[bytes], None]:
        i = slot % self.n
        bit = 1 << slot
        stats = self.stats
        errors, late, dup = stats.errors, stats.errors[_LATE], stats.errors[_DUPLICATE]
        received = stats.received
        last, age, fresh = self._last, self._age, self._fresh

        def on_frame(data: bytes) -> None:
            try:
                value = decode(data)
            except DecodeError as exc:
                errors[exc.kind][node] += 1
                return
            if not self._open:
                late[node] += 1
                return
            if self._bits & bit:
                dup[node] += 1          # the newest is kept
            else:
                self._bits |= bit
                fresh[slot] = True
                received[counter] += 1
            values[i] = value
            last[slot] = self.cycle
            age[slot] = 0

        return on_frame

    def _status(self, i: int, node: int, decode: Callable[[bytes], tuple[int, int, float]]
                ) -> Callable[[bytes], None]:
        slot = 2 * self.n + i
        errors, received = self.stats.errors, self.stats.received

        def on_frame(data: bytes) -> None:
            try:
                state, word, torque = decode(data)
            except DecodeError as exc:
                errors[exc.kind][node] += 1
                return
            self.drive_states[i] = state
            self.statuswords[i] = word
            self.drive_torque_actual[i] = torque
            self._last[slot] = self.cycle
            self._age[slot] = 0
            self._fresh[slot] = True
            received[_R_STATUS] += 1

        return on_frame

    def _other(self, node: int, length: int) -> Callable[[bytes], None]:
        errors, received = self.stats.errors, self.stats.received

        def on_frame(data: bytes) -> None:
            if len(data) != length:
                errors[PdoError.WRONG_LENGTH][node] += 1
                return
            received[_R_OTHER] += 1

        return on_frame

    def _heartbeat(self, node: int) -> Callable[[bytes], None]:
        s = self._hb_slot[node]
        slot = 3 * self.n + s
        errors, received = self.stats.errors, self.stats.received

        def on_frame(data: bytes) -> None:
            if len(data) != 1:
                errors[PdoError.WRONG_LENGTH][node] += 1
                return
            state = data[0] & 0x7F
            self.heartbeat_seen[s] += 1
            self.heartbeat_state[s] = state
            if state == 0:
                self.heartbeat_boots[s] += 1
            self._last[slot] = self.cycle
            self._age[slot] = 0
            received[_R_HB] += 1

        return on_frame

    def _emcy(self, node: int) -> Callable[[bytes], None]:
        drive = self._drive_of.get(node)
        errors, received = self.stats.errors, self.stats.received

        def on_frame(data: bytes) -> None:
            if len(data) != 8:
                errors[PdoError.WRONG_LENGTH][node] += 1
                return
            code = data[0] | data[1] << 8
            if drive is not None:
                self.drive_errors[drive] = code
            if code == 0:                 # "error reset or no error": not an emergency
                received[_R_EMCY] += 1
                return
            self.emcy_events.append(EmcyEvent(self.cycle, node, code, data[2],
                                              bytes(data[3:8])))
            self.emcy_count += 1
            received[_R_EMCY] += 1

        return on_frame

    def _unexpected(self, node: int) -> Callable[[bytes], None]:
        errors = self.stats.errors[PdoError.UNEXPECTED]

        def on_frame(data: bytes) -> None:
            errors[node] += 1

        return on_frame

    # -- convenience -------------------------------------------------------------------------
    def missing(self) -> tuple[list[int], list[int]]:
        """Winch indices whose encoder / tension PDO is not in this window."""
        return ([i for i in range(self.n) if not self.encoder_fresh[i]],
                [i for i in range(self.n) if not self.tension_fresh[i]])
