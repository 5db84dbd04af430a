"""`cdrpr can-map [--rate HZ] [--bitrate BPS] [--config FILE]`: the CAN frame map and the
bus-load budget as JSON; exit status 2 when the load is over the limit. Under ``canopen``: the
budget of the configured CANopen PDO set (`drivers.budget.canopen_budget`), with a warning
when it is over the limit (the cyclic path still runs on the frame map, which decides the
exit status)."""

from __future__ import annotations

import argparse
import json
import math
import sys

from cdrpr.drivers.budget import DEFAULT_RATE_HZ, BusTiming, canopen_budget, compute_budget
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.frames import FrameMap, FrameMapError
from cdrpr.tools.can_args import positive_int
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError


def _rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number of Hz, got {text}")
    return v


def _fraction(text: str) -> float:
    v = _rate(text)
    if v > 1:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("can-map", help="CAN frame map and bus-load budget (JSON)")
    p.add_argument("--rate", type=_rate, help="loop (SYNC) rate in Hz (default: loop.rate_hz "
                                              f"of the config, else {DEFAULT_RATE_HZ:g})")
    p.add_argument("--bitrate", type=positive_int, help="nominal bit rate (default: can.bitrate)")
    p.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None,
                   help="CAN FD (default: can.fd)")
    p.add_argument("--data-bitrate", type=positive_int, help="CAN FD data-phase bit rate")
    p.add_argument("--load-limit", type=_fraction, help="bus-load limit (default: can.load_limit)")
    p.add_argument("--dbc", help="frame map (default: can.dbc, else the shipped cdrpr.dbc)")
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--no-frames", action="store_true", help="the budget only")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    can = cfg.can
    loop = getattr(cfg, "loop", None)
    rate = args.rate or (loop.rate_hz if loop is not None else DEFAULT_RATE_HZ)
    bitrate = args.bitrate or can.bitrate or 1_000_000
    fd = args.fd if args.fd is not None else bool(can.fd)
    dbr = args.data_bitrate or (can.data_bitrate if fd else None)
    if dbr is not None and not fd:
        raise UsageError("--data-bitrate needs CAN FD (--fd or can.fd: true)")
    limit = args.load_limit or can.load_limit
    try:
        fm = FrameMap.load(args.dbc or can.dbc)
        timing = BusTiming(bitrate, fd, dbr)
    except (FrameMapError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    budget = compute_budget(fm, rate, timing, limit)
    pdo_budget = canopen_budget(canopen_config_of(cfg.raw, cfg.path.parent), rate, timing, limit)
    out: dict[str, object] = budget.to_dict()
    out["dbc"] = str(fm.path)
    out["canopen"] = pdo_budget.to_dict()
    if not args.no_frames:
        out["frames"] = fm.to_dict()["frames"]
    print(json.dumps(out, indent=2))
    if not pdo_budget.ok:
        print(f"cdrpr: warning: the CANopen PDO set: {pdo_budget.message()}", file=sys.stderr)
    if not budget.ok:
        print(f"cdrpr: error: {budget.message()}", file=sys.stderr)
        return 2
    return 0
