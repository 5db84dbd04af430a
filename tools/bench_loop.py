"""The control loop on the wall clock against the emulator process over the loopback bridge.

Two phases on the same bridge and emulator set-up, in one run:

1. the controller service itself (`cdrpr run --emulate`, the real loop): the full cycle, with
   its per-stage breakdown (decode, FK, supervisor, SMC, distribution, encode, telemetry);
2. baseline, I/O only: every cycle is the loop's own hardware boundary and nothing else —
   `CanopenHardware.read` (SYNC, the cycle's sensor PDOs received and decoded) and
   `CanopenHardware.write` (every drive's RPDO in one write), after its configure
   (commissioning) and activate — with no estimation or control: the floor that the transport
   and the codecs set. It does the controller's I/O: the drives walked to operation enabled
   (the CiA 402 controlword sequence, one step a cycle as the loop's) and then the torques the
   controller phase commanded once its drives were enabled, replayed cycle by cycle (τ = r·u
   of its record), so the drives' status PDOs (sent on change) flow as in the controller phase.
   Both phases print the frames received per cycle.

Prints compute per cycle (decode → encode) p50/p99/max, period jitter, deadline misses, the
ratio of the controller's compute to the baseline's, and the budget: each process's CPU share
over the controller phase (controller, emulator, bridge — none with ``serve``), SYNC → last
sensor frame as the controller sees it, and the emulator's own wake-up lateness (a stall of
the emulator, told apart from one of the controller).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from cdrpr.controller.realtime import set_fifo, set_normal
from cdrpr.controller.timing import CycleTimer, WallClock
from cdrpr.drivers import cia402
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import Config, load_config
from cdrpr.tools.numbers import SECONDS
from cdrpr.tools.service import ControllerChoice, canopen_hardware
from cdrpr.tools.session import (
    DEFAULT_TRANSPORT,
    TRANSPORTS,
    RunResult,
    emulator_process,
    make_report,
    run_wall_emulated,
)

_ENABLED = int(cia402.DriveState.OPERATION_ENABLED)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=SECONDS, default=60.0,
                   help="controller phase length in seconds (default 60)")
    p.add_argument("--baseline", type=SECONDS, default=10.0,
                   help="I/O-only baseline length in seconds (default 10)")
    p.add_argument("--trajectory", default="sway", help="trajectory of the controller phase")
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--telemetry", action="store_true",
                   help="stream telemetry to a throw-away .rrd during the controller phase")
    p.add_argument("--transport", choices=TRANSPORTS, default=DEFAULT_TRANSPORT,
                   help="serve: the emulator is the bus server (the default, one process and "
                        "one hop fewer); relay: a bridge process between controller and "
                        "emulator")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def replay_torques(result: RunResult, drum_radius: float) -> np.ndarray:
    """The drive torques (N·m, τ = r·u) the controller phase commanded on its cycles with every
    drive enabled, one row a cycle (none if it never enabled them)."""
    rec = result.loop.record
    n = rec.cycles
    on = np.all(rec.drive_state[:n] == _ENABLED, axis=1)
    return rec.tensions_cmd[:n][on] * drum_radius


def frames_per_cycle(received: dict[str, int], cycles: int) -> dict[str, float]:
    """Accepted frames per cycle by kind (`PdoStats` kinds) and in all."""
    per = {k: round(v / max(cycles, 1), 3) for k, v in received.items()}
    per["total"] = round(sum(received.values()) / max(cycles, 1), 3)
    return per


def io_baseline(cfg: Config, duration_s: float, torques_nm: np.ndarray,
                transport: str = DEFAULT_TRANSPORT) -> dict[str, object]:
    """The hardware's read and write per cycle, nothing else (phase 2): the drives enabled,
    then ``torques_nm``'s rows replayed (from the first again when they run out)."""
    rate = cfg.loop.rate_hz
    r = cfg.robot
    clock = WallClock(1.0 / rate)
    timer = CycleTimer()
    incomplete = 0
    m = len(r.tension_min)
    lo, hi = np.asarray(r.tension_min) * r.drum_radius, np.asarray(r.tension_max) * r.drum_radius
    profile = np.clip(torques_nm, lo, hi) if len(torques_nm) else lo[None, :]
    torques = np.zeros(m)
    enabled_at = None
    with emulator_process(cfg, rate_hz=rate, transport=transport) as emu:
        bus = emu.connect()
        hardware = canopen_hardware(cfg, bus, 1.0 / rate)   # the loop's own (tools/service.py)
        receiver = hardware.snapshot
        hardware.configure()
        hardware.activate()
        warning = set_fifo(cfg.loop.realtime_priority)
        try:
            time.sleep(0.3)  # heartbeats flowing
            n = math.ceil(duration_s * rate)
            before = receiver.stats.to_dict()["received"]
            clock.start()
            for k in range(n):
                wake = clock.wait_until(k)
                sync_ns = time.perf_counter_ns()
                decode_ns = hardware.read(
                    k, clock.receive_deadline_ns(k, cfg.loop.receive_fraction))
                if receiver.complete_ns:
                    timer.record_sync_to_last_frame((receiver.complete_ns - sync_ns) * 1e-3)
                else:
                    incomplete += 1
                t0 = time.perf_counter_ns()
                if enabled_at is None:   # as the loop's start-up: the first torques held
                    if hardware.drives.all_enabled:
                        enabled_at = k
                    else:
                        hardware.enable_drives()
                    torques[:] = profile[0]
                else:
                    torques[:] = profile[(k - enabled_at) % len(profile)]
                hardware.write(k, torques)
                t1 = time.perf_counter_ns()
                missed = time.perf_counter_ns() > clock.deadline_ns(k + 1)
                timer.record((t1 - t0 + decode_ns) * 1e-3, (wake - clock.deadline_ns(k)) * 1e-3,
                             missed)
            after = receiver.stats.to_dict()["received"]
            received = {kind: after[kind] - before[kind] for kind in after}
        finally:
            set_normal()
            bus.shutdown()
        emu.finish()
    return {"cycles": timer.count, "compute_us": timer.compute().to_dict(),
            "period_jitter_us": timer.jitter().to_dict(),
            "deadline_misses": timer.deadline_misses, "incomplete_cycles": incomplete,
            "sync_to_last_frame_us": timer.sync_to_last_frame().to_dict(),
            "scheduling": warning or "SCHED_FIFO",
            # the drives' enabling took this many cycles; then the controller's torques
            "enabled_after_cycles": enabled_at, "replayed_torque_rows": len(torques_nm),
            "frames_per_cycle": frames_per_cycle(received, timer.count)}


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    t_start = time.perf_counter()
    sinks = None
    if args.telemetry:
        import tempfile
        from pathlib import Path

        from cdrpr.tools.telemetry_sinks import TelemetrySinks

        sinks = TelemetrySinks(save=Path(tempfile.mkdtemp()) / "bench-loop.rrd")
    choice = ControllerChoice(trajectory=args.trajectory)
    result = run_wall_emulated(cfg, choice, args.duration, config_path=args.config, sinks=sinks,
                               transport=args.transport)
    report = make_report(cfg, result, trajectory=args.trajectory, duration_s=args.duration,
                         rate_hz=cfg.loop.rate_hz)
    timing = report["timing"]
    base = io_baseline(cfg, args.baseline, replay_torques(result, cfg.robot.drum_radius),
                       args.transport)
    figures = {
        "rate_hz": cfg.loop.rate_hz,
        "transport": args.transport,
        "baseline_io_only": base,
        "controller": {
            "cycles": report["cycles"], "exit": report["exit"],
            "compute_us": timing["compute_us"], "period_jitter_us": timing["period_jitter_us"],
            "deadline_misses": timing["deadline_misses"], "stalls": timing["stalls"],
            "skipped_cycles": timing["skipped_cycles"],
            "longest_stall_ms": timing["longest_stall_ms"], "breakdown_us": timing["breakdown_us"],
            "tracking": report["tracking"], "events": report["events"],
            "frames_per_cycle": frames_per_cycle(report["frames"]["received"],
                                                 report["cycles"]),
        },
        # each process's CPU time over the controller phase / its wall time (1.0: one core)
        "cpu": result.extra["cpu"],
        # SYNC sent → the cycle's 16th sensor frame in, as the controller sees it
        "sync_to_last_frame_us": timing["sync_to_last_frame_us"],
        # the emulator process's own wake-up lateness behind its physics deadlines
        "emulator_wake_lateness": result.extra["emulator"]["wake_lateness"],
        "ratio_compute_p50": _ratio(timing["compute_us"]["p50"], base["compute_us"]["p50"]),
        "ratio_compute_p99": _ratio(timing["compute_us"]["p99"], base["compute_us"]["p99"]),
        "load_average": [round(v, 2) for v in _loadavg()],
        "wall_s": round(time.perf_counter() - t_start, 1),
    }
    if args.json:
        print(jsonout.dumps(figures))
        return 0
    _print_table(figures)
    return 0


def _ratio(a: float, b: float) -> float | None:
    return round(a / b, 2) if b > 0 else None


def _loadavg() -> tuple[float, float, float]:
    import os

    return os.getloadavg()


def _print_table(f: dict) -> None:
    b, c = f["baseline_io_only"], f["controller"]
    print(f"control loop at {f['rate_hz']:g} Hz against the emulator process "
          f"({f['transport']}; load average {f['load_average']})")
    print(f"{'phase':<22}{'cycles':>8}{'compute p50':>13}{'p99':>9}{'max':>9}"
          f"{'jitter p99':>12}{'misses':>8}")
    for name, d in (("baseline (I/O only)", b), ("controller", c)):
        cu, j = d["compute_us"], d["period_jitter_us"]
        print(f"{name:<22}{d['cycles']:>8}{cu['p50']:>11.1f}µs{cu['p99']:>7.1f}µs"
              f"{cu['max']:>7.0f}µs{j['p99']:>10.1f}µs{d['deadline_misses']:>8}")
    print("controller breakdown (µs):")
    for stage, p in c["breakdown_us"].items():
        print(f"  {stage:<14} p50 {p['p50']:8.1f}   p99 {p['p99']:8.1f}   max {p['max']:8.1f}")
    print(f"compute ratio controller / baseline: p50 {f['ratio_compute_p50']}×, "
          f"p99 {f['ratio_compute_p99']}×")
    print(f"baseline incomplete cycles: {b['incomplete_cycles']}; scheduling: {b['scheduling']}; "
          f"drives enabled after {b['enabled_after_cycles']} cycles, then "
          f"{b['replayed_torque_rows']} cycles of the controller's torques replayed")
    for name, d in (("baseline", b), ("controller", c)):
        fp = d["frames_per_cycle"]
        print(f"frames per cycle ({name}): {fp['total']:.2f} (drive status "
              f"{fp['drive_status']:.2f}, encoder {fp['encoder']:.2f}, tension "
              f"{fp['tension']:.2f}, heartbeat {fp['heartbeat']:.2f})")
    for name, s in (("baseline", b["sync_to_last_frame_us"]),
                    ("controller", f["sync_to_last_frame_us"])):
        print(f"SYNC → last sensor frame ({name}): p50 {s['p50']:.0f} µs, p99 {s['p99']:.0f} µs, "
              f"max {s['max']:.0f} µs")
    cpu = f["cpu"]
    print("CPU over the controller phase (share of one core): "
          + ", ".join(f"{k} {'-' if v is None else f'{v:.2f}'}" for k, v in cpu.items()))
    w = f["emulator_wake_lateness"]
    if w is not None:
        stalls = "; ".join(f"{s['t_s']:.2f} s {s['late_ms']:.1f} ms" for s in w["stalls"][:8])
        print(f"emulator wake-up lateness: p50 {w['p50_us']:.0f} µs, p99 {w['p99_us']:.0f} µs, "
              f"max {w['max_us']:.0f} µs; {w['late_wakeups']} wake-ups over a period late"
              + (f" ({stalls})" if stalls else ""))
    print(f"controller stalls (wake-ups > 1 period late): {c['stalls']}, skipped cycles "
          f"{c['skipped_cycles']}, longest {c['longest_stall_ms']} ms")
    print(f"controller exit: {c['exit']}")
    if c["exit"] != "completed":
        print("events:", "; ".join(f"{e['t']:.3f} s {e['kind']}: {e['detail']}"
                                   for e in c["events"]))
