"""The issue's done-when commands, run as the operator runs them (a `cdrpr` subprocess):
exit status, the one-line reason, the report, and the recordings complete up to the fault
and closed cleanly (the CAN log read back to its last frame, the .rrd verified).
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.pdo_layout import build_layout
from cdrpr.tools.config_loader import load_config

CFG = load_config(None)


def _env(tmp: Path) -> dict[str, str]:
    home = tmp / "home"
    home.mkdir(exist_ok=True)
    env = dict(os.environ)
    env.update({"HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config"),
                "XDG_DATA_HOME": str(home / ".local/share"),
                "XDG_CACHE_HOME": str(home / ".cache"), "CI": "1"})
    return env


def _cdrpr(tmp: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cdrpr.tools.cli", *args], cwd=tmp,
                          env=_env(tmp), capture_output=True, text=True, timeout=300)


def _reason(stderr: str) -> str:
    lines = [ln for ln in stderr.strip().splitlines() if ln.startswith("cdrpr:")]
    assert len(lines) == 1, stderr
    return lines[0]


def test_cable_break_at_rest_stops_safely_with_complete_recordings(tmp_path) -> None:
    p = _cdrpr(tmp_path, "run", "--emulate", "--lockstep", "--trajectory", "hold",
               "--fault", "cable-break:3@2", "--duration", "4", "--report", "r.json",
               "--rerun-save", "run.rrd", "--can-log", "run.log")
    assert p.returncode == 1, p.stderr
    reason = _reason(p.stderr)
    assert reason.startswith("cdrpr: safe_stop: cable_break: cable 3 broken"), reason
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["exit"] == "safe_stop"
    breaks = [e for e in report["events"] if e["kind"] == "cable_break"]
    assert len(breaks) == 1 and 2.0 <= breaks[0]["t"] <= 2.02, report["events"]
    ten = report["tension"]
    assert ten["limit_min_n"] <= ten["min_n"] and ten["max_n"] <= ten["limit_max_n"]

    # the CAN log: every cycle's SYNC, readable to the end, every drive command in bounds,
    # the run ends with every drive disabled
    layout = build_layout(canopen_config_of({}))
    rpdo = {f.cob_id: f for f in layout.commands}
    r = CFG.robot
    per_mille_nm = 4000e-6         # 0x6076 of the emulated drives: 4000 mN·m
    syncs = 0
    last_cw: dict[int, int] = {}
    lo = np.array(r.tension_min) * r.drum_radius - 1e-6
    hi = np.array(r.tension_max) * r.drum_radius + 1e-6
    with can.LogReader(str(tmp_path / "run.log")) as reader:
        for msg in reader:
            if msg.arbitration_id == 0x080:
                syncs += 1
            elif msg.arbitration_id in rpdo:
                f = rpdo[msg.arbitration_id]
                cw, raw = struct.unpack(f.fmt, bytes(msg.data))   # 0x6040, 0x6071 ‰
                torque = raw * per_mille_nm
                if cia402.is_enable_operation(cw) or torque != 0.0:
                    assert lo[f.winch] <= torque <= hi[f.winch], (f.winch, torque, cw)
                last_cw[f.winch] = cw
    assert syncs == report["cycles"]
    assert len(last_cw) == 8 and not any(cia402.is_enable_operation(c)
                                         for c in last_cw.values())

    from cdrpr.tools.telemetry_sinks import _viewer_executable

    exe = _viewer_executable()
    if exe is None:
        pytest.skip("the rerun CLI is not installed with rerun-sdk")
    v = subprocess.run([exe, "rrd", "verify", str(tmp_path / "run.rrd")], env=_env(tmp_path),
                       capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr


def test_drive_fault_mid_trajectory_stops_safely_and_says_why(tmp_path) -> None:
    p = _cdrpr(tmp_path, "run", "--emulate", "--lockstep", "--trajectory", "sway",
               "--fault", "drive-fault:5@3", "--duration", "5")
    assert p.returncode == 1, p.stderr
    reason = _reason(p.stderr)
    # the drive's EMCY is on the bus in the cycle of the fault, before its status TPDO
    assert reason.startswith("cdrpr: safe_stop: emcy: EMCY from node 0x05: error code 0x5000"), \
        reason
    summary = json.loads(p.stdout)
    assert summary["exit"] == "safe_stop"
    assert (tmp_path / "cdrpr-run.rrd").stat().st_size > 0
