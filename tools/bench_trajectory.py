"""trajectory: per-call cost of Trajectory.sample_into for every named trajectory against a
baseline (copying three precomputed (6,) arrays), and the time of the pre-start check."""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from cdrpr.controller.trajectory import NAMES, Trajectory, make_trajectory
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.numbers import COUNT


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--calls", type=COUNT, default=20000,
                   help="sample_into calls per trajectory (default 20000)")
    p.add_argument("--config", help="robot YAML (default: the shipped prototype)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def _stats(ns: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.median(ns)), "p99": float(np.percentile(ns, 99)),
            "max": float(ns.max())}


def _time_calls(traj: Trajectory | None, times: list[float]) -> np.ndarray:
    """ns per call; ``traj=None`` times the baseline (three array copies)."""
    pos, vel, acc = np.empty(6), np.empty(6), np.empty(6)
    src = np.arange(6.0)
    clock = time.perf_counter_ns
    out = np.empty(len(times))
    if traj is None:
        for i, _ in enumerate(times):
            t0 = clock()
            pos[:] = src
            vel[:] = src
            acc[:] = src
            out[i] = clock() - t0
    else:
        sample = traj.sample_into
        for i, t in enumerate(times):
            t0 = clock()
            sample(t, pos, vel, acc)
            out[i] = clock() - t0
    return out


def run(args: argparse.Namespace) -> int:
    if args.calls < 100:
        raise SystemExit("cdrpr bench trajectory: --calls must be >= 100")
    from cdrpr.controller.dynamics import TaskSpaceDynamics  # the check pulls in SciPy
    from cdrpr.controller.feasibility import check_trajectory

    robot = load_config(args.config).robot
    dyn = TaskSpaceDynamics(robot)
    start = np.asarray(robot.home_pose, dtype=float)
    rows: dict[str, dict[str, object]] = {}
    base_times = [float(t) for t in np.linspace(0.0, 10.0, args.calls)]
    base = _stats(_time_calls(None, base_times))
    for name in NAMES:
        traj = make_trajectory(name, start, robot)
        horizon = traj.duration if math.isfinite(traj.duration) else traj.check_horizon
        times = [float(t) for t in np.linspace(0.0, horizon, args.calls)]
        _time_calls(traj, times[:200])                       # warm up
        s = _stats(_time_calls(traj, times))
        t0 = time.perf_counter()
        check_trajectory(traj, robot, dyn)
        check_s = time.perf_counter() - t0
        rows[name] = {"sample_into_ns": s, "ratio_p50": s["p50"] / base["p50"],
                      "check_s": check_s, "checked_s": horizon}
    out = {"calls": args.calls, "baseline_ns": base, "trajectories": rows}
    if args.json:
        print(jsonout.dumps(out))
        return 0
    print(f"trajectory bench: {args.calls} sample_into calls each; baseline = three (6,) "
          "array copies")
    print(f"  {'baseline':12s} p50 {base['p50']:7.0f} ns  p99 {base['p99']:7.0f} ns")
    for name, r in rows.items():
        s = r["sample_into_ns"]
        assert isinstance(s, dict)
        print(f"  {name:12s} p50 {s['p50']:7.0f} ns  p99 {s['p99']:7.0f} ns  "
              f"({r['ratio_p50']:.1f}x baseline)  check {r['check_s'] * 1e3:6.1f} ms "
              f"for {r['checked_s']:.1f} s at 10 ms")
    return 0
