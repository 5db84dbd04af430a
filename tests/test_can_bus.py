"""The bus factory (config, precedence, virtual round trip, clear errors) and recording."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
import pytest
from cdrpr.config.schema import ConfigError
from cdrpr.drivers import cia402
from cdrpr.drivers.bus import BusError, open_bus, resolve
from cdrpr.drivers.config import BusSettings, parse_can_config
from cdrpr.drivers.recording import BusRecorder, RecordingError


@pytest.fixture(autouse=True)
def _no_python_can_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for key in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setattr(can, "rc", {})
    monkeypatch.setattr("cdrpr.drivers.bus.load_file_config", lambda *a, **k: {})


def _f(frame_id: int, data: bytes, **kw: Any) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, **kw)


SYNC = _f(0x080, bytes((1,)))


# -- config ------------------------------------------------------------------------------
def test_can_section_defaults_and_values() -> None:
    assert parse_can_config({}) == BusSettings()
    s = parse_can_config({"can": {"interface": "socketcan", "channel": "can0",
                                  "bitrate": 500000, "fd": True, "data_bitrate": 2000000,
                                  "load_limit": 0.5, "options": {"state": "ACTIVE"}}})
    assert (s.interface, s.channel, s.bitrate, s.fd, s.data_bitrate, s.load_limit) == (
        "socketcan", "can0", 500000, True, 2000000, 0.5)
    assert s.options == {"state": "ACTIVE"}


@pytest.mark.parametrize(("section", "needle"), [
    ({"interfce": "virtual"}, "can.interfce: unknown key"),
    ({"interface": "nosuch"}, "can.interface: unknown python-can interface 'nosuch'"),
    ({"bitrate": "fast"}, "can.bitrate: must be an integer"),
    ({"bitrate": 2_000_000}, "can.bitrate: must be <= 1000000"),
    ({"data_bitrate": 2_000_000}, "can.data_bitrate: set only with can.fd: true"),
    ({"fd": True, "bitrate": 1_000_000, "data_bitrate": 500_000}, "can.data_bitrate: must be >="),
    ({"load_limit": 0}, "can.load_limit: must be > 0"),
    ({"load_limit": 1.5}, "can.load_limit: must be <= 1"),
    ({"channel": [1]}, "can.channel: must be a string or an integer"),
    ({"dbc": "cdrpr.dbc"}, "can.dbc: there is no frame-map DBC any more"),
    ({"options": {"bitrate": 5}}, "can.options.bitrate: set by its own key"),
])
def test_can_section_errors_name_the_key(section: dict[str, Any], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        parse_can_config({"can": section})


def test_shipped_config_has_a_can_section() -> None:
    from cdrpr.tools.config_loader import load_config

    s = load_config().can
    assert s.interface is None and s.channel is None  # left to python-can's config
    assert s.bitrate == 1_000_000 and s.fd is False and s.load_limit == 0.6


# -- precedence ----------------------------------------------------------------------------
def test_defaults_are_the_virtual_bus() -> None:
    r = resolve(BusSettings())
    assert (r.interface, r.channel, r.bitrate, r.fd) == ("virtual", "cdrpr", 1_000_000, False)
    assert r.sources["interface"] == "default"


def test_python_can_environment_fills_what_the_yaml_leaves_unset(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can1")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    r = resolve(BusSettings())
    assert (r.interface, r.channel, r.bitrate) == ("socketcan", "can1", 500_000)
    assert r.sources == {"interface": "environment", "channel": "environment",
                         "bitrate": "environment", "fd": "default"}
    # YAML beats the environment; CLI beats YAML
    r = resolve(BusSettings(bitrate=250_000))
    assert r.bitrate == 250_000 and r.interface == "socketcan"
    cli = BusSettings(bitrate=250_000).with_overrides(bitrate=125_000, interface=None)
    assert resolve(cli).bitrate == 125_000
    # another interface chosen above: the environment's channel is not taken for it
    r = resolve(BusSettings(interface="virtual"))
    assert (r.interface, r.channel) == ("virtual", "cdrpr")
    # and python-can's config can be switched off
    assert resolve(BusSettings(), python_can_config=False).interface == "virtual"


def test_can_rc_comes_before_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(can, "rc", {"interface": "virtual", "channel": "from-rc"})
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    r = resolve(BusSettings())
    assert (r.interface, r.channel, r.sources["interface"]) == ("virtual", "from-rc", "can.rc")


def test_bad_python_can_values_are_named(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "nosuch")
    with pytest.raises(BusError, match=r"'nosuch' .*from environment.* not a python-can"):
        resolve(BusSettings())
    monkeypatch.delenv("CAN_INTERFACE")
    monkeypatch.setenv("CAN_BITRATE", "fast")
    with pytest.raises(BusError, match=r"bitrate 'fast' .*environment"):
        resolve(BusSettings())


# -- opening ------------------------------------------------------------------------------
def test_virtual_round_trip_through_open_bus() -> None:
    settings = BusSettings(channel="test-round-trip")
    ctl, dev = open_bus(settings), open_bus(settings)
    try:
        ctl.send(SYNC)
        msg = dev.recv(2.0)
        assert msg is not None and (msg.arbitration_id, bytes(msg.data)) == (0x080, b"\x01")
        dev.send(_f(0x191, (1234).to_bytes(4, "little")))
        back = ctl.recv(2.0)
        assert back is not None and int.from_bytes(back.data, "little") == 1234
    finally:
        ctl.shutdown()
        dev.shutdown()


def test_an_unavailable_interface_gives_a_clear_error() -> None:
    with pytest.raises(BusError) as exc:
        open_bus(BusSettings(interface="socketcan", channel="cdrpr-no-such-can9"))
    text = str(exc.value)
    assert "interface 'socketcan'" in text and "channel 'cdrpr-no-such-can9'" in text
    # the kernel here has no AF_CAN (errno 97) or lacks the device: either way, what to do
    assert "virtual" in text or "ip link" in text


def test_a_missing_back_end_gives_a_clear_error() -> None:
    with pytest.raises(BusError, match=r"interface 'pcan'.*install"):
        open_bus(BusSettings(interface="pcan", channel="PCAN_USBBUS1"))


def test_a_bridge_that_does_not_answer_gives_a_clear_error() -> None:
    with pytest.raises(BusError, match="python-can-remote server"):
        open_bus(BusSettings(interface="remote", channel="ws://127.0.0.1:9/"))


# -- recording ------------------------------------------------------------------------------
@pytest.mark.parametrize("ext", [".blf", ".asc", ".log", ".trc"])
def test_recording_round_trip(tmp_path: Path, ext: str) -> None:
    sent = [SYNC, _f(0x203, cia402.ENABLE_OPERATION.to_bytes(2, "little") + b"\x96\x00")]
    received = [_f(0x191, (5).to_bytes(4, "little")), _f(0x1A8, (1250).to_bytes(4, "little")),
                _f(0x0A1, cia402.ERROR_SENSOR.to_bytes(2, "little") + b"\x01ab\x00\x00\x00")]
    path = tmp_path / f"bus{ext}"
    with BusRecorder(path) as rec:
        rec.tx(sent[0])
        for m in received:
            rec.rx(m)
        rec.tx(sent[1])
    assert rec.frames == 5
    back = list(can.LogReader(str(path)))
    expect = [sent[0], *received, sent[1]]
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in back] == [
        (m.arbitration_id, bytes(m.data), False) for m in expect]
    assert [m.is_rx for m in back] == [False, True, True, True, False]


def test_recorder_as_a_notifier_listener(tmp_path: Path) -> None:
    a = open_bus(BusSettings(channel="rec-listener"))
    b = open_bus(BusSettings(channel="rec-listener"))
    path = tmp_path / "n.asc"
    rec = BusRecorder(path)
    notifier = can.Notifier(b, [rec])
    try:
        for k in range(10):
            rec.send(a, _f(0x080, bytes((k + 1,))))  # the sending side records Tx
        deadline = time.monotonic() + 5
        while rec.frames < 20 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        notifier.stop()
        rec.stop()
        a.shutdown()
        b.shutdown()
    back = list(can.LogReader(str(path)))
    assert len(back) == 20  # 10 sent + 10 received through the listener
    assert sum(not m.is_rx for m in back) == 10


def test_recorder_refuses_an_unknown_format(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"unknown CAN log format '\.mp3'"):
        BusRecorder(tmp_path / "x.mp3")
    with pytest.raises(RecordingError, match="cannot write"):
        BusRecorder(tmp_path / "no" / "such" / "dir.asc")


def test_recording_replays_with_the_python_can_player(tmp_path: Path) -> None:
    path = tmp_path / "replay.blf"
    with BusRecorder(path) as rec:
        for k in range(5):
            rec.tx(_f(0x080, bytes((k + 1,))))
    out = subprocess.run([sys.executable, "-m", "can.player", "-i", "virtual", "-c", "replay",
                          "--ignore-timestamps", str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_can_fd_is_configuration() -> None:
    settings = BusSettings(channel="fd-round-trip", fd=True, data_bitrate=5_000_000)
    r = resolve(settings)
    assert r.fd and r.timing.data_bitrate == 5_000_000
    a, b = open_bus(settings), open_bus(settings)
    try:
        a.send(_f(0x192, (-9).to_bytes(4, "little", signed=True), is_fd=True,
                  bitrate_switch=True))
        msg = b.recv(2.0)
        assert msg is not None and msg.is_fd and msg.bitrate_switch
        assert int.from_bytes(msg.data, "little", signed=True) == -9
    finally:
        a.shutdown()
        b.shutdown()
