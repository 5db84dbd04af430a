"""CLI flags for the CAN bus, shared by every command that opens one (controller, emulator).

``--interface``, ``--channel``, ``--bitrate``, ``--fd`` / ``--no-fd``, ``--data-bitrate``
override the YAML ``can:`` section (which overrides python-can's own config; see
`cdrpr.drivers.bus`). ``--can-log FILE.blf|.asc|.log`` records the bus.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TypeVar

from cdrpr.drivers.bus import BusError
from cdrpr.drivers.config import BusSettings
from cdrpr.drivers.recording import FORMATS
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import BITRATE

T = TypeVar("T")


def add_bus_arguments(p: argparse.ArgumentParser, *, log: bool = True) -> None:
    g = p.add_argument_group("CAN bus (overrides the YAML can: section)")
    g.add_argument("--interface", help="python-can interface (virtual, socketcan, pcan, "
                                       "kvaser, remote, ...)")
    g.add_argument("--channel", help="channel (can0, vcan0, ws://127.0.0.1:PORT/, ...)")
    g.add_argument("--bitrate", type=BITRATE, help="nominal bit rate (bit/s)")
    g.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None,
                   help="CAN FD on the bus")
    g.add_argument("--data-bitrate", type=BITRATE, help="CAN FD data-phase bit rate")
    if log:
        g.add_argument("--can-log", metavar="FILE",
                       help=f"record the bus ({', '.join(FORMATS)}; python-can writers)")


def bus_settings(base: BusSettings, args: argparse.Namespace) -> BusSettings:
    """The YAML settings with the CLI flags applied."""
    s = base.with_overrides(interface=getattr(args, "interface", None),
                            channel=getattr(args, "channel", None),
                            bitrate=getattr(args, "bitrate", None),
                            fd=getattr(args, "fd", None),
                            data_bitrate=getattr(args, "data_bitrate", None))
    if s.data_bitrate is not None and not s.fd:
        raise UsageError("--data-bitrate needs CAN FD (--fd or can.fd: true)")
    log = getattr(args, "can_log", None)
    if log is not None and not str(log).lower().endswith(FORMATS):
        raise UsageError(f"--can-log: unknown format {log!r} (use {', '.join(FORMATS)})")
    return s


def open_with_flags(base: BusSettings, args: argparse.Namespace,
                    opener: Callable[[BusSettings], T]) -> T:
    """``opener`` (e.g. `open_bus`) on the YAML settings with the CLI flags applied; a bus that
    cannot be opened is a usage error (exit 2) with the opener's message."""
    try:
        return opener(bus_settings(base, args))
    except BusError as exc:
        raise UsageError(str(exc)) from None
