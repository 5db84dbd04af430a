"""The YAML section ``canopen:`` — the rig's CANopen network as configuration.

Per device role (``drive``, ``encoder``, ``tension``): the EDS file (a vendor's replaces the
shipped one), the expected device type (0x1000) and identity (0x1018:1 vendor id, 0x1018:2
product code), the node ids, one per cable (winch i = position i in the list; m entries, m
the robot's cable count) and the PDO set the master writes at commissioning (which objects
in which PDO, transmission type, inhibit time, event timer); the drive's mode of operation
(0x6060); the devices' ranges where the EDS cannot say them (the load cell's full scale, the
drive's rated torque and the amplifier's decimal digits as they are set in the devices:
drivers/device_ranges.py checks the robot's limits against them when the file is read, and
commissioning checks the nodes against them). Network-wide: SYNC period (0x1006), SYNC
counter overflow (0x1019), heartbeat producer time of every node (0x1017) and the consumer
time after which the master calls a node's heartbeat missing.

Every PDO entry is checked against the role's EDS when the file is read: the object exists,
may be mapped, an RPDO's object is writable, at most 64 bits per PDO. docs/can.md shows the
shipped PDO set and its bus budget (`drivers.budget.canopen_budget`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import canopen
from canopen.objectdictionary import ObjectDictionary, ODVariable
from cdrpr.config import DEFAULT_CONFIG, config_path
from cdrpr.config import schema as s
from cdrpr.config.robot import cable_count, parse_robot_config
from cdrpr.config.schema import ConfigError

SECTION = "canopen"
ROLES = ("drive", "encoder", "tension")
TT_EVENT = (254, 255)              # event-driven transmission types
_KEYS = frozenset({"sync_period_us", "sync_counter_overflow", "heartbeat_producer_ms",
                   "heartbeat_consumer_ms", "boot_timeout_s", "sdo_timeout_s",
                   "emulator_autostart", "controller_node_id", "devices"})
_ROLE_KEYS = frozenset({"eds", "device_type", "vendor_id", "product_code", "nodes", "pdos",
                        "mode", "range", "rated_torque_nm", "max_torque_permille",
                        "full_scale_n", "decimals"})
_ROLE_ONLY = {"rated_torque_nm": "drive", "max_torque_permille": "drive",
              "full_scale_n": "tension", "decimals": "tension"}
_PDO_KEYS = frozenset({"map", "transmission", "inhibit_ms", "event_ms"})
_PDO_RE = re.compile(r"^(?P<dir>rpdo|tpdo)(?P<n>[1-4])$")
_ENTRY_RE = re.compile(r"^\s*(0x[0-9A-Fa-f]{1,4}|\d+)\s*(?::\s*(0x[0-9A-Fa-f]{1,2}|\d+))?\s*$")


@dataclass(frozen=True)
class PdoEntry:
    index: int
    subindex: int
    bits: int

    @property
    def mapping_value(self) -> int:
        """The 32-bit value of a mapping parameter sub-index (0x1600:n / 0x1A00:n)."""
        return (self.index << 16) | (self.subindex << 8) | self.bits

    def __str__(self) -> str:
        return f"0x{self.index:04X}:{self.subindex}"


@dataclass(frozen=True)
class PdoConfig:
    """One PDO as the master configures it."""

    name: str                      # "rpdo1" .. "tpdo4"
    entries: tuple[PdoEntry, ...]
    transmission: int              # 0x1400/0x1800 sub 2: 1..240 every n-th SYNC, 254/255 event
    inhibit_ms: float = 0.0        # TPDO 0x1800:3 (100 µs units on the wire)
    event_ms: int = 0              # TPDO 0x1800:5

    @property
    def is_tpdo(self) -> bool:
        return self.name.startswith("tpdo")

    @property
    def number(self) -> int:
        return int(self.name[4])

    @property
    def comm_index(self) -> int:
        return (0x1800 if self.is_tpdo else 0x1400) + self.number - 1

    @property
    def map_index(self) -> int:
        return self.comm_index + 0x200

    def cob_id(self, node_id: int) -> int:
        """The CiA 301 pre-defined connection set COB-ID of this PDO on ``node_id``."""
        base = 0x180 if self.is_tpdo else 0x200
        return base + 0x100 * (self.number - 1) + node_id

    @property
    def length(self) -> int:
        """Data bytes of the frame."""
        return (sum(e.bits for e in self.entries) + 7) // 8


@dataclass(frozen=True)
class DeviceRole:
    role: str
    eds: Path
    device_type: int
    vendor_id: int
    product_code: int
    nodes: tuple[int, ...]
    pdos: tuple[PdoConfig, ...]
    mode: int | None               # 0x6060 written at commissioning (drives)
    range: tuple[float, float] | None = None   # a reading outside is rejected (physical units)
    rated_torque_nm: float | None = None   # drive: 0x6076 expected (None: the EDS default)
    max_torque_permille: int | None = None  # drive: 0x6072 as set in the drive (‰ of rated)
    full_scale_n: float | None = None      # tension: the load cell's rated capacity
    decimals: int | None = None            # tension: 0x6132:n expected (None: the EDS default)

    def object_dictionary(self, node_id: int) -> ObjectDictionary:
        """The role's EDS read for ``node_id`` ($NODEID resolved)."""
        return canopen.import_od(str(self.eds), node_id)


@dataclass(frozen=True)
class CanopenConfig:
    roles: Mapping[str, DeviceRole]
    sync_period_us: int
    sync_counter_overflow: int
    heartbeat_producer_ms: int
    heartbeat_consumer_ms: int
    boot_timeout_s: float
    sdo_timeout_s: float
    emulator_autostart: bool
    controller_node_id: int = 0x7F     # the master's heartbeat 0x700 + id, the nodes' 0x1016

    def nodes(self) -> tuple[tuple[int, DeviceRole], ...]:
        """Every configured node with its role, by node id."""
        return tuple(sorted(((n, r) for r in self.roles.values() for n in r.nodes),
                            key=lambda x: x[0]))


def _hex_or_int(value: Any, where: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where}: must be an integer (e.g. 0x{lo:X}), got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(f"{where}: must be in 0x{lo:X}..0x{hi:X}, got 0x{value:X}")
    return value


def _entry(value: Any, where: str, od: ObjectDictionary, rpdo: bool, role: str) -> PdoEntry:
    if isinstance(value, int) and not isinstance(value, bool):
        index, sub = value, 0
    elif isinstance(value, str) and (m := _ENTRY_RE.match(value)):
        index = int(m[1], 0)
        sub = int(m[2], 0) if m[2] else 0
    else:
        raise ConfigError(f"{where}: must be an object 0xIIII or 0xIIII:S, got {value!r}")
    if index not in od:
        raise ConfigError(f"{where}: object 0x{index:04X} is not in the {role} EDS")
    obj = od[index]
    if not isinstance(obj, ODVariable):
        if sub == 0 or sub not in obj:
            raise ConfigError(f"{where}: 0x{index:04X} has no sub-index {sub} "
                              "(write 0xIIII:S)")
        obj = obj[sub]
    elif sub != 0:
        raise ConfigError(f"{where}: 0x{index:04X} is a variable, sub-index must be 0")
    if not obj.pdo_mappable:
        raise ConfigError(f"{where}: 0x{index:04X}:{sub} ({obj.name}) may not be mapped to "
                          f"a PDO (the {role} EDS says PDOMapping=0)")
    if rpdo and not obj.writable:
        raise ConfigError(f"{where}: 0x{index:04X}:{sub} ({obj.name}) is read-only: it "
                          "cannot be received in an RPDO")
    return PdoEntry(index, sub, len(obj))


def _pdo(name: str, sec: Any, where: str, od: ObjectDictionary, role: str) -> PdoConfig:
    if not _PDO_RE.match(name):
        raise ConfigError(f"{where}: PDO names are rpdo1..rpdo4 and tpdo1..tpdo4")
    if not isinstance(sec, Mapping):
        raise ConfigError(f"{where}: must be a mapping {{map, transmission}}")
    s.reject_unknown(sec, _PDO_KEYS, where)
    rpdo = name.startswith("rpdo")
    comm = (0x1400 if rpdo else 0x1800) + int(name[4]) - 1
    if comm not in od or comm + 0x200 not in od:
        raise ConfigError(f"{where}: the {role} EDS has no {name} (0x{comm:04X} / "
                          f"0x{comm + 0x200:04X})")
    items = sec.get("map")
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{s.join(where, 'map')}: must be a non-empty list of objects")
    entries = tuple(_entry(v, s.join(s.join(where, "map"), i), od, rpdo, role)
                    for i, v in enumerate(items))
    bits = sum(e.bits for e in entries)
    if bits > 64:
        raise ConfigError(f"{s.join(where, 'map')}: {bits} bits mapped, a classical CAN PDO "
                          "carries at most 64")
    tt = s.integer(sec, "transmission", where, min=0, max=255)
    if not (1 <= tt <= 240 or tt in TT_EVENT):
        raise ConfigError(f"{s.join(where, 'transmission')}: use 1..240 (every n-th SYNC) "
                          f"or 254/255 (event driven), got {tt}")
    inhibit = 0.0
    event = 0
    if not rpdo:
        inhibit = s.number(sec, "inhibit_ms", where, default=0.0, min=0.0, max=6553.5)
        event = s.integer(sec, "event_ms", where, default=0, min=0, max=65535)
        if tt in TT_EVENT and inhibit <= 0:
            raise ConfigError(f"{s.join(where, 'inhibit_ms')}: an event-driven TPDO needs an "
                              "inhibit time > 0 (it bounds the worst-case bus load)")
        if abs(inhibit * 10 - round(inhibit * 10)) > 1e-9:
            raise ConfigError(f"{s.join(where, 'inhibit_ms')}: must be a multiple of 0.1 ms "
                              f"(0x1800:3 counts 100 µs), got {inhibit}")
    else:
        for key in ("inhibit_ms", "event_ms"):
            if key in sec:
                raise ConfigError(f"{s.join(where, key)}: only a TPDO has {key}")
    return PdoConfig(name, entries, tt, inhibit, event)


def _eds_path(value: str, where: str, base_dir: Path | None) -> Path:
    p = Path(value)
    if not p.is_absolute():
        local = (base_dir / p) if base_dir is not None else p
        p = local if local.is_file() else config_path(value)
    if not p.is_file():
        raise ConfigError(f"{where}: EDS file not found: {value}")
    return p


def _role(role: str, sec: Any, where: str, base_dir: Path | None, n_winches: int | None
          ) -> DeviceRole:
    if not isinstance(sec, Mapping):
        raise ConfigError(f"{where}: must be a mapping")
    s.reject_unknown(sec, _ROLE_KEYS, where)
    eds = _eds_path(s.string(sec, "eds", where), s.join(where, "eds"), base_dir)
    listed = sec.get("nodes")
    if isinstance(listed, list) and n_winches is not None and len(listed) != n_winches:
        raise ConfigError(f"{where}.nodes: must have {n_winches} entries (one per cable of "
                          f"robot.base_anchors), got {len(listed)}")
    nodes = s.int_list(sec, "nodes", where, len(listed) if isinstance(listed, list) else 0,
                       min=1, max=127)
    try:
        od = canopen.import_od(str(eds), nodes[0])
    except Exception as exc:  # the library raises many kinds on a malformed file
        raise ConfigError(f"{s.join(where, 'eds')}: {eds}: not a readable EDS ({exc})") from None
    for index in (0x1000, 0x1017, 0x1018):
        if index not in od:
            raise ConfigError(f"{s.join(where, 'eds')}: {eds} lacks object 0x{index:04X}")
    dtype = _hex_or_int(sec.get("device_type"), s.join(where, "device_type"), 0, 0xFFFFFFFF)
    vendor = _hex_or_int(sec.get("vendor_id"), s.join(where, "vendor_id"), 0, 0xFFFFFFFF)
    product = _hex_or_int(sec.get("product_code"), s.join(where, "product_code"), 0,
                          0xFFFFFFFF)
    psec = s.section(sec, "pdos", where, default={})
    pdos = tuple(_pdo(str(k), v, s.join(s.join(where, "pdos"), str(k)), od, role)
                 for k, v in psec.items())
    mode = None
    if sec.get("mode") is not None:
        mode = s.integer(sec, "mode", where, min=-128, max=127)
        if 0x6060 not in od:
            raise ConfigError(f"{s.join(where, 'mode')}: the {role} EDS has no 0x6060 "
                              "(modes of operation)")
    span = None
    if sec.get("range") is not None:
        lo_hi = s.array(sec, "range", where, (2,))
        if not lo_hi[0] < lo_hi[1]:
            raise ConfigError(f"{s.join(where, 'range')}: must be [low, high] with low < high, "
                              f"got {list(lo_hi)}")
        span = (float(lo_hi[0]), float(lo_hi[1]))
    for key, owner in _ROLE_ONLY.items():
        if key in sec and role != owner:
            raise ConfigError(f"{s.join(where, key)}: only canopen.devices.{owner} has {key}")
    rated = (s.number(sec, "rated_torque_nm", where, min=0.0, min_exclusive=True)
             if "rated_torque_nm" in sec else None)
    full = (s.number(sec, "full_scale_n", where, min=0.0, min_exclusive=True)
            if "full_scale_n" in sec else None)
    peak = (s.integer(sec, "max_torque_permille", where, min=1, max=32767)
            if "max_torque_permille" in sec else None)
    digits = s.integer(sec, "decimals", where, min=0, max=9) if "decimals" in sec else None
    return DeviceRole(role, eds, dtype, vendor, product, nodes, pdos, mode, span,
                      rated_torque_nm=rated, max_torque_permille=peak, full_scale_n=full,
                      decimals=digits)


def canopen_config_of(doc: Mapping[str, Any], base_dir: Path | None = None) -> CanopenConfig:
    """The ``canopen`` section of a whole config document; a document without one gets the
    shipped prototype's. Read on
    demand by the commands that need it (reading three EDS files costs ~0.1 s)."""
    if doc.get(SECTION) is None:
        shipped = config_path(DEFAULT_CONFIG)
        doc, base_dir = s.load_yaml(shipped), shipped.parent
    cfg = parse_canopen_config(doc, base_dir)
    if isinstance(doc.get("robot"), Mapping):
        # the devices' ranges against the robot's limits (a late import: device_ranges
        # reads the cyclic layout, which is built from this module's types)
        from cdrpr.drivers.device_ranges import check_config_ranges

        check_config_ranges(cfg, parse_robot_config(doc))
    return cfg


def parse_canopen_config(doc: Mapping[str, Any], base_dir: Path | None = None
                         ) -> CanopenConfig:
    """Parse the ``canopen`` section; a relative ``eds`` path is looked up next to the config
    file, then among the shipped files."""
    sec = s.section(doc, SECTION)
    s.reject_unknown(sec, _KEYS, SECTION)
    devs = s.section(sec, "devices", SECTION)
    s.reject_unknown(devs, frozenset(ROLES), s.join(SECTION, "devices"))
    roles: dict[str, DeviceRole] = {}
    # m from the robot; without a robot section the roles' lists must agree with each other
    n_winches = cable_count(doc["robot"]) if isinstance(doc.get("robot"), Mapping) else None
    for role in ROLES:
        if role not in devs:
            raise ConfigError(f"{SECTION}.devices.{role}: missing (roles: {', '.join(ROLES)})")
        roles[role] = _role(role, devs[role], f"{SECTION}.devices.{role}", base_dir, n_winches)
        n_winches = len(roles[role].nodes)
    seen: dict[int, str] = {}
    for r in roles.values():
        for n in r.nodes:
            if n in seen:
                raise ConfigError(f"{SECTION}.devices.{r.role}.nodes: node 0x{n:02X} is also "
                                  f"a {seen[n]}")
            seen[n] = r.role
    overflow = s.integer(sec, "sync_counter_overflow", SECTION, default=0, min=0, max=240)
    if overflow == 1:
        raise ConfigError(f"{SECTION}.sync_counter_overflow: 0 (no counter) or 2..240, got 1")
    producer = s.integer(sec, "heartbeat_producer_ms", SECTION, min=1, max=65535)
    consumer = s.integer(sec, "heartbeat_consumer_ms", SECTION, min=1, max=65535)
    if consumer <= producer:
        raise ConfigError(f"{SECTION}.heartbeat_consumer_ms: must exceed "
                          f"heartbeat_producer_ms ({producer}), got {consumer}")
    controller = s.integer(sec, "controller_node_id", SECTION, default=0x7F, min=1, max=127)
    if controller in seen:
        raise ConfigError(f"{SECTION}.controller_node_id: 0x{controller:02X} is also a "
                          f"{seen[controller]}")
    return CanopenConfig(
        roles=roles,
        sync_period_us=s.integer(sec, "sync_period_us", SECTION, min=1, max=0xFFFFFFFF),
        sync_counter_overflow=overflow,
        heartbeat_producer_ms=producer,
        heartbeat_consumer_ms=consumer,
        boot_timeout_s=s.number(sec, "boot_timeout_s", SECTION, default=2.0, min=0.0,
                                min_exclusive=True),
        sdo_timeout_s=s.number(sec, "sdo_timeout_s", SECTION, default=0.3, min=0.0,
                               min_exclusive=True),
        emulator_autostart=s.boolean(sec, "emulator_autostart", SECTION, default=True),
        controller_node_id=controller)
