"""`cdrpr can-map --write-dbc`: cantools loads the DBC of the configured CANopen network and
decodes the frames the emulated slaves send once commissioned and started; a drive obeys an
RPDO that cantools encoded from it."""

from __future__ import annotations

import json
import time
import uuid
from pathlib import Path

import can
import cantools
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.commission import commission
from cdrpr.sim.emulator import Emulator
from cdrpr.tools.cli import main
from emu_rig import config


@pytest.fixture(scope="module")
def dbc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("dbc") / "rig.dbc"
    assert main(["can-map", "--no-frames", "--write-dbc", str(path)]) == 0
    return path


def test_can_map_writes_a_dbc_cantools_loads(dbc: Path, capsys: pytest.CaptureFixture[str]
                                              ) -> None:
    assert main(["can-map", "--no-frames", "--write-dbc", str(dbc)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["canopen_dbc"] == {"path": str(dbc), "messages": 82}
    assert {"bus_load", "max_rate_hz", "canopen", "dbc"} <= set(out)    # the old fields stay
    db = cantools.database.load_file(str(dbc))                           # strict: no overlaps
    co = canopen_config_of(config().raw)
    assert len(db.nodes) == 1 + len(co.nodes())
    enc = db.get_message_by_frame_id(0x191)
    assert (enc.name, enc.length, enc.cycle_time) == ("ENC_1_TPDO1", 4, 5)
    assert enc.signals[0].unit == "counts" and not enc.signals[0].is_signed
    ten = db.get_message_by_name("TENS_8_TPDO1")
    assert ten.frame_id == 0x1A8 and ten.signals[0].scale == 0.01 and ten.signals[0].unit == "N"
    rx = db.get_message_by_frame_id(0x203)
    assert [s.name for s in rx.signals] == ["Controlword", "TargetTorque"]
    assert rx.senders == ["CONTROLLER"] and rx.signals[1].unit == "permille"
    tx = db.get_message_by_frame_id(0x183)
    assert tx.cycle_time == 100 and "inhibit 10 ms" in tx.comment
    assert db.encode_message("SYNC", {"Counter": 7}) == b"\x07"
    assert db.decode_message(0x725, b"\x7f")["NmtState"] == "pre_operational"
    emcy = db.decode_message(0x083, bytes.fromhex("1023010000000000"))
    assert (emcy["ErrorCode"], emcy["ErrorRegister"]) == ("overcurrent", 1)
    assert db.encode_message("NMT", {"Command": "start", "NodeId": 0}) == b"\x01\x00"


def test_cantools_decodes_what_the_emulated_slaves_send(dbc: Path) -> None:
    db = cantools.database.load_file(str(dbc))
    channel = f"test-{uuid.uuid4().hex}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    master = can.Bus(interface="virtual", channel=channel)
    spy = can.Bus(interface="virtual", channel=channel)
    cfg = config()
    try:
        with Emulator.from_config(cfg, emu_bus, lockstep=True) as emu:
            assert commission(master, canopen_config_of(cfg.raw, cfg.path.parent)).ok
            while spy.recv(timeout=0.0) is not None:      # what commissioning said
                pass
            master.send(can.Message(arbitration_id=0x000, data=db.encode_message(
                "NMT", {"Command": "start", "NodeId": 0}), is_extended_id=False))
            time.sleep(0.1)
            master.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
            got: dict[int, can.Message] = {}
            deadline = time.monotonic() + 5.0
            want = {0x181, 0x191, 0x1A1, 0x711}
            while not want <= set(got) and time.monotonic() < deadline:
                msg = spy.recv(timeout=0.1)
                if msg is not None:
                    got.setdefault(msg.arbitration_id, msg)
            assert want <= set(got), sorted(hex(i) for i in got)
            counts = emu.slaves.counts         # the readings sampled at that SYNC
            tensions = emu.slaves.tensions
            pos = db.decode_message(0x191, got[0x191].data)["PositionValue"]
            assert pos == int(counts[0]) & 0xFFFFFFFF
            force = db.decode_message(0x1A1, got[0x1A1].data)["AIInputProcessValue1"]
            assert force == pytest.approx(float(tensions[0]), abs=0.006)
            status = db.decode_message(0x181, got[0x181].data)
            assert status["SwitchOnDisabled"] == 1 and status["Remote"] == 1
            assert status["OperationEnabled"] == 0 and status["Fault"] == 0
            assert status["TorqueActualValue"] == 0
            hb = db.decode_message(0x711, got[0x711].data)
            assert hb["NmtState"] in ("operational", "pre_operational")
            # the other way: an RPDO encoded from the DBC walks drive 1 to ready
            master.send(can.Message(arbitration_id=0x201, data=db.encode_message(
                "DRIVE_1_RPDO1", {"Controlword": "shutdown", "TargetTorque": 0}),
                is_extended_id=False))
            deadline = time.monotonic() + 2.0
            while emu.devices.drives[0].state != cia402.DriveState.READY_TO_SWITCH_ON \
                    and time.monotonic() < deadline:
                time.sleep(0.005)
            assert emu.devices.drives[0].state == cia402.DriveState.READY_TO_SWITCH_ON
    finally:
        for b in (emu_bus, master, spy):
            b.shutdown()


def test_write_dbc_usage_error(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["can-map", "--write-dbc", str(tmp_path / "no" / "x.dbc")]) == 2
    assert "--write-dbc: cannot write" in capsys.readouterr().err
