"""Commissioning a CANopen network against its configuration (``cdrpr commission``).

The master's steps, in order (CiA 301 boot-up of a network, CiA 402 for the drives):

1. NMT reset communication to every node; wait for every configured node's boot-up message
   within ``boot_timeout_s`` (a node that does not boot is absent: wrong id, wrong bit rate,
   no power, no termination);
2. NMT enter pre-operational (a node that starts by itself must not send PDOs while its
   mapping changes);
3. per node over SDO: device type 0x1000 and identity 0x1018:1 / 0x1018:2 against the config
   (a node that differs is left untouched: it is not the device the config describes);
   heartbeat producer 0x1017, consumer 0x1016:1 (the controller's heartbeat), SYNC 0x1005 /
   0x1006 / 0x1019; every configured PDO written
   as CiA 301 asks (COB-ID invalid, mapping count 0, entries, count, transmission type,
   inhibit time, event timer, COB-ID valid) and every other PDO of the EDS disabled; drives:
   0x6502 bit of the mode, 0x6060 and its echo 0x6061, interpolation period 0x60C2 = the SYNC
   period, max torque 0x6072 = ``canopen.devices.drive.max_torque_permille`` where the key is
   set (the drive itself then clamps its torque, whatever the software sends), rated torque
   0x6076 read. Every write is read back;
4. every node's heartbeat within the consumer time, in PRE-OPERATIONAL.

The nodes are left in PRE-OPERATIONAL: starting them is the controller's (the cyclic path).
A problem names the node and the object that differs.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import can
import canopen
from canopen.objectdictionary import ObjectDictionary
from canopen.sdo import SdoAbortedError, SdoCommunicationError, SdoVariable
from cdrpr.drivers.canopen_config import CanopenConfig, DeviceRole, PdoConfig
from cdrpr.drivers.device_ranges import MAX_TORQUE
from cdrpr.drivers.heartbeat import HeartbeatConsumer

NMT_PRE_OPERATIONAL = 0x80
NMT_RESET_COMMUNICATION = 0x82
PRE_OPERATIONAL = 127
COB_ID_INVALID = 0x80000000
_MODE_ECHO_S = 0.1                 # how long a drive may take to show its new mode in 0x6061


class NodeProblem(Exception):
    """A node is not as configured (the message names the object)."""


@dataclass
class NodeReport:
    node_id: int
    role: str
    device_type: int | None = None
    vendor_id: int | None = None
    product_code: int | None = None
    problem: str | None = None
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.problem is None

    def to_dict(self) -> dict[str, Any]:
        return {"node_id": self.node_id, "role": self.role, "device_type": self.device_type,
                "vendor_id": self.vendor_id, "product_code": self.product_code,
                "ok": self.ok, "problem": self.problem, **self.details}


@dataclass
class CommissionReport:
    nodes: list[NodeReport]
    seconds: float

    @property
    def ok(self) -> bool:
        return all(n.ok for n in self.nodes)

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "seconds": round(self.seconds, 3),
                "nodes": [n.to_dict() for n in self.nodes]}


def interpolation_period(period_us: int) -> tuple[int, int]:
    """0x60C2 (value, index): period = value · 10^index s, value 1..255 (CiA 402), the
    finest index that fits."""
    for index in range(-6, 1):
        scale = 10 ** (index + 6)
        if period_us % scale == 0 and period_us // scale <= 255:
            return period_us // scale, index
    raise ValueError(f"SYNC period {period_us} µs has no exact 0x60C2 form")


class SdoNode:
    """SDO access to one node with the commissioning's error wording."""

    def __init__(self, net: canopen.Network, node_id: int, od: ObjectDictionary,
                 timeout_s: float) -> None:
        self.id = node_id
        self.remote = canopen.RemoteNode(node_id, od)
        net.add_node(self.remote)
        self.remote.sdo.RESPONSE_TIMEOUT = timeout_s
        self.remote.sdo.MAX_RETRIES = 1

    def _obj(self, index: int, sub: int) -> Any:
        obj = self.remote.sdo[index]
        return obj if isinstance(obj, SdoVariable) else obj[sub]

    @staticmethod
    @contextlib.contextmanager
    def _sdo(index: int, sub: int, request: str, doing: str) -> Iterator[None]:
        """An SDO transfer's failures as `NodeProblem`: ``request`` refused (an abort), no
        answer ``doing`` the object, an object the EDS does not have."""
        try:
            yield
        except SdoAbortedError as exc:
            raise NodeProblem(f"0x{index:04X}:{sub} {request} refused: {exc}") from None
        except SdoCommunicationError:
            raise NodeProblem(f"no SDO answer {doing} 0x{index:04X}:{sub}") from None
        except KeyError:
            raise NodeProblem(f"0x{index:04X}:{sub} is not in the node's EDS") from None

    def read(self, index: int, sub: int = 0) -> int:
        with self._sdo(index, sub, "read", "reading"):
            return int(self._obj(index, sub).raw)

    def write(self, index: int, sub: int, value: int, *, check: bool = True) -> None:
        with self._sdo(index, sub, f"= 0x{value:X}", "writing"):
            self._obj(index, sub).raw = value
        if check:
            got = self.read(index, sub)
            if got != value:
                raise NodeProblem(f"0x{index:04X}:{sub} reads 0x{got:X} after writing "
                                  f"0x{value:X}")


def _write_pdo(node: SdoNode, pdo: PdoConfig) -> None:
    comm, mapping = pdo.comm_index, pdo.map_index
    cob = pdo.cob_id(node.id)
    node.write(comm, 1, COB_ID_INVALID | cob, check=False)
    node.write(mapping, 0, 0)
    for i, e in enumerate(pdo.entries, 1):
        node.write(mapping, i, e.mapping_value)
    node.write(mapping, 0, len(pdo.entries))
    node.write(comm, 2, pdo.transmission)
    if pdo.is_tpdo:
        node.write(comm, 3, round(pdo.inhibit_ms * 10))
        node.write(comm, 5, pdo.event_ms)
    node.write(comm, 1, cob, check=False)
    got = node.read(comm, 1)
    if got & (COB_ID_INVALID | 0x7FF) != cob:
        raise NodeProblem(f"0x{comm:04X}:1 (COB-ID of {pdo.name}) reads 0x{got:08X}, wrote "
                          f"0x{cob:08X}")


def _disable_other_pdos(node: SdoNode, od: ObjectDictionary, role: DeviceRole) -> None:
    used = {p.comm_index for p in role.pdos}
    for comm in (*range(0x1400, 0x1404), *range(0x1800, 0x1804)):
        if comm in od and comm not in used:
            cob = node.read(comm, 1)
            if not cob & COB_ID_INVALID:
                node.write(comm, 1, cob | COB_ID_INVALID, check=False)


def _configure(node: SdoNode, od: ObjectDictionary, role: DeviceRole, cfg: CanopenConfig,
               rep: NodeReport) -> None:
    rep.device_type = node.read(0x1000)
    rep.vendor_id = node.read(0x1018, 1)
    rep.product_code = node.read(0x1018, 2)
    if rep.device_type != role.device_type:
        raise NodeProblem(f"device type 0x1000 is 0x{rep.device_type:08X}, configured "
                          f"0x{role.device_type:08X} ({role.role})")
    if rep.vendor_id != role.vendor_id:
        raise NodeProblem(f"identity 0x1018:1 vendor id is 0x{rep.vendor_id:08X}, configured "
                          f"0x{role.vendor_id:08X}")
    if rep.product_code != role.product_code:
        raise NodeProblem(f"identity 0x1018:2 product code is 0x{rep.product_code:08X}, "
                          f"configured 0x{role.product_code:08X}")
    node.write(0x1017, 0, cfg.heartbeat_producer_ms)
    if 0x1016 in od:    # the node watches the controller's heartbeat (CanopenHardware's)
        node.write(0x1016, 1, (cfg.controller_node_id << 16) | cfg.heartbeat_consumer_ms)
    node.write(0x1005, 0, 0x80)
    node.write(0x1006, 0, cfg.sync_period_us)
    if 0x1019 in od:
        node.write(0x1019, 0, cfg.sync_counter_overflow)
    elif cfg.sync_counter_overflow:
        raise NodeProblem("0x1019 (SYNC counter overflow) is not in the node's EDS but "
                          "canopen.sync_counter_overflow is set")
    _disable_other_pdos(node, od, role)
    for pdo in role.pdos:
        _write_pdo(node, pdo)
    if role.mode is not None:
        supported = node.read(0x6502)
        if 1 <= role.mode <= 32 and not supported >> (role.mode - 1) & 1:
            raise NodeProblem(f"0x6502 supported drive modes 0x{supported:08X} lack mode "
                              f"{role.mode}")
        node.write(0x6060, 0, role.mode, check=False)
        deadline = time.monotonic() + _MODE_ECHO_S
        while (shown := node.read(0x6061)) != role.mode and time.monotonic() < deadline:
            time.sleep(0.005)
        if shown != role.mode:
            raise NodeProblem(f"0x6061 mode display is {shown} after 0x6060 = {role.mode}")
        if 0x60C2 in od:
            value, index = interpolation_period(cfg.sync_period_us)
            node.write(0x60C2, 1, value)
            node.write(0x60C2, 2, index)
        if role.max_torque_permille is not None:
            _write_max_torque(node, od, role.max_torque_permille)
        rep.details["rated_torque_mNm"] = node.read(0x6076)


def _write_max_torque(node: SdoNode, od: ObjectDictionary, permille: int) -> None:
    """0x6072 (max torque, ‰ of the rated torque) written and read back."""
    key = "canopen.devices.drive.max_torque_permille"
    if MAX_TORQUE not in od:
        raise NodeProblem(f"0x6072 (max torque) is not in the drive's EDS but {key} is set")
    node.write(MAX_TORQUE, 0, permille, check=False)
    got = node.read(MAX_TORQUE)
    if got != permille:
        raise NodeProblem(f"0x6072 (max torque) reads {got} ‰ after writing {permille} ‰ "
                          f"({key})")


def commission(bus: can.BusABC, cfg: CanopenConfig, *,
               boot_timeout_s: float | None = None,
               progress: Callable[[str], None] | None = None) -> CommissionReport:
    """Commission every configured node on ``bus`` (see the module docstring); the bus stays
    open (it is the caller's)."""
    t0 = time.monotonic()
    nodes = cfg.nodes()
    hb = HeartbeatConsumer([n for n, _ in nodes], cfg.heartbeat_consumer_ms / 1000.0)
    net = canopen.Network(bus)
    net.connect()
    net.notifier.add_listener(hb)
    reports = {n: NodeReport(n, r.role) for n, r in nodes}
    try:
        hb.restart()
        net.send_message(0x000, [NMT_RESET_COMMUNICATION, 0])
        timeout = cfg.boot_timeout_s if boot_timeout_s is None else boot_timeout_s
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and any(hb.boot_ups(n) == 0 for n, _ in nodes):
            time.sleep(0.01)
        net.send_message(0x000, [NMT_PRE_OPERATIONAL, 0])
        ods: dict[str, ObjectDictionary] = {}
        for n, role in nodes:
            rep = reports[n]
            if hb.boot_ups(n) == 0:
                rep.problem = (f"no boot-up within {timeout:g} s of NMT reset communication "
                               "(absent: node id, bit rate, power, termination)")
                continue
            if role.role not in ods:
                ods[role.role] = role.object_dictionary(n)
            if progress is not None:
                progress(f"node 0x{n:02X} ({role.role})")
            try:
                _configure(SdoNode(net, n, ods[role.role], cfg.sdo_timeout_s), ods[role.role],
                           role, cfg, rep)
            except NodeProblem as exc:
                rep.problem = str(exc)
        # every node that is fine so far must now heartbeat within the consumer time (done
        # as soon as each has sent one since its configuration ended)
        configured = time.monotonic()
        wait_until = configured + hb.consumer_s
        fine = [n for n, _ in nodes if reports[n].ok]
        while time.monotonic() < wait_until and not hb.heard_since(configured, fine):
            time.sleep(0.01)
        late = set(hb.missing())
        for n, _ in nodes:
            rep = reports[n]
            state = hb.state(n)
            rep.details["nmt_state"] = state
            if not rep.ok:
                continue
            if n in late:
                rep.problem = (f"no heartbeat for {hb.consumer_s * 1000:g} ms (0x1017 = "
                               f"{cfg.heartbeat_producer_ms} ms)")
            elif state != PRE_OPERATIONAL:
                rep.problem = f"heartbeat says NMT state {state}, not pre-operational (127)"
    finally:
        net.notifier.stop(net.NOTIFIER_SHUTDOWN_TIMEOUT)
    return CommissionReport([reports[n] for n, _ in nodes], time.monotonic() - t0)
