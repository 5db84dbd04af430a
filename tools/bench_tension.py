"""Tension distribution: OSQP (direct and via qpsolvers), daqp, quadprog, Pott's closed form.

Every method gets the same wrenches: (1) ``trajectory`` — the six single-axis motions of the
paper's Figs. 11–16 at 200 Hz, w from the task-space dynamics (eq. 25) along the path, solved
in sequence (warm start matters); (2) ``random`` — poses over the workspace with random
accelerations, about a quarter of them infeasible. Printed per method and scenario: median and
p99 solve time (µs, the whole `TensionDistributor.solve` call), the largest relative equality
error ‖Aᵀu − w‖/‖w‖ on wrenches the LP says are feasible, the largest bound violation before
the final clip (max(lo − u, u − hi) of the raw solver output is what the clip hides; after it
the violation is 0 by construction and is checked), infeasible cycles flagged vs. the LP's
verdict, and the time ratio to the baseline (direct OSQP, the default).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from cdrpr.controller.config import RobotConfig
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.model import RobotModel
from cdrpr.controller.tension import FALLBACKS, METHODS, TensionDistributor, is_wrench_feasible
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError

BASELINE = "osqp"
# every method, and "auto" with each of its fallbacks ("auto/daqp-direct")
LABELS = (*METHODS, *(f"auto/{f}" for f in FALLBACKS if f != "osqp"))


def make(cfg: RobotConfig, label: str) -> TensionDistributor:
    method, _, fallback = label.partition("/")
    return TensionDistributor(cfg, method=method, fallback=fallback or "osqp")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="config file (default: the shipped prototype)")
    p.add_argument("--duration", type=float, default=5.0,
                   help="seconds of each single-axis motion at 200 Hz (default 5)")
    p.add_argument("--random", type=int, default=1000, help="random wrenches (default 1000)")
    p.add_argument("--methods", default=",".join(LABELS),
                   help=f"comma-separated subset of {', '.join(LABELS)}")
    p.add_argument("--seed", type=int, default=1)


def _smooth_start(t: np.ndarray, ramp: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A C² ramp 0 → 1 over ``ramp`` s (value, first and second derivative)."""
    s = np.clip(t / ramp, 0.0, 1.0)
    v = s**3 * (10 - 15 * s + 6 * s**2)
    dv = 30 * s**2 * (1 - s) ** 2 / ramp
    ddv = 60 * s * (1 - s) * (1 - 2 * s) / ramp**2
    return v, dv, ddv


def trajectory_samples(duration: float, rate: float = 200.0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses, rates, accelerations of the six single-axis motions, one after the other:
    sway/surge ±0.15 m, heave −1.04 ± 0.12 m, pitch/roll/yaw ±15°, period 5 s."""
    t = np.arange(0.0, duration, 1.0 / rate)
    period, om = 5.0, 2 * np.pi / 5.0
    amp = [0.15, 0.15, 0.12, np.radians(15), np.radians(15), np.radians(15)]
    del period
    ramp, dramp, ddramp = _smooth_start(t)
    poses, rates, accs = [], [], []
    for axis in range(6):
        x = np.zeros((t.size, 6))
        v = np.zeros_like(x)
        a = np.zeros_like(x)
        x[:, 2] = -1.04
        sn, cs = np.sin(om * t), np.cos(om * t)
        # y = A·r(t)·sin(ωt)
        x[:, axis] += amp[axis] * ramp * sn
        v[:, axis] = amp[axis] * (dramp * sn + ramp * om * cs)
        a[:, axis] = amp[axis] * (ddramp * sn + 2 * dramp * om * cs - ramp * om**2 * sn)
        poses.append(x)
        rates.append(v)
        accs.append(a)
    return np.concatenate(poses), np.concatenate(rates), np.concatenate(accs)


def random_samples(model: RobotModel, n: int, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cfg = model.config
    lo = np.concatenate([cfg.position_min, -cfg.angle_max])
    hi = np.concatenate([cfg.position_max, cfg.angle_max])
    poses = rng.uniform(lo, hi, size=(n, 6)) * np.array([0.7, 0.7, 1, 0.6, 0.6, 0.6]) \
        + np.array([0, 0, 0.0, 0, 0, 0]) * 0
    poses[:, 2] = rng.uniform(cfg.position_min[2], cfg.position_max[2], n)
    rates = rng.normal(0.0, 0.2, size=(n, 6))
    accs = rng.normal(0.0, 1.5, size=(n, 6))
    return poses, rates, accs


def _cases(model: RobotModel, dyn: TaskSpaceDynamics, poses: np.ndarray, rates: np.ndarray,
           accs: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    cfg = model.config
    ats, ws, feas = [], [], []
    for x, v, a in zip(poses, rates, accs, strict=True):
        at = model.structure_matrix(model.cable_state(x))
        w = dyn.required_wrench(x, v, a)
        ats.append(at)
        ws.append(w)
        feas.append(is_wrench_feasible(at, w, cfg.tension_min, cfg.tension_max))
    return ats, ws, np.array(feas)


def measure(dist: TensionDistributor, ats: list[np.ndarray], ws: list[np.ndarray],
            feasible: np.ndarray) -> dict[str, float]:
    times = np.empty(len(ws))
    rel_err = np.zeros(len(ws))
    flagged = 0
    missed = 0
    worst_violation = 0.0
    lo, hi = dist.u_min, dist.u_max
    for k, (at, w) in enumerate(zip(ats, ws, strict=True)):
        t0 = time.perf_counter_ns()
        d = dist.solve(at, w)
        times[k] = (time.perf_counter_ns() - t0) * 1e-3
        worst_violation = max(worst_violation, float(np.max(lo - d.tensions)),
                              float(np.max(d.tensions - hi)))
        rel_err[k] = d.wrench_error / np.linalg.norm(w)
        if not d.feasible:
            flagged += 1
            if feasible[k]:
                missed += 1
    return {
        "median_us": float(np.median(times)), "p99_us": float(np.percentile(times, 99)),
        "max_rel_err": float(rel_err[feasible].max()) if feasible.any() else 0.0,
        "violation": worst_violation, "flagged": flagged, "missed": missed,
    }


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config).robot
    model = RobotModel(cfg)
    dyn = TaskSpaceDynamics(cfg)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        if m not in LABELS:
            raise UsageError(f"bench tension: unknown method {m!r} (known: {', '.join(LABELS)})")
    rng = np.random.default_rng(args.seed)
    scenarios = {
        "trajectory": _cases(model, dyn, *trajectory_samples(args.duration)),
        "random": _cases(model, dyn, *random_samples(model, args.random, rng)),
    }
    print(f"{'scenario':<11} {'method':<17} {'median µs':>10} {'p99 µs':>9} {'×base':>6} "
          f"{'max rel err':>12} {'bound viol N':>13} {'flagged':>8} {'LP infeas':>9} "
          f"{'missed':>6}")
    for name, (ats, ws, feas) in scenarios.items():
        base = None
        for m in [BASELINE, *[x for x in methods if x != BASELINE]]:
            if m not in methods and m != BASELINE:
                continue
            dist = make(cfg, m)
            measure(dist, ats[:50], ws[:50], feas[:50])   # warm-up (imports, caches)
            dist = make(cfg, m)
            r = measure(dist, ats, ws, feas)
            if base is None:
                base = r["median_us"]
            print(f"{name:<11} {m:<17} {r['median_us']:10.1f} {r['p99_us']:9.1f} "
                  f"{r['median_us'] / base:6.2f} {r['max_rel_err']:12.2e} "
                  f"{r['violation']:13.2e} {r['flagged']:8d} {int((~feas).sum()):9d} "
                  f"{r['missed']:6d}")
    return 0
