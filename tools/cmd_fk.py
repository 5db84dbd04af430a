"""`cdrpr fk --lengths L1..Lm | --batch FILE`: the pose from cable lengths (FK), as JSON.

One result is {"pose": [x, y, z, rx, ry, rz], "converged": bool, "iterations": int,
"residual_m": float} (metres, radians; residual_m the RMS of the m length residuals, m the
robot's cable count). A failed solve has "pose": null, "converged": false and a "failure"
reason, and the command exits 1. ``--batch`` reads a JSON array of m-number arrays (a file, or
- for stdin) and prints an array of results in order, each solve warm-started from the previous
one (a trajectory) unless ``--cold``. Bad input exits 2 with one line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np
from cdrpr.controller.fk import DEFAULT_METHOD, METHODS, FKResult, ForwardKinematics
from cdrpr.controller.model import RobotModel
from cdrpr.tools import helptext, jsonout
from cdrpr.tools.cmd_ik import parse_floats
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fk", help="pose from cable lengths (JSON)",
                       description=helptext.paragraph(__doc__, 1))
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--lengths", nargs="+", metavar="L", help="the robot's m cable lengths (m)")
    src.add_argument("--batch", metavar="FILE",
                     help="JSON array of m-number arrays; - reads stdin")
    p.add_argument("--cold", action="store_true",
                   help="with --batch: solve each from scratch, not from the previous pose")
    p.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD,
                   help=f"FK method (default {DEFAULT_METHOD})")
    p.add_argument("--config", help="robot YAML (default: the shipped prototype)")
    p.set_defaults(handler=run)


def result_json(result: FKResult) -> dict:
    """The JSON form of one result (NaN never reaches the output)."""
    out: dict = {
        "pose": result.pose.tolist() if result.converged else None,
        "converged": result.converged,
        "iterations": result.iterations,
        "residual_m": result.residual_m if math.isfinite(result.residual_m) else None,
    }
    if not result.converged:
        out["failure"] = result.failure
    return out


def read_batch(source: str, n: int) -> list[np.ndarray]:
    """The --batch input: a JSON array of arrays of ``n`` finite numbers."""
    try:
        if source == "-":
            text = sys.stdin.read()
        else:
            with open(source, encoding="utf-8") as fh:
                text = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"--batch: cannot read {source!r}: {exc}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UsageError(f"--batch: {source!r} is not JSON: {exc}") from None
    if not isinstance(doc, list):
        raise UsageError(f"--batch: expected a JSON array of {n}-number arrays, "
                         f"got {type(doc).__name__}")
    rows = []
    for k, item in enumerate(doc):
        if not isinstance(item, list) or len(item) != n:
            got = f"{len(item)} values" if isinstance(item, list) else type(item).__name__
            raise UsageError(f"--batch: item {k}: expected {n} numbers, got {got}")
        for i, v in enumerate(item):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise UsageError(f"--batch: item {k} value {i + 1} is not a number: {v!r}")
            if not math.isfinite(v):
                raise UsageError(f"--batch: item {k} value {i + 1} is not finite: {v!r}")
        rows.append(np.array(item, dtype=float))
    return rows


def run(args: argparse.Namespace) -> int:
    if args.cold and args.batch is None:
        raise UsageError("--cold: only with --batch")
    model = RobotModel(load_config(args.config).robot)
    n = model.n_cables
    fk = ForwardKinematics(model, args.method)
    if args.lengths is not None:
        if len(args.lengths) != n:
            raise UsageError(f"--lengths: expected {n} numbers, got {len(args.lengths)}")
        result = fk.solve(parse_floats(args.lengths, "--lengths"))
        print(jsonout.dumps(result_json(result)))
        return 0 if result.converged else 1
    rows = read_batch(args.batch, n)
    results = []
    guess = None
    for lengths in rows:
        result = fk.solve(lengths, None if args.cold else guess)
        if result.converged:
            guess = result.pose
        results.append(result)
    print(jsonout.dumps([result_json(r) for r in results]))
    return 0 if all(r.converged for r in results) else 1
