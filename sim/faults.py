"""Fault injection for the emulated prototype: the spec (parsed from YAML or the CLI) and the
schedule that tells the devices, per control cycle, which faults are active.

A fault is ``KIND[:N]@T[+D]`` on the command line (``--fault tension-dead:3@2.5``), or a YAML
mapping ``{kind, device, at, duration}`` in ``emulator.faults``:

- ``kind``: one of `FAULT_KINDS`;
- ``N`` / ``device``: the winch (cable, device node) 1..m; required for every kind except
  ``bus-silence``, which takes none. The CANopen node kinds (`NODE_FAULT_EFFECTS`:
  ``node-absent``, ``wrong-identity``) take a node id instead, written in hexadecimal as
  docs/can.md lists them (``wrong-identity:12`` is node 0x12, the encoder of winch 2), and act
  from power-on: ``@0`` or no time at all;
- ``T`` / ``at``: seconds of emulator time (the SYNC count / rate in lockstep) when it starts;
- ``D`` / ``duration``: optional, seconds it lasts (absent: for ever). ``cable-break`` and
  ``drive-fault`` latch (a broken cable stays broken; a faulted drive waits for a fault reset)
  and take no duration.

What each kind does on the bus is documented in docs/emulator.md and in `FAULT_EFFECTS`.
The spec is a small frozen dataclass so the controller side can reuse the parser
(``cdrpr run --fault``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from cdrpr.config import schema as s
from cdrpr.config.robot import MAX_CABLES
from cdrpr.config.schema import ConfigError

N_DEVICES = MAX_CABLES      # a spec names winch 1..16; `check_devices` holds it to the robot's m

FAULT_EFFECTS: dict[str, str] = {
    "drop": "winch N's devices (encoder, tension sensor, drive) send nothing",
    "delay": "winch N's encoder and tension TPDOs of cycle k are sent after the controller's "
             "receive window of cycle k closed, before SYNC k+1 (a slow node)",
    "corrupt": "winch N's encoder and tension TPDOs are bad: one byte short on "
               "even cycles, an out-of-range raw value on odd cycles",
    "stuck-encoder": "encoder N repeats the counts it had when the fault started",
    "encoder-jump": "encoder N reads 1 cm (ENCODER_JUMP_M) longer than the cable is",
    "tension-dead": "tension sensor N reads 0 N",
    "tension-bias": "tension sensor N reads TENSION_BIAS_FACTOR (10) times the true tension",
    "drive-fault": "drive N goes to the CiA 402 fault state and sends an EMCY frame; "
                   "latched until a fault reset",
    "cable-break": "cable N breaks: its tension is 0 for ever (Plant.break_cable)",
    "bus-silence": "every device stops sending (no sensor, status, heartbeat frames)",
}
FAULT_KINDS: tuple[str, ...] = tuple(FAULT_EFFECTS)
# Faults of one CANopen node (node id N), present from power-on: what commissioning finds.
NODE_FAULT_EFFECTS: dict[str, str] = {
    "node-absent": "node N is silent from power-on: no boot-up, no heartbeat, no SDO answer, "
                   "none of its frames",
    "wrong-identity": "node N answers 0x1018:2 (product code) with a value one above the "
                      "configured one: another device model in its slot",
}
NODE_FAULT_KINDS: tuple[str, ...] = tuple(NODE_FAULT_EFFECTS)
_ALL_KINDS: tuple[str, ...] = FAULT_KINDS + NODE_FAULT_KINDS
LATCHED_KINDS = frozenset({"drive-fault", "cable-break"})
NO_DEVICE_KINDS = frozenset({"bus-silence"})

ENCODER_JUMP_M = 0.01       # encoder-jump: the reading steps by 1 cm of cable
TENSION_BIAS_FACTOR = 10.0  # tension-bias: the reading is 10 × the true tension

_FAULT_KEYS = frozenset({"kind", "device", "at", "duration"})
_SPEC_RE = re.compile(r"^(?P<kind>[^:@]+)(?::(?P<dev>[^@]*))?(?:@(?P<at>[^+]*))?"
                      r"(?:\+(?P<dur>.*))?$")


class FaultSpecError(ValueError):
    """A fault spec is malformed; the message names what is wrong."""


@dataclass(frozen=True)
class FaultSpec:
    """One scheduled fault. ``device`` is 1-based (None for bus-silence); times in seconds."""

    kind: str
    device: int | None
    at: float
    duration: float | None = None

    def __post_init__(self) -> None:
        _check(self.kind, self.device, self.at, self.duration, "fault")

    @property
    def index(self) -> int:
        """The 0-based winch index (cable i = index + 1)."""
        if self.device is None:
            raise FaultSpecError(f"fault {self}: {self.kind} names no device")
        return self.device - 1

    @property
    def until(self) -> float:
        """When the fault ends (inf when it lasts for ever)."""
        return math.inf if self.duration is None else self.at + self.duration

    def active(self, t: float) -> bool:
        return self.at <= t < self.until

    def __str__(self) -> str:
        if self.kind in NODE_FAULT_EFFECTS:
            return f"{self.kind}:{self.device:02X}@0"
        dev = "" if self.device is None else f":{self.device}"
        dur = "" if self.duration is None else f"+{self.duration:g}"
        return f"{self.kind}{dev}@{self.at:g}{dur}"


def _check(kind: Any, device: Any, at: Any, duration: Any, what: str) -> None:
    if kind not in _ALL_KINDS:
        raise FaultSpecError(f"{what}: unknown fault kind {kind!r} "
                             f"(known: {', '.join(_ALL_KINDS)})")
    if kind in NODE_FAULT_EFFECTS:
        if isinstance(device, bool) or not isinstance(device, int) or not 1 <= device <= 127:
            raise FaultSpecError(f"{what}: {kind} needs a CANopen node id 1..7F (hex), "
                                 f"got {device!r}")
        if at != 0 or duration is not None:
            raise FaultSpecError(f"{what}: {kind} acts from power-on: no time but @0 and no "
                                 "duration")
        return
    if kind in NO_DEVICE_KINDS:
        if device is not None:
            raise FaultSpecError(f"{what}: {kind} affects every device and takes no device "
                                 f"number, got {device!r}")
    else:
        if device is None:
            raise FaultSpecError(f"{what}: {kind} needs a device number 1..{N_DEVICES} "
                                 f"({kind}:N@T)")
        if isinstance(device, bool) or not isinstance(device, int):
            raise FaultSpecError(f"{what}: device must be an integer 1..{N_DEVICES}, "
                                 f"got {device!r}")
        if not 1 <= device <= N_DEVICES:
            raise FaultSpecError(f"{what}: device {device} out of range 1..{N_DEVICES}")
    for name, value in (("time", at), ("duration", duration)):
        if value is None and name == "duration":
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise FaultSpecError(f"{what}: {name} must be a number of seconds, got {value!r}")
        if not math.isfinite(value):
            raise FaultSpecError(f"{what}: {name} must be finite, got {value!r}")
        if value < 0 or (name == "duration" and value == 0):
            rel = "> 0" if name == "duration" else ">= 0"
            raise FaultSpecError(f"{what}: {name} must be {rel} s, got {value!r}")
    if duration is not None and kind in LATCHED_KINDS:
        raise FaultSpecError(f"{what}: {kind} latches and takes no duration, got {duration!r}")


def _seconds(text: str, name: str, spec: str) -> float:
    text = text.strip()
    if not text:
        raise FaultSpecError(f"fault {spec!r}: {name} is empty (seconds expected)")
    try:
        value = float(text)
    except ValueError:
        raise FaultSpecError(f"fault {spec!r}: {name} is not a number: {text!r}") from None
    if not math.isfinite(value):
        raise FaultSpecError(f"fault {spec!r}: {name} must be finite, got {text!r}")
    return value


def parse_fault(spec: str) -> FaultSpec:
    """Parse ``KIND[:N]@T[+D]`` (N 1..16, T and D in seconds); errors name what is wrong."""
    m = _SPEC_RE.match(spec.strip())
    kind = m["kind"].strip() if m is not None else ""
    if m is None or (m["at"] is None and kind not in NODE_FAULT_EFFECTS):
        raise FaultSpecError(f"fault {spec!r}: expected KIND[:N]@T[+D], e.g. "
                             "tension-dead:3@2.5 or bus-silence@1")
    if kind not in _ALL_KINDS:
        raise FaultSpecError(f"fault {spec!r}: unknown fault kind {kind!r} "
                             f"(known: {', '.join(_ALL_KINDS)})")
    device: int | None = None
    if m["dev"] is not None:
        dev = m["dev"].strip()
        if kind in NODE_FAULT_EFFECTS:
            if not re.fullmatch(r"(0[xX])?[0-9A-Fa-f]{1,2}", dev):
                raise FaultSpecError(f"fault {spec!r}: node id must be hexadecimal 1..7F, "
                                     f"got {dev!r}")
            device = int(dev, 16)
        elif not re.fullmatch(r"[+-]?\d+", dev):
            raise FaultSpecError(f"fault {spec!r}: device must be an integer "
                                 f"1..{N_DEVICES}, got {dev!r}")
        else:
            device = int(dev)
    at = 0.0 if m["at"] is None else _seconds(m["at"], "time", spec)
    duration = None if m["dur"] is None else _seconds(m["dur"], "duration", spec)
    _check(kind, device, at, duration, f"fault {spec!r}")
    return FaultSpec(kind, device, at, duration)


def check_devices(faults: Sequence[FaultSpec], m: int) -> None:
    """Every winch fault names one of the robot's ``m`` winches (`FaultSpecError` if not)."""
    for f in faults:
        if (f.kind not in NODE_FAULT_EFFECTS and f.device is not None
                and not 1 <= f.device <= m):
            raise FaultSpecError(f"fault {f}: device {f.device} out of range 1..{m} (the "
                                 f"robot's cables)")


def parse_faults(items: Any, path: str = "emulator.faults", m: int = N_DEVICES
                 ) -> tuple[FaultSpec, ...]:
    """The YAML list ``[{kind, device, at, duration}, ...]`` for a robot of ``m`` cables; a
    `ConfigError` names the key.

    A list entry may also be a CLI-style string (``"drop:2@1.5"``)."""
    if items is None:
        return ()
    if not isinstance(items, Sequence) or isinstance(items, (str, bytes)):
        raise ConfigError(f"{path}: must be a list of faults, got {type(items).__name__}")
    out = []
    for i, item in enumerate(items):
        where = s.join(path, i)
        if isinstance(item, str):
            try:
                out.append(parse_fault(item))
                check_devices(out[-1:], m)
            except FaultSpecError as exc:
                raise ConfigError(f"{where}: {exc}") from None
            continue
        if not isinstance(item, Mapping):
            raise ConfigError(f"{where}: must be a mapping {{kind, device, at}} or a string "
                              f"KIND[:N]@T, got {type(item).__name__}")
        s.reject_unknown(item, _FAULT_KEYS, where)
        kind = s.string(item, "kind", where, choices=_ALL_KINDS)
        if kind in NODE_FAULT_EFFECTS:
            node = s.integer(item, "device", where, min=1, max=127)
            if item.get("at", 0) != 0 or item.get("duration") is not None:
                raise ConfigError(f"{where}.at: {kind} acts from power-on: at 0, no duration")
            out.append(FaultSpec(kind, node, 0.0))
            continue
        if kind in NO_DEVICE_KINDS:
            if item.get("device") is not None:
                raise ConfigError(f"{where}.device: {kind} affects every device and takes "
                                  "no device")
            device = None
        else:
            device = s.integer(item, "device", where, min=1, max=m)
        at = s.number(item, "at", where, min=0.0)
        duration = None
        if item.get("duration") is not None:
            if kind in LATCHED_KINDS:
                raise ConfigError(f"{where}.duration: {kind} latches and takes no duration")
            duration = s.number(item, "duration", where, min=0.0, min_exclusive=True)
        out.append(FaultSpec(kind, device, at, duration))
    return tuple(out)


@dataclass(frozen=True)
class FaultState:
    """Which faults act on the frames of one control cycle: per-winch flags (tuples of
    `N_DEVICES` bools, winch i at index i - 1) and bus silence. Latched faults (drive-fault,
    cable-break) are events instead: `FaultSchedule.due_events`."""

    drop: tuple[bool, ...]
    delay: tuple[bool, ...]
    corrupt: tuple[bool, ...]
    stuck_encoder: tuple[bool, ...]
    encoder_jump: tuple[bool, ...]
    tension_dead: tuple[bool, ...]
    tension_bias: tuple[bool, ...]
    bus_silence: bool

_NONE = (False,) * N_DEVICES
NO_FAULTS = FaultState(_NONE, _NONE, _NONE, _NONE, _NONE, _NONE, _NONE, False)


class FaultSchedule:
    """The faults of a run, looked up by control cycle: fault times are turned into cycle
    numbers once (cycle k is at emulator time k / rate), so lockstep runs are exact.

    `state(k)` gives the frame faults acting in cycle k; it returns the same `FaultState`
    object while nothing changes (no allocation on the hot path). `due_events(k)` hands out
    each latched fault (drive-fault, cable-break) once, at the first call with k at or after
    its start cycle."""

    def __init__(self, faults: Sequence[FaultSpec], rate_hz: float) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"fault schedule: rate must be a positive number, got {rate_hz!r}")
        self.faults = tuple(faults)
        self.rate_hz = float(rate_hz)
        self._frame_faults = tuple(
            (f, self.cycle_of(f.at), math.inf if f.duration is None
             else self.cycle_of(f.at + f.duration))
            for f in self.faults
            if f.kind not in LATCHED_KINDS and f.kind not in NODE_FAULT_EFFECTS)
        self._events = sorted(((self.cycle_of(f.at), i, f) for i, f in enumerate(self.faults)
                               if f.kind in LATCHED_KINDS), key=lambda e: (e[0], e[1]))
        self._next_event = 0
        self._cached_key: tuple[bool, ...] | None = None
        self._cached = NO_FAULTS

    def cycle_of(self, t: float) -> int:
        """The first cycle at or after time t (s)."""
        return math.ceil(round(t * self.rate_hz, 9))

    def state(self, k: int) -> FaultState:
        if not self._frame_faults:
            return NO_FAULTS
        active = tuple(a <= k < b for _, a, b in self._frame_faults)
        if active == self._cached_key:
            return self._cached
        flags: dict[str, list[bool]] = {}
        silence = False
        for (f, _, _), on in zip(self._frame_faults, active, strict=True):
            if not on:
                continue
            if f.kind == "bus-silence":
                silence = True
            else:
                flags.setdefault(f.kind, [False] * N_DEVICES)[f.index] = True

        def get(kind: str) -> tuple[bool, ...]:
            return tuple(flags.get(kind, _NONE))

        st = FaultState(get("drop"), get("delay"), get("corrupt"), get("stuck-encoder"),
                        get("encoder-jump"), get("tension-dead"), get("tension-bias"),
                        silence)
        self._cached_key, self._cached = active, st
        return st

    def due_events(self, k: int) -> tuple[FaultSpec, ...]:
        """Latched faults whose start cycle is <= k and that were not handed out yet."""
        events = self._events
        start = self._next_event
        end = start
        while end < len(events) and events[end][0] <= k:
            end += 1
        if end == start:
            return ()
        self._next_event = end
        return tuple(e[2] for e in events[start:end])
