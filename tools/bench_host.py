"""Host: wake-up lateness at the loop rate (normal vs SCHED_FIFO) and the cost of the loop's
building blocks.

Can this machine keep a 200 Hz loop's deadlines, and how fast is it at the loop's kind of
work? A commissioning check, like cyclictest, in the loop's own terms. Two figures:

1. wake-up lateness: a thread that does nothing but wait for absolute deadlines at the loop
   rate with the loop's own clock (`WallClock`: sleep, then spin), first with normal
   scheduling (the baseline), then under SCHED_FIFO as the loop runs. Lateness p50 / p99 /
   max, the wake-ups later than 200 µs (the jitter bound) and those later than a whole period
   (a stall: the loop resumes at the next deadline; `safety.max_stall_s` bounds what it rides
   through). No controller can miss fewer deadlines than this thread.
2. the cost of the loop's building blocks: a small NumPy ufunc on an 8-vector, an (8,)·(6, 8)
   product, and a Python float multiply-add, in µs per call. The controller's cycle is a
   few hundred of these; the figures tell a slow host from a slow controller.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from typing import Any

import numpy as np
from cdrpr.controller.realtime import set_fifo, set_normal
from cdrpr.controller.timing import WallClock
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import RATE_HZ, SECONDS

JITTER_BOUND_US = 200.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=SECONDS, default=20.0,
                   help="seconds per scheduling phase (default 20)")
    p.add_argument("--rate", type=RATE_HZ, help="wake-up rate in Hz (default: loop.rate_hz)")
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def wakeups(rate_hz: float, duration_s: float) -> dict[str, Any]:
    """Wait for ``duration_s`` of absolute deadlines at ``rate_hz``; lateness statistics."""
    clock = WallClock(1.0 / rate_hz)
    n = max(1, math.ceil(duration_s * rate_hz))
    late_ns = np.zeros(n, dtype=np.int64)
    clock.start()
    k = 0
    i = 0
    while i < n:
        wake = clock.wait_until(k)
        late_ns[i] = wake - clock.deadline_ns(k)
        i += 1
        resume = clock.resume_after(k, wake)      # the loop's stall policy
        k = resume if resume != k else k + 1
    late_us = late_ns * 1e-3
    p50, p99 = np.percentile(late_us, [50, 99])
    return {"wakeups": n, "late_p50_us": round(float(p50), 1),
            "late_p99_us": round(float(p99), 1), "late_max_us": round(float(late_us.max()), 1),
            "over_jitter_bound": int(np.count_nonzero(late_us > JITTER_BOUND_US)),
            "over_one_period": int(np.count_nonzero(late_us >= 1e6 / rate_hz))}


def _per_call_us(fn: Any, n: int) -> float:
    """Median over 5 batches of ``n`` calls, µs per call."""
    out = []
    for _ in range(5):
        t0 = time.perf_counter_ns()
        for _ in range(n):
            fn()
        out.append((time.perf_counter_ns() - t0) / n * 1e-3)
    return float(np.median(out))


def building_blocks() -> dict[str, float]:
    """µs per call of the operations the controller's cycle is made of."""
    a, b, out = np.linspace(1.0, 2.0, 8), np.linspace(0.5, 1.5, 8), np.zeros(8)
    at, twist = np.linspace(-1.0, 1.0, 48).reshape(6, 8), np.linspace(0.1, 0.6, 6)
    x, y = 1.0001, 0.9999

    def python_madd() -> float:
        return x * y + x
    return {
        "numpy_ufunc_8_us": round(_per_call_us(lambda: np.multiply(a, b, out=out), 20000), 3),
        "numpy_matvec_6x8_us": round(_per_call_us(lambda: twist @ at, 20000), 3),
        "python_float_madd_us": round(_per_call_us(python_madd, 50000), 3),
    }


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    rate = args.rate if args.rate is not None else cfg.loop.rate_hz
    if not (math.isfinite(rate) and 1.0 <= rate <= 10_000.0):
        raise UsageError(f"--rate: must be within [1, 10000] Hz, got {rate:g}")
    if not (math.isfinite(args.duration) and args.duration > 0.0):
        raise UsageError(f"--duration: must be a positive number of seconds, got "
                         f"{args.duration:g}")
    normal = wakeups(rate, args.duration)
    # the loop's priority; a config that turns real time off still gets the FIFO phase measured
    warning = set_fifo(cfg.loop.realtime_priority or 20)
    try:
        fifo = wakeups(rate, args.duration) if warning is None else None
    finally:
        set_normal()
    figures = {"rate_hz": rate, "duration_s": args.duration,
               "load_average": [round(v, 2) for v in os.getloadavg()],
               "cpus": os.cpu_count(), "normal": normal, "sched_fifo": fifo,
               "sched_fifo_refused": warning, "building_blocks": building_blocks()}
    if args.json:
        print(jsonout.dumps(figures))
        return 0
    print(f"wake-ups at {rate:g} Hz for {args.duration:g} s per phase ({os.cpu_count()} CPUs, "
          f"load average {figures['load_average']})")
    print(f"{'scheduling':<14}{'wake-ups':>9}{'late p50':>11}{'p99':>10}{'max':>11}"
          f"{'>200µs':>8}{'>period':>9}")
    for name, d in (("normal", normal), ("SCHED_FIFO", fifo)):
        if d is None:
            print(f"{name:<14} refused: {warning}")
            continue
        print(f"{name:<14}{d['wakeups']:>9}{d['late_p50_us']:>9.1f}µs{d['late_p99_us']:>8.1f}µs"
              f"{d['late_max_us']:>9.0f}µs{d['over_jitter_bound']:>8}{d['over_one_period']:>9}")
    blocks = figures["building_blocks"]
    print(f"building blocks (µs per call): NumPy ufunc on 8 {blocks['numpy_ufunc_8_us']:.2f}, "
          f"(6,)·(6, 8) {blocks['numpy_matvec_6x8_us']:.2f}, Python float multiply-add "
          f"{blocks['python_float_madd_us']:.3f}")
    return 0
