"""The emulated nodes' cyclic PDOs and every frame fault on them, seen by an independent
master (the `canopen` library on a python-can virtual bus): winch 2's drive, encoder and
tension sensor mapped as the shipped `canopen:` section maps them, started, then SYNCs with
a counter; each window (the frames between SYNC k and SYNC k+1) compared with the same run
without the fault (lockstep, one seed: the same readings)."""

from __future__ import annotations

import dataclasses
import itertools
import time
from typing import Any

import can
import canopen
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.commission import commission
from cdrpr.sim.bridge import tune_remote_bus
from cdrpr.sim.bus_client import PdoClient
from cdrpr.sim.emulator import Emulator
from cdrpr.sim.faults import parse_fault
from cdrpr.sim.relay import RelayBus
from emu_rig import config
from test_canopen_slaves import master, node, wait_until

ENC, TEN, DRV = 0x12, 0x22, 0x02           # winch 2's nodes
PRESET = 5000                              # 0x6003 written before the run
SYNCS = 12
TORQUE_PERMILLE = 40                       # winch 2's drive enabled at 4 % of rated torque
FAULT_AT = 0.02                            # s: from the 5th SYNC (cycle index 4) on
INT32_MIN = -(1 << 31)


def _map(n: canopen.RemoteNode, which: str, entries: list[Any], tt: int,
         inhibit: int | None = None, event: int | None = None) -> None:
    pdos = n.tpdo if which == "tpdo" else n.rpdo
    pdos.read()
    pdo = pdos[1]
    pdo.clear()
    for index, sub in entries:
        pdo.add_variable(index, sub)
    pdo.trans_type = tt
    if inhibit is not None:
        pdo.inhibit_time = inhibit
    if event is not None:
        pdo.event_timer = event
    pdo.enabled = True
    pdo.save()


def _windows(fault: str | None) -> tuple[list[list[tuple[int, bytes]]], Any]:
    """Map winch 2, start its nodes, enable its drive, run SYNCS SYNCs: per SYNC the frames
    of that window (id, data), and the emulator."""
    faults = (parse_fault(fault),) if fault else ()
    with master(faults=faults) as (emu, net, _):
        # a third station on the bus sees the master's SYNCs and the answers in bus order
        observer = can.Bus(interface="virtual", channel=net.bus.channel_id)
        enc, ten, drv = node(net, ENC), node(net, TEN), node(net, DRV)
        for n in (enc, ten, drv):
            n.sdo.RESPONSE_TIMEOUT = 2.0           # a loaded host delays the emulator thread
            n.nmt.state = "PRE-OPERATIONAL"
        enc.sdo[0x6003].raw = PRESET
        _map(enc, "tpdo", [(0x6004, 0)], 1)
        _map(ten, "tpdo", [(0x9130, 1)], 1)
        _map(drv, "tpdo", [(0x6041, 0), (0x6077, 0)], 255, inhibit=100, event=100)
        _map(drv, "rpdo", [(0x6040, 0), (0x6071, 0)], 1)
        for n in (enc, ten, drv):
            n.nmt.state = "OPERATIONAL"
        assert wait_until(lambda: 0x202 in emu.slaves.rx_ids)
        for k in range(1, SYNCS + 1):
            control = 0x06 if k == 1 else 0x0F
            torque = 0 if k == 1 else TORQUE_PERMILLE
            net.send_message(0x202, control.to_bytes(2, "little")
                             + torque.to_bytes(2, "little", signed=True))
            if emu.late_pending(emu.cycle):        # a slow node's TPDOs: before the SYNC,
                assert emu.wait_late(emu.cycle, 2.0)   # as a master's cycle has time for
            net.sync.transmit(k)
            assert emu.wait_for_cycle(k, 2.0)      # answered: its frames are on the bus
        windows: list[list[tuple[int, bytes]]] = []
        while (msg := observer.recv(0.0)) is not None:
            if msg.arbitration_id == 0x080:
                windows.append([])
            elif windows:
                windows[-1].append((msg.arbitration_id, bytes(msg.data)))
        observer.shutdown()
        assert len(windows) == SYNCS
        return windows, emu


@pytest.fixture(scope="module")
def baseline() -> list[list[tuple[int, bytes]]]:
    return _windows(None)[0]


def _of(window: list[tuple[int, bytes]], can_id: int) -> list[bytes]:
    return [d for i, d in window if i == can_id]


def test_mapped_nodes_send_their_tpdos_and_the_others_nothing(
        baseline: list[list[tuple[int, bytes]]]) -> None:
    windows, emu = _windows(None)
    assert windows == baseline                     # lockstep: run to run identical
    for w in windows:
        enc, ten = _of(w, 0x180 + ENC), _of(w, 0x180 + TEN)
        assert [len(d) for d in enc] == [4] and [len(d) for d in ten] == [4]
        assert _of(w, 0x180 + 0x11) == []          # winch 1: not mapped, no PDO
    last = windows[-1]
    counts = int(emu.slaves.counts[1])
    assert int.from_bytes(_of(last, 0x192)[0], "little") == (counts + PRESET) % (1 << 32)
    pv = int.from_bytes(_of(last, 0x1A2)[0], "little", signed=True)
    assert pv == round(float(emu.slaves.tensions[1]) * 100)         # 0x6132:1 = 2 decimals
    truth = emu.truth_at(SYNCS).truth
    assert abs(pv / 100 - truth.tensions[1]) < 2.0
    # the drive's TPDO: on change, no faster than the 10 ms inhibit time (2 SYNCs)
    status = [(k, d) for k, w in enumerate(windows) for d in _of(w, 0x182)]
    assert status and all(b - a >= 2 for (a, _), (b, _) in itertools.pairwise(status))
    sw = int.from_bytes(status[-1][1][:2], "little")
    assert sw & 0x6F == 0x27                       # operation enabled
    torque = int.from_bytes(status[-1][1][2:], "little", signed=True)
    assert abs(torque - TORQUE_PERMILLE) <= 4
    assert emu.devices.drives[1].commands == SYNCS   # commands came as RPDOs


def _sensor_frames(windows: list[list[tuple[int, bytes]]], can_id: int) -> list[list[bytes]]:
    return [_of(w, can_id) for w in windows]


@pytest.mark.parametrize("fault", ["drop:2", "bus-silence"])
def test_silencing_faults_stop_the_tpdos(fault: str,
                                         baseline: list[list[tuple[int, bytes]]]) -> None:
    windows, _ = _windows(f"{fault}@{FAULT_AT}")
    first = 4
    assert windows[:first] == baseline[:first]
    for w in windows[first:]:
        assert not [i for i, _ in w if i in (0x192, 0x1A2, 0x182, 0x702, 0x712, 0x722)]
        assert [i for i, _ in w if i != 0x202] == []         # only the master's RPDO


def test_delay_sends_a_sensor_tpdo_after_the_masters_window(
        baseline: list[list[tuple[int, bytes]]]) -> None:
    """A slow node: its TPDO of SYNC k goes out after the master's command (the master sends
    it once its window closed), before SYNC k + 1; with no command after the last SYNC it is
    still held."""
    windows, emu = _windows(f"delay:2@{FAULT_AT}")
    for can_id in (0x192, 0x1A2):
        got, want = _sensor_frames(windows, can_id), _sensor_frames(baseline, can_id)
        assert got[:-1] == want[:-1] and got[-1] == []     # the same readings, the last held
    for w, w0 in zip(windows[4:-1], baseline[4:-1], strict=True):
        ids, ids0 = [i for i, _ in w], [i for i, _ in w0]
        assert ids0.index(0x192) < ids0.index(0x202)        # on time: before the command
        assert ids.index(0x202) < ids.index(0x192) and ids.index(0x202) < ids.index(0x1A2)
    assert emu.devices.stats["delayed"] == 2 * (SYNCS - 4)


def test_corrupt_alternates_short_frames_and_out_of_range_values(
        baseline: list[list[tuple[int, bytes]]]) -> None:
    windows, _ = _windows(f"corrupt:2@{FAULT_AT}")
    for k in range(4, SYNCS):
        cycle = k + 1                              # the SYNC counter
        (enc,), (ten,) = _of(windows[k], 0x192), _of(windows[k], 0x1A2)
        (enc0,), (ten0,) = _of(baseline[k], 0x192), _of(baseline[k], 0x1A2)
        if cycle % 2 == 0:
            assert enc == enc0[:3] and ten == ten0[:3]
        else:
            assert int.from_bytes(enc, "little") == (INT32_MIN + PRESET) % (1 << 32)
            assert int.from_bytes(ten, "little", signed=True) == INT32_MIN


def _values(windows: list[list[tuple[int, bytes]]], can_id: int) -> list[int]:
    return [int.from_bytes(d, "little", signed=can_id == 0x1A2)
            for w in windows for d in _of(w, can_id)]


def test_reading_faults_change_the_tpdo_values(
        baseline: list[list[tuple[int, bytes]]]) -> None:
    enc0, ten0 = _values(baseline, 0x192), _values(baseline, 0x1A2)
    assert len(set(enc0[4:])) > 1                  # the enabled drive moves winch 2
    stuck = _values(_windows(f"stuck-encoder:2@{FAULT_AT}")[0], 0x192)
    assert stuck[:5] == enc0[:5] and set(stuck[4:]) == {enc0[4]}
    jump = _values(_windows(f"encoder-jump:2@{FAULT_AT}")[0], 0x192)
    assert jump[:4] == enc0[:4]
    assert [b - a for a, b in zip(enc0[4:], jump[4:], strict=True)] == [100] * (SYNCS - 4)   # 1 cm
    dead = _values(_windows(f"tension-dead:2@{FAULT_AT}")[0], 0x1A2)
    assert dead[:4] == ten0[:4] and set(dead[4:]) == {0}
    bias = _values(_windows(f"tension-bias:2@{FAULT_AT}")[0], 0x1A2)
    assert bias[:4] == ten0[:4]
    assert all(abs(b - 10 * a) <= 10 for a, b in zip(ten0[4:], bias[4:], strict=True))


def test_drive_fault_sends_emcy_and_the_statusword_fault_bit() -> None:
    windows, _ = _windows(f"drive-fault:2@{FAULT_AT}")
    emcy = [(k, d) for k, w in enumerate(windows) for d in _of(w, 0x082)]
    assert emcy and emcy[0][0] == 4
    assert int.from_bytes(emcy[0][1][:2], "little") == 0x5000 and emcy[0][1][2] & 0x01
    status = [(k, int.from_bytes(d[:2], "little")) for k, w in enumerate(windows)
              for d in _of(w, 0x182) if k >= 4]
    assert status and status[0][0] <= 6            # within the 10 ms inhibit time
    assert status[-1][1] & 0x4F == 0x08            # fault
    assert [d for w in windows[4:] for d in _of(w, 0x192)]   # the sensors keep sending


def test_sync_counter_wraps_at_0x1019_and_an_empty_sync_is_the_next_cycle() -> None:
    with master() as (emu, net, _):
        for node_id in (ENC, TEN):
            node(net, node_id).sdo[0x1019].raw = 240    # what commissioning writes
        # counter c of the first SYNC is cycle c - 1 (SYNC k of a master carries k mod 240 + 1)
        for count, cycle in ((239, 238), (240, 239), (1, 240), (2, 241)):
            net.sync.transmit(count)
            assert emu.wait_for_cycle(cycle, 2.0)
            assert emu.cycle == cycle
        steps = emu.plant.steps
        node(net, ENC).sdo[0x1019].raw = 0
        node(net, TEN).sdo[0x1019].raw = 0
        net.sync.transmit()                           # no counter: one cycle more
        assert emu.wait_for_cycle(242, 2.0)
        assert emu.plant.steps == steps + emu.steps_per_cycle


@pytest.mark.xdist_group("wall_clock")
def test_wall_clock_emulator_serves_the_commissioned_pdos_over_the_relay() -> None:
    """The emulator as its own bus server at the wall clock (as ``emulate --serve``):
    commissioned, started, driven by RPDOs (taken from the relay's bytes) and answering
    every SYNC with the 16 sensor TPDOs."""
    cfg = config()
    # SDO timeout 2 s: a loaded host delays the emulator thread past the shipped 0.3 s
    co = dataclasses.replace(canopen_config_of(cfg.raw, cfg.path.parent), sdo_timeout_s=2.0)
    server = RelayBus()
    emu = Emulator.from_config(cfg, server, lockstep=False)
    try:
        with emu:
            bus = can.Bus(interface="remote", channel=server.url)
            try:
                tune_remote_bus(bus)
                assert commission(bus, co).ok
                client = PdoClient(bus, co, timeout=0.5)
                client.start()
                torques = emu.plant.static_torques()
                client.command([0.0] * len(torques), cia402.SHUTDOWN)
                answers = []
                enabled = []                           # (drive, torque) while enabled
                for _ in range(60):
                    answers.append(client.cycle(torques, cia402.ENABLE_OPERATION))
                    enabled += [(d.index, d.torque) for d in emu.devices.drives
                                if d.state == cia402.DriveState.OPERATION_ENABLED]
                    time.sleep(0.003)
                commands = [d.commands for d in emu.devices.drives]
            finally:
                bus.shutdown()
    finally:
        server.shutdown()
    assert sum(a.complete for a in answers) >= 50
    assert all(n >= 60 for n in commands)
    assert {i for i, _ in enabled} == set(range(len(torques)))
    rated = 4.0                                        # N·m, 0x6076 of the shipped EDS
    for i, torque in enabled:
        assert torque == pytest.approx(round(torques[i] / rated * 1000) * rated / 1000)
    last = answers[-1]
    assert all(t is not None and 0.0 < t < 200.0 for t in last.tensions)
