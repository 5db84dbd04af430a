"""`CanopenHardware` (drivers/canopen_hardware.py) against the emulated network on a
python-can virtual bus: commissioning, start, SYNC windows, the drives' lifecycle (CiA 402
enabling by the controlwords the hardware computes, one step a write), the torque window,
deactivate; an absent node named at configure."""

from __future__ import annotations

import contextlib
import dataclasses
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest
import yaml
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.canopen_hardware import CanopenHardware
from cdrpr.drivers.drive_lifecycle import LifecycleState
from cdrpr.drivers.hardware import HardwareError
from cdrpr.drivers.pdo_codec import EncodeError
from cdrpr.sim.emulator import Emulator
from cdrpr.sim.faults import parse_fault
from cdrpr.tools.config_loader import Config, load_config
from emu_rig import config

S = cia402.DriveState


@contextlib.contextmanager
def network(*faults: str, cfg: Config | None = None) -> Iterator[tuple[Emulator, can.BusABC]]:
    cfg = cfg or config()
    channel = f"hw-{uuid.uuid4().hex}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    ctrl_bus = can.Bus(interface="virtual", channel=channel)
    try:
        emu = Emulator.from_config(cfg, emu_bus, lockstep=True,
                                   faults=tuple(parse_fault(f) for f in faults))
        with emu:
            yield emu, ctrl_bus
    finally:
        emu_bus.shutdown()
        ctrl_bus.shutdown()


def _hardware(bus: can.BusABC, cfg: Config | None = None, **kw: object) -> CanopenHardware:
    cfg = cfg or config()
    r = cfg.robot
    # SDO answers of the in-process emulator wait for its thread: on a loaded host more than
    # the shipped 0.3 s now and then (that is the machine, not the protocol)
    net = dataclasses.replace(canopen_config_of(cfg.raw, cfg.path.parent), sdo_timeout_s=2.0)
    return CanopenHardware(bus, net,
                           period_s=0.005, drum_radius=r.drum_radius,
                           tension_min=r.tension_min, tension_max=r.tension_max,
                           metres_per_count=r.metres_per_count,
                           length_at_zero=r.length_at_zero, **kw)  # type: ignore[arg-type]


def _read(hw: CanopenHardware, k: int) -> None:
    hw.read(k, time.perf_counter_ns() + 200_000_000)


def test_lifecycle_against_the_emulated_network() -> None:
    with network() as (emu, bus):
        hw = _hardware(bus)
        hw.configure()
        assert emu.slaves.nodes[0x14].nmt_state == 127                     # commissioned: pre-op
        assert hw.codec.scales.rated_torque_mnm == (4000,) * 8       # read over SDO
        hw.activate()
        r = config().robot
        snap = hw.snapshot
        n = len(r.tension_min)
        torques = np.asarray(emu.plant.static_torques(), dtype=float)
        k = 0
        for k in range(60):
            _read(hw, k)
            assert snap.complete(), (k, snap.missing(), snap.stats.to_dict())
            enabled = hw.drives.all_enabled
            hw.enable_drives()
            hw.write(k, torques)
            if enabled and k > 10:
                break
        assert all(s == S.OPERATION_ENABLED for s in snap.drive_states.tolist()), k
        assert hw.drives.state == LifecycleState.ENABLED and k > 10
        assert emu.slaves.nodes[0x21].nmt_state == 5                       # started by activate
        lengths = np.asarray(r.length_at_zero) + np.asarray(r.metres_per_count) * \
            emu.slaves.counts
        assert snap.lengths == pytest.approx(lengths, abs=1e-9)
        assert snap.tensions == pytest.approx(emu.slaves.tensions, abs=0.006)
        assert np.all(np.isfinite(snap.drive_torque_actual))
        e = snap.stats.to_dict()["errors"]
        assert e["late"] == e["duplicate"] == 0, snap.stats.to_dict()
        seen = snap.heartbeat_seen[snap.heartbeat_nodes.index(0x01)]
        assert seen > 0 and int(snap.heartbeat_age.max()) < 100   # no node near node_lost_s
        with pytest.raises(EncodeError, match=r"drive 1: torque 1000\.0 N·m outside its window"):
            hw.write(k, np.full(n, 1000.0))
        hw.deactivate(k + 1)
        assert hw.drives.state == LifecycleState.DISABLING
        for j in range(k + 2, k + 8):
            _read(hw, j)
        assert all(s == S.SWITCHED_ON for s in snap.drive_states.tolist())
        assert hw.drives.none_enabled

        # the same network again, already commissioned: only the units are read
        again = _hardware(bus, commissioned=True)
        again.configure()
        again.activate()
        _read(again, 0)
        assert again.snapshot.encoders_complete()


def test_configure_names_an_absent_node() -> None:
    with network("node-absent:5@0") as (_, bus):
        hw = _hardware(bus)
        hw.cfg = dataclasses.replace(hw.cfg, boot_timeout_s=0.5)
        with pytest.raises(HardwareError, match=r"commissioning failed: node 0x05 \(drive 5\):"
                           " no boot-up"):
            hw.configure()


def test_commissioned_names_a_node_nobody_commissioned() -> None:
    with network() as (_, bus):
        hw = _hardware(bus, commissioned=True)
        with pytest.raises(HardwareError, match=r"node 0x01 \(drive 1\): 0x1400:1 \(COB-ID of "
                           r"rpdo1\) is 0x80000201, configured 0x201 valid: not commissioned"):
            hw.configure()


def test_configure_holds_the_nodes_against_the_stated_rated_torque() -> None:
    """canopen.devices.drive.rated_torque_nm states 0x6076 as set in the drives: a node that
    reports another is named (here every emulated drive reports 4 N·m)."""
    with network() as (_, bus):
        hw = _hardware(bus)
        drive = dataclasses.replace(hw.cfg.roles["drive"], rated_torque_nm=5.0)
        hw.cfg = dataclasses.replace(hw.cfg, roles={**hw.cfg.roles, "drive": drive})
        with pytest.raises(HardwareError, match=r"^node 0x01 \(drive 1\): 0x6076 \(rated "
                           r"torque\) is 4000 mN·m, canopen\.devices\.drive\.rated_torque_nm "
                           r"says 5 N·m$"):
            hw.configure()


def _max_torque_config(tmp_path: Path, permille: int) -> Config:
    doc = yaml.safe_load(config().path.read_text(encoding="utf-8"))
    doc["canopen"]["devices"]["drive"]["max_torque_permille"] = permille
    path = tmp_path / f"rig-{permille}.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return load_config(path)


def test_commissioning_writes_the_drives_max_torque(tmp_path: Path) -> None:
    """canopen.devices.drive.max_torque_permille is written to every drive's 0x6072 in
    PRE-OPERATIONAL and read back: the drive itself clamps the torque."""
    cfg = _max_torque_config(tmp_path, 2500)
    with network(cfg=cfg) as (emu, bus):
        assert emu.slaves.nodes[1].value(0x6072) == 32767          # the EDS default
        _hardware(bus, cfg).configure()
        assert [emu.slaves.nodes[n].value(0x6072) for n in range(1, 9)] == [2500] * 8
        assert [emu.slaves.nodes[n].max_torque for n in range(1, 9)] == [2500] * 8


def test_a_max_torque_that_does_not_read_back_names_node_and_object(tmp_path: Path) -> None:
    cfg = _max_torque_config(tmp_path, 2500)
    with network(cfg=cfg) as (emu, bus):
        # drive 3 keeps its own limit whatever is written (as a drive capped lower would)
        emu.slaves.nodes[3].add_read_callback(
            lambda index, subindex, od: 2000 if index == 0x6072 else None)
        hw = _hardware(bus, cfg)
        with pytest.raises(HardwareError, match=r"commissioning failed: node 0x03 \(drive 3\): "
                           r"0x6072 \(max torque\) reads 2000 ‰ after writing 2500 ‰ "
                           r"\(canopen\.devices\.drive\.max_torque_permille\)$"):
            hw.configure()


def test_commissioned_holds_the_drives_max_torque_against_the_file(tmp_path: Path) -> None:
    """On a bus commissioned before (``commissioned``: nothing written), a drive whose 0x6072
    differs from canopen.devices.drive.max_torque_permille is named."""
    with network(cfg=_max_torque_config(tmp_path, 3000)) as (_, bus):
        _hardware(bus, _max_torque_config(tmp_path, 3000)).configure()
        hw = _hardware(bus, _max_torque_config(tmp_path, 2500), commissioned=True)
        with pytest.raises(HardwareError, match=r"^node 0x01 \(drive 1\): 0x6072 \(max torque\) "
                           r"is 3000 ‰, canopen\.devices\.drive\.max_torque_permille says "
                           r"2500 ‰$"):
            hw.configure()
