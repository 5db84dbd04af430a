"""`cdrpr ik --pose X Y Z RX RY RZ`: cable lengths at a pose (eq. 2), as JSON
``{"lengths_m": [L1, ..., L8]}``."""

from __future__ import annotations

import argparse
import math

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
    pose = parse_floats(args.pose, "--pose")
    model = RobotModel(load_config(args.config).robot)
    print(jsonout.dumps({"lengths_m": model.lengths(pose).tolist()}))
    return 0
