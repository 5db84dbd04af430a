"""`cdrpr ik --pose X Y Z RX RY RZ`: cable lengths at a pose (eq. 2), as JSON
``{"lengths": [L1, ..., Lm]}`` (metres, one per cable; the name is the CLI contract)."""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
from cdrpr.controller.model import RobotModel
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ik", help="cable lengths at a pose (JSON)")
    p.add_argument("--pose", nargs=6, required=True, metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
                   help="pose: metres and radians")
    p.add_argument("--config", help="robot YAML (default: the shipped prototype)")
    p.set_defaults(handler=run)


#: the largest magnitude a pose coordinate, a length or an encoder count may have on the CLI
PLAUSIBLE = 1e12


def parse_floats(values: list[str], what: str) -> np.ndarray:
    out = np.empty(len(values))
    for i, v in enumerate(values):
        try:
            out[i] = float(v)
        except ValueError:
            raise UsageError(f"{what}: value {i + 1} is not a number: {v!r}") from None
        if not math.isfinite(out[i]):
            raise UsageError(f"{what}: value {i + 1} is not finite: {v!r}")
        if abs(out[i]) > PLAUSIBLE:   # metres, radians or counts: 1e300 only overflows
            raise UsageError(f"{what}: value {i + 1} is outside ±{PLAUSIBLE:g}: {v!r}")
    return out


def run(args: argparse.Namespace) -> int:
    from cdrpr.controller.feasibility import workspace_violation

    pose = parse_floats(args.pose, "--pose")
    robot = load_config(args.config).robot
    outside = workspace_violation(robot, pose[None])
    if outside is not None:   # lengths are still geometry; `calibrate` refuses such a pose
        print(f"cdrpr: warning: --pose is outside the workspace: {outside[1]}",
              file=sys.stderr)
    print(jsonout.dumps({"lengths": RobotModel(robot).lengths(pose).tolist()}))
    return 0
