"""`cdrpr bench host` runs end to end on a short window; the stall policy it shares with the
loop; its argument errors (what the host can do is its job to print, not a test's)."""

from __future__ import annotations

import json
import time

import pytest
from cdrpr.tools.bench_host import wakeups
from cdrpr.tools.cli import main


@pytest.mark.xdist_group("wall_clock")   # pyproject.toml: a SCHED_FIFO sleeper
def test_bench_host_short_run_prints_both_phases_and_the_building_blocks(capsys) -> None:
    code = main(["bench", "host", "--duration", "0.2", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0
    phases = [doc["normal"]] + ([doc["sched_fifo"]] if doc["sched_fifo"] is not None else [])
    assert doc["sched_fifo"] is not None or "SCHED_FIFO" in doc["sched_fifo_refused"]
    for d in phases:
        assert d["wakeups"] == 40
        assert 0.0 <= d["late_p50_us"] <= d["late_p99_us"] <= d["late_max_us"]
        assert 0 <= d["over_one_period"] <= d["over_jitter_bound"] <= d["wakeups"]
    assert all(v > 0.0 for v in doc["building_blocks"].values())


@pytest.mark.xdist_group("wall_clock")
def test_a_late_wakeup_is_counted_once_and_the_schedule_resumes(monkeypatch) -> None:
    # the first wake-up comes 23 ms late (a stall): one wake-up over a period, and the next
    # one is on the schedule again, not a burst of late ones
    real_sleep = time.sleep
    calls = {"n": 0}

    def stalling_sleep(s: float) -> None:
        calls["n"] += 1
        real_sleep(s + (0.023 if calls["n"] == 2 else 0.0))
    monkeypatch.setattr(time, "sleep", stalling_sleep)
    d = wakeups(200.0, 0.1)
    assert d["wakeups"] == 20
    assert d["over_one_period"] == 1, d
    assert d["late_max_us"] >= 22_000   # the sleep ends 0.3 ms before the deadline, then spins


@pytest.mark.parametrize("argv, message", [
    (["--duration", "0"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--rate", "0.5"], "--rate"),
])
def test_bad_arguments_name_what_is_wrong(capsys, argv, message) -> None:
    assert main(["bench", "host", *argv]) == 2
    assert message in capsys.readouterr().err
