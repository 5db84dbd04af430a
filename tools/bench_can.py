"""can-codec: µs per frame of the struct codecs against cantools (the baseline), encode and
decode per frame type, and one receiver cycle (SYNC answers of 8 encoders + 8 sensors); the
CANopen PDO path (drivers/pdo_codec.py, pdo_receiver.py) against the frame map's in the same
run: one receive window of 16 sensor PDOs, 8 drive commands encoded."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import can
import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.codec import Codec
from cdrpr.drivers.frames import FrameMap
from cdrpr.drivers.pdo_codec import DeviceScales, PdoCodec, window_from_tensions
from cdrpr.drivers.pdo_layout import build_layout
from cdrpr.drivers.pdo_receiver import PdoReceiver
from cdrpr.drivers.receiver import CycleReceiver
from cdrpr.tools import jsonout
from cdrpr.tools.numbers import COUNT


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--calls", type=COUNT, default=20000, help="calls per case (default 20000)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def _time(fn: Callable[[], object], calls: int, batch: int = 20) -> dict[str, float]:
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
    fm = FrameMap.load()
    codec = Codec(fm, np.full(8, 5.0), np.full(8, 120.0), 0.03)
    db = fm.db
    cases: dict[str, tuple[Callable[[], object], Callable[[], object],
                           Callable[[], object], Callable[[], object]]] = {}

    def add(name: str, enc: Callable[[], object], values: dict[str, float]) -> None:
        msg = enc()
        m = db.get_message_by_frame_id(msg.arbitration_id)  # type: ignore[attr-defined]
        data = bytes(msg.data)  # type: ignore[attr-defined]
        cases[name] = (enc, lambda: m.encode(values),
                       lambda: codec.decode(msg), lambda: m.decode(data))  # type: ignore[arg-type]

    add("sync", lambda: codec.sync(5), {"Cycle": 5})
    add("encoder", lambda: codec.encoder(3, 123456, 5), {"Counts": 123456, "Cycle": 5,
                                                          "Status": 0})
    add("tension", lambda: codec.tension(3, 42.5, 5), {"Tension": 42.5, "Cycle": 5, "Status": 0})
    add("drive_cmd", lambda: codec.drive_command(3, 1.2, cia402.ENABLE_OPERATION, 5),
        {"TargetTorque": 1.2, "CW_SwitchOn": 1, "CW_EnableVoltage": 1, "CW_QuickStop": 1,
         "CW_EnableOperation": 1, "CW_Reserved": 0, "CW_FaultReset": 0, "Cycle": 5})
    add("drive_status", lambda: codec.drive_status(3, 4, 1.2, 0, 5),
        {"State": 4, "ActualTorque": 1.2, "ErrorCode": 0, "Cycle": 5})
    rows: dict[str, dict[str, object]] = {}
    for name, (enc, ct_enc, dec, ct_dec) in cases.items():
        e, ce = _time(enc, args.calls), _time(ct_enc, args.calls // 4)
        d, cd = _time(dec, args.calls), _time(ct_dec, args.calls // 4)
        rows[name] = {"encode": e, "encode_cantools": ce,
                      "encode_speedup": ce["p50_us"] / e["p50_us"],
                      "decode": d, "decode_cantools": cd,
                      "decode_speedup": cd["p50_us"] / d["p50_us"]}

    rx = CycleReceiver(codec, np.full(8, 1e-4), np.zeros(8))
    frames = [codec.encoder(i, 1000 + i, 0) for i in range(8)] + [
        codec.tension(i, 20.0 + i, 0) for i in range(8)]
    state = {"k": 0}

    def cycle() -> None:
        state["k"] += 256  # every cycle answers SYNC counter 0
        rx.start_cycle(state["k"])
        for f in frames:
            rx.feed(f)

    cyc = _time(cycle, max(200, args.calls // 16), batch=5)
    assert rx.complete()
    out = {"frames": rows, "receiver_cycle_16_frames": cyc,
           "receiver_us_per_frame": cyc["p50_us"] / 16,
           "pdo": _pdo_path(codec, cycle, max(200, args.calls // 16))}
    if args.json:
        print(jsonout.dumps(out))
        return 0
    print(f"{'frame':<13} {'encode µs':>10} {'cantools':>9} {'×':>5}   "
          f"{'decode µs':>10} {'cantools':>9} {'×':>5}   (median; p99 in --json)")
    for name, r in rows.items():
        print(f"{name:<13} {r['encode']['p50_us']:>10.2f} "  # type: ignore[index]
              f"{r['encode_cantools']['p50_us']:>9.2f} {r['encode_speedup']:>5.1f}   "  # type: ignore[index]
              f"{r['decode']['p50_us']:>10.2f} {r['decode_cantools']['p50_us']:>9.2f} "  # type: ignore[index]
              f"{r['decode_speedup']:>5.1f}")
    print(f"receiver: one cycle of 16 sensor frames {cyc['p50_us']:.1f} µs median, "
          f"{cyc['p99_us']:.1f} µs p99 ({cyc['p50_us'] / 16:.2f} µs per frame)")
    for name, r in out["pdo"].items():   # type: ignore[union-attr]
        print(f"{name}: PDO {r['pdo']['p50_us']:.1f} µs median / {r['pdo']['p99_us']:.1f} p99, "
              f"frame map {r['frame_map']['p50_us']:.1f} / {r['frame_map']['p99_us']:.1f}")
    return 0


def _pdo_path(codec: Codec, frame_map_cycle: Callable[[], None], calls: int
              ) -> dict[str, dict[str, dict[str, float]]]:
    """One window of 16 sensor PDOs and 8 commands, PDO path and frame map, the same run."""
    layout = build_layout(canopen_config_of({}))
    m = layout.n
    lo, hi = window_from_tensions([5.0] * m, [120.0] * m, 0.03)
    pdo = PdoCodec(layout, DeviceScales((4000,) * m, (0,) * m, (2,) * m, (0x00210000,) * m),
                   metres_per_count=[1e-4] * m, length_at_zero=[0.0] * m, torque_min_nm=lo,
                   torque_max_nm=hi, tension_range=(-50.0, 500.0))
    rx = PdoReceiver(pdo)
    msgs = [can.Message(arbitration_id=f.cob_id, data=(1000 + f.winch).to_bytes(4, "little"),
                        is_extended_id=False) for f in layout.encoders + layout.tensions]
    state = {"k": 0}

    def window() -> None:
        state["k"] += 1
        rx.start_cycle(state["k"])
        rx.open_window()
        for msg in msgs:
            rx.feed(msg)

    encoders = pdo.command_encoders()
    on = cia402.ENABLE_OPERATION

    def commands_pdo() -> None:
        for i, encode in enumerate(encoders):
            encode(1.0 + 0.1 * i, on)

    def commands_frame_map() -> None:
        for i in range(8):
            codec.drive_command_data(i, 1.0 + 0.1 * i, on, 5)

    pairs = {"receive_16_frames": (window, frame_map_cycle),
             "encode_8_commands": (commands_pdo, commands_frame_map)}
    out = {name: {"pdo": _time(a, calls, batch=5), "frame_map": _time(b, calls, batch=5)}
           for name, (a, b) in pairs.items()}
    assert rx.complete()
    return out
