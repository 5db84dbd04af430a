"""`cdrpr soak [--minutes M]`: the wall-clock HIL with random faults, recovered by restart
(tools/soak.py). Not for CI.

Exit status: 0 when every check of the summary's "verdict" passed (every fault detected, no
false trip, no run ended in an error, RSS growth below the limit); 1 when one failed, named
on stderr; 130 / 143 when SIGINT / SIGTERM stopped the soak (the summary says "aborted")."""

from __future__ import annotations

import argparse
import signal
import sys

from cdrpr.tools import interrupt, jsonout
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
    from cdrpr.tools.soak import run_soak, verdict

    summary = run_soak(args.minutes, args.seed, args.config)
    summary["verdict"] = judged = verdict(summary)
    text = jsonout.dumps(summary)
    print(text)
    if args.json:
        try:
            with open(args.json, "w", encoding="utf-8") as f:
                f.write(text + "\n")
        except OSError as exc:
            raise UsageError(f"--json: cannot write {args.json}: {exc.strerror}") from None
    if judged["ok"]:
        print(f"cdrpr: soak passed: {', '.join(judged['checks'])}", file=sys.stderr)
        return 0
    print(f"cdrpr: soak failed: {'; '.join(judged['failed'])}", file=sys.stderr)
    if summary["aborted"]:
        return interrupt.exit_status(getattr(signal, summary["interrupted_by"]))
    return 1
