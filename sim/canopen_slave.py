"""The emulated prototype's 3m devices as CANopen slaves (CiA 301; CiA 402, 406, 404).

Each node serves the object dictionary of its role's EDS over SDO: a `canopen.LocalNode`
(the library's SDO server) whose live objects are read and written through callbacks —
the drive's statusword, mode, error code and torque from the winch's `Drive` state machine
(`sim.drive`, the one CiA 402 implementation), the encoder's position value and the load
cell's process value from the plant's latest readings. What the library lacks is here:

- NMT (CiA 301): power-on → boot-up message (0x700 + id, one byte 0x00) → PRE-OPERATIONAL,
  or OPERATIONAL at once with ``emulator_autostart``; start, stop, enter pre-operational,
  reset node, reset communication (the communication objects 0x1000-0x1FFF back to their EDS
  values, then a boot-up). STOPPED answers no SDO and sends no PDO.
- Heartbeat producer on the emulator's step clock at each node's 0x1017 (0 = none).
- PDOs: the communication (0x1400 / 0x1800) and mapping (0x1600 / 0x1A00) parameters are
  stored and checked as CiA 301 asks (a mapping is written with the PDO invalid, bit 31 of its
  COB-ID, and sub-index 0 at 0; every entry a mappable object; at most 64 bits). In
  OPERATIONAL a valid TPDO of transmission type n (1..240) goes out on every n-th SYNC with
  its mapped objects' values of that SYNC; types 254/255 when their content changed (looked
  at each SYNC), no sooner than the inhibit time, and at least every event timer. A valid
  RPDO is unpacked into its mapped objects (a controlword or target torque in it drives the
  CiA 402 machine at once). Each PDO is compiled into one `struct` layout when its
  parameters change (`sim.slave_pdos`). A node sends nothing on SYNC until a master mapped
  and enabled its PDOs (the shipped EDS files start every PDO invalid).
- SYNC: with a counter (one byte, 1..0x1019) or without (empty: the next cycle); the
  emulator un-wraps the counter at the nodes' 0x1019 overflow. EMCY is `sim.devices`'.
Faults: the frame faults act on the TPDOs (`sim.slave_pdos.answer_sync`; a delayed one is
held for `release_late`); ``node-absent`` (nothing sent or answered, from power-on) and
``wrong-identity`` (0x1018:2 one above the configured product code).
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from functools import lru_cache
from typing import Any

import can
import canopen
import numpy as np
from canopen.objectdictionary import ObjectDictionary, ODVariable
from canopen.sdo import SdoAbortedError
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import CanopenConfig, DeviceRole
from cdrpr.drivers.cia402 import NmtState
from cdrpr.sim.devices import Devices, heartbeat
from cdrpr.sim.slave_pdos import (
    COB_ID_INVALID,
    N_LIVE,
    Pdo,
    answer_sync,
    check_mapping,
    position_value,
    process_value,
    sensor_fast_path,
    torque_permille,
)

NMT_ID, SYNC_ID = 0x000, 0x080
NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL = 0x01, 0x02, 0x80
NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x81, 0x82
SERIAL_BASE = 0x00C0_0000          # the emulated devices' serial number: base + node id
# SDO abort codes (CiA 301): value range exceeded; command specifier not valid or unknown
ABORT_VALUE_RANGE, ABORT_COMMAND = 0x06090030, 0x05040001
ABORT_FRAME = struct.Struct("<BHBL")
_STORE_SLOTS = 8                   # a TPDO's slots for mapped objects that are not live
_NODEID_RE = re.compile(r"\+?\$NODEID\+?", re.IGNORECASE)


@lru_cache(maxsize=16)
def _object_dictionary(path: str) -> ObjectDictionary:
    """An EDS read once per process, shared by every node of its role ($NODEID-relative
    defaults are resolved per node in the node's own store)."""
    return canopen.import_od(path, None)


def _variables(od: ObjectDictionary) -> list[ODVariable]:
    objs = (od[index] for index in od.indices)
    return [v for o in objs for v in ([o] if isinstance(o, ODVariable) else o.values())]


class _Funnel:
    """What the library's SDO server sends on: one node's frames into the network's outbox."""

    def __init__(self, net: SlaveNetwork, node: EmulatedNode) -> None:
        self._net = net
        self._node = node

    def send_message(self, can_id: int, data: Any, remote: bool = False) -> None:
        self._net.send(self._node, can_id, bytes(data))


class EmulatedNode(canopen.LocalNode):
    """One emulated CANopen node (see the module docstring)."""

    def __init__(self, node_id: int, role: DeviceRole, winch: int, net: SlaveNetwork,
                 wrong_identity: bool) -> None:
        super().__init__(node_id, _object_dictionary(str(role.eds)))
        self.role = role.role
        self.winch = winch
        self.wrong_identity = wrong_identity
        self.product_code = role.product_code
        self._net = net
        self._write_callbacks.clear()      # the library's NmtSlave would start a timer thread
        self.add_read_callback(self._read)
        self.add_write_callback(self._check_write)
        self.sdo.network = _Funnel(net, self)   # type: ignore[assignment]
        od = self.object_dictionary
        self._relative = [v for v in _variables(od) if v.relative and v.default_raw]
        self.tpdos = {n: Pdo() for n in range(1, 5) if 0x1800 + n - 1 in od}
        self.rpdos = {n: Pdo() for n in range(1, 5) if 0x1400 + n - 1 in od}
        #: this SYNC's live values and mapped store objects (`sim.slave_pdos` slots)
        self.live: list[Any] = [0] * (N_LIVE + _STORE_SLOTS * len(self.tpdos))
        self.active_tpdos: tuple[Pdo, ...] = ()
        self.fast: tuple[Pdo, bool] | None = None   # `sim.slave_pdos.sensor_fast_path`
        self.preset = 0            # 0x6003 (encoder)
        self.scale = 1.0           # 10 ** 0x6132:1 (tension sensor)
        self.rated = 0             # 0x6076 mN·m (drive)
        self.max_torque = 32767    # 0x6072 ‰ of 0x6076 (drive): the target torque's clamp
        self.mode = 0              # 0x6060 (drive): its display 0x6061
        self.nmt_state = NmtState.BOOT_UP
        self.heartbeat_steps = 0
        self.next_heartbeat = 0

    # -- the object dictionary -----------------------------------------------------------
    def value(self, index: int, subindex: int = 0) -> Any:
        """An object's current value, decoded."""
        obj = self._find_object(index, subindex)
        return obj.decode_raw(self.get_data(index, subindex))

    def power_on_communication(self) -> None:
        """0x1000-0x1FFF back to their EDS values (NMT reset communication, power-on)."""
        store = self.data_store
        for index in [i for i in store if 0x1000 <= i <= 0x1FFF]:
            del store[index]
        for var in self._relative:
            value = int(_NODEID_RE.sub("", var.default_raw), 0) + self.id
            store.setdefault(var.index, {})[var.subindex] = var.encode_raw(value)
        hb = self.value(0x1017)
        self.heartbeat_steps = self._net.steps_of_ms(hb)
        for n in self.tpdos:
            self._load_pdo(self.tpdos[n], 0x1800 + n - 1)
        for n in self.rpdos:
            self._load_pdo(self.rpdos[n], 0x1400 + n - 1)
        self._load_scales()

    def _load_scales(self) -> None:
        """The application objects a live value is computed with, cached."""
        od = self.object_dictionary
        if 0x6003 in od:
            self.preset = self.value(0x6003)
        if 0x6132 in od:
            self.scale = float(10 ** self.value(0x6132, 1))
        if 0x6076 in od:
            self.rated = self.value(0x6076)
        if 0x6072 in od:
            self.max_torque = self.value(0x6072)
        if 0x6060 in od:
            self.mode = self.value(0x6060)

    def power_on_application(self) -> None:
        """Every object back to its EDS value (NMT reset node)."""
        self.data_store.clear()
        self.power_on_communication()

    def _read(self, index: int, subindex: int, od: ODVariable) -> Any:
        net = self._net
        w = self.winch
        if index == 0x1018:
            if subindex == 2 and self.wrong_identity:
                return self.product_code + 1
            if subindex == 4:
                return SERIAL_BASE + self.id
            return None
        if self.role == "drive":
            d = net.devices.drives[w]
            if index == 0x6041:
                return cia402.statusword(d.state)
            if index == 0x603F:
                return d.error_code
            if index == 0x1001:
                return d.error_register
            if index == 0x6061:
                return self.mode
            if index == 0x6077:
                return torque_permille(float(net.torques()[w]) if d.enabled else 0.0,
                                       self.rated)
        elif self.role == "encoder" and index == 0x6004:
            return position_value(int(net.counts[w]), self.preset)
        elif self.role == "tension" and index == 0x9130 and subindex == 1:
            return process_value(float(net.tensions[w]), self.scale)
        return None

    def _check_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        """CiA 301 / 402 rules on a write, before it is stored (an abort refuses it)."""
        value = od.decode_raw(data)
        if index == 0x6060:
            supported = self.value(0x6502)
            if not 1 <= value <= 32 or not supported >> (value - 1) & 1:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
        elif index == 0x1005 and value & 0x7FF != SYNC_ID:
            raise SdoAbortedError(ABORT_VALUE_RANGE)   # the emulated nodes' SYNC is 0x080
        elif 0x1600 <= index <= 0x1603 or 0x1A00 <= index <= 0x1A03:
            check_mapping(self, index, subindex, value)

    def set_data(self, index: int, subindex: int, data: bytes,
                 check_writable: bool = False) -> None:
        super().set_data(index, subindex, data, check_writable)
        if check_writable:                 # a master's SDO write: act on it
            self._written(index, subindex)

    def _written(self, index: int, subindex: int) -> None:
        net = self._net
        if index == 0x1017:
            self.heartbeat_steps = net.steps_of_ms(self.value(0x1017))
            self.next_heartbeat = net.step
            net.heartbeat_changed()
        elif 0x1800 <= index <= 0x1803 or 0x1A00 <= index <= 0x1A03:
            n = (index & 0xFF) + 1
            self._load_pdo(self.tpdos[n], 0x1800 + n - 1)
        elif 0x1400 <= index <= 0x1403 or 0x1600 <= index <= 0x1603:
            n = (index & 0xFF) + 1
            self._load_pdo(self.rpdos[n], 0x1400 + n - 1)
        elif self.role == "drive" and index in (0x6040, 0x6071):
            self.command(self.value(0x6040), self.value(0x6071), net.step)
            return
        elif index in (0x6003, 0x6132, 0x6076, 0x6072, 0x6060):
            self._load_scales()
            return
        elif index != 0x1019:
            return
        net.refresh()

    def command(self, controlword: int, target_permille: int, step: int) -> None:
        """The drive's controlword and target torque (‰ of 0x6076, clamped to ± the max
        torque 0x6072 as a CiA 402 drive does) to its state machine."""
        peak = self.max_torque
        target_permille = max(-peak, min(peak, target_permille))
        torque = target_permille * self.rated * 1e-6                 # ‰ × mN·m → N·m
        self._net.devices.control(self.winch, torque, controlword & 0xFF, step)

    def _load_pdo(self, pdo: Pdo, comm: int) -> None:
        cob = self.value(comm, 1)
        pdo.cob_id = cob & 0x7FF
        pdo.valid = not cob & COB_ID_INVALID
        pdo.transmission = self.value(comm, 2)
        if comm >= 0x1800:
            pdo.inhibit_steps = self._net.steps_of_ms(self.value(comm, 3) / 10.0)
            pdo.event_steps = self._net.steps_of_ms(self.value(comm, 5))
        entries = []
        for i in range(1, self.value(comm + 0x200, 0) + 1):
            m = self.value(comm + 0x200, i)
            entries.append((m >> 16, (m >> 8) & 0xFF, (m & 0xFF) // 8))
        pdo.entries = tuple(entries)
        pdo.syncs = 0
        first_slot = N_LIVE + _STORE_SLOTS * ((comm & 0xFF) if comm >= 0x1800 else 0)
        pdo.compile([self._find_object(i, s) for i, s, _ in entries], first_slot)
        pdo.message = can.Message(arbitration_id=pdo.cob_id, data=bytes(pdo.size),
                                  is_extended_id=False)
        self.active_tpdos = tuple(p for p in self.tpdos.values() if p.active)
        self.fast = sensor_fast_path(self.role, self.active_tpdos)

    # -- PDOs ----------------------------------------------------------------------------
    def receive_rpdo(self, pdo: Pdo, data: bytes, step: int) -> bool:
        """An RPDO's data into its objects (False: too short, ignored as CiA 301 asks)."""
        if len(data) < pdo.size:
            return False
        store = self.data_store
        for index, sub, off, n in pdo.offsets:
            store.setdefault(index, {})[sub] = bytes(data[off:off + n])
        if pdo.command and self.role == "drive":
            values = pdo.packer.unpack_from(data)
            cw = values[pdo.i_controlword] if pdo.i_controlword >= 0 else self.value(0x6040)
            tq = values[pdo.i_torque] if pdo.i_torque >= 0 else self.value(0x6071)
            self.command(cw, tq, step)
        return True


class SlaveNetwork:
    """Every emulated node behind the emulator's bus handling (see the module docstring).

    The emulator hands it every frame whose id is in `rx_ids` (`receive`), tells it each
    SYNC (`on_sync`, when `sync_active`), the plant's latest readings (`counts`,
    `tensions`; `torques` is called on demand) and the time (`heartbeats(step)`); the
    answers (SDO, boot-up after an NMT reset, PDOs) collect in `outbox` and are sent at once.
    """

    def __init__(self, cfg: CanopenConfig, devices: Devices, physics_rate_hz: float,
                 torques: Callable[[], np.ndarray], *, absent: frozenset[int] = frozenset(),
                 wrong_identity: frozenset[int] = frozenset()) -> None:
        self.devices = devices
        self.physics_rate_hz = float(physics_rate_hz)
        self.autostart = cfg.emulator_autostart
        self.torques = torques
        self.counts = np.zeros(len(devices.drives), dtype=np.int64)
        self.tensions = np.zeros(len(devices.drives))
        self.outbox: list[can.Message] = []
        #: a TPDO's frame object is refilled each SYNC: the bus keeps no sent message
        #: (virtual copies, the relay and bridge clients frame at once); off when something
        #: holds on to sent messages (the emulator's CAN log)
        self.reuse_messages = True
        self.step = 0
        configured = {n for n, _ in cfg.nodes()}
        for n in absent | wrong_identity:
            if n not in configured:
                raise ValueError(f"fault on node 0x{n:02X}: no such node in canopen.devices")
        self.absent = absent
        self.nodes: dict[int, EmulatedNode] = {}
        for role in cfg.roles.values():
            for winch, n in enumerate(role.nodes):
                if n not in absent:
                    self.nodes[n] = EmulatedNode(n, role, winch, self, n in wrong_identity)
        self._next_due = 0                 # no heartbeat is due before this step
        self.rx_ids: set[int] = set()
        self._rpdo: dict[int, tuple[EmulatedNode, Pdo]] = {}
        self._sync_nodes: list[EmulatedNode] = []
        #: delayed sensor TPDOs (winch, frame): out once the master's window closed
        #: (`release_late`), at the latest before the next SYNC's answer
        self._held: list[tuple[int, can.Message]] = []
        #: the SYNC counter's cycle (0x1019 overflow when the nodes have one, else 256: the
        #: cycles the emulator counts for SYNCs without counter)
        self.sync_modulus = 256
        for node in self.nodes.values():
            node.power_on_application()
        self.refresh()

    @property
    def sync_active(self) -> bool:
        """Some node sends TPDOs on SYNC now (operational, a valid TPDO)."""
        return bool(self._sync_nodes)

    def steps_of_ms(self, ms: float) -> int:
        return round(ms * self.physics_rate_hz / 1000.0)

    # -- sending -------------------------------------------------------------------------
    def send(self, node: EmulatedNode, can_id: int, data: bytes) -> None:
        """An answer of ``node``, sent at once unless a fault silences its winch."""
        self._queue(self.outbox, node.winch, can.Message(arbitration_id=can_id, data=data,
                                                         is_extended_id=False))

    def _queue(self, out: list[can.Message], winch: int, msg: can.Message) -> None:
        dev = self.devices
        if dev.silenced(winch):
            dev.stats["dropped"] += 1
            return
        out.append(msg)

    # -- NMT and heartbeat ---------------------------------------------------------------
    def boot(self) -> None:
        """Power-on: every present node's boot-up message, queued with the devices' first
        frames, then PRE-OPERATIONAL (OPERATIONAL with autostart)."""
        for node in self.nodes.values():
            self.devices.emit(self._bootup(node), node.winch)

    def _bootup(self, node: EmulatedNode) -> can.Message:
        node.nmt_state = NmtState.OPERATIONAL if self.autostart else NmtState.PRE_OPERATIONAL
        node.next_heartbeat = self.step
        self._next_due = min(self._next_due, self.step)
        return heartbeat(node.id, NmtState.BOOT_UP)

    def next_heartbeat(self) -> int | None:
        """The step of the next heartbeat due (None: no node produces one)."""
        due = [n.next_heartbeat for n in self.nodes.values() if n.heartbeat_steps > 0]
        return min(due) if due else None

    @property
    def next_due(self) -> int:
        """The first step at which `heartbeats` has a heartbeat to send."""
        return self._next_due

    def heartbeat_changed(self) -> None:
        """A node's producer time changed: its next heartbeat is due now."""
        self._next_due = min(self._next_due, self.step)

    def restart_clock(self) -> None:
        """The step clock starts over (the first SYNC): heartbeats are due at step 0."""
        self.step = 0
        for node in self.nodes.values():
            node.next_heartbeat = 0
        self._next_due = 0

    def heartbeats(self, step: int) -> None:
        """Heartbeats due by ``step`` into the devices' outbox (one per node and period)."""
        self.step = step
        if step < self._next_due:
            return
        dev = self.devices
        for node in self.nodes.values():
            p = node.heartbeat_steps
            if p > 0 and step >= node.next_heartbeat:
                dev.emit(heartbeat(node.id, node.nmt_state), node.winch)
                node.next_heartbeat = (step // p + 1) * p
        self._reschedule()

    def _reschedule(self) -> None:
        due = self.next_heartbeat()
        self._next_due = (1 << 62) if due is None else due

    def _nmt(self, data: bytes, step: int) -> None:
        if len(data) != 2:
            return
        cmd, target = data[0], data[1]
        for node in self.nodes.values():
            if target not in (0, node.id):
                continue
            if cmd == NMT_START:
                node.nmt_state = NmtState.OPERATIONAL
            elif cmd == NMT_STOP:
                node.nmt_state = NmtState.STOPPED
            elif cmd == NMT_PRE_OPERATIONAL:
                node.nmt_state = NmtState.PRE_OPERATIONAL
            elif cmd in (NMT_RESET_NODE, NMT_RESET_COMMUNICATION):
                if cmd == NMT_RESET_NODE:
                    node.power_on_application()
                    if node.role == "drive":        # the application restarts: no power
                        self.devices.control(node.winch, 0.0, cia402.DISABLE_VOLTAGE, step)
                else:
                    node.power_on_communication()
                self._queue(self.outbox, node.winch, self._bootup(node))
        self.refresh()

    # -- frames in -----------------------------------------------------------------------
    def refresh(self) -> None:
        """Rebuild what the network listens to and which nodes answer SYNC."""
        ids = {NMT_ID}
        rpdo: dict[int, tuple[EmulatedNode, Pdo]] = {}
        sync_nodes = []
        overflow = 0
        for node in self.nodes.values():
            overflow = max(overflow, node.value(0x1019))
            if node.nmt_state != NmtState.STOPPED:
                ids.add(0x600 + node.id)
            if node.nmt_state != NmtState.OPERATIONAL:
                continue
            for pdo in node.rpdos.values():
                if pdo.active:
                    rpdo[pdo.cob_id] = (node, pdo)
            if node.active_tpdos:
                sync_nodes.append(node)
        ids.update(rpdo)
        self.rx_ids = ids
        self._rpdo = rpdo
        self._sync_nodes = sync_nodes
        self.sync_modulus = overflow if overflow > 1 else 256

    def receive(self, msg: can.Message, step: int) -> None:
        """A frame whose id is in `rx_ids`: NMT, an SDO request, an active RPDO."""
        self.step = step
        fid = msg.arbitration_id
        if fid == NMT_ID:
            self._nmt(bytes(msg.data), step)
            return
        if self.receive_rpdo(fid, msg.data, step):
            return
        node = self.nodes.get(fid - 0x600)
        if node is not None and len(msg.data) == 8:
            try:
                node.sdo.on_request(fid, bytes(msg.data), 0.0)
            except struct.error:
                # the library's server cannot abort a transfer that never began (a segment
                # or an unknown command first: its abort packs index None): abort it here
                self.send(node, 0x580 + node.id, ABORT_FRAME.pack(0x80, 0, 0, ABORT_COMMAND))

    def is_rpdo(self, fid: int) -> bool:
        """``fid`` is an active RPDO's COB-ID (a node listens to it now)."""
        return fid in self._rpdo

    def receive_rpdo(self, fid: int, data: bytes | bytearray, step: int) -> bool:
        """An RPDO's data by its COB-ID (False: no active RPDO has it); a frame shorter
        than the mapping is counted bad and ignored (CiA 301)."""
        hit = self._rpdo.get(fid)
        if hit is None:
            return False
        self.step = step
        if not hit[0].receive_rpdo(hit[1], data, step):
            self.devices.stats["bad_frames"] += 1
        return True

    @property
    def late_pending(self) -> bool:
        """TPDOs of the last SYNC are held by a delay fault."""
        return bool(self._held)

    def release_late(self, out: list[can.Message]) -> None:
        """The TPDOs held at the last SYNC (fault delay) into ``out``."""
        for w, msg in self._held:
            self._queue(out, w, msg)
        self._held.clear()

    def on_sync(self, step: int, cycle: int) -> None:
        """SYNC ``cycle`` (its counter, or the emulator's count): every operational node's
        due TPDOs (`sim.slave_pdos.answer_sync`) into the devices' outbox, from this SYNC's
        readings (`counts`, `tensions`: the faults already applied)."""
        self.step = step
        dev = self.devices
        if self._held:                     # still held (no command came): now, first
            self.release_late(dev.outbox)
        answer_sync(self._sync_nodes, dev, self.counts.tolist(), self.tensions.tolist(),
                    self.torques, step, cycle, self._held, self.reuse_messages)
