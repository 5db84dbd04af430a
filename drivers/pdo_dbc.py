"""A DBC of the configured CANopen network, for `cantools monitor` and `cantools decode`
(``cdrpr can-map --write-dbc FILE``).

Built from the ``canopen`` section and the roles' EDS files, so it describes the PDOs the
commissioning writes, not a fixed frame map: one message per configured PDO and node (COB-ID
of CiA 301's pre-defined connection set, the mapped objects in mapping order, little endian),
one signal per mapped object with its EDS data type and the profile's scaling:

- CiA 402 statusword 0x6041 as its bits (ready to switch on … internal limit active), the
  controlword 0x6040 with the device-control commands as a value table, target torque 0x6071
  and torque actual 0x6077 in ‰ of the motor rated torque 0x6076 (the EDS value in the
  comment; the device's own is read at commissioning);
- CiA 406 position value 0x6004 in counts (the length model is ``encoder:`` in the YAML);
- CiA 404 process value 0x9130:n scaled by 10^-decimals (0x6132:n) in the unit of 0x6131:n,
  both the EDS values (set them in the vendor's EDS if the device differs);
- any other mappable object as its raw value, named after its EDS parameter name.

Besides the PDOs: NMT, SYNC (with its counter when ``sync_counter_overflow`` is set), every
node's EMCY (error code with CiA 301 / 402 names, error register, manufacturer data) and
heartbeat (NMT state with names). The cycle time of a SYNC-driven PDO is the SYNC period
times its transmission type.
"""

from __future__ import annotations

import re
from collections import OrderedDict
from pathlib import Path

from canopen.objectdictionary import ODVariable
from canopen.objectdictionary.datatypes import SIGNED_TYPES
from cantools.database.can import Database, Message, Node, Signal
from cantools.database.conversion import BaseConversion
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import TT_EVENT, CanopenConfig, DeviceRole, PdoConfig

CONTROLLER = "CONTROLLER"
NODE_PREFIX = {"drive": "DRIVE", "encoder": "ENC", "tension": "TENS"}
NMT_STATES = OrderedDict([(0, "boot_up"), (4, "stopped"), (5, "operational"),
                          (127, "pre_operational")])
NMT_COMMANDS = OrderedDict([(0x01, "start"), (0x02, "stop"), (0x80, "enter_pre_operational"),
                            (0x81, "reset_node"), (0x82, "reset_communication")])
CONTROLWORD_COMMANDS = OrderedDict([
    (cia402.DISABLE_VOLTAGE, "disable_voltage"), (cia402.QUICK_STOP, "quick_stop"),
    (cia402.SHUTDOWN, "shutdown"), (cia402.SWITCH_ON, "switch_on_or_disable_operation"),
    (cia402.ENABLE_OPERATION, "enable_operation"), (cia402.FAULT_RESET, "fault_reset")])
#: CiA 402 statusword 0x6041: (first bit, bits, signal name)
STATUSWORD_BITS = ((0, 1, "ReadyToSwitchOn"), (1, 1, "SwitchedOn"), (2, 1, "OperationEnabled"),
                   (3, 1, "Fault"), (4, 1, "VoltageEnabled"), (5, 1, "QuickStop"),
                   (6, 1, "SwitchOnDisabled"), (7, 1, "Warning"), (8, 1, "ManufacturerBit8"),
                   (9, 1, "Remote"), (10, 1, "TargetReached"), (11, 1, "InternalLimitActive"),
                   (12, 2, "OperationModeSpecific"), (14, 2, "ManufacturerSpecific"))
#: CiA 303-2 physical units (0x6131: prefix in bits 24-31, unit in bits 16-23)
UNITS = {0x01: "m", 0x21: "N", 0x22: "Pa", 0x03: "s", 0x02: "kg"}
PREFIXES = {0x00: "", 0x03: "k", 0xFD: "m", 0xFA: "u"}
_ERRORS = OrderedDict(sorted((v, n[6:].lower()) for n, v in vars(cia402).items()
                             if n.startswith("ERROR_") and isinstance(v, int)))


def _camel(name: str) -> str:
    words = re.findall(r"[A-Za-z0-9]+", name)
    return "".join(w if w.isupper() else w[:1].upper() + w[1:] for w in words) or "Value"


def _unit(code: int) -> str | None:
    prefix, unit = code >> 24 & 0xFF, code >> 16 & 0xFF
    if unit in UNITS and prefix in PREFIXES:
        return PREFIXES[prefix] + UNITS[unit]
    return None


def _pdo_signals(role: DeviceRole, pdo: PdoConfig, node_id: int, receiver: str) -> list[Signal]:
    od = role.object_dictionary(node_id)
    out: list[Signal] = []
    start = 0
    for e in pdo.entries:
        obj = od[e.index]
        var = obj if isinstance(obj, ODVariable) else obj[e.subindex]
        signed = var.data_type in SIGNED_TYPES
        where = f"0x{e.index:04X}:{e.subindex} {var.name}"
        if e.index == 0x6041 and e.bits == 16:
            out += [Signal(name, start + first, n, receivers=[receiver],
                           comment=f"{where}, bit {first}" + (f"-{first + n - 1}" if n > 1
                                                                 else ""))
                    for first, n, name in STATUSWORD_BITS]
            start += e.bits
            continue
        conv = BaseConversion.factory()
        unit: str | None = None
        comment = where
        if e.index == 0x6040:
            conv = BaseConversion.factory(choices=CONTROLWORD_COMMANDS)
            comment += " (CiA 402 device-control commands; bit 2 quick stop is active low)"
        elif e.index in (0x6071, 0x6077):
            unit = "permille"
            rated = od[0x6076].default if 0x6076 in od else None
            comment += (" in per mille of the motor rated torque 0x6076"
                        + (f" ({rated} mN*m in the EDS)" if rated else ""))
        elif e.index == 0x6004:
            unit = "counts"
            comment += " (cable length = length_at_zero + metres_per_count * counts, YAML)"
        elif e.index == 0x9130:
            digits = od[0x6132][e.subindex].default if 0x6132 in od else 0
            conv = BaseConversion.factory(scale=10.0 ** -int(digits or 0))
            code = od[0x6131][e.subindex].default if 0x6131 in od else 0
            unit = _unit(int(code or 0))
            comment += f" x 10^-{digits} (0x6132:{e.subindex}), unit 0x{int(code or 0):08X}"
        out.append(Signal(_camel(var.name), start, e.bits, is_signed=signed, conversion=conv,
                          unit=unit, receivers=[receiver], comment=comment))
        start += e.bits
    return out


def pdo_database(cfg: CanopenConfig) -> Database:
    """The configured network as a cantools database (see the module docstring)."""
    nodes = [Node(CONTROLLER, comment="the master: NMT, SYNC, RPDOs")]
    messages = [
        Message(0x000, "NMT", 2, [
            Signal("Command", 0, 8, conversion=BaseConversion.factory(choices=NMT_COMMANDS)),
            Signal("NodeId", 8, 8, comment="0: every node")], senders=[CONTROLLER])]
    sync_signals = []
    if cfg.sync_counter_overflow:
        sync_signals.append(Signal("Counter", 0, 8, minimum=1,
                                   maximum=cfg.sync_counter_overflow,
                                   comment=f"1..{cfg.sync_counter_overflow} (0x1019)"))
    messages.append(Message(0x080, "SYNC", 1 if sync_signals else 0, sync_signals,
                            senders=[CONTROLLER],
                            cycle_time=round(cfg.sync_period_us / 1000) or None,
                            comment=f"every {cfg.sync_period_us} us (0x1006)"))
    for n, role in cfg.nodes():
        name = f"{NODE_PREFIX.get(role.role, role.role.upper())}_{role.nodes.index(n) + 1}"
        nodes.append(Node(name, comment=f"CANopen node id 0x{n:02X} ({role.role}, "
                                         f"{role.eds.name})"))
        messages.append(Message(0x080 + n, f"EMCY_{name}", 8, [
            Signal("ErrorCode", 0, 16, conversion=BaseConversion.factory(choices=_ERRORS),
                   receivers=[CONTROLLER]),
            Signal("ErrorRegister", 16, 8, receivers=[CONTROLLER], comment="0x1001"),
            Signal("ManufacturerData", 24, 40, receivers=[CONTROLLER])], senders=[name]))
        messages.append(Message(0x700 + n, f"HEARTBEAT_{name}", 1, [
            Signal("NmtState", 0, 7, conversion=BaseConversion.factory(choices=NMT_STATES),
                   receivers=[CONTROLLER]),
            Signal("Toggle", 7, 1, comment="node guarding only; 0 in a heartbeat")],
            senders=[name], cycle_time=cfg.heartbeat_producer_ms))
        for pdo in role.pdos:
            sender, receiver = (name, CONTROLLER) if pdo.is_tpdo else (CONTROLLER, name)
            tt = pdo.transmission
            if tt in TT_EVENT:
                timing = (f"on change, inhibit {pdo.inhibit_ms:g} ms"
                          + (f", at least every {pdo.event_ms} ms" if pdo.event_ms else ""))
                cycle = pdo.event_ms or None
            else:
                timing = f"every {tt} SYNC" if tt > 1 else "every SYNC"
                cycle = round(cfg.sync_period_us * tt / 1000) or None
            messages.append(Message(
                pdo.cob_id(n), f"{name}_{pdo.name.upper()}", pdo.length,
                _pdo_signals(role, pdo, n, receiver), senders=[sender], cycle_time=cycle,
                comment=f"{pdo.name.upper()} of node 0x{n:02X}, transmission type {tt}: "
                        f"{timing}"))
    messages.sort(key=lambda m: m.frame_id)
    return Database(messages=messages, nodes=nodes, version="")


def write_dbc(cfg: CanopenConfig, path: str | Path) -> Database:
    """Write `pdo_database` of ``cfg`` as a DBC file; returns the database."""
    db = pdo_database(cfg)
    Path(path).write_text(db.as_dbc_string(), encoding="cp1252")
    return db
