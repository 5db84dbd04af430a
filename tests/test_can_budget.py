"""The bus-load budget against the hand arithmetic of docs/can.md, and `cdrpr can-map`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cdrpr.config import config_path
from cdrpr.drivers.budget import (
    BudgetError,
    BusTiming,
    canopen_budget,
    classical_frame_bits,
    fd_frame_bits,
)
from cdrpr.drivers.canopen_config import CanopenConfig, canopen_config_of
from cdrpr.tools.cli import main
from cdrpr.tools.config_loader import load_config

# docs/can.md: SYNC with counter (1 B) + per cable RPDO, encoder and tension TPDO (4 B each)
HAND_CYCLE_BITS = 65 + 3 * 8 * 95                          # 2345
# the drives' status TPDO (4 B) at most once per 10 ms inhibit time, 24 + 1 heartbeats at 5 Hz
HAND_PERIODIC_BPS = 8 * 100 * 95 + 25 * 5 * 65             # 84 125
HAND_LOAD_200 = (200 * 2345 + 84_125) / 1e6                # 0.553125
HAND_MAX_RATE = (0.6e6 - 84_125) / 2345                    # 219.99


@pytest.fixture(scope="module")
def net() -> CanopenConfig:
    return canopen_config_of({})


def test_classical_formula() -> None:
    assert [classical_frame_bits(n) for n in (0, 1, 4, 6, 8)] == [55, 65, 95, 115, 135]
    with pytest.raises(ValueError, match=r"0\.\.8 data bytes"):
        classical_frame_bits(9)


def test_fd_formula() -> None:
    # 8 bytes: nominal 17 + 4 stuff + CRC delimiter + ACK 2 + EOF 7 + IFS 3 = 34;
    # data 5 + 64 + (floor(85/4) - 4 = 17) + 4 + 17 + 6 = 113
    assert fd_frame_bits(8) == (34, 113)
    # 64 bytes: CRC-21, 7 fixed stuff bits: 5 + 512 + (floor(533/4) - 4 = 129) + 4 + 21 + 7
    assert fd_frame_bits(64) == (34, 678)
    assert fd_frame_bits(9) == fd_frame_bits(12)  # padded to a valid FD length
    # without bit-rate switch an FD frame is longer than a classical one; with 5x it is shorter
    assert BusTiming(10**6, True).frame_bits(8) == 147 > 135
    assert BusTiming(10**6, True, 5 * 10**6).frame_bits(8) == pytest.approx(34 + 113 / 5)


def test_budget_matches_the_hand_arithmetic(net: CanopenConfig) -> None:
    b = canopen_budget(net, 200.0)
    assert b.frames_per_cycle == 25
    assert b.cycle_frame_bits == HAND_CYCLE_BITS == 2345
    assert b.periodic_bits_per_s == HAND_PERIODIC_BPS == 84_125
    assert b.bus_load == pytest.approx(HAND_LOAD_200)
    assert b.bits_per_cycle == pytest.approx(2345 + 84_125 / 200)
    assert b.max_rate_hz == pytest.approx(HAND_MAX_RATE)
    assert round(b.max_rate_hz, 1) == 220.0
    b.check()
    over = canopen_budget(net, 250.0)
    with pytest.raises(BudgetError, match=r"loop rate 250 Hz .* 67\.0% .* limit 60%"):
        over.check()


def test_the_max_rate_is_the_edge(net: CanopenConfig) -> None:
    b = canopen_budget(net, 200.0)
    assert canopen_budget(net, b.max_rate_hz * 0.999).ok
    assert not canopen_budget(net, b.max_rate_hz * 1.001).ok


def test_twelve_cables_do_not_fit_200_hz_on_one_classical_bus() -> None:
    """m = 12 with the shipped mapping: 65 + 36 × 95 = 3485 bit a cycle and 12 status TPDOs
    at 100/s + 37 heartbeats at 5/s = 126 025 bit/s: 82.3 % at 200 Hz. The example robot
    runs at 100 Hz (47.5 %); 200 Hz needs CAN FD or a second bus."""
    cfg = load_config(str(config_path("twelve_cable.yaml")))
    net = canopen_config_of(cfg.raw, cfg.path.parent)
    b = canopen_budget(net, 200.0)
    assert b.cycle_frame_bits == 65 + 36 * 95
    assert b.periodic_bits_per_s == 12 * 100 * 95 + 37 * 5 * 65
    assert b.bus_load == pytest.approx((200 * 3485 + 126_025) / 1e6)
    with pytest.raises(BudgetError, match=r"200 Hz .* 82\.3% .*\(37 frames, 3485 bit a cycle"):
        b.check()
    assert canopen_budget(net, cfg.loop.rate_hz).ok and cfg.loop.rate_hz == 100.0
    assert canopen_budget(net, 200.0, BusTiming(10**6, True, 5 * 10**6)).ok


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict, str]:
    code = main(["can-map", *argv])
    out = capsys.readouterr()
    return code, json.loads(out.out) if out.out else {}, out.err


def test_can_map_json(capsys: pytest.CaptureFixture[str]) -> None:
    code, doc, err = run_cli(capsys)
    assert code == 0 and err == ""
    assert doc["frames_per_cycle"] == 25
    assert doc["bits_per_cycle"] == pytest.approx(2345 + 84_125 / 200)
    assert doc["bus_load"] == pytest.approx(HAND_LOAD_200)
    assert doc["max_rate_hz"] == pytest.approx(HAND_MAX_RATE)
    assert doc["bitrate"] == 1_000_000 and doc["rate_hz"] == 200
    assert doc["canopen"]["bus_load"] == doc["bus_load"]
    names = {f["name"]: f for f in doc["frames"]}
    assert len(names) == 32
    enc = names["encoder 1 tpdo1"]
    assert (enc["id"], enc["node_id"], enc["length"], enc["timing"]) == (0x191, 0x11, 4, "sync")
    assert enc["objects"] == ["0x6004:0"]
    assert names["drive 3 tpdo1"]["timing"] == "event"
    assert names["drive 3 rpdo1"]["objects"] == ["0x6040:0", "0x6071:0"]


def test_can_map_refuses_a_rate_the_bus_cannot_carry(capsys: pytest.CaptureFixture[str]) -> None:
    code, doc, err = run_cli(capsys, "--rate", "400", "--no-frames")
    assert code == 2
    # (400 × 2345 + 84 125) / 10⁶ (docs/can.md)
    assert doc["bus_load"] == pytest.approx((400 * 2345 + 84_125) / 1e6)
    assert "the CANopen PDO set: loop rate 400 Hz" in err and "102.2%" in err
    assert "limit 60%" in err
    # a faster bus carries it
    code, doc, _ = run_cli(capsys, "--rate", "400", "--fd", "--data-bitrate", "5000000",
                           "--no-frames")
    assert code == 0 and doc["fd"] is True
    code, doc, _ = run_cli(capsys, "--rate", "80", "--bitrate", "500000", "--no-frames")
    assert code == 0 and doc["bus_load"] == pytest.approx((80 * 2345 + 84_125) / 5e5)
    code, _, _ = run_cli(capsys, "--rate", "100", "--bitrate", "500000", "--no-frames")
    assert code == 2   # the PDO set needs 63.7 % of a 500 kbit/s bus at 100 Hz


def test_can_map_reads_the_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = config_path("prototype.yaml").read_text()
    cfg = tmp_path / "c.yaml"
    cfg.write_text(text.replace("  bitrate: 1000000", "  bitrate: 500000")
                       .replace("  load_limit: 0.6", "  load_limit: 0.5"))
    code, doc, err = run_cli(capsys, "--config", str(cfg), "--no-frames")
    assert code == 2 and doc["bitrate"] == 500_000 and doc["load_limit"] == 0.5
    assert "limit 50%" in err


def test_can_map_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["can-map", "--rate", "-5"]) == 2
    assert "-5 is outside [1, 10000] Hz" in capsys.readouterr().err
    assert main(["can-map", "--data-bitrate", "5000000"]) == 2
    assert "needs CAN FD" in capsys.readouterr().err
