"""`cdrpr can-map [--rate HZ] [--bitrate BPS] [--config FILE] [--write-dbc FILE]`: the
configured CANopen PDO set (`canopen:`, drivers/pdo_layout.py) and its worst-case bus-load
budget (`drivers.budget.canopen_budget`) as JSON; exit status 2 when the load is over the
limit, with the arithmetic on stderr. ``--write-dbc FILE`` writes a DBC of the configured
network for `cantools monitor` (`drivers.pdo_dbc`) and names it under ``canopen_dbc``.
``devices``: every tension sensor's and drive's range and resolution against what the
robot's limits need (`drivers.device_ranges`)."""

from __future__ import annotations

import argparse
import sys

from cdrpr.drivers.budget import DEFAULT_RATE_HZ, Budget, BusTiming, canopen_budget
from cdrpr.drivers.canopen_config import TT_EVENT, canopen_config_of
from cdrpr.drivers.device_ranges import ranges_to_dict
from cdrpr.drivers.pdo_dbc import write_dbc
from cdrpr.drivers.pdo_layout import build_layout
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import BITRATE, FRACTION, RATE_HZ


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("can-map", help="CANopen PDO set and bus-load budget (JSON)")
    p.add_argument("--rate", type=RATE_HZ, help="loop (SYNC) rate in Hz (default: loop.rate_hz "
                                              f"of the config, else {DEFAULT_RATE_HZ:g})")
    p.add_argument("--bitrate", type=BITRATE, help="nominal bit rate (default: can.bitrate)")
    p.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None,
                   help="CAN FD (default: can.fd)")
    p.add_argument("--data-bitrate", type=BITRATE, help="CAN FD data-phase bit rate")
    p.add_argument("--load-limit", type=FRACTION, help="bus-load limit (default: can.load_limit)")
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--no-frames", action="store_true", help="the budget only")
    p.add_argument("--write-dbc", metavar="FILE",
                   help="write a DBC of the configured CANopen PDOs, SYNC, NMT, EMCY and "
                        "heartbeats (for cantools monitor)")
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
        timing = BusTiming(bitrate, fd, dbr)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    co = canopen_config_of(cfg.raw, cfg.path.parent)
    budget = canopen_budget(co, rate, timing, limit)
    out: dict[str, object] = budget.to_dict()
    out["notes"] = _notes(budget)
    out["canopen"] = budget.to_dict()
    out["dbc"] = str(args.write_dbc) if args.write_dbc else None   # no DBC ships: it is written
    out["devices"] = ranges_to_dict(co, cfg.robot)
    if args.write_dbc:
        try:
            db = write_dbc(co, args.write_dbc)
        except OSError as exc:
            raise UsageError(f"--write-dbc: cannot write {args.write_dbc}: "
                             f"{exc.strerror or exc}") from None
        out["canopen_dbc"] = {"path": str(args.write_dbc), "messages": len(db.messages)}
    if not args.no_frames:
        lay = build_layout(co)
        tt = {(r.role, p.name): p.transmission for r in co.roles.values() for p in r.pdos}
        out["frames"] = [
            {"name": f"{lay.node_names[f.node_id]} {f.pdo}", "id": f.cob_id,
             "node_id": f.node_id, "length": f.length,
             "timing": "event" if tt[(f.role, f.pdo)] in TT_EVENT else "sync",
             "objects": [f"0x{i:04X}:{s}" for i, s in f.objects]}
            for f in lay.commands + lay.encoders + lay.tensions + lay.statuses + lay.others]
    print(jsonout.dumps(out))
    if not budget.ok:
        print(f"cdrpr: error: the CANopen PDO set: {budget.message()}", file=sys.stderr)
        return 2
    return 0


def _notes(budget: Budget) -> dict[str, str]:
    """What "ok" judges, and what a peak cycle load above 1 means beside it."""
    peak = budget.peak_bits_per_cycle / budget.timing.bitrate * budget.rate_hz
    spill = (f"{peak:.2f} > 1: that cycle's frames spill into the next period, so devices "
             "must stagger their periodic frames (e.g. by node id) rather than send them all "
             "on the same SYNC" if peak > 1 else f"{peak:.2f} <= 1: even that cycle fits")
    return {
        "ok": f"the average bus load bus_load ({budget.bus_load:.1%}) against load_limit "
              f"({budget.load_limit:.0%})",
        "peak_cycle_load": "the worst single cycle, every periodic frame (heartbeats, "
                           "event-driven drive status) on the same SYNC as the cyclic ones, "
                           f"as a fraction of a period; not judged by ok; {spill}",
    }
