"""`cdrpr bench TARGET`: benchmarks that print medians and p99s against a baseline measured
in the same run. Each target lives in its own module with ``add_arguments(parser)`` and
``run(args) -> int``."""

from __future__ import annotations

import argparse
import importlib

from cdrpr.tools import helptext

# target name -> module (imported only when that target runs: benchmarks pull in heavy parts)
TARGETS: dict[str, str] = {
    "can-codec": "cdrpr.tools.bench_can",
    "telemetry": "cdrpr.tools.bench_telemetry",
    "trajectory": "cdrpr.tools.bench_trajectory",
    "plant": "cdrpr.tools.bench_plant",
    "fk": "cdrpr.tools.bench_fk",
    "emulator": "cdrpr.tools.bench_emulator",
    "tension": "cdrpr.tools.bench_tension",
    "loop": "cdrpr.tools.bench_loop",
    "faults": "cdrpr.tools.bench_faults",
    "host": "cdrpr.tools.bench_host",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (medians, p99s, ratio to a baseline)")
    targets = p.add_subparsers(dest="target", required=True, parser_class=type(p))
    for name, module_name in TARGETS.items():
        module = importlib.import_module(module_name)
        about = helptext.paragraph(module.__doc__)
        tp = targets.add_parser(name, help=about, description=about)
        module.add_arguments(tp)
        tp.set_defaults(handler=module.run)
