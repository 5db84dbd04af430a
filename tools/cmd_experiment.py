"""`cdrpr experiment NAME [--out DIR] [--jobs N] [--rrd]`: reproduce one of the paper's
experiments (or ``all``) against the emulated prototype — PNG figures, a JSON of metrics per
experiment, optionally a Rerun recording per closed-loop run (tools/experiments/)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

from cdrpr.tools import interrupt
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import JOBS

EXPERIMENTS = ("table3", "fk-convergence", "c3-sweep", "q3-sweep", "six-directions",
               "feedback-comparison")
HELP = {
    "table3": "FK of the paper's Table 3 rows, IK back, residuals",
    "fk-convergence": "Fig. 6: FK error per LM iteration, the printed method vs ours",
    "c3-sweep": "Fig. 9: the heave step for c3 in 15..40",
    "q3-sweep": "Fig. 10: the heave step for q3 in 8..28 (c3 = 25)",
    "six-directions": "Figs. 11-16: the six single-axis motions with the paper's gains",
    "feedback-comparison": "FK feedback vs joint-space vs true-pose SMC, friction on/off",
}


def register(sub: argparse._SubParsersAction) -> None:
    jobs = os.cpu_count() or 1
    names = "; ".join(f"{k}: {v}" for k, v in HELP.items())
    p = sub.add_parser("experiment", help="reproduce the paper's experiments (figures, JSON)",
                       description=f"NAME is one of {', '.join(EXPERIMENTS)}, or all. {names}.")
    p.add_argument("name", metavar="NAME", help=f"{', '.join(EXPERIMENTS)} or all")
    p.add_argument("--out", default="out", metavar="DIR",
                   help="output folder, one sub-folder per experiment (default: out)")
    p.add_argument("--jobs", type=JOBS, default=jobs, metavar="N",
                   help=f"worker processes for the closed-loop runs (default: {jobs}, the CPUs)")
    p.add_argument("--rrd", action="store_true",
                   help="also save a Rerun recording (.rrd) of every closed-loop run")
    p.add_argument("--config", help="robot YAML (default: the shipped prototype)")
    p.set_defaults(handler=run)


STATIC = ("table3", "fk-convergence")


def _static(name: str, args: argparse.Namespace) -> dict[str, Any]:
    from cdrpr.tools.experiments import table3
    from cdrpr.tools.experiments.common import base_config

    cfg = base_config(args.config)
    out = Path(args.out)
    return (table3.run_table3(cfg, out) if name == "table3"
            else table3.run_fk_convergence(cfg, out))


def _plan(name: str, args: argparse.Namespace) -> Any:
    from cdrpr.tools.experiments import feedback, six_directions, sweeps

    out, cfg = Path(args.out), args.config
    if name in ("c3-sweep", "q3-sweep"):
        return sweeps.plan_sweep(name.split("-")[0], out, config_path=cfg, rrd=args.rrd)
    if name == "six-directions":
        return six_directions.plan_six_directions(out, config_path=cfg, rrd=args.rrd)
    return feedback.plan_feedback_comparison(out, config_path=cfg)


def run(args: argparse.Namespace) -> int:
    from cdrpr.tools.experiments.common import run_plans

    if args.name != "all" and args.name not in EXPERIMENTS:
        raise UsageError(f"experiment {args.name!r}: unknown (known: "
                         f"{', '.join(EXPERIMENTS)}, all)")
    if args.config is not None and not Path(args.config).is_file():
        raise UsageError(f"--config: no such file {args.config!r}")
    if args.config is not None:
        _require_paper_layout(args.name, args.config)
    names = EXPERIMENTS if args.name == "all" else (args.name,)
    t_all = time.perf_counter()
    for name in (n for n in names if n in STATIC):
        t0 = time.perf_counter()
        doc = _static(name, args)
        _done(name, doc, time.perf_counter() - t0)
    closed = [n for n in names if n not in STATIC]
    aborted: list[str] = []
    if closed:   # every closed-loop run of every experiment in one process pool
        t0 = time.perf_counter()
        plans = [_plan(n, args) for n in closed]
        with interrupt.reports_aborted_runs():
            docs = run_plans(plans, jobs=args.jobs)
        for name, doc in zip(closed, docs, strict=True):
            _done(name, doc, None if len(closed) > 1 else time.perf_counter() - t0)
            aborted += [f"{name}: {label}" for label in doc.get("aborted_runs", [])]
        if len(closed) > 1:
            print(f"closed-loop runs: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if len(names) > 1:
        print(f"all: {time.perf_counter() - t_all:.1f} s wall, {_cpu_s():.1f} s CPU "
              "(this process and its workers)", file=sys.stderr)
    signum = interrupt.requested()
    if signum is not None:
        print(f"cdrpr: experiment interrupted by {interrupt.name(signum)}: runs aborted or "
              f"not run: {', '.join(aborted) or 'none'} (flagged in the JSON and figures; "
              "experiments with runs not run have no figure)", file=sys.stderr)
        return interrupt.exit_status(signum)
    return 0


def _require_paper_layout(name: str, config: str) -> None:
    """The paper's experiments are the paper's robot's: 8 cables paired on 4 corners."""
    from cdrpr.controller.fk_paper import PAPER_CORNERS
    from cdrpr.tools.config_loader import load_config

    robot = load_config(config).robot
    if robot.cable_corners != PAPER_CORNERS:
        raise UsageError(
            f"experiment {name}: the paper's experiments are defined for the paper's robot "
            f"({len(PAPER_CORNERS)} cables paired on 4 corners, robot.cable_corners "
            f"[1, 1, 2, 2, 3, 3, 4, 4]); {config} has {robot.n_cables} cables on "
            f"{len(robot.platform_points)} platform points")


def _done(name: str, doc: dict[str, Any], seconds: float | None) -> None:
    took = f"{seconds:.1f} s " if seconds is not None else ""
    print(f"{name}: {took}-> {', '.join(doc.get('files', []))}", file=sys.stderr)
    print(_summary(name, doc))


def _summary(name: str, doc: dict[str, Any]) -> str:
    """One line per experiment on stdout: where the JSON went and its headline."""
    files = doc.get("files", [])
    head = files[0] if files else ""
    if doc.get("aborted"):
        return f"{name}: {head}: ABORTED ({doc['interrupted_by']}): " + ", ".join(
            f"{r['label']} {r['exit']}" for r in doc["runs"])
    if name in ("c3-sweep", "q3-sweep"):
        key = name.split("-")[0]
        runs = ", ".join(f"{key}={r[key]:g}: rise {_fmt(r['rise_time_s'])} s"
                         + (" (ABORTED)" if r["exit"] == "aborted" else "")
                         for r in doc["runs"])
        return f"{name}: {head}: {runs}"
    if name == "six-directions":
        runs = ", ".join(f"{r['trajectory']} {r['exit']}" for r in doc["runs"])
        return f"{name}: {head}: {runs}"
    return f"{name}: {head}"


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def _cpu_s() -> float:
    """User + system CPU time of this process and its finished workers (s)."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime
