"""Digest of lockstep runs: the proof that a refactoring of the loop changed no number.

    python -m cdrpr.tools.lockstep_digest [--duration S] [--json] [--only NAME ...]

Runs the controller against the in-process emulator in lockstep (deterministic) on the six
single-axis trajectories, wave, heave-step, and wave with a cable break and with a dead tension
sensor, and prints for each run one SHA-256 over every number of its report (`cdrpr run
--report`, without the wall-clock ``timing`` object) and one over the per-cycle `RunRecord`
arrays, with a few headline figures beside them. Run it before and after a change (or on two
branches): identical digests mean bit-identical records. With ``--json`` each run also has
``columns``: a digest of every `RunRecord` array on its own (the device columns too), so a
change that moves one column (a state renamed, say) shows which one and leaves the others
provably alike.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from typing import Any

import numpy as np
from cdrpr.sim.faults import parse_fault
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.service import ControllerChoice
from cdrpr.tools.session import make_report, run_lockstep

#: name → (trajectory, faults)
RUNS: dict[str, tuple[str, tuple[str, ...]]] = {
    "sway": ("sway", ()), "surge": ("surge", ()), "heave": ("heave", ()),
    "pitch": ("pitch", ()), "roll": ("roll", ()), "yaw": ("yaw", ()),
    "wave": ("wave", ()), "heave-step": ("heave-step", ()),
    "wave+cable-break": ("wave", ("cable-break:3@3",)),
    "wave+tension-dead": ("wave", ("tension-dead:3@2",)),
}
#: the report's wall-clock parts (not deterministic in lockstep either): the timing, and the
#: count of heartbeats received, since the emulator's heartbeats before the first SYNC are
#: on the wall clock (sim/emulator.py) while the controller waits for every node's first
WALL_CLOCK_KEYS = ("timing",)
WALL_CLOCK_FRAMES = ("heartbeat",)
RECORD_ARRAYS = ("t", "cycle", "state", "desired", "estimate", "tensions_cmd",
                 "tensions_meas", "lengths")


def report_digest(report: dict[str, Any]) -> str:
    """SHA-256 of the report without its wall-clock parts (floats in repr: every bit)."""
    kept = {k: v for k, v in report.items() if k not in WALL_CLOCK_KEYS}
    frames = kept.get("frames")
    if isinstance(frames, dict) and isinstance(frames.get("received"), dict):
        received = {k: v for k, v in frames["received"].items() if k not in WALL_CLOCK_FRAMES}
        kept["frames"] = {**frames, "received": received}
    text = json.dumps(kept, sort_keys=True, default=repr, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def record_digest(record: Any) -> str:
    """SHA-256 over the valid rows of every `RunRecord` array (raw bytes)."""
    h = hashlib.sha256()
    n = record.cycles
    for name in RECORD_ARRAYS:
        a = np.ascontiguousarray(getattr(record, name)[:n])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(a.tobytes())
    h.update(repr(record.tracking_start_t).encode())
    return h.hexdigest()


def column_digests(record: Any) -> dict[str, str]:
    """Per `RunRecord` array (its valid rows, raw bytes): the first 16 hex digits of its
    SHA-256."""
    n = record.cycles
    out = {}
    for name, value in vars(record).items():
        if isinstance(value, np.ndarray):
            a = np.ascontiguousarray(value[:n])
            out[name] = hashlib.sha256(str(a.dtype).encode() + a.tobytes()).hexdigest()[:16]
    return out


def digest_run(name: str, duration_s: float, config: str | None = None) -> dict[str, Any]:
    trajectory, faults = RUNS[name]
    cfg = load_config(config)
    choice = ControllerChoice(trajectory=trajectory, rate_hz=cfg.loop.rate_hz)
    result = run_lockstep(cfg, choice, duration_s,
                          faults=tuple(parse_fault(f) for f in faults))
    report = make_report(cfg, result, trajectory=trajectory, duration_s=duration_s,
                         rate_hz=cfg.loop.rate_hz)
    tracking = report.get("tracking") or {}
    return {"run": name, "cycles": report["cycles"], "exit": report["exit"],
            "rms_position_mm": tracking.get("rms_position_mm"),
            "reason": report.get("reason"),
            "report_sha256": report_digest(report),
            "record_sha256": record_digest(result.loop.record),
            "columns": column_digests(result.loop.record)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="lockstep_digest", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=8.0, help="tracking time (default 8 s)")
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--only", nargs="+", choices=tuple(RUNS), help="a subset of the runs")
    p.add_argument("--json", action="store_true", help="one JSON object per run")
    args = p.parse_args(argv)
    for name in args.only or RUNS:
        d = digest_run(name, args.duration, args.config)
        if args.json:
            print(json.dumps(d), flush=True)
        else:
            print(f"{name:<18} {d['cycles']:>5} {d['exit']:<10} "
                  f"report {d['report_sha256'][:16]}  record {d['record_sha256'][:16]}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
