"""`cdrpr trajectory NAME|FILE.csv`: build a reference trajectory, run the pre-start check
(workspace and wrench feasibility) and print a summary as JSON; optionally export it as CSV."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from cdrpr.controller.trajectory import (
    BLEND_S,
    NAMES,
    Trajectory,
    TrajectoryError,
    make_trajectory,
)
from cdrpr.tools import jsonout
from cdrpr.tools.cmd_ik import parse_floats
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import (
    BLEND_SECONDS,
    FRACTION_OR_ZERO,
    STEP_SECONDS,
    TRAJECTORY_SECONDS,
)

_AXES = ("x", "y", "z", "rx", "ry", "rz")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("trajectory", help="check a trajectory before a run (JSON summary)",
                       description=f"NAME is one of {', '.join(NAMES)}, or a CSV file with the "
                                   "header t,x,y,z,rx,ry,rz (s, m, rad).")
    p.add_argument("trajectory", metavar="NAME|FILE.csv")
    p.add_argument("--start", nargs=6, metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
                   help="start pose, metres and radians (default: the robot's home pose)")
    p.add_argument("--blend", type=BLEND_SECONDS, default=BLEND_S,
                   help=f"minimum start-up blend, s (default {BLEND_S:g})")
    p.add_argument("--step-s", type=BLEND_SECONDS, default=0.0,
                   help="heave-step rise time, s (default 0: a true step)")
    p.add_argument("--check-step", type=STEP_SECONDS, default=0.01,
                   help="check sample spacing, s (default 0.01)")
    p.add_argument("--duration", type=TRAJECTORY_SECONDS,
                   help="seconds to check (default: the natural length; endless ones a horizon)")
    p.add_argument("--margin", type=FRACTION_OR_ZERO, default=0.05,
                   help="tension margin, fraction of each cable's range (default 0.05)")
    p.add_argument("--export", metavar="FILE.csv",
                   help="write the sampled reference (poses) as a trajectory CSV")
    p.add_argument("--dt", type=STEP_SECONDS, default=0.05,
                   help="export row spacing, s (default 0.05)")
    p.add_argument("--config", help="robot YAML (default: the shipped prototype)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from cdrpr.controller.dynamics import TaskSpaceDynamics  # the check pulls in SciPy
    from cdrpr.controller.feasibility import check_trajectory

    robot = load_config(args.config).robot
    start = (np.asarray(robot.home_pose, dtype=float) if args.start is None
             else parse_floats(args.start, "--start"))
    traj = make_trajectory(args.trajectory, start, robot, blend_s=args.blend,
                           step_s=args.step_s)
    horizon = args.duration
    if horizon is None:
        horizon = traj.duration if math.isfinite(traj.duration) else traj.check_horizon
    try:
        check_trajectory(traj, robot, TaskSpaceDynamics(robot), step_s=args.check_step,
                         duration=horizon, margin=args.margin)
    except ValueError as exc:
        if isinstance(exc, TrajectoryError):
            raise
        raise UsageError(str(exc)) from None
    times = np.arange(0.0, horizon + 1e-12, min(args.check_step, 0.01))
    pos, vel, acc = traj.sample_many(times)
    out = {
        "trajectory": traj.name,
        "duration_s": traj.duration if math.isfinite(traj.duration) else None,
        "blend_s": traj.blend_duration,
        "checked_s": horizon,
        "check": "ok",
        "range": {a: [float(pos[:, i].min()), float(pos[:, i].max())]
                  for i, a in enumerate(_AXES)},
        "peak_rate": {a: float(np.abs(vel[:, i]).max()) for i, a in enumerate(_AXES)},
        "peak_acc": {a: float(np.abs(acc[:, i]).max()) for i, a in enumerate(_AXES)},
    }
    if args.export:
        out["export"] = _export(traj, horizon, args.dt, Path(args.export))
    print(jsonout.dumps(out))
    return 0


def _export(traj: Trajectory, horizon: float, dt: float, path: Path) -> str:
    if not (math.isfinite(dt) and dt > 0.0):
        raise UsageError(f"--dt: must be a positive number of seconds, got {dt!r}")
    times = np.arange(0.0, horizon + 1e-12, dt)
    # a jump (a true step) is written as two rows at its time, the poses before and after it,
    # which the CSV reader takes for a step (controller/trajectory_csv.py)
    jumps = [t for t in traj.jump_times() if 0.0 < t <= horizon]
    if jumps:
        times = np.sort(np.concatenate([
            times[np.min(np.abs(times[:, None] - np.array(jumps)[None]), axis=1) > 1e-9],
            jumps, jumps]))
    pos, _, _ = traj.sample_many(times)
    for t in jumps:   # the first of the two rows: the pose just before the jump
        k = int(np.searchsorted(times, t))
        pos[k] = traj.sample_many(np.array([t - 1e-9]))[0][0]
    lines = ["t,x,y,z,rx,ry,rz"]
    lines += [",".join([f"{t:.6g}", *(f"{v:.9g}" for v in p)]) for t, p in zip(times, pos,
                                                                              strict=True)]
    try:
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"--export: cannot write {path} ({exc.strerror or exc})") from None
    return str(path)
