"""The emulated prototype as CANopen slaves, seen by an independent master: the `canopen`
library acting as a rig's PLC would, on a python-can virtual bus."""

from __future__ import annotations

import contextlib
import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any

import can
import canopen
import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError
from cdrpr.config import config_path
from cdrpr.drivers import cia402
from cdrpr.sim.emulator import Emulator
from cdrpr.sim.faults import parse_fault
from emu_rig import config

EDS = {"drive": "drive_cia402.eds", "encoder": "encoder_cia406.eds",
       "tension": "tension_cia404.eds"}
NODES = {**{n: "drive" for n in range(1, 9)}, **{n: "encoder" for n in range(0x11, 0x19)},
         **{n: "tension" for n in range(0x21, 0x29)}}
# CiA 402 statusword masks (docs/can.md), written out here as an independent check
READY = (0x6F, 0x21)
SWITCH_ON_DISABLED = (0x4F, 0x40)
OPERATION_ENABLED = (0x6F, 0x27)


class Frames(can.Listener):
    """Every frame the master's bus sees, with its arrival time."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.frames.append(msg)

    def of(self, can_id: int) -> list[can.Message]:
        with self._lock:
            return [m for m in self.frames if m.arbitration_id == can_id]


@contextlib.contextmanager
def master(**kwargs: Any) -> Iterator[tuple[Emulator, canopen.Network, Frames]]:
    channel = f"test-{uuid.uuid4().hex}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    net = canopen.Network()
    net.connect(interface="virtual", channel=channel)
    frames = Frames()
    net.notifier.add_listener(frames)
    emu = Emulator.from_config(config(), emu_bus, lockstep=True, **kwargs)
    try:
        with emu:
            yield emu, net, frames
    finally:
        net.disconnect()
        emu_bus.shutdown()


def node(net: canopen.Network, node_id: int) -> canopen.RemoteNode:
    n = canopen.RemoteNode(node_id, str(config_path(EDS[NODES[node_id]])))
    net.add_node(n)
    n.sdo.RESPONSE_TIMEOUT = 0.5
    n.sdo.MAX_RETRIES = 1          # one attempt (0 would retry for ever)
    return n


def wait_until(cond: Any, timeout: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def test_master_reads_device_type_and_identity_of_all_24_nodes() -> None:
    with master() as (_, net, frames):
        assert wait_until(lambda: len({m.arbitration_id for m in frames.frames
                                       if 0x701 <= m.arbitration_id <= 0x77F}) == 24)
        serials = set()
        for node_id, role in NODES.items():
            n = node(net, node_id)
            profile = {"drive": 0x0192, "encoder": 0x0196, "tension": 0x0194}[role]
            assert n.sdo[0x1000].raw & 0xFFFF == profile
            assert n.sdo[0x1018][1].raw == 0x00000CD7
            assert n.sdo[0x1018][2].raw == int(EDS[role][-7:-4]) // 100 * 0x100 + \
                int(EDS[role][-7:-4]) % 100
            serials.add(n.sdo[0x1018][4].raw)
            assert n.sdo[0x1017].raw == 200
        assert len(serials) == 24


def test_master_selects_cst_and_walks_a_drive_to_ready() -> None:
    with master() as (emu, net, _):
        d = node(net, 3)
        assert d.sdo[0x6502].raw & (1 << 9)
        d.sdo[0x6060].raw = 10
        assert d.sdo[0x6061].raw == 10
        with pytest.raises(SdoAbortedError):          # profile position: not supported
            d.sdo[0x6060].raw = 1
        assert d.sdo[0x6061].raw == 10
        sw = d.sdo[0x6041].raw
        assert sw & SWITCH_ON_DISABLED[0] == SWITCH_ON_DISABLED[1]
        d.sdo[0x6040].raw = 0x06                       # shutdown
        sw = d.sdo[0x6041].raw
        assert sw & READY[0] == READY[1]
        assert emu.devices.drives[2].state == cia402.DriveState.READY_TO_SWITCH_ON
        d.sdo[0x6071].raw = 250                        # 25 % of the rated torque
        d.sdo[0x6040].raw = 0x0F                       # switch on + enable operation
        assert d.sdo[0x6041].raw & OPERATION_ENABLED[0] == OPERATION_ENABLED[1]
        rated = d.sdo[0x6076].raw
        assert emu.devices.drives[2].torque == pytest.approx(0.25 * rated / 1000)
        assert d.sdo[0x603F].raw == 0



def test_the_drive_clamps_its_target_torque_to_its_max_torque() -> None:
    """0x6072 (max torque, ‰ of 0x6076) as a CiA 402 drive honours it: a target torque
    beyond ± 0x6072 is clamped, within it passes; the EDS default clamps nothing."""
    with master() as (emu, net, _):
        d = node(net, 4)
        assert d.sdo[0x6072].raw == 32767
        d.sdo[0x6072].raw = 1500                       # 150 % of the rated torque
        assert d.sdo[0x6072].raw == 1500
        rated = d.sdo[0x6076].raw
        d.sdo[0x6040].raw = 0x06
        d.sdo[0x6071].raw = 2500
        d.sdo[0x6040].raw = 0x0F                       # enabled: the target applies
        drive = emu.devices.drives[3]
        assert drive.state == cia402.DriveState.OPERATION_ENABLED
        assert drive.torque == pytest.approx(1.5 * rated / 1000)
        d.sdo[0x6071].raw = -3000
        assert drive.torque == pytest.approx(-1.5 * rated / 1000)
        d.sdo[0x6071].raw = 1200
        assert drive.torque == pytest.approx(1.2 * rated / 1000)

def test_master_maps_an_encoder_tpdo_and_gets_one_per_sync() -> None:
    with master() as (emu, net, frames):
        enc = node(net, 0x12)
        enc.nmt.state = "PRE-OPERATIONAL"
        enc.tpdo.read()
        pdo = enc.tpdo[1]
        pdo.clear()
        pdo.add_variable(0x6004)
        pdo.trans_type = 1
        pdo.enabled = True
        pdo.save()
        assert enc.sdo[0x1A00][1].raw == 0x60040020
        assert enc.sdo[0x1800][2].raw == 1
        assert enc.sdo[0x1800][1].raw & 0x800007FF == 0x192
        before = len(frames.of(0x192))
        net.sync.transmit()                            # pre-operational: no PDO
        time.sleep(0.05)
        assert len(frames.of(0x192)) == before
        enc.nmt.state = "OPERATIONAL"
        time.sleep(0.02)
        for k in range(1, 6):
            net.sync.transmit()
            assert wait_until(lambda k=k: len(frames.of(0x192)) == before + k)
        time.sleep(0.05)
        got = frames.of(0x192)[before:]
        assert len(got) == 5 and all(len(m.data) == 4 for m in got)
        counts = int(emu.plant.encoder_counts()[1])
        assert int.from_bytes(got[-1].data, "little") == counts & 0xFFFFFFFF
        # only the node that was started and mapped answers
        assert frames.of(0x191) == [] and frames.of(0x1A1) == []


def test_mapping_rules_and_nmt() -> None:
    with master() as (_, net, frames):
        enc = node(net, 0x11)
        with pytest.raises(SdoAbortedError) as info:   # a valid PDO's map: refused
            enc.sdo[0x1800][1].raw = 0x191
            enc.sdo[0x1A00][0].raw = 0
        assert info.value.code == 0x08000022
        enc.sdo[0x1800][1].raw = 0x80000191
        enc.sdo[0x1A00][0].raw = 0
        with pytest.raises(SdoAbortedError) as info:   # 0x6003 preset is not mappable
            enc.sdo[0x1A00][1].raw = 0x60030020
        assert info.value.code == 0x06040041
        for sub in (1, 2, 3):                          # 3 x 32 bits: over a frame's 64
            enc.sdo[0x1A00][sub].raw = 0x60040020
        with pytest.raises(SdoAbortedError) as info:
            enc.sdo[0x1A00][0].raw = 3
        assert info.value.code == 0x06040042
        # reset communication: the map is back to the EDS value, a boot-up is sent
        n_boot = len([m for m in frames.of(0x711) if bytes(m.data) == b"\x00"])
        enc.nmt.state = "RESET COMMUNICATION"
        assert wait_until(lambda: len([m for m in frames.of(0x711)
                                       if bytes(m.data) == b"\x00"]) == n_boot + 1)
        assert enc.sdo[0x1800][1].raw == 0x80000191
        assert enc.sdo[0x1A00][0].raw == 1
        enc.nmt.state = "STOPPED"
        time.sleep(0.02)
        with pytest.raises(SdoCommunicationError):      # stopped: no SDO
            enc.sdo[0x1000].raw  # noqa: B018
        enc.nmt.state = "PRE-OPERATIONAL"
        time.sleep(0.02)
        assert enc.sdo[0x1000].raw & 0xFFFF == 0x0196
        # heartbeat producer time honoured (the emulator is idle: wall clock)
        enc.sdo[0x1017].raw = 50
        t0 = time.monotonic()
        n0 = len(frames.of(0x711))
        time.sleep(1.0)
        rate = (len(frames.of(0x711)) - n0) / (time.monotonic() - t0)
        assert 7 < rate <= 21                          # 20 Hz, well above the 5 Hz of 200 ms
        assert bytes(frames.of(0x711)[-1].data) == bytes((127,))


def test_node_faults() -> None:
    with master(faults=(parse_fault("node-absent:5@0"), parse_fault("wrong-identity:12"))
                ) as (_, net, frames):
        assert wait_until(lambda: len(frames.of(0x701)) > 0)
        time.sleep(0.1)
        assert frames.of(0x705) == []                      # no boot-up, no heartbeat
        with pytest.raises(SdoCommunicationError):
            node(net, 5).sdo[0x1000].raw  # noqa: B018
        assert node(net, 0x12).sdo[0x1018][2].raw == 0x407   # configured 0x406
        assert node(net, 0x13).sdo[0x1018][2].raw == 0x406


def test_drive_rpdo_drives_the_state_machine_and_the_status_tpdo_follows() -> None:
    with master() as (emu, net, frames):
        d = node(net, 3)
        d.nmt.state = "PRE-OPERATIONAL"
        d.rpdo.read()
        d.tpdo.read()
        rx, tx = d.rpdo[1], d.tpdo[1]
        rx.clear()
        rx.add_variable(0x6040)
        rx.add_variable(0x6071)
        rx.trans_type = 1
        rx.enabled = True
        rx.save()
        tx.clear()
        tx.add_variable(0x6041)
        tx.add_variable(0x6077)
        tx.trans_type = 255
        tx.inhibit_time = 100                          # 10 ms in 100 µs units
        tx.enabled = True
        tx.save()
        # pre-operational: the RPDO is valid but not listened to (no PDO before operational)
        assert emu.slaves.nodes[3].rpdos[1].valid
        assert 0x203 not in emu.slaves.rx_ids
        d.nmt.state = "OPERATIONAL"
        assert wait_until(lambda: 0x203 in emu.slaves.rx_ids)
        net.send_message(0x203, (0x06).to_bytes(2, "little") + (0).to_bytes(2, "little"))
        assert wait_until(lambda: emu.devices.drives[2].state
                          == cia402.DriveState.READY_TO_SWITCH_ON)
        net.sync.transmit()
        assert wait_until(lambda: len(frames.of(0x183)) == 1)
        status = int.from_bytes(frames.of(0x183)[0].data[:2], "little")
        assert status & READY[0] == READY[1]
        net.sync.transmit()                            # nothing changed: nothing sent
        time.sleep(0.05)
        assert len(frames.of(0x183)) == 1
        assert emu.devices.drives[2].commands == 1      # the one RPDO
