"""Ctrl-C and SIGTERM for every `cdrpr` command: stop, say so, exit 128 + the signal number.

`commands()` (the CLI's main) turns SIGINT/SIGTERM into an `Interrupted` exception wherever
the command is (a benchmark's timing loop, a figure being drawn), so nothing goes on after
the user asked it to stop. While a control loop runs, `session.stop_on_signals` takes the
signal over instead: the loop stops in a controlled way (drives ramped down and disabled, the
run's record complete, its outcome "aborted") and the signal is noted here. What happens
after such a loop depends on the command:

* one that reports aborted runs itself (`cdrpr run`, experiments, soak) enters
  `reports_aborted_runs()` and asks `requested()` after each run;
* everything else (benchmarks) gets `Interrupted` as soon as the loop has stopped.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType

SIGNALS = (signal.SIGINT, signal.SIGTERM)

_noted: int | None = None
_reporting = 0


class Interrupted(BaseException):   # like KeyboardInterrupt: no "except Exception" swallows it
    """The user asked the command to stop (SIGINT / SIGTERM)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)   # picklable: a worker process raises it to its parent
        self.signum = signum

    def __str__(self) -> str:
        return name(self.signum)

    @property
    def exit_status(self) -> int:
        return exit_status(self.signum)


def exit_status(signum: int) -> int:
    """The shell's convention for a command ended by a signal: 130 for SIGINT, 143 SIGTERM."""
    return 128 + int(signum)


def name(signum: int) -> str:
    return signal.Signals(signum).name


def note(signum: int) -> None:
    """A signal arrived while a loop ran (the loop stops itself)."""
    global _noted
    _noted = _noted or signum


def requested() -> int | None:
    """The signal noted since the command started, or None."""
    return _noted


def _raise(signum: int, frame: FrameType | None) -> None:
    note(signum)
    raise Interrupted(signum)


@contextlib.contextmanager
def commands() -> Iterator[None]:
    """For the duration of a CLI command: SIGINT/SIGTERM raise `Interrupted`."""
    global _noted
    _noted = None
    if threading.current_thread() is not threading.main_thread():   # signals reach main only
        yield
        return
    old = {s: signal.signal(s, _raise) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _noted = None   # the next command in this process (a test's) starts afresh


@contextlib.contextmanager
def reports_aborted_runs() -> Iterator[None]:
    """The caller reports an interrupted run's aborted result itself (`after_loop`)."""
    global _reporting
    _reporting += 1
    try:
        yield
    finally:
        _reporting -= 1


def after_loop() -> None:
    """Called when a loop that noted a signal has stopped: `Interrupted` unless the caller
    reports aborted runs itself."""
    if _noted is not None and not _reporting:
        raise Interrupted(_noted)
