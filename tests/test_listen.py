"""`cdrpr listen` against the emulated prototype: against `cdrpr emulate --serve` (its 24
nodes' heartbeats), and on a virtual bus where a master commissions and starts the nodes and
sends SYNC, so PDOs flow; crafted EMCY, foreign and error frames; nothing is ever sent."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest
from cdrpr.drivers.bus_health import BusHealth
from cdrpr.drivers.bus_view import BusView, cob_service
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.commission import commission
from cdrpr.drivers.config import BusSettings
from cdrpr.drivers.listen_only import SILENT, ReceiveOnlyBus, open_listen_only
from cdrpr.sim.emulator import Emulator
from cdrpr.tools import cmd_listen
from cdrpr.tools.cli import main
from emu_rig import config
from test_commission import served
from test_emulator_process import _json_line, _lines


def _listen(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict]:
    code = main(["listen", "--json", *args])
    return code, json.loads(capsys.readouterr().out)


def test_listen_to_emulate_serve(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cmd = [sys.executable, "-m", "cdrpr.tools.cli", "emulate", "--serve", "--lockstep",
           "--wall-timeout", "90", "--idle-timeout", "60"]
    with (tmp_path / "stderr.txt").open("w") as stderr:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, text=True)
        try:
            lines: queue.Queue[str] = queue.Queue()
            threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True).start()
            url = str(_json_line(lines, "ready", 60.0)["bridge_url"])
            code, doc = _listen(capsys, "--interface", "remote", "--channel", url,
                                "--seconds", "1.5")
        finally:
            proc.terminate()
            proc.wait(timeout=20)
    assert code == 0, doc
    assert doc["ok"] is True and doc["silent"] == [] and len(doc["nodes"]) == 24
    # the shipped emulator starts its nodes (emulator_autostart): operational, 5 Hz
    assert all(n["nmt_state"] == 5 and n["nmt_state_name"] == "operational"
               for n in doc["nodes"]), doc["nodes"]
    rates = [n["heartbeat_hz"] for n in doc["nodes"]]
    assert all(r is not None and 3.0 < r < 7.0 for r in rates), rates
    assert doc["listen_only"]["interface"] == "remote"
    assert doc["listen_only"]["controller_silent"] is False
    assert doc["unknown_nodes"] == [] and doc["sync"]["frames"] == 0


def test_listen_names_a_silent_node(capsys: pytest.CaptureFixture[str]) -> None:
    with served("node-absent:5@0") as url:
        code = main(["listen", "--interface", "remote", "--channel", url, "--seconds", "1"])
    out = capsys.readouterr().out
    assert code == 1
    line = next(s for s in out.splitlines() if s.startswith("0x05"))
    assert "silent for 1.0 s" in line
    assert "23 of 24 configured nodes heard; silent: 0x05" in out
    assert next(s for s in out.splitlines() if s.startswith("0x06")).endswith("ok")


class _Sync(threading.Thread):
    """A master's SYNC at ``hz`` (no counter byte) until stopped."""

    def __init__(self, bus: can.BusABC, hz: float) -> None:
        super().__init__(daemon=True)
        self.bus, self.period, self.stop = bus, 1.0 / hz, threading.Event()

    def run(self) -> None:           # no catching up after a late wake-up: never above hz
        while not self.stop.is_set():
            self.bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
            time.sleep(self.period)


def test_listen_sees_pdos_sync_emcy_and_strangers(capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    channel = f"test-{uuid.uuid4().hex}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    master = can.Bus(interface="virtual", channel=channel)
    cfg = config()
    try:
        with Emulator.from_config(cfg, emu_bus, lockstep=True):
            rep = commission(master, canopen_config_of(cfg.raw, cfg.path.parent))
            assert rep.ok, rep.to_dict()
            master.send(can.Message(arbitration_id=0x000, data=[0x01, 0],
                                    is_extended_id=False))          # NMT start all
            sync = _Sync(master, 100.0)
            sync.start()
            time.sleep(0.2)
            frames = [
                can.Message(arbitration_id=0x201, data=[0x06, 0, 0, 0],
                            is_extended_id=False),                  # RPDO1: drive 1 shutdown
                can.Message(arbitration_id=0x083, data=bytes.fromhex("1023010000000000"),
                            is_extended_id=False),                  # EMCY 0x2310 from 3
                can.Message(arbitration_id=0x730, data=[5], is_extended_id=False),
                can.Message(arbitration_id=0x7F0, data=[1], is_extended_id=False),
                can.Message(arbitration_id=0x004 | 0x020, is_error_frame=True,
                            data=bytes([0, 0x20, 0, 0, 0, 0, 0, 0]),
                            is_extended_id=False)]                  # passive, no ack
            timer = threading.Timer(0.5, lambda: [master.send(m) for m in frames])
            listen = cmd_listen.listen

            def listening(*args: object) -> float:      # the bus is open: send them soon
                timer.start()
                return listen(*args)

            monkeypatch.setattr(cmd_listen, "listen", listening)
            try:
                code, doc = _listen(capsys, "--interface", "virtual", "--channel", channel,
                                    "--seconds", "1.5")
            finally:
                timer.join()
                sync.stop.set()
                sync.join()
    finally:
        emu_bus.shutdown()
        master.shutdown()
    assert code == 0, doc["silent"]
    assert all(n["nmt_state"] == 5 for n in doc["nodes"])
    s = doc["sync"]
    assert 30 < s["rate_hz"] <= 100.5 and s["counter"] is False   # a loaded host: slower
    assert s["jitter_ms_p99"] is not None and s["jitter_ms_p99"] >= 0
    pdos = {p["cob_id"]: p for p in doc["pdos"]}
    for cid in [*(f"0x{0x190 + i:03X}" for i in range(1, 9)),
                *(f"0x{0x1A0 + i:03X}" for i in range(1, 9))]:
        p = pdos[cid]
        assert p["configured"] and p["bytes"] == [4] and "problem" not in p, p
        assert p["rate_hz"] == pytest.approx(s["rate_hz"], rel=0.15), p  # every SYNC
        assert p["expected_hz"] == pytest.approx(s["rate_hz"], abs=0.1)
    assert pdos["0x201"]["pdo"] == "rpdo1" and pdos["0x201"]["configured"]
    assert pdos["0x201"]["frames"] == 1 and pdos["0x201"]["bytes"] == [4]
    assert "0x202" in doc["missing_pdos"]        # nobody commands drive 2
    assert doc["emcy"] == [{"node_id": 3, "error_code": "0x2310", "register": "0x01",
                            "count": 1}]
    assert doc["unknown_nodes"] == [0x30] and doc["unknown_ids"] == [{"id": "0x7F0",
                                                                      "frames": 1}]
    assert doc["bus"]["state"] == "error_passive" and doc["bus"]["error_frames"] == 1
    assert doc["bus"]["classes"] == {"controller": 1, "no_ack": 1}


def _frame(cid: int, data: bytes, t: float) -> can.Message:
    return can.Message(arbitration_id=cid, data=data, is_extended_id=False, timestamp=t)


def test_bus_view_rates_jitter_and_counter() -> None:
    cfg = config()
    view = BusView(canopen_config_of(cfg.raw, cfg.path.parent), BusHealth(None, "virtual"))
    t0 = 1000.0
    counter = 0
    for k in range(400):                        # 2 s of 200 Hz SYNC, counter 1..240
        t = t0 + k * 0.005 + (0.0003 if k % 50 == 7 else 0.0)     # some late SYNCs
        counter = counter % 240 + 1
        if k != 300:                            # one SYNC lost: a counter gap
            view.feed(_frame(0x080, bytes([counter]), t), 0.0)
        view.feed(_frame(0x191, bytes(4), t + 0.0002), 0.0)
        view.feed(_frame(0x1A1, bytes(6), t + 0.0003), 0.0)     # not the configured 4 bytes
        if k % 20 == 0:                         # the drive status every 100 ms
            view.feed(_frame(0x181, bytes(4), t + 0.0004), 0.0)
        if k % 40 == 0:
            view.feed(_frame(0x711, bytes([127]), t + 0.0001), 0.0)
    doc = view.report(2.0)
    s = doc["sync"]
    assert s["counter"] and s["counter_gaps"] == 1 and s["frames"] == 399
    assert s["rate_hz"] == pytest.approx(200.0, rel=0.01)
    assert s["period_ms_median"] == pytest.approx(5.0, abs=1e-6)
    assert s["jitter_ms_max"] == pytest.approx(5.0, abs=1e-3)          # the lost one
    assert 0.2 <= s["jitter_ms_p99"] <= 0.31
    pdos = {p["cob_id"]: p for p in doc["pdos"]}
    assert pdos["0x191"]["rate_hz"] == pytest.approx(200.0, rel=0.01)
    assert pdos["0x191"]["expected_hz"] == pytest.approx(200.0, rel=0.01)
    assert pdos["0x1A1"]["problem"] == "[6] bytes, the configured mapping has 4"
    assert pdos["0x181"]["rate_hz"] == pytest.approx(10.0, rel=0.01)
    assert pdos["0x181"]["expected_hz"] is None and pdos["0x181"]["max_hz"] == 100.0
    n11 = next(n for n in doc["nodes"] if n["node_id"] == 0x11)
    assert (n11["nmt_state_name"], n11["heartbeat_hz"]) == ("pre-operational", 5.0)
    n01 = next(n for n in doc["nodes"] if n["node_id"] == 0x01)
    assert n01["seen"] and n01["problem"] == "heard, but no heartbeat (0x1017 = 0?)"
    assert not doc["ok"] and 0x12 in doc["silent"]


def test_listen_only_bus_refuses_to_send() -> None:
    lo = open_listen_only(BusSettings(interface="virtual", channel=f"t-{uuid.uuid4().hex}"))
    try:
        assert isinstance(lo.bus, ReceiveOnlyBus) and not lo.controller_silent
        with pytest.raises(can.CanOperationError, match="receive-only"):
            lo.bus.send(can.Message(arbitration_id=0x080, is_extended_id=False))
        assert "nothing is sent" in lo.note
    finally:
        lo.bus.shutdown()
    assert SILENT["pcan"] == {"state": can.BusState.PASSIVE}


def test_cob_services() -> None:
    assert cob_service(0x000) == ("nmt", None) and cob_service(0x080) == ("sync", None)
    assert cob_service(0x085) == ("emcy", 5) and cob_service(0x191) == ("tpdo1", 0x11)
    assert cob_service(0x2A1) == ("tpdo2", 0x21) and cob_service(0x503) == ("rpdo4", 3)
    assert cob_service(0x5A1) == ("sdo_response", 0x21)
    assert cob_service(0x611) == ("sdo_request", 0x11)
    assert cob_service(0x77F) == ("heartbeat", 0x7F) and cob_service(0x7E5) == ("lss", None)
    assert cob_service(0x700) == ("unknown", None) and cob_service(0x7F0) == ("unknown", None)


def test_listen_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["listen", "--seconds", "soon"]) == 2
    assert "--seconds" in capsys.readouterr().err
    assert main(["listen", "--interface", "remote", "--channel", "ws://127.0.0.1:9/"]) == 2
    assert "python-can-remote" in capsys.readouterr().err


def test_silent_options_are_the_interfaces_own() -> None:
    """Each listen-only keyword is one its python-can back-end reads (no adapter needed)."""
    import importlib
    import inspect

    from can.interfaces import BACKENDS
    from can.interfaces.kvaser import canlib

    for name, kwargs in SILENT.items():
        module, cls = BACKENDS[name]
        bus_class = getattr(importlib.import_module(module), cls)
        params = inspect.signature(bus_class.__init__).parameters
        source = inspect.getsource(bus_class)
        for key in kwargs:
            assert key in params or f'"{key}"' in source, (name, key)
    assert SILENT["kvaser"]["driver_mode"] is canlib.DRIVER_MODE_SILENT


def test_sync_counter_wraps_at_its_overflow() -> None:
    import dataclasses

    cfg = config()
    co = canopen_config_of(cfg.raw, cfg.path.parent)

    def gaps(overflow: int, counters: list[int]) -> int:
        view = BusView(dataclasses.replace(co, sync_counter_overflow=overflow),
                       BusHealth(None, "virtual"))
        for k, c in enumerate(counters):
            view.feed(_frame(0x080, bytes([c]), 10.0 + 0.005 * k), 0.0)
        return view.report(1.0)["sync"]["counter_gaps"]

    assert gaps(240, [239, 240, 1, 2]) == 0 and gaps(240, [239, 240, 0, 1]) == 1
    assert gaps(0, [254, 255, 0, 1]) == 0 and gaps(0, [254, 0, 1, 3]) == 2


def test_any_frame_is_taken_without_an_exception() -> None:
    """Seeded random frames of every kind (ids in and outside CANopen's set, extended,
    remote, error frames, FD lengths): the view counts each and reports."""
    import random

    rng = random.Random(12)
    cfg = config()
    view = BusView(canopen_config_of(cfg.raw, cfg.path.parent), BusHealth(None, "virtual"))
    n = 20_000
    for k in range(n):
        kind = rng.random()
        ext = kind < 0.05
        err = 0.05 <= kind < 0.15
        length = rng.choice((0, 1, 2, 3, 4, 6, 8, 12, 64))
        view.feed(can.Message(arbitration_id=rng.randrange(1 << (29 if ext else 11)),
                              is_extended_id=ext, is_error_frame=err,
                              is_remote_frame=0.15 <= kind < 0.2,
                              is_fd=length > 8, data=rng.randbytes(length),
                              timestamp=k * 1e-4), 0.0)
    doc = view.report(2.0)
    assert view.frames + view.health.error_frames == n
    assert doc["extended_frames"] > 0 and doc["remote_frames"] > 0
    assert doc["bus"]["error_frames"] == view.health.error_frames > 0
    assert json.dumps(doc)                      # a plain JSON document


def test_the_controllers_heartbeat_is_the_master_not_a_stranger() -> None:
    """`cdrpr run` produces a heartbeat on 0x700 + canopen.controller_node_id: the bus view
    names it as the controller, with its rate, and keeps it out of the unknown nodes."""
    run_cfg = config()
    cfg = canopen_config_of(run_cfg.raw, run_cfg.path.parent)
    view = BusView(cfg, BusHealth(None, "virtual"))
    master = cfg.controller_node_id
    for k in range(6):
        view.feed(can.Message(arbitration_id=0x700 + master, data=[0x05],
                              is_extended_id=False, timestamp=0.2 * k), 0.2 * k)
    view.feed(can.Message(arbitration_id=0x700 + 0x6E, data=[0x05], is_extended_id=False,
                          timestamp=1.2), 1.2)
    doc = view.report(1.2)
    assert doc["controller"] == {"node_id": master, "heard": True, "heartbeat_hz": 5.0}
    assert doc["unknown_nodes"] == [0x6E]
