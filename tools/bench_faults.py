"""Run the fault matrix (docs/faults.md) and print what each row measured: the first fault
event, the cycles from the fault to it, the outcome, the command-bounds check, the cost."""

from __future__ import annotations

import argparse
import time

import numpy as np
from cdrpr.sim.faults import parse_fault
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.faultlab import MATRIX, Extras, FaultRun, command_violations, run_fault

_QUIET = frozenset({"nodes", "enabled", "tracking", "complete", "stopped", "scheduling"})
EXTRAS: list[tuple[str, str, float, float, Extras]] = [
    ("10 % frame loss", "hold", 2.0, 1.0, Extras(loss=0.10, loss_seed=3, loss_start_s=1.0)),
    ("junk 40 unknown + 40 wrong-length / cycle", "hold", 1.0, 0.8,
     Extras(junk_unknown=40, junk_wrong_length=40, junk_start_s=0.8)),
    ("emulator restarted", "hold", 1.5, 1.0, Extras(restart_at_s=1.0)),
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--json", action="store_true", help="JSON instead of a Markdown table")


def _row(name: str, where: str, at: float, run: FaultRun, wall: float, cpu: float,
         cfg) -> dict:  # type: ignore[no-untyped-def]
    sup = run.loop.supervisor
    first = next((e for e in sup.events if e.kind not in _QUIET), None)
    r = cfg.robot
    bad = command_violations(run, np.array(r.tension_min), np.array(r.tension_max),
                             r.drum_radius)
    return {"fault": name, "where": where, "outcome": run.result.outcome.value,
            "event": first.kind if first else None,
            "cycles": None if first is None else round((first.t - at) / run.loop.period),
            "detail": first.detail if first else "", "command_violations": len(bad),
            "wall_s": round(wall, 2), "cpu_s": round(cpu, 2)}


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    rows = []
    for fault, (traj, duration, at), *_ in MATRIX:
        w, c = time.perf_counter(), time.process_time()
        res = run_fault(cfg, traj, duration, [parse_fault(f"{fault}@{at}")])
        rows.append(_row(fault, traj, at, res, time.perf_counter() - w,
                         time.process_time() - c, cfg))
    for name, traj, duration, at, extras in EXTRAS:
        w, c = time.perf_counter(), time.process_time()
        res = run_fault(cfg, traj, duration, (), extras)
        rows.append(_row(name, traj, at, res, time.perf_counter() - w,
                         time.process_time() - c, cfg))
    if args.json:
        print(jsonout.dumps(rows))
        return 0
    print("| fault | where | first event | cycles after T | outcome | bad commands | wall s "
          "| CPU s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['fault']} | {r['where']} | {r['event'] or '—'} | "
              f"{'—' if r['cycles'] is None else r['cycles']} | {r['outcome']} | "
              f"{r['command_violations']} | {r['wall_s']} | {r['cpu_s']} |")
    print(f"\ntotal: wall {sum(r['wall_s'] for r in rows):.1f} s, CPU "
          f"{sum(r['cpu_s'] for r in rows):.1f} s")
    return 0
