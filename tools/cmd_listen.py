"""`cdrpr listen`: a listen-only look at a live CANopen bus before arming.

    cdrpr listen [--interface I --channel C] [--config FILE] [--seconds S] [--json]

Opens the bus receive-only (the interface's listen-only mode where python-can has one, and
a bus that refuses every send in any case: `drivers.listen_only`), listens for S seconds and
reports what the traffic showed against the ``canopen`` section (`drivers.bus_view`): each
configured node heard or silent, its NMT state from its heartbeat or boot-up, the PDO
COB-IDs that flow and their rates against the configured ones, the SYNC rate and jitter,
EMCYs, unknown nodes and ids, error frames and the bus state (`drivers.bus_health`). A table,
or with ``--json`` the report (``ok``, ``silent``, ``nodes``, ``pdos``, ``sync``, ``emcy``,
``unknown_nodes``, ``unknown_ids``, ``bus``, ``listen_only``). Exit status 0 when every
configured node was heard, 1 when one was silent (named), 2 on bad usage.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from cdrpr.drivers.bus_health import BusHealth
from cdrpr.drivers.bus_view import BusView
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.listen_only import open_listen_only
from cdrpr.tools import jsonout
from cdrpr.tools.can_args import add_bus_arguments, open_with_flags
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.numbers import SECONDS

DEFAULT_SECONDS = 2.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("listen", help="listen-only view of a live CANopen bus: nodes, NMT "
                                      "states, PDO rates, SYNC jitter, EMCY, error frames")
    add_bus_arguments(p, log=False)
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--seconds", type=SECONDS, default=DEFAULT_SECONDS, metavar="S",
                   help=f"how long to listen (default {DEFAULT_SECONDS:g} s; a heartbeat "
                        "every 200 ms needs well over 0.2 s)")
    p.add_argument("--json", action="store_true", help="the report as JSON")
    p.set_defaults(handler=run)


def listen(view: BusView, bus: Any, seconds: float) -> float:
    """Feed ``view`` every frame for ``seconds``; the time listened."""
    t0 = time.monotonic()
    deadline = t0 + seconds
    k = 0
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(left, 0.05))
        if msg is not None:
            view.feed(msg, time.time())
        view.health.check(k)
        k += 1
    return time.monotonic() - t0


def _hz(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def _table(doc: dict[str, Any]) -> str:
    lines = [f"listening on {doc['listen_only']['interface']} "
             f"{doc['listen_only']['channel']} for {doc['seconds']:g} s: "
             f"{doc['listen_only']['note']}", "",
             f"{'node':<6}{'role':<9}{'NMT state':<17}{'heartbeat Hz':<14}{'frames':<8}status"]
    for n in doc["nodes"]:
        state = "-" if n["nmt_state"] is None else f"{n['nmt_state_name']} ({n['nmt_state']})"
        lines.append(f"0x{n['node_id']:02X}  {n['role']:<9}{state:<17}"
                     f"{_hz(n['heartbeat_hz']):<14}{n['frames']:<8}{n['problem'] or 'ok'}")
    lines += ["", f"{'COB-ID':<8}{'PDO':<7}{'node':<6}{'Hz':<9}{'expected':<10}{'bytes':<7}"
                  "configured"]
    for p in doc["pdos"]:
        exp = _hz(p.get("expected_hz")) if p["configured"] else ""
        if p["configured"] and p.get("expected_hz") is None and p.get("max_hz"):
            exp = f"<={p['max_hz']:.0f}"
        node = "-" if p["node_id"] is None else f"0x{p['node_id']:02X}"
        lines.append(f"{p['cob_id']:<8}{p['pdo']:<7}{node:<6}{_hz(p['rate_hz']):<9}{exp:<10}"
                     f"{','.join(map(str, p['bytes'])):<7}"
                     f"{'yes' if p['configured'] else 'no'}"
                     + (f"  {p['problem']}" if p.get("problem") else ""))
    if doc["missing_pdos"]:
        lines.append("configured, not seen: " + ", ".join(doc["missing_pdos"]))
    s = doc["sync"]
    lines += ["", f"SYNC: {s['frames']} frames, {_hz(s['rate_hz'])} Hz (configured period "
                  f"{s['configured_period_ms']:g} ms), median period "
                  f"{s['period_ms_median'] if s['period_ms_median'] is not None else '-'} ms, "
                  f"jitter p99 {s['jitter_ms_p99'] if s['jitter_ms_p99'] is not None else '-'}"
                  f" ms, max {s['jitter_ms_max'] if s['jitter_ms_max'] is not None else '-'} "
                  f"ms, counter {'yes' if s['counter'] else 'no'}"]
    for e in doc["emcy"]:
        lines.append(f"EMCY from 0x{e['node_id']:02X}: error code {e['error_code']}, register "
                     f"{e['register']} ({e['count']}x)")
    c = doc["controller"]
    if c["heard"]:
        lines.append(f"controller (master) 0x{c['node_id']:02X}: heartbeat "
                     f"{c['heartbeat_hz'] if c['heartbeat_hz'] is not None else '-'} Hz")
    if doc["unknown_nodes"]:
        lines.append("nodes not in the config: "
                     + ", ".join(f"0x{n:02X}" for n in doc["unknown_nodes"]))
    if doc["unknown_ids"]:
        lines.append("ids outside CANopen's pre-defined set: "
                     + ", ".join(f"{u['id']} ({u['frames']})" for u in doc["unknown_ids"]))
    if doc["nmt_commands"]:
        lines.append(f"NMT commands seen (a master is active): {len(doc['nmt_commands'])}")
    b = doc["bus"]
    lines.append(f"bus: {b['state'].replace('_', ' ')}, {b['error_frames']} error frames"
                 + (f" ({', '.join(f'{k} {v}' for k, v in b['classes'].items())})"
                    if b["classes"] else "")
                 + (f", TEC {b['tx_errors']} REC {b['rx_errors']}"
                    if b["tx_errors"] is not None else ""))
    heard = len(doc["nodes"]) - len(doc["silent"])
    lines.append(f"{heard} of {len(doc['nodes'])} configured nodes heard"
                 + ("" if not doc["silent"] else "; silent: "
                    + ", ".join(f"0x{n:02X}" for n in doc["silent"])))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    co = canopen_config_of(cfg.raw, cfg.path.parent)
    lo = open_with_flags(cfg.can, args, open_listen_only)
    try:
        view = BusView(co, BusHealth(lo.bus.inner, lo.interface))
        seconds = listen(view, lo.bus, args.seconds)
    finally:
        lo.bus.shutdown()
    doc = view.report(seconds)
    doc["listen_only"] = lo.to_dict()
    print(jsonout.dumps(doc) if args.json else _table(doc), flush=True)
    return 0 if doc["ok"] else 1
