"""The controller's cyclic layout: where each value of a cycle sits in the configured PDO set.

Built once from the ``canopen:`` section (`drivers.canopen_config`) and the roles' EDS data
types, before any frame is seen. Per winch i (position i of each role's ``nodes``):

- the encoder TPDO that carries the position value 0x6004 (CiA 406),
- the tension sensor TPDO that carries an AI process value 0x9130:n (CiA 404; its decimal
  digits are 0x6132:n, its unit 0x6131:n),
- the drive TPDO that carries the statusword 0x6041 (CiA 402; torque actual 0x6077 if mapped),
- the drive RPDO that carries exactly the controlword 0x6040 and the target torque 0x6071.

Each becomes a `PdoFrame`: COB-ID, exact length and the little-endian `struct` format of all
its entries (CANopen PDOs are Intel byte order, entries packed in mapping order), with the
tuple position of every object the controller reads or writes. A layout the controller cannot
run on (a value not mapped, a sensor PDO not sent every SYNC, an entry that is not whole
bytes, a data type without a fixed-size integer form) is a `ConfigError` naming the key.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from canopen.objectdictionary import ObjectDictionary, ODVariable
from cdrpr.config.schema import ConfigError
from cdrpr.drivers.canopen_config import CanopenConfig, DeviceRole, PdoConfig

ENCODER_POSITION = 0x6004
ENCODER_PRESET = 0x6003
AI_PROCESS_VALUE = 0x9130
AI_UNIT = 0x6131
AI_DECIMALS = 0x6132
CONTROLWORD, STATUSWORD = 0x6040, 0x6041
TARGET_TORQUE, TORQUE_ACTUAL, RATED_TORQUE = 0x6071, 0x6077, 0x6076

# CiA 301 data types (EDS DataType) with a struct code
_STRUCT_CODES = {0x02: "b", 0x03: "h", 0x04: "i", 0x05: "B", 0x06: "H", 0x07: "I",
                 0x15: "q", 0x1B: "Q"}
_NAMES = {"drive": "drive", "encoder": "encoder", "tension": "tension sensor"}


@dataclass(frozen=True)
class PdoFrame:
    """One configured PDO of one node, as the cyclic codecs see it."""

    cob_id: int
    node_id: int
    role: str
    winch: int                          # 0-based
    pdo: str                            # "tpdo1", "rpdo1", ...
    fmt: str                            # struct format of every entry, e.g. "<Hh"
    objects: tuple[tuple[int, int], ...]   # (index, sub-index) of each entry, in order

    @property
    def length(self) -> int:
        return struct.calcsize(self.fmt)

    def position(self, index: int, sub: int = 0) -> int:
        """The tuple position of object ``index:sub`` (-1: not mapped here)."""
        key = (index, sub)
        return self.objects.index(key) if key in self.objects else -1

    def code(self, index: int, sub: int = 0) -> str:
        """The struct code of object ``index:sub`` ("I", "h", ...)."""
        return self.fmt[1 + self.position(index, sub)]


@dataclass(frozen=True)
class PdoLayout:
    """Every cyclic PDO of the configured network, per winch (lists of length m)."""

    encoders: tuple[PdoFrame, ...]
    tensions: tuple[PdoFrame, ...]
    statuses: tuple[PdoFrame, ...]
    commands: tuple[PdoFrame, ...]
    others: tuple[PdoFrame, ...]        # configured TPDOs the controller does not read
    tension_channel: int                # n of 0x9130:n (decimals 0x6132:n, unit 0x6131:n)
    node_names: dict[int, str]          # node id -> "drive 3", ...; the controller too
    heartbeat_nodes: tuple[int, ...]    # every configured node, by id
    controller_node_id: int
    sync_counter_overflow: int          # 0: empty SYNC; else a counter 1..overflow

    @property
    def n(self) -> int:
        return len(self.encoders)


def _fmt(pdo: PdoConfig, od: ObjectDictionary, where: str) -> str:
    codes = []
    for e in pdo.entries:
        obj = od[e.index]
        var = obj if isinstance(obj, ODVariable) else obj[e.subindex]
        code = _STRUCT_CODES.get(var.data_type)
        if code is None or struct.calcsize(code) * 8 != e.bits:
            raise ConfigError(f"{where}: {e} ({var.name}) has data type 0x{var.data_type:02X}, "
                              "not an integer of 8/16/32/64 bits the cyclic codecs pack")
        codes.append(code)
    return "<" + "".join(codes)


def _frames(role: DeviceRole, od: ObjectDictionary, pdo: PdoConfig) -> list[PdoFrame]:
    where = f"canopen.devices.{role.role}.pdos.{pdo.name}"
    fmt = _fmt(pdo, od, where)
    objects = tuple((e.index, e.subindex) for e in pdo.entries)
    return [PdoFrame(pdo.cob_id(n), n, role.role, i, pdo.name, fmt, objects)
            for i, n in enumerate(role.nodes)]


def _carrying(role: DeviceRole, tpdo: bool, index: int) -> PdoConfig | None:
    for pdo in role.pdos:
        if pdo.is_tpdo == tpdo and any(e.index == index for e in pdo.entries):
            return pdo
    return None


def _sensor_pdo(role: DeviceRole, index: int, what: str) -> PdoConfig:
    pdo = _carrying(role, True, index)
    where = f"canopen.devices.{role.role}.pdos"
    if pdo is None:
        raise ConfigError(f"{where}: no TPDO maps 0x{index:04X} ({what}): the controller "
                          "reads it every cycle")
    if pdo.transmission != 1:
        raise ConfigError(f"{where}.{pdo.name}.transmission: the {what} must come every SYNC "
                          f"(1), got {pdo.transmission}")
    return pdo


def build_layout(cfg: CanopenConfig) -> PdoLayout:
    """The cyclic layout of ``cfg`` (see the module docstring)."""
    drive, enc, ten = cfg.roles["drive"], cfg.roles["encoder"], cfg.roles["tension"]
    m = len(drive.nodes)
    for role in (enc, ten):
        if len(role.nodes) != m:
            raise ConfigError(f"canopen.devices.{role.role}.nodes: {len(role.nodes)} nodes, "
                              f"the drives have {m} (one of each per winch)")
    ods = {r.role: r.object_dictionary(r.nodes[0]) for r in (drive, enc, ten)}
    used: set[tuple[str, str]] = set()

    def frames(role: DeviceRole, pdo: PdoConfig) -> tuple[PdoFrame, ...]:
        used.add((role.role, pdo.name))
        return tuple(_frames(role, ods[role.role], pdo))

    encoders = frames(enc, _sensor_pdo(enc, ENCODER_POSITION, "position value"))
    ten_pdo = _sensor_pdo(ten, AI_PROCESS_VALUE, "AI process value")
    channel = next(e.subindex for e in ten_pdo.entries if e.index == AI_PROCESS_VALUE)
    tensions = frames(ten, ten_pdo)
    status_pdo = _carrying(drive, True, STATUSWORD)
    if status_pdo is None:
        raise ConfigError("canopen.devices.drive.pdos: no TPDO maps 0x6041 (statusword): the "
                          "controller follows the drive's state from it")
    statuses = frames(drive, status_pdo)
    cmd_pdo = _carrying(drive, False, CONTROLWORD)
    objs = set() if cmd_pdo is None else {(e.index, e.subindex) for e in cmd_pdo.entries}
    if cmd_pdo is None or objs != {(CONTROLWORD, 0), (TARGET_TORQUE, 0)}:
        raise ConfigError("canopen.devices.drive.pdos: one RPDO must map exactly 0x6040 "
                          "(controlword) and 0x6071 (target torque)")
    if cmd_pdo.transmission > 240:
        raise ConfigError(f"canopen.devices.drive.pdos.{cmd_pdo.name}.transmission: the "
                          "command must act on SYNC (1..240)")
    commands = frames(drive, cmd_pdo)
    others = tuple(f for r in (drive, enc, ten) for p in r.pdos
                   if p.is_tpdo and (r.role, p.name) not in used
                   for f in _frames(r, ods[r.role], p))
    names = {n: f"{_NAMES[r.role]} {i + 1}" for r in (drive, enc, ten)
             for i, n in enumerate(r.nodes)}
    names[cfg.controller_node_id] = "controller"
    return PdoLayout(encoders, tensions, statuses, commands, others, channel, names,
                     tuple(n for n, _ in cfg.nodes()), cfg.controller_node_id,
                     cfg.sync_counter_overflow)
