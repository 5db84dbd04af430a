"""Ctrl-C (SIGINT) on the long commands — an experiment, the soak, a benchmark: each stops
promptly, says so, exits 130, and flags what was cut short. A real signal to a real `cdrpr`
process (the signal goes to that process only, as `kill -INT PID` sends it; a terminal's
Ctrl-C reaches the whole process group, the experiment's workers included, which the
experiment also forwards to)."""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.xdist_group("wall_clock")

#: from the signal to the process's exit. The loop itself stops within a control period and
#: its controlled stop ramp (0.5 s of emulator time); the rest is the process winding down
#: (worker processes joined, files closed) on a 2-core machine shared with other tests.
STOP_WITHIN_S = 3.0


def _start(tmp_path: Path, *argv: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "cdrpr.tools.cli", *argv], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _wait_for(proc: subprocess.Popen[str], marker: str, timeout: float) -> str:
    """Read stderr until ``marker`` shows up (progress lines end in \\r or \\n)."""
    assert proc.stderr is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    seen = ""
    deadline = time.monotonic() + timeout
    while marker not in seen:
        assert time.monotonic() < deadline, f"no {marker!r} within {timeout} s: {seen[-500:]}"
        assert proc.poll() is None, f"ended early ({proc.returncode}): {seen[-500:]}"
        if sel.select(0.1):
            seen += os.read(proc.stderr.fileno(), 65536).decode()
    return seen


def _interrupt(proc: subprocess.Popen[str]) -> tuple[float, str, str]:
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return time.monotonic() - t0, out, err


def test_ctrl_c_stops_an_experiment_and_flags_its_runs(tmp_path: Path) -> None:
    proc = _start(tmp_path, "experiment", "c3-sweep", "--jobs", "2", "--out", "out")
    _wait_for(proc, "c3-sweep [", 60)
    time.sleep(2.0)                       # two runs under way in the workers
    took, out, err = _interrupt(proc)
    assert proc.returncode == 130, err
    assert took < STOP_WITHIN_S, took
    assert "experiment interrupted by SIGINT" in err
    assert "Traceback" not in err
    assert "ABORTED (SIGINT)" in out
    doc = json.loads((tmp_path / "out" / "c3-sweep" / "c3-sweep.json").read_text())
    assert doc["aborted"] is True and doc["interrupted_by"] == "SIGINT"
    exits = {r["label"]: r["exit"] for r in doc["runs"]}
    assert "aborted" in exits.values() and "not run" in exits.values(), exits
    assert doc["aborted_runs"] == [k for k, v in exits.items() if v != "completed"]
    assert not (tmp_path / "out" / "c3-sweep" / "c3-sweep.png").exists()   # no cut curves


def test_ctrl_c_stops_the_soak_and_the_summary_says_so(tmp_path: Path) -> None:
    proc = _start(tmp_path, "soak", "--minutes", "5", "--json", "soak.json")
    seen = _wait_for(proc, "soak: run 1:", 120)  # the second run is starting
    took, out, err = _interrupt(proc)
    assert proc.returncode == 130, err
    assert took < STOP_WITHIN_S, took
    assert out, seen + err
    summary = json.loads(out)
    assert summary["aborted"] is True and summary["interrupted_by"] == "SIGINT"
    assert summary["verdict"]["ok"] is False
    assert summary["verdict"]["failed"][-1] == "interrupted by SIGINT before the end"
    assert "cdrpr: soak failed: " in err and "Traceback" not in err
    assert json.loads((tmp_path / "soak.json").read_text()) == summary


def test_ctrl_c_stops_a_benchmark(tmp_path: Path) -> None:
    proc = _start(tmp_path, "bench", "plant", "--steps", "5e6")
    _wait_for(proc, "", 1)
    time.sleep(6.0)                       # imported, compiled, stepping
    took, out, err = _interrupt(proc)
    assert proc.returncode == 130, err
    assert took < STOP_WITHIN_S, took
    assert err.strip().splitlines()[-1].startswith("cdrpr: interrupted by SIGINT")
    assert "Traceback" not in err and out == ""


def test_ctrl_c_ends_a_run_with_its_aborted_report(tmp_path: Path) -> None:
    proc = _start(tmp_path, "run", "--emulate", "--lockstep", "--duration", "600",
                  "--report", "r.json", "--rerun-save", "run.rrd")
    deadline = time.monotonic() + 120
    while not (tmp_path / "run.rrd").exists():   # telemetry open: the loop is starting
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.1)
    time.sleep(2.0)
    took, out, err = _interrupt(proc)
    assert proc.returncode == 130, err
    assert took < STOP_WITHIN_S, took
    assert json.loads(out)["exit"] == "aborted"
    assert json.loads((tmp_path / "r.json").read_text())["exit"] == "aborted"
    assert "cdrpr: aborted: interrupted: signal SIGINT" in err
