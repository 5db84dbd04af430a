"""`cdrpr commission` against the emulated prototype (process and in-process, over the
loopback relay), and the heartbeat consumer it relies on."""

from __future__ import annotations

import contextlib
import json
import queue
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from cdrpr.drivers.commission import interpolation_period
from cdrpr.drivers.heartbeat import HeartbeatConsumer
from cdrpr.sim.emulator import Emulator
from cdrpr.sim.faults import parse_fault
from cdrpr.sim.relay import RelayBus
from cdrpr.tools.cli import main
from emu_rig import config
from test_emulator_process import _json_line, _lines


def _commission(capsys: pytest.CaptureFixture[str], url: str, *extra: str
                ) -> tuple[int, dict]:
    code = main(["commission", "--interface", "remote", "--channel", url, "--json", *extra])
    return code, json.loads(capsys.readouterr().out)


@contextlib.contextmanager
def served(*faults: str) -> Iterator[str]:
    """An in-process lockstep emulator that is its own bus server (as ``emulate --serve``)."""
    bus = RelayBus()
    emu = Emulator.from_config(config(), bus, lockstep=True,
                               faults=tuple(parse_fault(f) for f in faults))
    try:
        with emu:
            yield bus.url
    finally:
        bus.shutdown()


def test_commission_against_emulate_serve(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    cmd = [sys.executable, "-m", "cdrpr.tools.cli", "emulate", "--serve", "--lockstep",
           "--wall-timeout", "90", "--idle-timeout", "60"]
    stderr_path = tmp_path / "stderr.txt"
    with stderr_path.open("w") as stderr:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, text=True)
        try:
            lines: queue.Queue[str] = queue.Queue()
            threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True).start()
            url = str(_json_line(lines, "ready", 60.0)["bridge_url"])
            code, doc = _commission(capsys, url)
        finally:
            proc.terminate()
            proc.wait(timeout=20)
    assert code == 0, doc
    assert doc["ok"] is True and len(doc["nodes"]) == 24
    first = doc["nodes"][0]
    assert {"node_id", "role", "device_type", "vendor_id", "product_code", "ok",
            "problem"} <= set(first)
    assert first == {**first, "node_id": 1, "role": "drive", "device_type": 0x00020192,
                     "vendor_id": 0xCD7, "product_code": 0x402, "ok": True, "problem": None,
                     "nmt_state": 127, "rated_torque_mNm": 4000}
    assert {n["role"] for n in doc["nodes"]} == {"drive", "encoder", "tension"}
    assert all(n["ok"] and n["nmt_state"] == 127 for n in doc["nodes"])


def test_commission_writes_the_configured_mapping(capsys: pytest.CaptureFixture[str]) -> None:
    bus = RelayBus()
    emu = Emulator.from_config(config(), bus, lockstep=True)
    try:
        with emu:
            assert main(["commission", "--interface", "remote", "--channel", bus.url]) == 0
            table = capsys.readouterr().out
            enc = emu.slaves.nodes[0x14]
            drive = emu.slaves.nodes[0x02]
            assert enc.value(0x1800, 1) == 0x194 and enc.value(0x1A00, 1) == 0x60040020
            assert (enc.value(0x1006), enc.value(0x1019)) == (5000, 240)
            assert drive.value(0x1400, 1) == 0x202 and drive.value(0x1600, 2) == 0x60710010
            assert (drive.value(0x1800, 2), drive.value(0x1800, 3),
                    drive.value(0x1800, 5)) == (255, 100, 100)
            assert drive.value(0x6061) == 10
            assert (drive.value(0x60C2, 1), drive.value(0x60C2, 2)) == (50, -4)
            assert emu.slaves.nodes[0x14].nmt_state == 127
    finally:
        bus.shutdown()
    assert "24 of 24 nodes as configured" in table
    assert "0x21  tension  0x00020194" in table


def test_commission_names_an_absent_node(capsys: pytest.CaptureFixture[str]) -> None:
    with served("node-absent:5@0") as url:
        code, doc = _commission(capsys, url, "--boot-timeout", "0.5")
    assert code == 1 and doc["ok"] is False
    bad = [n for n in doc["nodes"] if not n["ok"]]
    assert [n["node_id"] for n in bad] == [5]
    assert "no boot-up" in bad[0]["problem"]


def test_commission_names_the_identity_that_differs(capsys: pytest.CaptureFixture[str]
                                                   ) -> None:
    with served("wrong-identity:12") as url:
        assert main(["commission", "--interface", "remote", "--channel", url]) == 1
    out = capsys.readouterr().out
    line = next(s for s in out.splitlines() if s.startswith("0x12"))
    assert "0x1018:2 product code is 0x00000407, configured 0x00000406" in line
    assert "not: 0x12" in out


def test_commission_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["commission", "--boot-timeout", "soon"]) == 2
    assert "--boot-timeout" in capsys.readouterr().err
    assert main(["commission", "--interface", "remote", "--channel", "ws://127.0.0.1:9/"]) == 2
    assert "python-can-remote" in capsys.readouterr().err


def test_heartbeat_consumer_reports_a_missing_node() -> None:
    now = [0.0]
    hb = HeartbeatConsumer([0x11, 0x12], 0.5, clock=lambda: now[0])

    def beat(node: int, state: int) -> None:
        hb.feed(can.Message(arbitration_id=0x700 + node, data=[state], is_extended_id=False))

    beat(0x11, 0)
    beat(0x12, 127)
    now[0] = 0.4
    beat(0x11, 127)
    assert hb.missing() == []
    now[0] = 0.6                               # 0x12 silent for 0.6 s > 0.5 s
    assert hb.missing() == [0x12]
    assert hb.state(0x11) == 127 and hb.boot_ups(0x11) == 1 and hb.boot_ups(0x12) == 0
    hb.feed(can.Message(arbitration_id=0x712, data=[5, 0], is_extended_id=False))  # 2 bytes
    hb.feed(can.Message(arbitration_id=0x713, data=[5], is_extended_id=False))     # unwatched
    assert hb.missing() == [0x12]
    hb.restart()                               # never heard since: missing after 0.5 s
    assert hb.missing() == [] and hb.missing(now=1.2) == [0x11, 0x12]


def test_interpolation_period() -> None:
    assert interpolation_period(5000) == (50, -4)
    assert interpolation_period(1000) == (100, -5)
    assert interpolation_period(250) == (250, -6)
    with pytest.raises(ValueError, match="no exact 0x60C2 form"):
        interpolation_period(1_234_567)
