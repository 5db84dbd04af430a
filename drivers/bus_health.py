"""Bus health: the CAN controller's error state, error frames and error counters, watched once
per cycle by the hardware read.

A CAN controller (ISO 11898-1 §12) counts transmit and receive errors (TEC, REC): up to 95 it
is *error active*, from 96 *warning*, above 127 *error passive* (it may no longer signal
errors with an active error flag and waits before each transmission: its frames come late),
and with TEC above 255 *bus off* (it sends nothing at all: no command reaches a drive).

Two sources, whichever the interface has:

- **error frames** (``msg.is_error_frame``). SocketCAN reports the controller's state changes
  as error frames laid out as in linux/can/error.h: the error classes are bits of the CAN id
  (`CLASSES`), data[1] the controller status (`CONTROLLER`), data[2] the protocol violation
  (`PROTOCOL`), data[6] / data[7] TEC / REC when the class CNT is set. That layout is decoded
  on ``socketcan`` and on the buses that carry what they are given (``virtual`` — a replayed
  SocketCAN log, crafted frames —, ``remote``); elsewhere an error frame is counted, not
  decoded. A SocketCAN link reports error frames only when it is brought up with
  ``berr-reporting on`` for bus errors; state changes (warning, passive, bus-off, restarted)
  come always.
- **python-can's ``bus.state``**, on interfaces that implement it (polled every
  ``state_poll_cycles``): `can.BusState.ERROR` is taken as bus-off. `can.BusState.PASSIVE`
  is *not* taken as error passive: on pcan, ixxat and systec it means the listen-only mode
  the bus was opened in. On ``pcan`` the poll reads ``bus.status()`` instead (PCAN-Basic's
  CAN_GetStatus: bus off, error passive, the error counters' warning limit), which says all
  four states.

A bus that is neither — python-can's ``virtual`` bus between the controller and the
emulated prototype, or the ``remote`` bridge client — has no CAN controller at all: no error
counter, no state; its health is "error active" because nothing can report otherwise
(`to_dict`'s ``source`` says so), and only error frames someone puts on it are seen.

The hardware read (drivers/canopen_hardware.py) hands every error frame to `on_error` from
the receive path's rare branch (drivers/pdo_receiver.py) and calls `check(k)` once per
cycle: in the common case (no error frame, no state poll due) that is one comparison and no
allocation. `health_of(bus)` finds the interface and the bus to poll under this project's
wrappers (each keeps the bus it wraps as ``inner``). A change of state makes one
`HealthFinding`: an event on warning, error passive and back to error active
(`EVENT_WARNING`, `EVENT_ERROR_PASSIVE`, `EVENT_ERROR_ACTIVE`), a trip on bus-off
(`TRIP_BUS_OFF`, the reason string the loop uses: the controller can no
longer command the drives, whose command timeout and heartbeat consumer 0x1016 disable them).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import can

# the kinds the loop reports (supervisor event / trip reason)
EVENT_WARNING = "bus_error_warning"
EVENT_ERROR_PASSIVE = "bus_error_passive"
EVENT_ERROR_ACTIVE = "bus_error_active"
TRIP_BUS_OFF = "bus_off"

#: interfaces whose error frames carry SocketCAN's layout (see the module docstring)
SOCKETCAN_LAYOUT = frozenset({"socketcan", "virtual", "remote"})
#: interfaces with no CAN controller behind them: nothing reports a state or counters
NO_CONTROLLER = frozenset({"virtual", "remote"})
# PCAN-Basic status bits (can/interfaces/pcan/basic.py: PCAN_ERROR_BUSOFF, _BUSPASSIVE, _BUSHEAVY)
PCAN_BUSOFF, PCAN_BUSPASSIVE, PCAN_BUSHEAVY = 0x00010, 0x40000, 0x00008

# linux/can/error.h: error classes (bits of the error frame's CAN id)
CLASSES = {0x001: "tx_timeout", 0x002: "lost_arbitration", 0x004: "controller",
           0x008: "protocol", 0x010: "transceiver", 0x020: "no_ack", 0x040: "bus_off",
           0x080: "bus_error", 0x100: "restarted", 0x200: "counters"}
_CLASS_ITEMS = tuple(CLASSES.items())
ERR_CRTL, ERR_BUSOFF, ERR_RESTARTED, ERR_CNT = 0x004, 0x040, 0x100, 0x200
# data[1]: controller status
CONTROLLER = {0x01: "rx_overflow", 0x02: "tx_overflow", 0x04: "rx_warning",
              0x08: "tx_warning", 0x10: "rx_passive", 0x20: "tx_passive", 0x40: "active"}
CRTL_WARNING, CRTL_PASSIVE, CRTL_ACTIVE = 0x0C, 0x30, 0x40
# data[2]: protocol violation type
PROTOCOL = {0x01: "bit", 0x02: "form", 0x04: "stuff", 0x08: "bit0", 0x10: "bit1",
            0x20: "overload", 0x40: "active_error", 0x80: "on_tx"}


class BusErrorState(IntEnum):
    """The controller's fault confinement state (ISO 11898-1), by severity."""

    ERROR_ACTIVE = 0
    ERROR_WARNING = 1
    ERROR_PASSIVE = 2
    BUS_OFF = 3


def _chain(bus: Any) -> list[Any]:
    """``bus`` and the buses under it (this project's wrappers keep theirs as ``inner``)."""
    out = [bus]
    while (inner := getattr(out[-1], "inner", None)) is not None and len(out) < 8:
        out.append(inner)
    return out


def interface_of(bus: Any) -> str:
    """The python-can interface name of ``bus`` (its class or a base in python-can's
    back-end table), looked up under the wrappers; "unknown" if none matches."""
    backends = {(mod, name): key for key, (mod, name) in can.interfaces.BACKENDS.items()}
    for b in _chain(bus):
        for cls in type(b).__mro__:
            key = backends.get((cls.__module__, cls.__name__))
            if key is not None:
                return key
    return "unknown"


def _polls_state(bus: Any) -> bool:
    t = type(bus)
    return isinstance(bus, can.BusABC) and t.state is not can.BusABC.state


def health_of(bus: Any, **kwargs: Any) -> BusHealth:
    """A `BusHealth` for ``bus`` (a python-can bus or one of this project's wrappers around
    one): its interface by `interface_of`, and ``bus.state`` polled on the outermost bus in
    the chain whose class implements it."""
    polled = next((b for b in _chain(bus) if _polls_state(b)), None)
    return BusHealth(polled, interface_of(bus), **kwargs)


def _names(bits: int, table: dict[int, str]) -> list[str]:
    return [name for bit, name in table.items() if bits & bit]


@dataclass(frozen=True)
class ErrorFrame:
    """One SocketCAN error frame, decoded (linux/can/error.h)."""

    classes: tuple[str, ...]
    controller: tuple[str, ...]       # data[1]
    protocol: tuple[str, ...]         # data[2]
    tx_errors: int | None             # data[6] when the class "counters" is set
    rx_errors: int | None             # data[7]
    state: BusErrorState | None       # the state this frame reports (None: no change said)

    def describe(self) -> str:
        parts = [", ".join(self.classes) or "no class"]
        if self.controller:
            parts.append("controller " + ", ".join(self.controller))
        if self.protocol:
            parts.append("protocol " + ", ".join(self.protocol))
        if self.tx_errors is not None:
            parts.append(f"TEC {self.tx_errors}, REC {self.rx_errors}")
        return "; ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        return {"classes": list(self.classes), "controller": list(self.controller),
                "protocol": list(self.protocol), "tx_errors": self.tx_errors,
                "rx_errors": self.rx_errors,
                "state": None if self.state is None else self.state.name.lower()}


def reported_state(classes: int, data: bytes | bytearray) -> BusErrorState | None:
    """The controller state a SocketCAN error frame reports, or None (it reports none)."""
    if classes & ERR_BUSOFF:
        return BusErrorState.BUS_OFF
    if classes & ERR_CRTL and len(data) > 1:
        status = data[1]
        if status & CRTL_PASSIVE:
            return BusErrorState.ERROR_PASSIVE
        if status & CRTL_WARNING:
            return BusErrorState.ERROR_WARNING
        if status & CRTL_ACTIVE:
            return BusErrorState.ERROR_ACTIVE
    if classes & ERR_RESTARTED:
        return BusErrorState.ERROR_ACTIVE
    return None


def decode_error_frame(can_id: int, data: bytes | bytearray) -> ErrorFrame:
    """A SocketCAN error frame's CAN id (class bits) and data, decoded."""
    counted = bool(can_id & ERR_CNT) and len(data) >= 8
    return ErrorFrame(
        classes=tuple(_names(can_id, CLASSES)),
        controller=tuple(_names(data[1], CONTROLLER)) if len(data) > 1 and can_id & ERR_CRTL
        else (),
        protocol=tuple(_names(data[2], PROTOCOL)) if len(data) > 2 and can_id & 0x008 else (),
        tx_errors=data[6] if counted else None,
        rx_errors=data[7] if counted else None,
        state=reported_state(can_id, data))


@dataclass(frozen=True)
class HealthFinding:
    """A change of the bus state: an event for the supervisor, or (``trip``) a safe stop."""

    cycle: int
    kind: str            # EVENT_* or TRIP_BUS_OFF
    detail: str
    trip: bool

    def to_dict(self) -> dict[str, Any]:
        return {"cycle": self.cycle, "kind": self.kind, "detail": self.detail,
                "trip": self.trip}


_KIND = {BusErrorState.ERROR_ACTIVE: EVENT_ERROR_ACTIVE,
         BusErrorState.ERROR_WARNING: EVENT_WARNING,
         BusErrorState.ERROR_PASSIVE: EVENT_ERROR_PASSIVE,
         BusErrorState.BUS_OFF: TRIP_BUS_OFF}
_WHAT = {BusErrorState.ERROR_ACTIVE: "back to error active",
         BusErrorState.ERROR_WARNING: "error warning (an error counter reached 96)",
         BusErrorState.ERROR_PASSIVE: "error passive (an error counter above 127: its frames "
                                      "may come late)",
         BusErrorState.BUS_OFF: "bus off (transmit error counter above 255: nothing it sends "
                                "reaches the bus)"}


class BusHealth:
    """The bus's error state and counts, from error frames and ``bus.state`` (see the module
    docstring). ``interface`` is the python-can interface name the bus was opened with."""

    def __init__(self, bus: can.BusABC | None, interface: str, *,
                 state_poll_cycles: int = 20, keep_findings: int = 64) -> None:
        if state_poll_cycles < 1:
            raise ValueError(f"state_poll_cycles must be >= 1, got {state_poll_cycles}")
        self.interface = interface
        self.decodes = interface in SOCKETCAN_LAYOUT
        polled = bus is not None and _polls_state(bus)
        self._bus = bus if polled else None
        self._reads_status = polled and interface == "pcan" and callable(
            getattr(bus, "status", None))
        self._poll_every = state_poll_cycles
        self._next_poll = 0 if polled else 1 << 62
        self.state = BusErrorState.ERROR_ACTIVE
        self.error_frames = 0
        self.class_counts: dict[str, int] = dict.fromkeys(CLASSES.values(), 0)
        self.tx_errors: int | None = None
        self.rx_errors: int | None = None
        self.bus_off_count = 0
        self._last_raw: tuple[int, bytes] | None = None
        self.findings: deque[HealthFinding] = deque(maxlen=keep_findings)
        self._reported = BusErrorState.ERROR_ACTIVE
        self._worst = BusErrorState.ERROR_ACTIVE      # the worst state entered since a check
        self._pending = False

    @property
    def state_polled(self) -> bool:
        """The interface reports its state through ``bus.state`` (polled)."""
        return self._bus is not None

    def on_error_frame(self, msg: can.Message) -> None:
        """One error frame from the receive path (anything else is not looked at)."""
        self.on_error(msg.arbitration_id, msg.data)

    def on_error(self, classes: int, data: bytes | bytearray) -> None:
        """One error frame by its CAN id (the class bits) and data; decoded in full only when
        a finding or the report names it (`last_error`)."""
        self.error_frames += 1
        if not self.decodes:
            return
        self._last_raw = (classes, bytes(data))
        counts = self.class_counts
        for bit, name in _CLASS_ITEMS:
            if classes & bit:
                counts[name] += 1
        if classes & ERR_CNT and len(data) >= 8:
            self.tx_errors, self.rx_errors = data[6], data[7]
        state = reported_state(classes, data)
        if state is not None:
            self._enter(state)

    @property
    def last_error(self) -> ErrorFrame | None:
        """The last error frame, decoded (None: none decoded yet)."""
        raw = self._last_raw
        return None if raw is None else decode_error_frame(*raw)

    def _enter(self, state: BusErrorState) -> None:
        if state == BusErrorState.BUS_OFF and self.state != BusErrorState.BUS_OFF:
            self.bus_off_count += 1
        self.state = state
        self._worst = max(self._worst, state)
        self._pending = True

    def check(self, k: int) -> HealthFinding | None:
        """Once per cycle ``k``: the change of state since the last check (the worst state it
        passed through if that is worse than where it is now), else None."""
        if k >= self._next_poll:
            self._next_poll = k + self._poll_every
            if self._reads_status:
                self._poll_status()
            elif self._bus.state is can.BusState.ERROR:        # type: ignore[union-attr]
                if self.state != BusErrorState.BUS_OFF:
                    self._enter(BusErrorState.BUS_OFF)
            elif self.state == BusErrorState.BUS_OFF:     # the interface says it recovered
                self._enter(BusErrorState.ERROR_ACTIVE)
        if not self._pending:
            return None
        self._pending = False
        worst, self._worst = self._worst, BusErrorState.ERROR_ACTIVE   # states entered since
        shown = worst if worst > self.state else self.state
        if shown == self._reported and shown == self.state:
            return None
        self._reported = self.state
        detail = f"CAN bus {_WHAT[shown]}"
        if self.tx_errors is not None:
            detail += f"; TEC {self.tx_errors}, REC {self.rx_errors}"
        last = self.last_error
        if last is not None:
            detail += f"; last error frame: {last.describe()}"
        finding = HealthFinding(k, _KIND[shown], detail, shown == BusErrorState.BUS_OFF)
        self.findings.append(finding)
        return finding

    def _poll_status(self) -> None:
        """pcan: the controller state from ``bus.status()`` (a PCAN-Basic status)."""
        code = self._bus.status()                              # type: ignore[union-attr]
        code = int(getattr(code, "value", code))
        state = (BusErrorState.BUS_OFF if code & PCAN_BUSOFF
                 else BusErrorState.ERROR_PASSIVE if code & PCAN_BUSPASSIVE
                 else BusErrorState.ERROR_WARNING if code & PCAN_BUSHEAVY
                 else BusErrorState.ERROR_ACTIVE)
        if state != self.state:
            self._enter(state)

    @property
    def source(self) -> str:
        """Where the state comes from, in words (the report's ``source``)."""
        if self.interface in NO_CONTROLLER and not self.state_polled:
            return (f"none: the {self.interface} bus has no CAN controller (no error counter, "
                    "no state); only error frames put on it are seen")
        said = []
        if self.state_polled:
            what = "bus.status()" if self._reads_status else "bus.state"
            said.append(f"{what} every {self._poll_every} cycles")
        said.append("error frames, decoded (SocketCAN layout)" if self.decodes
                    else "error frames, counted (not decoded on this interface)")
        return "; ".join(said)

    def to_dict(self) -> dict[str, Any]:
        return {"interface": self.interface, "state": self.state.name.lower(),
                "source": self.source,
                "state_polled": self.state_polled, "error_frames_decoded": self.decodes,
                "error_frames": self.error_frames,
                "classes": {k: v for k, v in self.class_counts.items() if v},
                "tx_errors": self.tx_errors, "rx_errors": self.rx_errors,
                "bus_off_count": self.bus_off_count,
                "last_error": None if (last := self.last_error) is None else last.to_dict(),
                "transitions": [f.to_dict() for f in self.findings]}
