"""FK: µs per solve and pose error of each method against scipy's least_squares.

On the same inputs in one run: a trajectory through the workspace sampled at the loop rate
with lengths quantised to the encoders' resolution (each solve warm-started from the
previous one's pose), and random poses (cold starts). For every FK method and for
``scipy.optimize.least_squares`` on the same eight residuals (MINPACK's LM, analytic
Jacobian, from the same start: its own previous pose when warm, the FK's closed-form
estimate when cold) it prints the median and p99 µs per solve and the max pose error
against the true pose, then the speed ratios and the default method's verdict against the
targets (warm median ≤ 100 µs, p99 ≤ 300 µs, ≥ 3× faster than least_squares). Times are
wall clock and, beside them, the thread's CPU time, which a busy machine does not inflate.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import time
from dataclasses import asdict, dataclass

import numpy as np
from cdrpr.controller.fk import DEFAULT_METHOD, METHODS, ForwardKinematics
from cdrpr.controller.model import RobotModel
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.numbers import COUNT, RATE_HZ, SEED

WARM_MEDIAN_US = 100.0
WARM_P99_US = 300.0
MIN_SPEEDUP = 3.0
LSQ = "least_squares"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--samples", type=COUNT, default=4000,
                   help="trajectory points, warm solves (default 4000, 20 s at 200 Hz)")
    p.add_argument("--cold-samples", type=COUNT, default=400,
                   help="random poses, cold solves (default 400)")
    p.add_argument("--rate", type=RATE_HZ, default=200.0, help="loop rate (Hz, default 200)")
    p.add_argument("--seed", type=SEED, default=1, help="random seed (default 1)")
    p.add_argument("--config", help="robot YAML (default: the shipped prototype)")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead")


@dataclass
class Row:
    """One solver's figures on one input set."""

    solver: str
    inputs: str                  # "warm" or "cold"
    median_us: float             # wall clock
    p99_us: float
    cpu_median_us: float         # this thread's CPU time (excludes preemption by others)
    cpu_p99_us: float
    max_position_error_m: float
    max_angle_error_rad: float
    failures: int
    mean_iterations: float


def trajectory(n: int, rate: float) -> np.ndarray:
    """A smooth 6-D Lissajous path through the workspace (x, y ±0.2 m, z in [−1.25, −0.75] m,
    angles ±0.3 rad): up to ~0.15 m/s and ~0.3 rad/s, every axis at once."""
    t = np.arange(n) / rate
    w = 2.0 * np.pi
    return np.column_stack([
        0.20 * np.sin(w * 0.11 * t), 0.20 * np.sin(w * 0.07 * t + 1.0),
        -1.0 + 0.25 * np.sin(w * 0.05 * t + 0.5),
        0.30 * np.sin(w * 0.13 * t), 0.30 * np.sin(w * 0.09 * t + 2.0),
        0.30 * np.sin(w * 0.06 * t + 4.0),
    ])


def random_poses(n: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform in x, y ±0.25 m, z in [−1.3, −0.7] m, angles ±20°."""
    a = math.radians(20.0)
    return np.column_stack([rng.uniform(-0.25, 0.25, (n, 2)), rng.uniform(-1.3, -0.7, n),
                            rng.uniform(-a, a, (n, 3))])


def quantise(lengths: np.ndarray, step: np.ndarray) -> np.ndarray:
    return np.round(lengths / step) * step


def _row(solver: str, inputs: str, times_ns: list[tuple[int, int]], poses: np.ndarray,
         truth: np.ndarray, failures: int, iterations: list[int]) -> Row:
    us, cpu = (np.array(times_ns) / 1e3).T
    ok = np.all(np.isfinite(poses), axis=1)
    err = np.abs(poses[ok] - truth[ok]) if ok.any() else np.full((1, 6), np.nan)
    return Row(solver, inputs, float(np.median(us)), float(np.percentile(us, 99)),
               float(np.median(cpu)), float(np.percentile(cpu, 99)),
               float(err[:, :3].max()), float(err[:, 3:].max()), failures,
               float(np.mean(iterations)))


def _bench_fk(model: RobotModel, method: str, warm_l: np.ndarray, warm_x: np.ndarray,
              cold_l: np.ndarray, cold_x: np.ndarray) -> list[Row]:
    fk = ForwardKinematics(model, method)
    rows = []
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    # warm: the trajectory, each solve from the previous pose (the first from the true pose)
    times, poses, its, fails = [], np.empty_like(warm_x), [], 0
    guess = fk.solve(warm_l[0], warm_x[0]).pose
    for k, lengths in enumerate(warm_l):
        t0, c0 = clock(), cpu()
        r = fk.solve(lengths, guess)
        c1, t1 = cpu(), clock()
        times.append((t1 - t0, c1 - c0))
        poses[k] = r.pose
        its.append(r.iterations)
        if r.converged:
            guess = r.pose
        else:
            fails += 1
    rows.append(_row(method, "warm", times, poses, warm_x, fails, its))
    times, poses, its, fails = [], np.empty_like(cold_x), [], 0
    for k, lengths in enumerate(cold_l):
        t0, c0 = clock(), cpu()
        r = fk.solve(lengths)
        c1, t1 = cpu(), clock()
        times.append((t1 - t0, c1 - c0))
        poses[k] = r.pose
        its.append(r.iterations)
        fails += not r.converged
    rows.append(_row(method, "cold", times, poses, cold_x, fails, its))
    return rows


def _bench_lsq(model: RobotModel, warm_l: np.ndarray, warm_x: np.ndarray, cold_l: np.ndarray,
               cold_x: np.ndarray) -> list[Row]:
    from scipy.optimize import least_squares

    fk = ForwardKinematics(model)
    clock, cpu = time.perf_counter_ns, time.thread_time_ns

    def solve(lengths: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, bool, int]:
        res = least_squares(lambda x: model.lengths(x) - lengths, start,
                            jac=lambda x: model.pose_jacobian(x), method="lm",
                            xtol=1e-12, ftol=1e-12, gtol=1e-12)
        return res.x, bool(res.success), int(res.nfev)

    rows = []
    times, poses, its, fails = [], np.empty_like(warm_x), [], 0
    guess = warm_x[0]
    for k, lengths in enumerate(warm_l):
        t0, c0 = clock(), cpu()
        x, ok, n = solve(lengths, guess)
        c1, t1 = cpu(), clock()
        times.append((t1 - t0, c1 - c0))
        poses[k], guess = x, x
        its.append(n)
        fails += not ok
    rows.append(_row(LSQ, "warm", times, poses, warm_x, fails, its))
    times, poses, its, fails = [], np.empty_like(cold_x), [], 0
    for k, lengths in enumerate(cold_l):
        start = fk.coarse_pose(lengths)
        t0, c0 = clock(), cpu()
        x, ok, n = solve(lengths, start)
        c1, t1 = cpu(), clock()
        times.append((t1 - t0, c1 - c0))
        poses[k] = x
        its.append(n)
        fails += not ok
    rows.append(_row(LSQ, "cold", times, poses, cold_x, fails, its))
    return rows


def run(args: argparse.Namespace) -> int:
    if args.samples < 10 or args.cold_samples < 10:
        raise SystemExit("cdrpr: error: --samples and --cold-samples must be >= 10")
    model = RobotModel(load_config(args.config).robot)
    step = np.asarray(model.config.metres_per_count, dtype=float)
    rng = np.random.default_rng(args.seed)
    warm_x = trajectory(args.samples, args.rate)
    warm_l = quantise(np.array([model.lengths(x) for x in warm_x]), step)
    cold_x = random_poses(args.cold_samples, rng)
    cold_l = quantise(np.array([model.lengths(x) for x in cold_x]), step)

    rows: list[Row] = []
    gc.disable()
    try:
        for method in METHODS:
            rows += _bench_fk(model, method, warm_l, warm_x, cold_l, cold_x)
        rows += _bench_lsq(model, warm_l, warm_x, cold_l, cold_x)
    finally:
        gc.enable()

    by = {(r.solver, r.inputs): r for r in rows}
    ratios = {f"{m}/{inputs}": by[(LSQ, inputs)].median_us / by[(m, inputs)].median_us
              for m in METHODS for inputs in ("warm", "cold")}
    cpu_ratios = {k: by[(LSQ, k.split("/")[1])].cpu_median_us
                  / by[(k.split("/")[0], k.split("/")[1])].cpu_median_us for k in ratios}
    d = by[(DEFAULT_METHOD, "warm")]
    checks = {
        f"warm median <= {WARM_MEDIAN_US:g} us": d.median_us <= WARM_MEDIAN_US,
        f"warm p99 <= {WARM_P99_US:g} us": d.p99_us <= WARM_P99_US,
        f">= {MIN_SPEEDUP:g}x faster than {LSQ} (warm median)":
            ratios[f"{DEFAULT_METHOD}/warm"] >= MIN_SPEEDUP,
        "no failures": all(r.failures == 0 for r in rows if r.solver != LSQ),
    }
    if args.json:
        print(jsonout.dumps({"rows": [asdict(r) for r in rows], "speedup_vs_lsq": ratios,
                             "cpu_speedup_vs_lsq": cpu_ratios,
                             "default": DEFAULT_METHOD, "checks": checks}))
        return 0 if all(checks.values()) else 1

    print(f"FK benchmark: {args.samples} warm solves on a trajectory at {args.rate:g} Hz, "
          f"{args.cold_samples} cold solves at random poses; lengths quantised to "
          f"{step.max() * 1e3:g} mm.")
    header = (f"{'solver':<14} {'inputs':<5} {'median µs':>10} {'p99 µs':>9} "
              f"{'cpu med':>8} {'cpu p99':>8} "
              f"{'max |Δpos| m':>13} {'max |Δang| rad':>15} {'iter':>6} {'fail':>5}")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r.solver:<14} {r.inputs:<5} {r.median_us:>10.1f} {r.p99_us:>9.1f} "
              f"{r.cpu_median_us:>8.1f} {r.cpu_p99_us:>8.1f} "
              f"{r.max_position_error_m:>13.2e} {r.max_angle_error_rad:>15.2e} "
              f"{r.mean_iterations:>6.2f} {r.failures:>5d}")
    print("speed-up against least_squares (median wall / CPU): " + ", ".join(
        f"{k} {v:.1f}x / {cpu_ratios[k]:.1f}x" for k, v in ratios.items()))
    print("(least_squares 'iter' is function evaluations; the pose errors include the "
          "quantisation's own effect, the same for every solver)")
    for name, ok in checks.items():
        print(f"default '{DEFAULT_METHOD}': {name}: {'PASS' if ok else 'FAIL'}")
    if d.p99_us > WARM_P99_US >= d.cpu_p99_us:
        print(f"note: the wall-clock p99 includes time other processes held the CPU; this "
              f"thread's CPU-time p99 is {d.cpu_p99_us:.1f} us (load average "
              f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores)")
    return 0 if all(checks.values()) else 1
