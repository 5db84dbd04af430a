"""The CAN frame map: `config/cdrpr.dbc` read with cantools and checked at start-up.

The DBC is the source of truth for ids, lengths, scales, ranges, value tables and rates. The
codecs (`drivers/codec.py`) do the per-cycle work with precompiled `struct.Struct`s, so the
byte layout the code packs is pinned here: `FrameMap.load` checks every message of the DBC
against `LAYOUTS` (signal names, start bits, lengths, signedness, little-endian byte order,
integer scales) and against the CANopen-style id scheme (function code + node id), and refuses
a DBC that differs with a `FrameMapError` naming the message and the signal.

Frame classes (one frame per device per cycle for the per-cycle ones)::

    SYNC            0x080           controller -> all   Cycle uint8
    EMCY_<node>     0x080 + node    node -> controller  ErrorCode u16, ErrorRegister u8, MfrData 5 B
    ENCODER_k       0x180 + node    encoder k           Counts i32, Cycle u8, Status u8
    TENSION_k       0x180 + node    tension sensor k    Tension i16 (0.01 N), Cycle u8, Status u8
    DRIVE_CMD_k     0x200 + node    controller -> drive TargetTorque i16 (mN.m), controlword, Cycle
    DRIVE_STATUS_k  0x280 + node    drive k             State u8, ActualTorque i16, ErrorCode u16,
                                                        Cycle u8
    HEARTBEAT_<n>   0x700 + node    every node          NmtState (bits 0-6), bit 7 reserved

Nodes: drives 0x01-0x08, absolute encoders 0x11-0x18, tension sensors 0x21-0x28, the
controller 0x7F (BU_ attribute ``NodeId``). Timing per message: attribute ``CdrprTiming``
(PerCycle / Periodic / OnEvent) and ``GenMsgCycleTime`` (ms) for the periodic ones.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

N_DEVICES = 8
DBC_NAME = "cdrpr.dbc"


class FrameMapError(ValueError):
    """The DBC cannot be read or does not match the layout the codecs implement."""


class FrameKind(enum.IntEnum):
    SYNC = 0
    ENCODER = 1
    TENSION = 2
    DRIVE_CMD = 3
    DRIVE_STATUS = 4
    HEARTBEAT = 5
    EMCY = 6


class Timing(enum.Enum):
    PER_CYCLE = "PerCycle"   # once per control cycle
    PERIODIC = "Periodic"    # every GenMsgCycleTime ms, independent of the loop rate
    ON_EVENT = "OnEvent"     # on faults only (not part of the steady bus load)


@dataclass(frozen=True)
class SignalSpec:
    """What the struct codecs assume about a signal. ``closed``: only values of the value
    table are valid (states); otherwise the DBC's [min|max] range is the valid set."""

    name: str
    start: int
    length: int
    signed: bool
    closed: bool = False
    scaled: bool = False  # a physical scale other than 1 is allowed (read from the DBC)


# The byte layout the codecs in drivers/codec.py implement (little-endian throughout).
LAYOUTS: dict[FrameKind, tuple[SignalSpec, ...]] = {
    FrameKind.SYNC: (SignalSpec("Cycle", 0, 8, False),),
    FrameKind.ENCODER: (
        SignalSpec("Counts", 0, 32, True),
        SignalSpec("Cycle", 32, 8, False),
        SignalSpec("Status", 40, 8, False),
    ),
    FrameKind.TENSION: (
        SignalSpec("Tension", 0, 16, True, scaled=True),
        SignalSpec("Cycle", 16, 8, False),
        SignalSpec("Status", 24, 8, False),
    ),
    FrameKind.DRIVE_CMD: (
        SignalSpec("TargetTorque", 0, 16, True, scaled=True),
        SignalSpec("CW_SwitchOn", 16, 1, False),
        SignalSpec("CW_EnableVoltage", 17, 1, False),
        SignalSpec("CW_QuickStop", 18, 1, False),
        SignalSpec("CW_EnableOperation", 19, 1, False),
        SignalSpec("CW_Reserved", 20, 3, False),
        SignalSpec("CW_FaultReset", 23, 1, False),
        SignalSpec("Cycle", 24, 8, False),
    ),
    FrameKind.DRIVE_STATUS: (
        SignalSpec("State", 0, 8, False, closed=True),
        SignalSpec("ActualTorque", 8, 16, True, scaled=True),
        SignalSpec("ErrorCode", 24, 16, False),
        SignalSpec("Cycle", 40, 8, False),
    ),
    FrameKind.HEARTBEAT: (
        SignalSpec("NmtState", 0, 7, False, closed=True),
        SignalSpec("Toggle", 7, 1, False),
    ),
    FrameKind.EMCY: (
        SignalSpec("ErrorCode", 0, 16, False),
        SignalSpec("ErrorRegister", 16, 8, False),
        SignalSpec("MfrData", 24, 40, False),
    ),
}

LENGTHS: dict[FrameKind, int] = {
    FrameKind.SYNC: 1, FrameKind.ENCODER: 6, FrameKind.TENSION: 4, FrameKind.DRIVE_CMD: 4,
    FrameKind.DRIVE_STATUS: 6, FrameKind.HEARTBEAT: 1, FrameKind.EMCY: 8,
}

# CANopen function codes (COB-ID = base + node id).
ID_BASE: dict[FrameKind, int] = {
    FrameKind.SYNC: 0x080, FrameKind.EMCY: 0x080, FrameKind.ENCODER: 0x180,
    FrameKind.TENSION: 0x180, FrameKind.DRIVE_CMD: 0x200, FrameKind.DRIVE_STATUS: 0x280,
    FrameKind.HEARTBEAT: 0x700,
}

_NAME_RE = re.compile(
    r"^(?:(?P<sync>SYNC)|(?P<dev>ENCODER|TENSION|DRIVE_CMD|DRIVE_STATUS)_(?P<k>[1-8])"
    r"|(?P<node>HEARTBEAT|EMCY)_(?P<n>[A-Z0-9_]+))$")
_DEV_KIND = {"ENCODER": FrameKind.ENCODER, "TENSION": FrameKind.TENSION,
             "DRIVE_CMD": FrameKind.DRIVE_CMD, "DRIVE_STATUS": FrameKind.DRIVE_STATUS}
# Which node a device frame belongs to: DRIVE_CMD_k is sent by the controller to DRIVE_k.
_DEV_NODE_PREFIX = {FrameKind.ENCODER: "ENC_", FrameKind.TENSION: "TENS_",
                    FrameKind.DRIVE_CMD: "DRIVE_", FrameKind.DRIVE_STATUS: "DRIVE_"}


@dataclass(frozen=True)
class SignalInfo:
    """A signal as the DBC defines it, with its valid raw range."""

    name: str
    scale: float
    raw_min: int
    raw_max: int
    choices: Mapping[int, str]
    closed: bool


@dataclass(frozen=True)
class FrameInfo:
    """One message of the map."""

    name: str
    frame_id: int
    length: int
    kind: FrameKind
    index: int           # device index 0..7 (encoder/tension/drive frames), -1 otherwise
    node_id: int         # CANopen node the frame belongs to (0 for SYNC)
    timing: Timing
    period_s: float | None  # for Periodic frames

    def rate_hz(self, loop_rate_hz: float) -> float:
        """Average frames per second at ``loop_rate_hz`` (0 for event frames)."""
        if self.timing is Timing.PER_CYCLE:
            return loop_rate_hz
        if self.timing is Timing.PERIODIC:
            assert self.period_s is not None
            return 1.0 / self.period_s
        return 0.0


def default_dbc_path() -> Path:
    from cdrpr.config import config_path

    return config_path(DBC_NAME)


class FrameMap:
    """The validated frame map: ids per device index 0..7, node ids, lengths, rates."""

    def __init__(self, path: Path, db: Database, frames: tuple[FrameInfo, ...],
                 signals: dict[FrameKind, dict[str, SignalInfo]],
                 node_names: dict[int, str]) -> None:
        self.path = path
        self.db = db
        self.frames = frames
        self.by_id: dict[int, FrameInfo] = {f.frame_id: f for f in frames}
        self.signals = signals
        self.node_names = node_names  # node id -> DBC node name

        def dev(kind: FrameKind) -> tuple[FrameInfo, ...]:
            out = sorted((f for f in frames if f.kind is kind), key=lambda f: f.index)
            return tuple(out)

        (sync,) = (f for f in frames if f.kind is FrameKind.SYNC)
        self.sync_id: int = sync.frame_id
        self.encoder_ids = tuple(f.frame_id for f in dev(FrameKind.ENCODER))
        self.tension_ids = tuple(f.frame_id for f in dev(FrameKind.TENSION))
        self.drive_cmd_ids = tuple(f.frame_id for f in dev(FrameKind.DRIVE_CMD))
        self.drive_status_ids = tuple(f.frame_id for f in dev(FrameKind.DRIVE_STATUS))
        self.encoder_node_ids = tuple(f.node_id for f in dev(FrameKind.ENCODER))
        self.tension_node_ids = tuple(f.node_id for f in dev(FrameKind.TENSION))
        self.drive_node_ids = tuple(f.node_id for f in dev(FrameKind.DRIVE_CMD))
        self.controller_node_id: int = next(n for n, name in node_names.items()
                                            if name == "CONTROLLER")
        hb = {f.node_id: f.frame_id for f in frames if f.kind is FrameKind.HEARTBEAT}
        em = {f.node_id: f.frame_id for f in frames if f.kind is FrameKind.EMCY}
        self.node_ids: tuple[int, ...] = tuple(sorted(node_names))
        #: node id -> frame id (every node, the controller included)
        self.heartbeat_node_ids: dict[int, int] = hb
        self.emcy_node_ids: dict[int, int] = em
        #: per device index 0..7 (the drive's, encoder's and tension sensor's own frames)
        self.heartbeat_ids = {
            "drive": tuple(hb[n] for n in self.drive_node_ids),
            "encoder": tuple(hb[n] for n in self.encoder_node_ids),
            "tension": tuple(hb[n] for n in self.tension_node_ids),
            "controller": hb[self.controller_node_id],
        }
        self.emcy_ids = {
            "drive": tuple(em[n] for n in self.drive_node_ids),
            "encoder": tuple(em[n] for n in self.encoder_node_ids),
            "tension": tuple(em[n] for n in self.tension_node_ids),
            "controller": em[self.controller_node_id],
        }
        self.lengths: dict[FrameKind, int] = dict(LENGTHS)

    # -- queries -------------------------------------------------------------------------
    def signal(self, kind: FrameKind, name: str) -> SignalInfo:
        return self.signals[kind][name]

    def message(self, frame_id: int) -> Message:
        """The cantools message of ``frame_id`` (for slow paths: dumps, tests, tools)."""
        return self.db.get_message_by_frame_id(frame_id)

    def to_dict(self) -> dict[str, object]:
        """The map as plain data (for ``cdrpr can-map``)."""
        return {
            "dbc": str(self.path),
            "frames": [
                {"name": f.name, "id": f"0x{f.frame_id:03X}", "length": f.length,
                 "kind": f.kind.name.lower(), "index": f.index, "node_id": f.node_id,
                 "timing": f.timing.value,
                 **({"period_ms": round(f.period_s * 1000.0, 6)} if f.period_s else {})}
                for f in self.frames
            ],
        }

    # -- loading -------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None) -> FrameMap:
        """Load and check a DBC (default: the shipped ``config/cdrpr.dbc``)."""
        p = Path(path) if path is not None else default_dbc_path()
        try:
            db = cantools.database.load_file(str(p), database_format="dbc", strict=True)
        except FileNotFoundError:
            raise FrameMapError(f"{p}: frame map (DBC) not found") from None
        except Exception as exc:  # cantools raises several parse error types
            raise FrameMapError(f"{p}: cannot read the DBC ({exc})") from exc
        assert isinstance(db, Database)
        return cls._from_db(p, db)

    @classmethod
    def _from_db(cls, p: Path, db: Database) -> FrameMap:
        node_names: dict[int, str] = {}
        node_by_name: dict[str, int] = {}
        for node in db.nodes:
            attr = node.dbc.attributes.get("NodeId") if node.dbc else None
            if attr is None:
                raise FrameMapError(f"{p}: node {node.name}: missing attribute NodeId")
            nid = int(attr.value)
            if not 1 <= nid <= 127:
                raise FrameMapError(f"{p}: node {node.name}: NodeId {nid} not in 1..127")
            if nid in node_names:
                raise FrameMapError(f"{p}: node {node.name}: NodeId 0x{nid:02X} also used by "
                                    f"{node_names[nid]}")
            node_names[nid] = node.name
            node_by_name[node.name] = nid
        if "CONTROLLER" not in node_by_name:
            raise FrameMapError(f"{p}: no node named CONTROLLER")

        timing_def = db.dbc.attribute_definitions.get("CdrprTiming") if db.dbc else None
        frames: list[FrameInfo] = []
        signals: dict[FrameKind, dict[str, SignalInfo]] = {}
        for msg in db.messages:
            where = f"{p}: message {msg.name} (0x{msg.frame_id:03X})"
            m = _NAME_RE.match(msg.name)
            if m is None:
                raise FrameMapError(f"{where}: name does not follow the frame map "
                                    "(SYNC, ENCODER_k, TENSION_k, DRIVE_CMD_k, DRIVE_STATUS_k, "
                                    "HEARTBEAT_<node>, EMCY_<node>)")
            index = -1
            if m.group("sync"):
                kind, node_id = FrameKind.SYNC, 0
            elif m.group("dev"):
                kind = _DEV_KIND[m.group("dev")]
                index = int(m.group("k")) - 1
                node_name = _DEV_NODE_PREFIX[kind] + m.group("k")
                if node_name not in node_by_name:
                    raise FrameMapError(f"{where}: its node {node_name} is not declared (BU_)")
                node_id = node_by_name[node_name]
            else:
                kind = FrameKind.HEARTBEAT if m.group("node") == "HEARTBEAT" else FrameKind.EMCY
                if m.group("n") not in node_by_name:
                    raise FrameMapError(f"{where}: node {m.group('n')} is not declared (BU_)")
                node_id = node_by_name[m.group("n")]
            if msg.is_extended_frame:
                raise FrameMapError(f"{where}: must be a standard (11-bit) frame")
            expected_id = ID_BASE[kind] + node_id
            if msg.frame_id != expected_id:
                raise FrameMapError(f"{where}: id must be 0x{expected_id:03X} "
                                    f"(0x{ID_BASE[kind]:03X} + node 0x{node_id:02X})")
            if msg.length != LENGTHS[kind]:
                raise FrameMapError(f"{where}: length must be {LENGTHS[kind]} bytes, "
                                    f"got {msg.length}")
            sigs = _check_signals(where, msg, LAYOUTS[kind])
            prev = signals.setdefault(kind, sigs)
            if prev != sigs:
                raise FrameMapError(f"{where}: scales, ranges or value tables differ from "
                                    f"the other {kind.name} frames")
            timing, period = _timing(where, msg, timing_def)
            frames.append(FrameInfo(msg.name, msg.frame_id, msg.length, kind, index, node_id,
                                    timing, period))
        _check_complete(p, frames, node_by_name["CONTROLLER"])
        frames.sort(key=lambda f: f.frame_id)
        return cls(p, db, tuple(frames), signals, node_names)


def _check_signals(where: str, msg: Message, layout: tuple[SignalSpec, ...]
                   ) -> dict[str, SignalInfo]:
    have = {s.name for s in msg.signals}
    want = {s.name for s in layout}
    if have != want:
        raise FrameMapError(f"{where}: signals must be {sorted(want)}, got {sorted(have)}")
    out: dict[str, SignalInfo] = {}
    for spec in layout:
        sig = msg.get_signal_by_name(spec.name)
        w = f"{where}: signal {spec.name}"
        if sig.byte_order != "little_endian":
            raise FrameMapError(f"{w}: must be little-endian (@1)")
        if (sig.start, sig.length, sig.is_signed) != (spec.start, spec.length, spec.signed):
            raise FrameMapError(
                f"{w}: must be {spec.start}|{spec.length}@1{'-' if spec.signed else '+'}, "
                f"got {sig.start}|{sig.length}@1{'-' if sig.is_signed else '+'}")
        if sig.offset != 0:
            raise FrameMapError(f"{w}: offset must be 0, got {sig.offset}")
        if not spec.scaled and sig.scale != 1:
            raise FrameMapError(f"{w}: scale must be 1, got {sig.scale}")
        if sig.scale <= 0:
            raise FrameMapError(f"{w}: scale must be positive, got {sig.scale}")
        lo_type = -(1 << (spec.length - 1)) if spec.signed else 0
        hi_type = (1 << (spec.length - 1)) - 1 if spec.signed else (1 << spec.length) - 1
        lo = lo_type if sig.minimum is None else round(sig.minimum / sig.scale)
        hi = hi_type if sig.maximum is None else round(sig.maximum / sig.scale)
        if not lo_type <= lo <= hi <= hi_type:
            raise FrameMapError(f"{w}: range [{sig.minimum}|{sig.maximum}] does not fit "
                                f"{spec.length} bits")
        choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
        if spec.closed and not choices:
            raise FrameMapError(f"{w}: needs a value table (VAL_)")
        out[spec.name] = SignalInfo(spec.name, float(sig.scale), lo, hi, choices, spec.closed)
    return out


def _timing(where: str, msg: Message, timing_def: object) -> tuple[Timing, float | None]:
    attrs = msg.dbc.attributes if msg.dbc else {}
    value: object = None
    if "CdrprTiming" in attrs:
        value = attrs["CdrprTiming"].value
    elif timing_def is not None:
        value = getattr(timing_def, "default_value", None)
    if isinstance(value, int) and timing_def is not None:
        choices = getattr(timing_def, "choices", None) or []
        value = choices[value] if 0 <= value < len(choices) else value
    if value is None:
        value = Timing.PER_CYCLE.value
    try:
        timing = Timing(value)
    except ValueError:
        raise FrameMapError(f"{where}: CdrprTiming must be PerCycle, Periodic or OnEvent, "
                            f"got {value!r}") from None
    if timing is Timing.PERIODIC:
        if not msg.cycle_time or msg.cycle_time <= 0:
            raise FrameMapError(f"{where}: a Periodic frame needs GenMsgCycleTime > 0 ms")
        return timing, msg.cycle_time / 1000.0
    return timing, None


def _check_complete(p: Path, frames: list[FrameInfo], controller: int) -> None:
    count = {k: 0 for k in FrameKind}
    for f in frames:
        count[f.kind] += 1
    for kind in (FrameKind.ENCODER, FrameKind.TENSION, FrameKind.DRIVE_CMD,
                 FrameKind.DRIVE_STATUS):
        idx = sorted(f.index for f in frames if f.kind is kind)
        if idx != list(range(N_DEVICES)):
            raise FrameMapError(f"{p}: needs {kind.name}_1..{N_DEVICES} exactly once each, "
                                f"got indices {[i + 1 for i in idx]}")
    if count[FrameKind.SYNC] != 1:
        raise FrameMapError(f"{p}: needs exactly one SYNC message, got {count[FrameKind.SYNC]}")
    hb = {f.node_id for f in frames if f.kind is FrameKind.HEARTBEAT}
    em = {f.node_id for f in frames if f.kind is FrameKind.EMCY}
    nodes = {f.node_id for f in frames if f.kind in _DEV_NODE_PREFIX} | {controller}
    for what, have in (("HEARTBEAT", hb), ("EMCY", em)):
        missing = sorted(nodes - have)
        if missing:
            raise FrameMapError(f"{p}: no {what} frame for node(s) "
                                f"{', '.join(f'0x{n:02X}' for n in missing)}")
    for f in frames:
        if f.kind is FrameKind.SYNC and f.timing is not Timing.PER_CYCLE:
            raise FrameMapError(f"{p}: SYNC must be PerCycle")
