"""The emulated nodes' cyclic PDOs, compiled: a TPDO's mapping becomes one `struct` packer
over the node's live values, an RPDO's one unpacker into its objects (CiA 301 §7.4.7).

A PDO is compiled when its parameters are loaded (power-on, an NMT reset, an SDO write of
its communication or mapping parameter, or of an object that scales a live value), never
per SYNC. Per SYNC a node fills its slots of live values once (`LIVE`), from the plant's
readings of this SYNC with the reading faults applied (`sim.devices`), and each due TPDO is
``packer.pack(*values)``: no object-dictionary look-up, no per-object callback.

The live values are written once here, and the SDO server reads the same functions:

- CiA 406 position value 0x6004 (U32) = encoder counts + preset 0x6003, modulo 2³²;
- CiA 404 process value 0x9130:1 (I32) = tension (N) × 10^decimals (0x6132:1), rounded,
  saturated to INT32;
- CiA 402 torque actual 0x6077 (I16, ‰ of the rated torque 0x6076 in mN·m), saturated;
  statusword 0x6041, error code 0x603F, error register 0x1001 and the mode display 0x6061
  from the winch's drive (`sim.drive.Drive`).

A mapped object that is none of these is read from the node's store at each SYNC.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from operator import itemgetter
from typing import TYPE_CHECKING, Any

import can
import numpy as np
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import TT_EVENT
from cdrpr.sim.faults import NO_FAULTS

if TYPE_CHECKING:
    from cdrpr.sim.devices import Devices

# the live objects' slots in a node's value list
POSITION, PROCESS_VALUE, STATUSWORD, TORQUE_ACTUAL, ERROR_CODE, ERROR_REGISTER, MODE = range(7)
LIVE: dict[tuple[int, int], int] = {
    (0x6004, 0): POSITION, (0x9130, 1): PROCESS_VALUE, (0x6041, 0): STATUSWORD,
    (0x6077, 0): TORQUE_ACTUAL, (0x603F, 0): ERROR_CODE, (0x1001, 0): ERROR_REGISTER,
    (0x6061, 0): MODE,
}
N_LIVE = len(LIVE)
CONTROLWORD, TARGET_TORQUE = (0x6040, 0), (0x6071, 0)
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1
POSITION_MODULUS = 1 << 32
OUT_OF_RANGE_COUNTS = _I32_MIN     # corrupt: counts −2³¹ (±214 km at 0.1 mm/count)
OUT_OF_RANGE_PROCESS_VALUE = _I32_MIN   # corrupt: −2³¹ (a negative tension of meganewtons)
_STATUSWORDS = {int(s): cia402.statusword(s) for s in cia402.DriveState}
COB_ID_INVALID = 0x80000000
# SDO abort codes (CiA 301) of a mapping write
ABORT_DEVICE_STATE = 0x08000022    # not in the present device state
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042


def position_value(counts: int, preset: int) -> int:
    """CiA 406 0x6004: counts + preset 0x6003, modulo 2³² (UNSIGNED32)."""
    return (counts + preset) % POSITION_MODULUS


def process_value(tension_n: float, scale: float) -> int:
    """CiA 404 0x9130:n: tension × 10^decimals (``scale``), rounded, saturated to INT32."""
    raw = round(tension_n * scale)
    return _I32_MIN if raw < _I32_MIN else _I32_MAX if raw > _I32_MAX else raw


def torque_permille(torque_nm: float, rated_mnm: int) -> int:
    """CiA 402 0x6077: torque in ‰ of the rated torque 0x6076 (mN·m), saturated to INT16."""
    if not rated_mnm:
        return 0
    return int(max(-32768, min(32767, round(torque_nm * 1e6 / rated_mnm))))


def _format(var: ODVariable) -> str:
    fmt = ODVariable.STRUCT_TYPES.get(var.data_type)
    if fmt is None:
        raise ValueError(f"0x{var.index:04X}:{var.subindex} ({var.name}): data type "
                         f"0x{var.data_type:02X} cannot be mapped to a PDO here")
    return fmt.format.lstrip("<")


class Pdo:
    """One PDO of a node as its parameters stand (COB-ID, type, timing, the mapped layout)
    and its compiled form: `packer` (the frame's layout) with `values` (a TPDO's slots of
    the node's live values), `offsets` and the command's positions (an RPDO)."""

    __slots__ = ("cob_id", "command", "entries", "event_steps", "i_controlword",
                 "i_torque", "inhibit_steps", "last", "last_step", "message", "offsets", "packer",
                 "size", "store", "syncs", "transmission", "valid", "values")

    def __init__(self) -> None:
        self.cob_id = 0
        self.valid = False
        self.transmission = 0
        self.inhibit_steps = 0
        self.event_steps = 0
        self.entries: tuple[tuple[int, int, int], ...] = ()   # (index, subindex, bytes)
        self.syncs = 0
        self.last = b""
        self.last_step = -(1 << 60)
        self.message: Any = None         # the TPDO's frame (can.Message), refilled per SYNC
        self.packer = struct.Struct("<")
        self.size = 0
        self.values: Any = None          # live values list -> the packer's arguments
        self.store: tuple[tuple[int, ODVariable], ...] = ()   # (slot, object) from the store
        self.offsets: tuple[tuple[int, int, int, int], ...] = ()  # (index, sub, offset, n)
        self.command = False             # an RPDO carrying the drive's controlword / torque
        self.i_controlword = -1
        self.i_torque = -1

    @property
    def active(self) -> bool:
        return self.valid and bool(self.entries)

    def compile(self, variables: list[ODVariable], n_slots: int) -> int:
        """Build the packer from the mapped objects (``variables``, in frame order); a
        TPDO's objects that are not live get slots from ``n_slots`` on. Returns the slots
        used."""
        fmt = "<" + "".join(_format(v) for v in variables)
        self.packer = struct.Struct(fmt)
        self.size = self.packer.size
        slots: list[int] = []
        store: list[tuple[int, ODVariable]] = []
        for var in variables:
            slot = LIVE.get((var.index, var.subindex))
            if slot is None:
                slot = n_slots
                n_slots += 1
                store.append((slot, var))
            slots.append(slot)
        self.store = tuple(store)
        if not slots:
            self.values = lambda live: ()
        elif len(slots) == 1:
            one = slots[0]
            self.values = lambda live: (live[one],)
        else:
            self.values = itemgetter(*slots)
        offsets = []
        off = 0
        self.i_controlword = self.i_torque = -1
        for i, var in enumerate(variables):
            n = struct.calcsize("<" + _format(var))
            offsets.append((var.index, var.subindex, off, n))
            off += n
            if (var.index, var.subindex) == CONTROLWORD:
                self.i_controlword = i
            elif (var.index, var.subindex) == TARGET_TORQUE:
                self.i_torque = i
        self.offsets = tuple(offsets)
        self.command = self.i_controlword >= 0 or self.i_torque >= 0
        return n_slots

    def pack(self, live: list[Any]) -> bytes:
        """The TPDO's data from the node's live values."""
        return self.packer.pack(*self.values(live))


def sensor_fast_path(role: str, tpdos: Sequence[Pdo]) -> tuple[Pdo, bool] | None:
    """A sensor node whose one active TPDO goes out every SYNC with its one live value (the
    shipped set: 0x6004, 0x9130:1): (the TPDO, is an encoder) for `answer_sync`'s path
    without faults; None for anything else (the general path)."""
    if role == "drive" or len(tpdos) != 1:
        return None
    pdo = tpdos[0]
    live = (0x6004, 0) if role == "encoder" else (0x9130, 1)
    if pdo.transmission != 1 or pdo.store or [e[:2] for e in pdo.entries] != [live]:
        return None
    return pdo, role == "encoder"


def check_mapping(node: Any, index: int, subindex: int, value: int) -> None:
    """CiA 301 rules on an SDO write of a mapping parameter (0x1600 / 0x1A00, sub-index
    ``subindex``) of ``node`` (`sim.canopen_slave.EmulatedNode`), before it is stored: an
    `SdoAbortedError` refuses it."""
    comm = index - 0x200
    if node.value(comm, 1) & COB_ID_INVALID == 0:
        raise SdoAbortedError(ABORT_DEVICE_STATE)     # map only a disabled PDO
    if subindex == 0:
        if value > 8 or sum(node.value(index, i) & 0xFF for i in range(1, value + 1)) > 64:
            raise SdoAbortedError(ABORT_PDO_LENGTH)
        return
    if node.value(index, 0) != 0:
        raise SdoAbortedError(ABORT_DEVICE_STATE)     # sub-index 0 must be 0 first
    if value == 0:
        return
    obj_index, obj_sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
    try:
        obj = node._find_object(obj_index, obj_sub)
    except SdoAbortedError:
        raise SdoAbortedError(ABORT_NOT_MAPPABLE) from None
    if not obj.pdo_mappable or len(obj) != bits or (index < 0x1A00 and not obj.writable):
        raise SdoAbortedError(ABORT_NOT_MAPPABLE)


def answer_sync(nodes: Sequence[Any], dev: Devices, counts: list[int], tensions: list[float],
                motor_torques: Callable[[], np.ndarray], step: int, cycle: int,
                held: list[tuple[int, can.Message]], reuse: bool) -> None:
    """SYNC ``cycle``: the due TPDOs of ``nodes`` (operational, `sim.canopen_slave`
    nodes) into ``dev.outbox``, packed from this SYNC's ``counts`` and ``tensions`` per
    winch (the reading faults applied) and the drives' state, after the frame faults: drop
    and bus-silence send nothing; delay appends a sensor's TPDO to ``held`` (sent at the
    next SYNC, in the master's next window); corrupt sends a sensor's TPDO one byte short
    (even cycles) or with an out-of-range value (odd cycles). A drive's values are looked
    at only when one of its TPDOs may go out (past its inhibit time). ``reuse``: each TPDO
    refills its own frame object (the bus keeps no sent message)."""
    f = dev.faults
    odd = cycle & 1
    torques: list[float] | None = None
    drives = dev.drives
    out = dev.outbox
    silence = f.bus_silence
    drop = f.drop
    no_faults = f is NO_FAULTS
    for node in nodes:
        w = node.winch
        fast = node.fast
        if fast is not None and no_faults:     # a sensor's one value, every SYNC
            pdo, encoder = fast
            data = pdo.packer.pack((counts[w] + node.preset) % POSITION_MODULUS if encoder
                                   else process_value(tensions[w], node.scale))
            if reuse:
                msg = pdo.message
                msg.data = data
                out.append(msg)
            else:
                out.append(can.Message(arbitration_id=pdo.cob_id, data=data,
                                       is_extended_id=False))
            continue
        live = node.live
        role = node.role
        sensor = role != "drive"
        corrupt = sensor and f.corrupt[w]
        silent = silence or drop[w]
        if role == "encoder":
            live[POSITION] = position_value(
                OUT_OF_RANGE_COUNTS if corrupt and odd else counts[w], node.preset)
        elif role == "tension":
            live[PROCESS_VALUE] = (OUT_OF_RANGE_PROCESS_VALUE if corrupt and odd
                                   else process_value(tensions[w], node.scale))
        looked = sensor
        for pdo in node.active_tpdos:
            tt = pdo.transmission
            event = tt in TT_EVENT
            if event:
                since = step - pdo.last_step
                if since < pdo.inhibit_steps:
                    continue
            else:
                pdo.syncs += 1
                if pdo.syncs < tt:
                    continue
                pdo.syncs = 0
            if not looked:             # a drive: its values of this SYNC
                looked = True
                d = drives[w]
                if torques is None:
                    torques = motor_torques().tolist()
                live[STATUSWORD] = _STATUSWORDS[d.state]
                live[TORQUE_ACTUAL] = torque_permille(
                    torques[w] if d.enabled else 0.0, node.rated)
                live[ERROR_CODE] = d.error_code
                live[ERROR_REGISTER] = d.error_register
                live[MODE] = node.mode
            for slot, var in pdo.store:
                live[slot] = var.decode_raw(node.get_data(var.index, var.subindex))
            data = pdo.pack(live)
            if event and data == pdo.last and not (
                    pdo.event_steps and since >= pdo.event_steps):
                continue
            pdo.last = data
            pdo.last_step = step
            if corrupt:
                dev.stats["corrupted"] += 1
                if not odd:
                    data = data[:-1]
            if sensor and f.delay[w]:
                dev.stats["delayed"] += 1
                held.append((w, can.Message(arbitration_id=pdo.cob_id, data=data,
                                            is_extended_id=False)))
                continue
            if silent:
                dev.stats["dropped"] += 1
            elif reuse:                # its own frame object, refilled
                msg = pdo.message
                msg.data = data
                msg.dlc = len(data)
                out.append(msg)
            else:
                out.append(can.Message(arbitration_id=pdo.cob_id, data=data,
                                       is_extended_id=False))
