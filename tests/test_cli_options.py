"""No traceback for any value of any numeric CLI option (issue 13, items 2 and 6).

The options are read from the argparse parser itself, so a new option is covered the day it
is added: every option whose type is a `Number` (and the numeric lists --pose, --start,
--lengths, --counts) is given 0, a negative, a tiny, a huge value and exponent notation. Each
command then runs up to the point where its work would start — `cdrpr run` through every
pre-loop check to the loop, the emulator up to serving, the quick commands (ik, fk,
trajectory, can-map, calibrate) to the end; the long ones (benchmarks, experiments, soak)
are judged at parsing, where their bounds live — and must end in exit 0, 1 or 2 with one
line per message, never an exception. A short lockstep run covers the extremes `run`
accepts.
"""

from __future__ import annotations

import argparse

import pytest
from cdrpr.tools import cli, cmd_emulate, cmd_run
from cdrpr.tools.numbers import Number

VALUES = ("0", "-1", "1e-300", "1e300", "2.5e1")
NUMERIC_LISTS = {"--pose": 6, "--start": 6, "--lengths": 8, "--counts": 8}
POSE = ["0", "0", "-1.19", "0", "0", "0"]

#: the arguments each command needs besides the option under test
BASE: dict[tuple[str, ...], list[str]] = {
    ("run",): ["--emulate", "--lockstep", "--no-rerun"],
    ("ik",): ["--pose", *POSE],
    ("fk",): ["--lengths", *["1.3"] * 8],
    ("trajectory",): ["hold"],
    ("can-map",): ["--no-frames"],
    ("emulate",): ["--lockstep"],
    ("experiment",): ["table3"],
    ("calibrate",): ["--pose", *POSE, "--counts", *["1000"] * 8],
    ("soak",): [],
    ("commission",): [],
    ("listen",): [],
    **{("bench", t): [] for t in ("can-codec", "telemetry", "trajectory", "plant", "fk",
                                  "emulator", "tension", "loop", "faults", "host")},
}
#: the commands that run to the end in this test (the others stop where their work starts)
QUICK = {("ik",), ("fk",), ("trajectory",), ("can-map",), ("calibrate",)}


class Reached(Exception):
    """The command got past every check to where its work starts."""


def _commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for a in subs:
        for name, sp in a.choices.items():
            yield from _commands(sp, (*path, name))


def _cases():
    for path, parser in _commands(cli.build_parser()):
        for a in parser._actions:
            if not a.option_strings:
                continue
            opt = a.option_strings[0]
            if isinstance(a.type, Number):
                yield pytest.param(path, opt, 1, id=f"{' '.join(path)} {opt}")
            elif opt in NUMERIC_LISTS:
                yield pytest.param(path, opt, NUMERIC_LISTS[opt], id=f"{' '.join(path)} {opt}")


def test_every_numeric_option_has_a_bounded_type() -> None:
    """A plain float or int would accept nan, inf and 1e300 silently: none is left."""
    loose = []
    for path, parser in _commands(cli.build_parser()):
        assert path in BASE, f"new command {' '.join(path)}: add it to BASE"
        for a in parser._actions:
            if a.type in (float, int):
                loose.append(f"{' '.join(path)} {a.option_strings[0]}")
    assert not loose, loose


@pytest.fixture()
def stop_before_work(monkeypatch: pytest.MonkeyPatch) -> None:
    def reached(*args: object, **kwargs: object) -> None:
        raise Reached

    for name in ("run_lockstep", "_run_wall_emulated", "_run_rig"):
        monkeypatch.setattr(cmd_run, name, reached)
    monkeypatch.setattr(cmd_emulate, "_serve", reached)


def _drop(base: list[str], opt: str, n: int) -> list[str]:
    """``base`` without its own ``opt`` (the option under test replaces it)."""
    if opt not in base:
        return base
    i = base.index(opt)
    return base[:i] + base[i + 1 + n:]


@pytest.mark.filterwarnings("error::RuntimeWarning")   # no overflow either
@pytest.mark.parametrize(("path", "opt", "n"), list(_cases()))
def test_numeric_option_values_never_raise(path, opt, n, stop_before_work, capsys,
                                           tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    for value in VALUES:
        argv = [*path, *_drop(BASE[path], opt, n), opt, *[value] * n]
        if path not in QUICK and path[0] not in ("run", "emulate"):
            try:
                cli.build_parser().parse_args(argv)
            except cli.UsageError:
                pass
            continue
        try:
            code = cli.main(argv)
        except Reached:
            code = 0
        err = capsys.readouterr().err
        assert code in (0, 1, 2), (argv, code, err)
        assert "Traceback" not in err, (argv, err)
        for line in err.splitlines():
            assert line.startswith(("cdrpr", "recording saved")), (argv, line)


@pytest.mark.parametrize("argv", [
    ["--duration", "1e-300"], ["--duration", "2.5e-1", "--rate", "8e1", "--seed", "4.294967295e9"],
])
def test_accepted_extremes_run_without_a_traceback(argv, capsys, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    code = cli.main(["run", "--emulate", "--lockstep", "--no-rerun", *argv])
    err = capsys.readouterr().err
    assert code in (0, 1), err
    assert "Traceback" not in err
