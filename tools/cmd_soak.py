"""`cdrpr soak [--minutes M]`: the wall-clock HIL with random faults, recovered by restart
(tools/soak.py). Not for CI."""

from __future__ import annotations

import argparse
import math

from cdrpr.tools import jsonout
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import MINUTES, SEED


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("soak", help="wall-clock HIL soak with random faults (not for CI)")
    p.add_argument("--minutes", type=MINUTES, default=10.0,
                   help="how long to soak (default 10 minutes)")
    p.add_argument("--seed", type=SEED, default=0, help="fault schedule seed (default 0)")
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--json", metavar="FILE", help="also write the summary to FILE")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.minutes) and args.minutes > 0):
        raise UsageError(f"--minutes: must be a positive number, got {args.minutes}")
    from cdrpr.tools.soak import run_soak

    summary = run_soak(args.minutes, args.seed, args.config)
    text = jsonout.dumps(summary)
    print(text)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    rss = summary["rss_kib"]
    growth = rss["growth_after_warm_up"]
    if growth is None:   # too short for every fault kind to run once: the whole growth
        growth = rss["growth"]
    ok = not summary["undetected"] and growth < 0.10 and not summary["errors"]
    return 0 if ok else 1
