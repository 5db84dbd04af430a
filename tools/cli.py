"""The `cdrpr` command line. Each sub-command lives in its own module with
``register(subparsers)``; every error is one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version

from cdrpr.config.schema import ConfigError
from cdrpr.drivers.recording import RecordingError
from cdrpr.tools import (
    cmd_bench,
    cmd_calibrate,
    cmd_can_map,
    cmd_commission,
    cmd_emulate,
    cmd_experiment,
    cmd_fk,
    cmd_ik,
    cmd_listen,
    cmd_run,
    cmd_soak,
    cmd_trajectory,
    interrupt,
)
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import NEGATIVE_NUMBER

COMMANDS = (cmd_run, cmd_ik, cmd_fk, cmd_bench, cmd_trajectory, cmd_can_map, cmd_emulate,
            cmd_experiment, cmd_calibrate, cmd_soak, cmd_commission, cmd_listen)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._negative_number_matcher = NEGATIVE_NUMBER  # "-2.5e-05" is a value, not an option

    def error(self, message: str) -> None:  # argparse's own misuse messages: one line, exit 2
        sub = self.prog.removeprefix("cdrpr").strip()
        raise UsageError(f"{sub}: {message}" if sub else message)


def _version() -> str:
    try:
        return version("cdrpr")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cdrpr", description=(
        "cdrpr: the controller service of an 8-cable parallel robot, its emulated prototype, "
        "benchmarks and experiments (start with: cdrpr run --emulate)."))
    parser.add_argument("--version", action="version", version=f"cdrpr {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in COMMANDS:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        with interrupt.commands():
            args = build_parser().parse_args(argv)
            return int(args.handler(args) or 0)
    except (UsageError, ConfigError) as exc:
        print(f"cdrpr: error: {exc}", file=sys.stderr)
        return 2
    except RecordingError as exc:   # the run happened; its --can-log file did not
        print(f"cdrpr: error: --can-log: {exc}", file=sys.stderr)
        return 1
    except interrupt.Interrupted as exc:
        print(f"cdrpr: interrupted by {exc}: stopped before the end, nothing more written",
              file=sys.stderr)
        return exc.exit_status
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
