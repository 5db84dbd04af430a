"""`cdrpr emulate` as its own process over the loopback bridge, with a bus client in the test
process completing full cycles; its truth log and CAN log (replayed); CLI errors."""

from __future__ import annotations

import contextlib
import json
import queue
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
import yaml
from cdrpr.drivers import cia402
from cdrpr.drivers.commission import commission
from cdrpr.sim.bridge import Bridge, tune_remote_bus
from cdrpr.sim.bus_client import PdoClient
from cdrpr.sim.truth_log import read_truth_log
from cdrpr.tools.cli import main
from emu_rig import config, network

CYCLES = 30


def _lines(stream: object, out: queue.Queue[str]) -> None:
    for line in stream:  # type: ignore[attr-defined]
        out.put(line)


def _json_line(lines: queue.Queue[str], event: str, timeout: float) -> dict[str, object]:
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no {event!r} line from the emulator within {timeout:g} s")
        try:
            line = lines.get(timeout=left)
        except queue.Empty:
            continue
        try:
            doc = json.loads(line)
        except ValueError:
            continue
        if doc.get("event") == event:
            return doc


@pytest.mark.parametrize("server", ["relay", "remote", "serve"])
def test_emulate_process_over_the_bridge(tmp_path: Path, server: str) -> None:
    """``server``: the bridge's relay or python-can-remote's server between the processes, or
    ``emulate --serve`` (the emulator is the server)."""
    co = network(config())
    truth_log = tmp_path / "truth.npz"
    can_log = tmp_path / "bus.asc"
    proc: subprocess.Popen[str] | None = None
    bus: can.BusABC | None = None
    stderr_path = tmp_path / "stderr.txt"
    cmd = [sys.executable, "-m", "cdrpr.tools.cli", "emulate", "--lockstep",
           "--wall-timeout", "60", "--idle-timeout", "30",
           "--truth-log", str(truth_log), "--can-log", str(can_log)]
    with contextlib.ExitStack() as stack:
        stderr = stack.enter_context(stderr_path.open("w"))
        if server == "serve":
            bridge = None
            cmd.append("--serve")
        else:
            bridge = stack.enter_context(Bridge(channel=f"proc-{uuid.uuid4().hex[:8]}",
                                                server=server))
            cmd += ["--interface", "remote", "--channel", bridge.url]
        try:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, text=True)
            lines: queue.Queue[str] = queue.Queue()
            threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True).start()
            ready = _json_line(lines, "ready", 30.0)
            assert ready["lockstep"] is True and ready["rate_hz"] == 200.0
            url = bridge.url if bridge is not None else str(ready["bridge_url"])
            assert url.startswith("ws://127.0.0.1:")
            bus = can.Bus(interface="remote", channel=url)
            assert tune_remote_bus(bus)
            assert commission(bus, co).ok
            client = PdoClient(bus, co, timeout=10.0)
            client.start()
            torques = [0.0] * 8
            answers = [client.cycle(torques, cia402.SHUTDOWN) for _ in range(CYCLES)]
            assert all(a.complete for a in answers)
            # the emulator counts the last SYNC only after its answer: wait for our commands
            time.sleep(0.2)
        finally:
            if bus is not None:
                bus.shutdown()
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)
    assert proc is not None and proc.returncode == 0, stderr_path.read_text()
    done = _json_line(lines, "done", 5.0)
    assert done["syncs"] == CYCLES and done["last_cycle"] == CYCLES - 1
    assert done["drive_commands"] == [CYCLES] * 8            # the RPDOs, every cycle

    tr = read_truth_log(truth_log)
    assert np.array_equal(tr["cycle"], np.arange(CYCLES))
    assert tr["pose"].shape == (CYCLES, 6) and tr["time"][-1] == pytest.approx(0.145)
    assert np.all(np.diff(tr["wall_time"]) >= 0)

    # the CAN log replays with python-can's player logic onto a bus, frame for frame
    logged = list(can.LogReader(str(can_log)))
    syncs = [m for m in logged if m.arbitration_id == 0x080]
    assert len(syncs) == CYCLES and all(m.is_rx for m in syncs)
    enc = [m for m in logged if m.arbitration_id == 0x191]
    assert len(enc) == CYCLES and not any(m.is_rx for m in enc)
    channel = f"replay-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as tx, \
            can.Bus(interface="virtual", channel=channel) as rx:
        for msg in can.MessageSync(can.LogReader(str(can_log)), timestamps=True, skip=0.001):
            tx.send(msg)
        replayed = []
        while (m := rx.recv(0.0)) is not None:
            replayed.append((m.arbitration_id, bytes(m.data)))
    assert replayed == [(m.arbitration_id, bytes(m.data)) for m in logged]
    assert sum(i == 0x080 for i, _ in replayed) == CYCLES
    assert sum(0x191 <= i <= 0x198 for i, _ in replayed) == 8 * CYCLES


def test_emulate_cli_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["emulate", "--fault", "drop:9@1"]) == 2
    assert "device 9 out of range 1..8" in capsys.readouterr().err
    assert main(["emulate", "--fault", "meltdown:1@1"]) == 2
    assert "unknown fault kind 'meltdown'" in capsys.readouterr().err
    assert main(["emulate", "--fault", "drop:1@-3"]) == 2
    assert "time must be >= 0" in capsys.readouterr().err
    assert main(["emulate", "--rate", "300"]) == 2
    assert "integer multiple of the control rate 300" in capsys.readouterr().err
    assert main(["emulate", "--truth-log", "x.csv", "--wall-timeout", "1"]) == 2
    assert "truth log must be .npz or .jsonl" in capsys.readouterr().err
    assert main(["emulate", "--interface", "remote", "--channel", "ws://127.0.0.1:9/"]) == 2
    assert "python-can-remote" in capsys.readouterr().err


def test_emulate_yaml_faults_are_parsed(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    doc = yaml.safe_load(Path(config().path).read_text(encoding="utf-8"))
    doc.setdefault("emulator", {})["faults"] = [{"kind": "drop", "device": 12, "at": 1}]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    assert main(["emulate", "--config", str(path), "--wall-timeout", "1"]) == 2
    assert "emulator.faults[0].device: must be <= 8" in capsys.readouterr().err
