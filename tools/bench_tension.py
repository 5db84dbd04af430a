"""Tension distribution: OSQP (direct and via qpsolvers), daqp, quadprog, Pott's closed form.

The qpsolvers methods (``qpsolvers-osqp``, ``daqp``, ``quadprog``: tools/tension_qpsolvers.py)
need the ``bench`` extra; without it they are left out of the default set.

Every method gets the same wrenches: (1) ``trajectory`` — the six single-axis trajectories
of the paper's Figs. 11–16 at 200 Hz, w from the task-space dynamics (eq. 25) along the path,
solved in sequence (warm start matters); (2) ``random`` — poses over the workspace with
random rates and accelerations, about a third of them infeasible. Printed per method and
scenario: the median and p99 time of the whole `TensionDistributor.solve` call (µs; wall
clock, and the thread's CPU time, which other processes on the machine do not inflate), the
CPU median's ratio to the baseline (direct OSQP) measured in the same run, the largest
relative equality error ‖Aᵀu − w‖/‖w‖ over the wrenches the LP (HiGHS) calls feasible, the
largest bound violation of the solver's raw output (the final clip removes it; the clipped
tensions are asserted inside the box), the cycles flagged infeasible against the LP's count,
and the feasible wrenches wrongly flagged ("missed").
"""

from __future__ import annotations

import argparse
import importlib.util
import time

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.feasibility import is_wrench_feasible
from cdrpr.controller.model import RobotModel
from cdrpr.controller.tension import FALLBACKS, METHODS, TensionDistributor
from cdrpr.controller.trajectory import make_trajectory
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import COUNT, SECONDS, SEED

BASELINE = "osqp"
SINGLE_AXIS = ("sway", "surge", "heave", "pitch", "roll", "yaw")
DEFAULT = "auto/daqp-direct"
# the same QP through qpsolvers (the bench extra): tools/tension_qpsolvers.QPSOLVERS_METHODS
QPSOLVERS_LABELS = ("qpsolvers-osqp", "daqp", "quadprog")
HAVE_QPSOLVERS = all(importlib.util.find_spec(m) is not None for m in ("qpsolvers", "quadprog"))
# every method; "auto" with each of its fallbacks ("auto/daqp-direct" is the default)
LABELS = (*(m for m in METHODS if m != "auto"), *QPSOLVERS_LABELS,
          *(f"auto/{f}" for f in FALLBACKS))
DEFAULT_LABELS = tuple(m for m in LABELS if HAVE_QPSOLVERS or m not in QPSOLVERS_LABELS)


def make(cfg: RobotConfig, label: str) -> TensionDistributor:
    method, _, fallback = label.partition("/")
    if method in QPSOLVERS_LABELS:
        from cdrpr.tools.tension_qpsolvers import QpsolversDistributor
        return QpsolversDistributor(cfg, method=method)
    if fallback:
        return TensionDistributor(cfg, method=method, fallback=fallback)
    return TensionDistributor(cfg, method=method)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="config file (default: the shipped prototype)")
    p.add_argument("--duration", type=SECONDS, default=18.0,
                   help="seconds of each single-axis trajectory at 200 Hz (default: all, 18)")
    p.add_argument("--random", type=COUNT, default=1000, help="random wrenches (default 1000)")
    p.add_argument("--methods", default=",".join(DEFAULT_LABELS),
                   help=f"comma-separated subset of {', '.join(LABELS)} (the qpsolvers ones "
                   "need the bench extra: pip install 'cdrpr[bench]')")
    p.add_argument("--seed", type=SEED, default=1,
                   help="seed of the random wrenches (default 1)")


def trajectory_samples(cfg: RobotConfig, duration: float, rate: float = 200.0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses, rates, accelerations of the six single-axis trajectories (controller/trajectory.py,
    from the home pose), the first ``duration`` s of each, one after the other."""
    poses, rates, accs = [], [], []
    home = np.array(cfg.home_pose, dtype=float)
    for name in SINGLE_AXIS:
        traj = make_trajectory(name, home, cfg)
        t = np.arange(0.0, min(duration, traj.duration), 1.0 / rate)
        x, v, a = traj.sample_many(t)
        poses.append(x)
        rates.append(v)
        accs.append(a)
    return np.concatenate(poses), np.concatenate(rates), np.concatenate(accs)


def random_samples(model: RobotModel, n: int, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses over most of the workspace box, random rates (σ 0.2) and accelerations (σ 1.5)."""
    cfg = model.config
    lo = np.concatenate([0.7 * cfg.position_min[:2], cfg.position_min[2:], -0.6 * cfg.angle_max])
    hi = np.concatenate([0.7 * cfg.position_max[:2], cfg.position_max[2:], 0.6 * cfg.angle_max])
    poses = rng.uniform(lo, hi, size=(n, 6))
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
    cpu = np.empty(len(ws))
    rel_err = np.zeros(len(ws))
    flagged = 0
    missed = 0
    worst_violation = 0.0
    lo, hi = dist.u_min, dist.u_max
    for k, (at, w) in enumerate(zip(ats, ws, strict=True)):
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        d = dist.solve(at, w)
        times[k] = (time.perf_counter_ns() - t0) * 1e-3
        cpu[k] = (time.thread_time_ns() - c0) * 1e-3
        worst_violation = max(worst_violation, d.bound_violation)
        assert np.all(d.tensions >= lo) and np.all(d.tensions <= hi)   # after the clip: never
        rel_err[k] = d.wrench_error / np.linalg.norm(w)
        if not d.feasible:
            flagged += 1
            if feasible[k]:
                missed += 1
    return {
        "median_us": float(np.median(times)), "p99_us": float(np.percentile(times, 99)),
        "cpu_median_us": float(np.median(cpu)), "cpu_p99_us": float(np.percentile(cpu, 99)),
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
        if m in QPSOLVERS_LABELS and not HAVE_QPSOLVERS:
            raise UsageError(f"bench tension: method {m!r} needs qpsolvers and quadprog "
                             "(pip install 'cdrpr[bench]')")
    rng = np.random.default_rng(args.seed)
    scenarios = {
        "trajectory": _cases(model, dyn, *trajectory_samples(cfg, args.duration)),
        "random": _cases(model, dyn, *random_samples(model, args.random, rng)),
    }
    print("wall: perf_counter around each call; cpu: the thread's CPU time (immune to other "
          "processes on a shared machine)")
    print(f"{'scenario':<11} {'method':<17} {'median µs':>10} {'p99 µs':>9} {'cpu med':>8} "
          f"{'cpu p99':>8} {'×base':>6} "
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
                base = r["cpu_median_us"]
            print(f"{name:<11} {m:<17} {r['median_us']:10.1f} {r['p99_us']:9.1f} "
                  f"{r['cpu_median_us']:8.1f} {r['cpu_p99_us']:8.1f} "
                  f"{r['cpu_median_us'] / base:6.2f} {r['max_rel_err']:12.2e} "
                  f"{r['violation']:13.2e} {r['flagged']:8d} {int((~feas).sum()):9d} "
                  f"{r['missed']:6d}{'   (default)' if m == DEFAULT else ''}")
    return 0
