"""`Hardware` (drivers/hardware.py) over a CANopen network: the rig's devices, or the emulated
prototype's, which is the same network emulated — the two differ by configuration only.

Lifecycle, as ros2_control's SystemInterface:

- ``configure()``: commissioning (drivers/commission.py: NMT reset communication, boot-up,
  identity, PDO mapping and transmission types written in PRE-OPERATIONAL and read back, SYNC
  period, heartbeats, CST mode) unless the bus is already commissioned (``commissioned``);
  then, either way, the units the cyclic codecs need are read over SDO: rated torque 0x6076
  of every drive, preset 0x6003 of every encoder, decimals 0x6132:n and unit 0x6131:n of
  every load cell, checked against what ``canopen.devices`` states (rated torque, decimals)
  and the robot's limits against them (drivers/device_ranges.py). A node that is absent or
  not as configured raises `HardwareError` naming the node and the object;
- ``activate()``: NMT start all nodes and the controller's first heartbeat;
- ``read(k, deadline_ns)``: the queued frames (late ones, drivers/pdo_receiver.py), SYNC k
  (with the controller's heartbeat when due: one write), the receive window until
  ``deadline_ns``; then the bus health once (drivers/bus_health.py: the error frames the
  receive passed on, ``bus.state`` every few cycles where the interface has one) into the
  snapshot's ``bus_finding``;
- ``write(k, torques_nm)``: every drive's RPDO in one write, its controlword the drives'
  lifecycle's for this cycle (drivers/drive_lifecycle.py: ``enable_drives()``,
  ``disable_drives()``, ``isolate_drives(active)`` ask, ``drives`` is the view); a torque
  outside a drive's window is refused (`EncodeError`);
- ``deactivate(k)``: every drive torque 0 with "disable operation", once.

The controller's heartbeat (0x700 + ``controller_node_id``, NMT state operational) goes out
on the cycle clock every ``heartbeat_producer_ms`` — what the nodes' 0x1016 consumer, written
at commissioning, expects within ``heartbeat_consumer_ms``; no extra thread.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import can
import canopen
import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.batch import raw_batch_sender
from cdrpr.drivers.bus_health import health_of
from cdrpr.drivers.canopen_config import CanopenConfig, DeviceRole
from cdrpr.drivers.commission import NodeProblem, SdoNode, commission
from cdrpr.drivers.device_ranges import (
    MAX_TORQUE,
    check_ranges,
    configured_scales,
    expected_scales,
)
from cdrpr.drivers.drive_lifecycle import DriveLifecycle
from cdrpr.drivers.hardware import HardwareError
from cdrpr.drivers.pdo_codec import DeviceScales, PdoCodec, window_from_tensions
from cdrpr.drivers.pdo_layout import (
    AI_DECIMALS,
    AI_UNIT,
    ENCODER_PRESET,
    RATED_TORQUE,
    PdoLayout,
    build_layout,
)
from cdrpr.drivers.pdo_receiver import HEARTBEAT_BASE, NMT_ID, SYNC_ID, PdoReceiver
from cdrpr.drivers.remote_reader import frame_source

NMT_START_ALL = bytes((0x01, 0x00))
HEARTBEAT_OPERATIONAL = bytes((int(cia402.NmtState.OPERATIONAL),))


def _message(frame_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


class CanopenHardware:
    """The configured CANopen network on ``bus`` (module docstring). ``bus`` may be replaced
    (wrapped) until `activate`, which binds the sender and the reader to it."""

    def __init__(self, bus: Any, cfg: CanopenConfig, *, period_s: float,
                 drum_radius: float, tension_min: Sequence[float],
                 tension_max: Sequence[float], metres_per_count: Sequence[float],
                 length_at_zero: Sequence[float], commissioned: bool = False,
                 progress: Callable[[str], None] | None = None) -> None:
        self.bus = bus
        self.cfg = cfg
        self.commissioned = commissioned
        self.progress = progress
        self.layout: PdoLayout = build_layout(cfg)
        m = self.layout.n
        if len(tension_min) != m:
            raise HardwareError(f"canopen.devices: {m} winches configured, the robot has "
                                f"{len(tension_min)} cables")
        self._model = dict(metres_per_count=list(metres_per_count),
                           length_at_zero=list(length_at_zero))
        self._torque_lo, self._torque_hi = window_from_tensions(tension_min, tension_max,
                                                                drum_radius)
        self._limits = (list(tension_min), list(tension_max), drum_radius)
        self.codec = self._codec(configured_scales(cfg))
        self.snapshot = PdoReceiver(self.codec)
        #: the drives' lifecycle: their controlwords, and the view the loop reads
        self.drives = DriveLifecycle(self.snapshot, m)
        ctrl = self.layout.controller_node_id
        self.node_names = {n: name for n, name in self.layout.node_names.items() if n != ctrl}
        self._heartbeat_id = HEARTBEAT_BASE + ctrl
        self._heartbeat_cycles = max(1, round(cfg.heartbeat_producer_ms * 1e-3 / period_s))
        self._next_heartbeat = 0
        self._datas: list[bytes] = []
        self._sync_ids = (SYNC_ID,)
        self._sync_hb_ids = (SYNC_ID, self._heartbeat_id)
        self.activate_bindings()

    # -- set-up ------------------------------------------------------------------------------
    def _codec(self, scales: DeviceScales) -> PdoCodec:
        try:
            return PdoCodec(self.layout, scales, torque_min_nm=self._torque_lo,
                            torque_max_nm=self._torque_hi,
                            tension_range=self.cfg.roles["tension"].range,
                            length_range=self.cfg.roles["encoder"].range, **self._model)
        except ValueError as exc:
            raise HardwareError(str(exc)) from None

    def _read_scales(self) -> DeviceScales:
        """Rated torque, preset, decimals and unit of every node, over SDO (and the max
        torque 0x6072 held against ``max_torque_permille`` where the EDS has it); with
        ``commissioned``, also every configured PDO's COB-ID (valid, the configured id): a
        node nobody commissioned is named instead of sending nothing."""
        net = canopen.Network(self.bus)
        net.connect()
        ch = self.layout.tension_channel
        try:
            nodes: dict[int, SdoNode] = {}

            def node(role: DeviceRole, n: int) -> SdoNode:
                if n not in nodes:
                    nodes[n] = SdoNode(net, n, role.object_dictionary(n), self.cfg.sdo_timeout_s)
                return nodes[n]

            def column(role: DeviceRole, index: int, sub: int) -> tuple[int, ...]:
                out = []
                for n in role.nodes:
                    try:
                        out.append(node(role, n).read(index, sub))
                        if self.commissioned and index in (RATED_TORQUE, ENCODER_PRESET,
                                                           AI_DECIMALS):
                            self._check_pdos(node(role, n), role)
                    except NodeProblem as exc:
                        raise HardwareError(f"node 0x{n:02X} ({self.layout.node_names[n]}): "
                                            f"{exc}") from None
                return tuple(out)

            r = self.cfg.roles
            drive = r["drive"]
            peak = drive.max_torque_permille
            if peak is not None and MAX_TORQUE in drive.object_dictionary(drive.nodes[0]):
                for n, got in zip(drive.nodes, column(drive, MAX_TORQUE, 0), strict=True):
                    if got != peak:
                        raise HardwareError(
                            f"node 0x{n:02X} ({self.layout.node_names[n]}): 0x6072 (max "
                            f"torque) is {got} ‰, canopen.devices.drive.max_torque_permille "
                            f"says {peak} ‰")
            return DeviceScales(column(drive, RATED_TORQUE, 0),
                                column(r["encoder"], ENCODER_PRESET, 0),
                                column(r["tension"], AI_DECIMALS, ch),
                                column(r["tension"], AI_UNIT, ch))
        finally:
            net.notifier.stop(net.NOTIFIER_SHUTDOWN_TIMEOUT)

    @staticmethod
    def _check_pdos(node: SdoNode, role: DeviceRole) -> None:
        for pdo in role.pdos:
            cob = node.read(pdo.comm_index, 1)
            if cob & 0x80000000 or cob & 0x7FF != pdo.cob_id(node.id):
                raise NodeProblem(f"0x{pdo.comm_index:04X}:1 (COB-ID of {pdo.name}) is "
                                  f"0x{cob:08X}, configured 0x{pdo.cob_id(node.id):03X} valid: "
                                  "not commissioned (run cdrpr commission, or drop "
                                  "--commissioned)")

    def configure(self) -> None:
        if not self.commissioned:
            report = commission(self.bus, self.cfg, progress=self.progress)
            bad = [n for n in report.nodes if not n.ok]
            if bad:
                first = "; ".join(f"node 0x{n.node_id:02X} ({self.layout.node_names[n.node_id]})"
                                  f": {n.problem}" for n in bad[:3])
                more = f" and {len(bad) - 3} more" if len(bad) > 3 else ""
                raise HardwareError(f"commissioning failed: {first}{more}")
        scales = self._read_scales()
        problem = expected_scales(self.cfg, scales)
        if problem is not None:
            raise HardwareError(problem)
        try:       # the robot's limits against what the nodes report
            check_ranges(self.cfg, scales, *self._limits)
        except ValueError as exc:
            raise HardwareError(f"the nodes' units: {exc}") from None
        self.codec = self._codec(scales)
        self.snapshot.use(self.codec)

    def activate_bindings(self) -> None:
        """The sender, the reader and the bus health on ``bus`` as it is now."""
        self._send_raw = raw_batch_sender(self.bus, _message)
        self._source = frame_source(self.bus)
        self.snapshot.bus_health = health = health_of(self.bus)
        self._health_check = health.check
        self._commands = self.codec.command_encoders()
        self._cmd_ids = self.codec.command_ids

    def activate(self) -> None:
        self.activate_bindings()
        self._send_raw((NMT_ID, self._heartbeat_id), (NMT_START_ALL, HEARTBEAT_OPERATIONAL))
        self._next_heartbeat = self._heartbeat_cycles

    # -- the cycle ---------------------------------------------------------------------------
    def read(self, k: int, deadline_ns: int) -> int:
        rec = self.snapshot
        rec.start_cycle(k)
        spent = rec.drain(self._source)
        sync = self.codec.sync_data(k)
        if k >= self._next_heartbeat:
            self._next_heartbeat = k + self._heartbeat_cycles
            self._send_raw(self._sync_hb_ids, (sync, HEARTBEAT_OPERATIONAL))
        else:
            self._send_raw(self._sync_ids, (sync,))
        rec.open_window()
        spent += rec.receive(self._source, deadline_ns)
        rec.bus_finding = self._health_check(k)
        return spent

    def enable_drives(self) -> None:
        self.drives.enable()

    def disable_drives(self) -> None:
        self.drives.disable()

    def isolate_drives(self, active: np.ndarray) -> None:
        self.drives.isolate(active)

    def write(self, k: int, torques_nm: np.ndarray) -> None:
        datas = self._datas
        datas.clear()
        for encode, torque, cw in zip(self._commands, torques_nm.tolist(),
                                      self.drives.words(), strict=True):
            datas.append(encode(torque, cw))
        self._send_raw(self._cmd_ids, datas)

    def deactivate(self, k: int) -> None:
        self.drives.disable()
        off = cia402.DISABLE_OPERATION
        self._send_raw(self._cmd_ids, [encode(0.0, off) for encode in self._commands])
