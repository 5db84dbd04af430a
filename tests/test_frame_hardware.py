"""FrameHardware: the hardware boundary over the frame map on a python-can virtual bus — SYNC
out and the cycle's frames into the snapshot on read, every drive's command in one write, the
codec's torque window refused, disable on deactivate."""

from __future__ import annotations

import time

import can
import numpy as np
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.codec import Codec, DriveCommandFrame, EncodeError, SyncFrame
from cdrpr.drivers.frame_hardware import FrameHardware
from cdrpr.drivers.frames import FrameMap
from cdrpr.drivers.receiver import CycleReceiver

M = 8
MPC = np.full(M, 1e-4)
L0 = np.linspace(1.0, 1.7, M)


@pytest.fixture()
def rig():  # type: ignore[no-untyped-def]
    channel = f"frame-hw-{time.monotonic_ns()}"
    ctrl = can.Bus(interface="virtual", channel=channel)
    dev = can.Bus(interface="virtual", channel=channel)
    codec = Codec(FrameMap.load(), np.full(M, 5.0), np.full(M, 120.0), 0.03)
    hw = FrameHardware(ctrl, codec, CycleReceiver(codec, MPC, L0))
    yield hw, dev, codec
    ctrl.shutdown()
    dev.shutdown()


def _drain(bus: can.BusABC, codec: Codec) -> list[object]:
    out = []
    while (msg := bus.recv(0.05)) is not None:
        out.append(codec.decode(msg))
    return out


def test_read_sends_sync_and_fills_the_snapshot(rig) -> None:  # type: ignore[no-untyped-def]
    hw, dev, codec = rig
    hw.configure()
    hw.activate()
    k = 300   # SYNC carries k & 0xFF
    for i in range(M):
        dev.send(codec.encoder(i, 1000 * (i + 1), k & 0xFF))
        dev.send(codec.tension(i, 10.0 + i, k & 0xFF))
    decode_ns = hw.read(k, time.perf_counter_ns() + 200_000_000)
    snap = hw.snapshot
    assert decode_ns > 0
    assert snap.complete() and snap.complete_ns > 0
    np.testing.assert_allclose(snap.lengths, L0 + 1e-4 * 1000 * np.arange(1, M + 1))
    np.testing.assert_allclose(snap.tensions, 10.0 + np.arange(M), atol=1e-2)
    assert _drain(dev, codec) == [SyncFrame(k & 0xFF)]


def test_a_missing_frame_is_missing_from_the_snapshot(rig) -> None:  # type: ignore[no-untyped-def]
    hw, dev, codec = rig
    for i in range(M):
        if i != 4:
            dev.send(codec.encoder(i, 0, 7))
        dev.send(codec.tension(i, 20.0, 7))
    hw.read(7, time.perf_counter_ns() + 20_000_000)
    assert not hw.snapshot.complete()
    assert hw.snapshot.missing() == ([4], [])


def test_write_sends_every_drive_command_once(rig) -> None:  # type: ignore[no-untyped-def]
    hw, dev, codec = rig
    torques = np.linspace(0.2, 3.0, M)
    cws = np.full(M, cia402.ENABLE_OPERATION, dtype=np.int64)
    cws[2] = cia402.SHUTDOWN
    hw.write(513, torques, cws)
    got = _drain(dev, codec)
    assert [type(f) for f in got] == [DriveCommandFrame] * M
    assert [f.index for f in got] == list(range(M))
    assert [f.control for f in got] == cws.tolist()
    assert {f.cycle for f in got} == {513 & 0xFF}
    np.testing.assert_allclose([f.torque_nm for f in got], torques, atol=1e-3)


def test_write_refuses_a_torque_outside_the_window(rig) -> None:  # type: ignore[no-untyped-def]
    hw, _, _ = rig
    torques = np.full(M, 1.0)
    torques[5] = 120.0 * 0.03 * 1.5          # over r·u_max
    with pytest.raises(EncodeError):
        hw.write(1, torques, np.full(M, cia402.ENABLE_OPERATION, dtype=np.int64))


def test_deactivate_disables_every_drive(rig) -> None:  # type: ignore[no-untyped-def]
    hw, dev, codec = rig
    hw.deactivate(9)
    got = _drain(dev, codec)
    assert [(f.index, f.torque_nm, f.control) for f in got] == [
        (i, 0.0, cia402.DISABLE_OPERATION) for i in range(M)]


def test_node_names_are_the_nodes_to_wait_for(rig) -> None:  # type: ignore[no-untyped-def]
    hw, _, codec = rig
    fm = codec.frame_map
    assert fm.controller_node_id not in hw.node_names
    assert set(hw.node_names) == set(fm.heartbeat_node_ids) - {fm.controller_node_id}
