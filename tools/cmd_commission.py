"""`cdrpr commission`: bring the CANopen network to its configured state and check it.

    cdrpr commission [--interface I --channel C] [--config FILE] [--boot-timeout S] [--json]

NMT reset communication, every configured node's boot-up, device type and identity against
the ``canopen`` section, heartbeat / SYNC / PDO mapping / transmission types written in
PRE-OPERATIONAL and read back, the drives' mode (cyclic synchronous torque) and its echo,
every node's heartbeat (`drivers.commission`). Prints a table, or with ``--json``
``{"ok", "seconds", "nodes": [{"node_id", "role", "device_type", "vendor_id",
"product_code", "ok", "problem", ...}]}``. Exit status 0 when every node is as configured,
1 when a node is absent or differs (named, with the object), 2 on bad usage.
"""

from __future__ import annotations

import argparse
import json

from cdrpr.drivers.bus import open_bus
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.commission import CommissionReport, commission
from cdrpr.tools.can_args import add_bus_arguments, open_with_flags
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.numbers import SECONDS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("commission", help="commission the CANopen network (NMT, identity, "
                                          "PDO mapping, CST mode) and check every node")
    add_bus_arguments(p, log=False)
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--boot-timeout", type=SECONDS, metavar="S",
                   help="wait this long for the boot-ups (default: canopen.boot_timeout_s)")
    p.add_argument("--json", action="store_true", help="the report as JSON")
    p.set_defaults(handler=run)


def _hex(v: int | None, width: int = 8) -> str:
    return "-" if v is None else f"0x{v:0{width}X}"


def _table(report: CommissionReport) -> str:
    lines = [f"{'node':<6}{'role':<9}{'device type':<13}{'vendor':<12}{'product':<12}"
             "status"]
    for n in report.nodes:
        lines.append(f"0x{n.node_id:02X}  {n.role:<9}{_hex(n.device_type):<13}"
                     f"{_hex(n.vendor_id):<12}{_hex(n.product_code):<12}"
                     f"{'ok' if n.ok else n.problem}")
    bad = [n for n in report.nodes if not n.ok]
    lines.append(f"{len(report.nodes) - len(bad)} of {len(report.nodes)} nodes as configured "
                 f"({report.seconds:.1f} s)" + ("" if not bad else "; not: " + ", ".join(
                     f"0x{n.node_id:02X}" for n in bad)))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    co = canopen_config_of(cfg.raw, cfg.path.parent)
    bus = open_with_flags(cfg.can, args, open_bus)
    try:
        report = commission(bus, co, boot_timeout_s=args.boot_timeout)
    finally:
        bus.shutdown()
    print(json.dumps(report.to_dict(), indent=2) if args.json else _table(report), flush=True)
    return 0 if report.ok else 1
