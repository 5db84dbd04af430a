"""The bus-load budget against the hand arithmetic of docs/can.md, and `cdrpr can-map`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cdrpr.drivers.budget import (
    BudgetError,
    BusTiming,
    classical_frame_bits,
    compute_budget,
    fd_frame_bits,
)
from cdrpr.drivers.frames import FrameMap
from cdrpr.tools.cli import main

# docs/can.md, "Hand arithmetic: the default map at 1 Mbit/s"
HAND_CYCLE_BITS = 65 + 8 * 115 + 8 * 95 + 8 * 95          # 2505
HAND_PERIODIC_BPS = 8 * 115 * 10 + 25 * 65 * 5            # 17 325
HAND_LOAD_200 = (200 * 2505 + 17_325) / 1e6               # 0.518325
HAND_MAX_RATE = (0.6e6 - 17_325) / 2505                   # 232.6


@pytest.fixture(scope="module")
def fm() -> FrameMap:
    return FrameMap.load()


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


def test_budget_matches_the_hand_arithmetic(fm: FrameMap) -> None:
    b = compute_budget(fm, 200.0)
    assert b.frames_per_cycle == 25
    assert b.cycle_frame_bits == HAND_CYCLE_BITS == 2505
    assert b.periodic_bits_per_s == HAND_PERIODIC_BPS == 17_325
    assert b.bus_load == pytest.approx(HAND_LOAD_200)
    assert b.bits_per_cycle == pytest.approx(2505 + 17_325 / 200)
    assert b.max_rate_hz == pytest.approx(HAND_MAX_RATE)
    assert round(b.max_rate_hz, 1) == 232.6
    b.check()
    over = compute_budget(fm, 250.0)
    with pytest.raises(BudgetError, match=r"loop rate 250 Hz .* 64\.4% .* limit 60%"):
        over.check()


def test_the_max_rate_is_the_edge(fm: FrameMap) -> None:
    b = compute_budget(fm, 200.0)
    assert compute_budget(fm, b.max_rate_hz * 0.999).ok
    assert not compute_budget(fm, b.max_rate_hz * 1.001).ok


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict, str]:
    code = main(["can-map", *argv])
    out = capsys.readouterr()
    return code, json.loads(out.out) if out.out else {}, out.err


def test_can_map_json(capsys: pytest.CaptureFixture[str]) -> None:
    code, doc, err = run_cli(capsys)
    assert code == 0 and err == ""
    assert doc["frames_per_cycle"] == 25
    assert doc["bits_per_cycle"] == pytest.approx(2505 + 17_325 / 200)
    assert doc["bus_load"] == pytest.approx(HAND_LOAD_200)
    assert doc["max_rate_hz"] == pytest.approx(HAND_MAX_RATE)
    assert doc["bitrate"] == 1_000_000 and doc["rate_hz"] == 200
    names = {f["name"]: f for f in doc["frames"]}
    assert names["ENCODER_1"]["id"] == "0x191" and names["ENCODER_1"]["length"] == 6
    assert names["HEARTBEAT_CONTROLLER"]["period_ms"] == 200


def test_can_map_refuses_a_rate_the_bus_cannot_carry(capsys: pytest.CaptureFixture[str]) -> None:
    code, doc, err = run_cli(capsys, "--rate", "400", "--no-frames")
    assert code == 2
    assert doc["bus_load"] == pytest.approx((400 * 2505 + 17_325) / 1e6)
    # the PDO set the run uses decides: (400 × 2345 + 84 125) / 10⁶ (docs/can.md)
    assert doc["canopen"]["bus_load"] == pytest.approx((400 * 2345 + 84_125) / 1e6)
    assert "the CANopen PDO set: loop rate 400 Hz" in err and "102.2%" in err
    assert "limit 60%" in err
    # a faster bus carries it
    code, doc, _ = run_cli(capsys, "--rate", "400", "--fd", "--data-bitrate", "5000000",
                           "--no-frames")
    assert code == 0 and doc["fd"] is True
    code, doc, _ = run_cli(capsys, "--rate", "80", "--bitrate", "500000", "--no-frames")
    assert code == 0 and doc["bus_load"] == pytest.approx((80 * 2505 + 17_325) / 5e5)
    assert doc["canopen"]["bus_load"] == pytest.approx((80 * 2345 + 84_125) / 5e5)
    code, _, _ = run_cli(capsys, "--rate", "100", "--bitrate", "500000", "--no-frames")
    assert code == 2   # the PDO set needs 63.7 % of a 500 kbit/s bus at 100 Hz


def test_can_map_reads_the_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from cdrpr.config import config_path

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
