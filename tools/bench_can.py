"""can-codec: µs of the cyclic CANopen path (drivers/pdo_codec.py, pdo_receiver.py) against
a plain `struct` baseline in the same run, for the configured PDO set of m cables.

- ``receive_window``: one receive window, every encoder and tension TPDO fed to
  `PdoReceiver.feed` (decode, range check, age and window bookkeeping) — the baseline
  unpacks the same frames' values with one precompiled `struct.Struct` each into two lists;
- ``encode_commands``: every drive's RPDO encoded by the codec's command encoders (window
  check, ‰ of the rated torque, saturation) — the baseline packs controlword and torque.

The difference is what the codec's checks and bookkeeping cost over the bare byte work."""

from __future__ import annotations

import argparse
import struct
import time
from collections.abc import Callable

import can
import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.pdo_codec import DeviceScales, PdoCodec, window_from_tensions
from cdrpr.drivers.pdo_layout import build_layout
from cdrpr.drivers.pdo_receiver import PdoReceiver
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.numbers import COUNT


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--calls", type=COUNT, default=20000, help="calls per case (default 20000)")
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def _time(fn: Callable[[], object], calls: int, batch: int = 5) -> dict[str, float]:
    """µs per call: median and p99 over batches of ``batch`` calls."""
    clock = time.perf_counter_ns
    out = np.empty(max(1, calls // batch))
    for i in range(out.size):
        t0 = clock()
        for _ in range(batch):
            fn()
        out[i] = (clock() - t0) / batch / 1e3
    return {"p50_us": float(np.median(out)), "p99_us": float(np.percentile(out, 99))}


def run(args: argparse.Namespace) -> int:
    if args.calls < 200:
        raise SystemExit("cdrpr bench can-codec: --calls must be >= 200")
    cfg = load_config(args.config)
    layout = build_layout(canopen_config_of(cfg.raw, cfg.path.parent))
    m = layout.n
    lo, hi = window_from_tensions([5.0] * m, [120.0] * m, 0.03)
    codec = PdoCodec(layout, DeviceScales((4000,) * m, (0,) * m, (2,) * m, (0x00210000,) * m),
                     metres_per_count=[1e-4] * m, length_at_zero=[0.0] * m,
                     torque_min_nm=lo, torque_max_nm=hi, tension_range=(-50.0, 500.0))
    rx = PdoReceiver(codec)
    sensors = layout.encoders + layout.tensions
    msgs = [can.Message(arbitration_id=f.cob_id, data=(1000 + f.winch).to_bytes(4, "little"),
                        is_extended_id=False) for f in sensors]
    state = {"k": 0}

    def window() -> None:
        state["k"] += 1
        rx.start_cycle(state["k"])
        rx.open_window()
        for msg in msgs:
            rx.feed(msg)

    unpack = [struct.Struct("<" + ("I" if f in layout.encoders else "i")).unpack for f in sensors]
    slot = {f.cob_id: (i, f in layout.encoders, f.winch) for i, f in enumerate(sensors)}
    counts, raws = [0] * m, [0] * m

    def window_baseline() -> None:
        for msg in msgs:
            i, enc, w = slot[msg.arbitration_id]
            (counts if enc else raws)[w] = unpack[i](msg.data)[0]

    encoders = codec.command_encoders()
    on = cia402.ENABLE_OPERATION
    torques = [1.0 + 0.1 * i for i in range(m)]
    cmd = struct.Struct("<Hh").pack

    def commands() -> None:
        for encode, t in zip(encoders, torques, strict=True):
            encode(t, on)

    def commands_baseline() -> None:
        for t in torques:
            cmd(on, round(t * 250.0))

    calls = max(200, args.calls // m)
    out: dict[str, object] = {"m": m}
    for name, (a, b) in {"receive_window": (window, window_baseline),
                         "encode_commands": (commands, commands_baseline)}.items():
        pdo, base = _time(a, calls), _time(b, calls)
        out[name] = {"pdo": pdo, "struct_baseline": base,
                     "overhead_x": pdo["p50_us"] / base["p50_us"]}
    assert rx.complete()
    if args.json:
        print(jsonout.dumps(out))
        return 0
    print(f"m = {m}: µs per call, median / p99 (same run)")
    for name in ("receive_window", "encode_commands"):
        r = out[name]
        print(f"{name:<16} PDO path {r['pdo']['p50_us']:.1f} / {r['pdo']['p99_us']:.1f}, "   # type: ignore[index]
              f"struct baseline {r['struct_baseline']['p50_us']:.1f} / "   # type: ignore[index]
              f"{r['struct_baseline']['p99_us']:.1f} ({r['overhead_x']:.1f}×)")  # type: ignore[index]
    return 0
