"""`cdrpr bench loop` end to end on a short window: today's figures, a baseline with the
controller's own frames, and the budget beside them — each process's CPU share over the
controller phase, SYNC → last sensor frame as the controller sees it, the emulator's own
wake-up lateness."""

from __future__ import annotations

import json

import pytest
from cdrpr.tools.cli import main


@pytest.mark.xdist_group("wall_clock")   # SCHED_FIFO controller and emulator processes
@pytest.mark.parametrize("transport", ["serve", "relay"])
def test_bench_loop_prints_the_budget_beside_todays_figures(capsys, transport: str) -> None:
    code = main(["bench", "loop", "--duration", "1.5", "--baseline", "0.5",
                 "--transport", transport, "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and doc["transport"] == transport
    c, b = doc["controller"], doc["baseline_io_only"]
    assert c["cycles"] > 0 and b["cycles"] == 100
    for key in ("compute_us", "period_jitter_us", "breakdown_us"):
        assert key in c
    assert {"ratio_compute_p50", "ratio_compute_p99", "load_average"} <= doc.keys()
    # the baseline does the controller's I/O: drives enabled, its torques replayed, so the
    # drives' status PDOs (on change, at most one a drive every 2 cycles) flow in both phases
    # (with disabled drives at torque 0 they came every 100 ms: 0.4 a cycle)
    assert b["enabled_after_cycles"] is not None and b["replayed_torque_rows"] > 0
    fb, fc = b["frames_per_cycle"], c["frames_per_cycle"]
    assert fb["encoder"] == pytest.approx(8.0, abs=0.1) and fc["encoder"] > 7.5
    assert fb["drive_status"] > 1.0 and fc["drive_status"] > 1.0
    cpu = doc["cpu"]
    assert set(cpu) == {"controller", "emulator", "bridge"}
    assert 0.0 < cpu["controller"] < 2.0 and 0.0 < cpu["emulator"] < 2.0
    assert (cpu["bridge"] is None) == (transport == "serve")
    if transport == "relay":
        assert 0.0 <= cpu["bridge"] < 2.0
    for s in (doc["sync_to_last_frame_us"], b["sync_to_last_frame_us"]):
        assert set(s) == {"p50", "p99", "max"}
        assert 0.0 < s["p50"] <= s["p99"] <= s["max"]
    w = doc["emulator_wake_lateness"]
    assert w["wakeups"] > 0 and 0.0 <= w["p50_us"] <= w["p99_us"] <= w["max_us"]
    assert w["late_wakeups"] == len(w["stalls"]) or len(w["stalls"]) == 32
