"""`cdrpr calibrate --pose X Y Z RX RY RZ --counts C1 … C8`: the encoders' zero offsets from
a known pose. With the platform held at a measured pose, the true cable lengths are IK's
(eq. 2); each encoder reads ``length = length_at_zero + metres_per_count · counts``, so

    length_at_zero_i = L_i(pose) − metres_per_count_i · counts_i

Prints the ``encoder.length_at_zero`` line for the YAML (and, with ``--json``, the numbers)."""

from __future__ import annotations

import argparse

import numpy as np
from cdrpr.controller.model import RobotModel
from cdrpr.tools import helptext, jsonout
from cdrpr.tools.cmd_ik import parse_floats
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="encoder zero offsets (length_at_zero) from a known pose",
                       description=" ".join(helptext.paragraph(__doc__, i) for i in range(3))
                       .split(": ", 1)[1])
    p.add_argument("--pose", nargs=6, required=True, metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
                   help="the measured pose: metres and radians")
    p.add_argument("--counts", nargs="+", required=True, metavar="C",
                   help="the encoders' raw counts at that pose (cables 1..m)")
    p.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    p.add_argument("--config", help="robot YAML (default: the shipped prototype)")
    p.set_defaults(handler=run)


def zero_offsets(model: RobotModel, pose: np.ndarray, counts: np.ndarray,
                 metres_per_count: np.ndarray) -> np.ndarray:
    """length_at_zero (n,) such that the encoders read IK's lengths at ``pose``."""
    return model.lengths(pose) - metres_per_count * counts


def run(args: argparse.Namespace) -> int:
    pose = parse_floats(args.pose, "--pose")
    cfg = load_config(args.config)
    robot = cfg.robot
    model = RobotModel(robot)
    if len(args.counts) != model.n_cables:
        raise UsageError(f"--counts: expected {model.n_cables} values (cables 1..{model.n_cables}),"
                         f" got {len(args.counts)}")
    counts = parse_floats(args.counts, "--counts")
    if not np.all(counts == np.round(counts)):
        bad = int(np.flatnonzero(counts != np.round(counts))[0])
        raise UsageError(f"--counts: value {bad + 1} is not an integer count: "
                         f"{args.counts[bad]!r}")
    lo, hi = np.asarray(robot.position_min), np.asarray(robot.position_max)
    if not (np.all(lo <= pose[:3]) and np.all(pose[:3] <= hi)):
        raise UsageError(f"--pose: position {pose[:3].tolist()} is outside the workspace "
                         f"{lo.tolist()}..{hi.tolist()}")
    mpc = np.asarray(robot.metres_per_count, dtype=float)
    zero = zero_offsets(model, pose, counts, mpc)
    lengths = model.lengths(pose)
    if args.json:
        print(jsonout.dumps({"length_at_zero": zero.tolist(), "lengths_m": lengths.tolist(),
                          "pose": pose.tolist(), "counts": counts.astype(int).tolist()}))
    else:
        values = ", ".join(f"{v:.6f}" for v in zero)
        print("encoder:")
        print(f"  length_at_zero: [{values}]")
    return 0
