"""The `cdrpr` command line. Each sub-command lives in its own module with
``register(subparsers)``; every error is one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from cdrpr.controller.schema import ConfigError
from cdrpr.tools import (
    cmd_bench,
    cmd_calibrate,
    cmd_can_map,
    cmd_commission,
    cmd_emulate,
    cmd_experiment,
    cmd_fk,
    cmd_ik,
    cmd_run,
    cmd_soak,
    cmd_trajectory,
)
from cdrpr.tools.errors import UsageError

COMMANDS = (cmd_run, cmd_ik, cmd_fk, cmd_bench, cmd_trajectory, cmd_can_map, cmd_emulate,
            cmd_experiment, cmd_calibrate, cmd_soak, cmd_commission)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own misuse messages: one line, exit 2
        raise UsageError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cdrpr", description=(
        "cdrpr: the controller service of an 8-cable parallel robot, its emulated prototype, "
        "benchmarks and experiments. Start with: cdrpr run --emulate"))
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in COMMANDS:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return int(args.handler(args) or 0)
    except (UsageError, ConfigError) as exc:
        print(f"cdrpr: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
