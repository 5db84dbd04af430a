"""telemetry: log_cycle cost (ring buffer + background sender) against rr.log per cycle, and
the loop's wake-up lateness with and without the sender running."""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from cdrpr.controller import telemetry_scene as sc
from cdrpr.controller.model import RobotModel
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import COUNT, RATE_HZ, SWITCH_INTERVAL_S

if TYPE_CHECKING:  # rerun is imported when the bench runs, not when the CLI starts
    import rerun as rr


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cycles", type=COUNT, default=2000,
                   help="cycles per phase: no telemetry, paced sender, unpaced (default 2000)")
    p.add_argument("--rounds", type=COUNT, default=4,
                   help="the phases alternate this many times, so machine load hits all alike")
    p.add_argument("--rate", type=RATE_HZ, default=200.0, help="loop rate, Hz (default 200)")
    p.add_argument("--baseline-cycles", type=COUNT, default=400,
                   help="cycles of the rr.log-per-cycle baseline (default 400)")
    p.add_argument("--config", help="robot YAML (default: the shipped prototype)")
    p.add_argument("--switch-interval", type=SWITCH_INTERVAL_S, default=None, metavar="S",
                   help="sys.setswitchinterval for the run (the GIL hand-over bound; Python's "
                        "default is 0.005 s)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def _stats(ns: list[int] | np.ndarray) -> dict[str, float]:
    us = np.asarray(ns, dtype=float) / 1e3
    return {"p50": float(np.median(us)), "p99": float(np.percentile(us, 99)),
            "max": float(us.max()), "over_500us": float(np.mean(us > 500.0))}


def _paced(n: int, rate: float, body: Callable[[int], None]) -> tuple[list[int], list[int]]:
    """Run ``body(i)`` at absolute deadlines; returns (body ns, wake-up lateness ns)."""
    period = round(1e9 / rate)
    cost, late = [], []
    start = time.perf_counter_ns() + period
    for i in range(n):
        deadline = start + i * period
        now = time.perf_counter_ns()
        if deadline > now:
            time.sleep((deadline - now) / 1e9)
        woke = time.perf_counter_ns()
        late.append(max(0, woke - deadline))
        body(i)
        cost.append(time.perf_counter_ns() - woke)
    return cost, late


class _Inputs:
    """Synthetic cycles along a small motion (heave and pitch sines), precomputed."""

    def __init__(self, model: RobotModel, n: int, rate: float) -> None:
        t = np.arange(n) / rate
        home = np.asarray(model.config.home_pose)
        self.t = t
        self.desired = np.tile(home, (n, 1))
        self.desired[:, 2] += 0.02 * np.sin(2 * np.pi * 0.5 * t)
        self.desired[:, 3] += 0.03 * np.sin(2 * np.pi * 0.3 * t)
        self.estimate = self.desired + 1e-4
        self.truth = self.desired - 1e-4
        self.u = 30.0 + 10.0 * np.sin(t[:, None] + np.arange(8))
        self.lengths = np.array([model.lengths(x) for x in self.estimate])
        self.sliding = np.zeros((n, 6))


def _baseline_body(rec: rr.RecordingStream, model: RobotModel, inp: _Inputs,
                   scene_every: int) -> Callable[[int], None]:
    """The same streams logged with rr.log every cycle (the scene decimated alike)."""
    import rerun as rr

    robot = model.config
    t_min, t_max = np.asarray(robot.tension_min), np.asarray(robot.tension_max)
    anchors, points = np.asarray(robot.base_anchors), np.asarray(robot.cable_points)
    limits = np.array([t_min[0], t_max[0]])

    def body(i: int) -> None:
        rec.set_time("time", duration=float(inp.t[i]))
        rec.set_time("cycle", sequence=i)
        d, e, x = inp.desired[i], inp.estimate[i], inp.truth[i]
        for k, axis in enumerate(sc.AXES):
            f = 1.0 if k < 3 else 180.0 / np.pi
            rec.log(sc.pose_series(axis), rr.Scalars([d[k] * f, e[k] * f, x[k] * f]))
        rec.log(sc.ERROR_POSITION, rr.Scalars(np.concatenate([e[:3] - d[:3], x[:3] - d[:3]])
                                              * 1e3))
        rec.log(sc.ERROR_ANGLE, rr.Scalars(np.degrees(np.concatenate([e[3:] - d[3:],
                                                                      x[3:] - d[3:]]))))
        rec.log(sc.TENSION, rr.Scalars(np.concatenate([inp.u[i], inp.u[i], limits])))
        rec.log(sc.CABLE_LENGTH, rr.Scalars(inp.lengths[i]))
        rec.log(sc.SLIDING, rr.Scalars(inp.sliding[i]))
        rec.log(sc.TIMING, rr.Scalars([100.0, 5.0]))
        rec.log(sc.STATE_CODE, rr.Scalars(1.0))
        if i % scene_every == 0:
            for src, p in (("estimate", e), ("desired", d), ("truth", x)):
                rec.log(sc.POSE_FRAME[src], rr.Transform3D(
                    translation=p[:3], quaternion=sc.quaternions_xyzw(p[None, 3:])[0]))
            seg = sc.cable_segments(anchors, points, e[None])[0]
            rec.log(sc.CABLES, rr.LineStrips3D(seg, colors=sc.tension_colors(inp.u[i], t_min,
                                                                             t_max)))
    return body


_SETTLE = 30  # cycles skipped at the start of each phase (the previous phase's last batch)


def run(args: argparse.Namespace) -> int:
    import rerun as rr
    from cdrpr.controller.telemetry import Telemetry
    from cdrpr.tools.telemetry_sinks import TelemetrySinks

    robot = load_config(args.config).robot
    if args.switch_interval is not None:
        if not args.switch_interval > 0:
            raise UsageError(f"--switch-interval: must be positive, got {args.switch_interval}")
        sys.setswitchinterval(args.switch_interval)
    if args.rounds < 1 or args.cycles < args.rounds * (_SETTLE + 10):
        raise UsageError(f"--cycles: need at least {_SETTLE + 10} per round and phase, got "
                         f"{args.cycles} over {args.rounds} rounds")
    model = RobotModel(robot)
    n, rate, rounds = int(args.cycles), float(args.rate), int(args.rounds)
    per = n // rounds
    inp = _Inputs(model, max(2 * n, args.baseline_cycles), rate)
    out: dict[str, object] = {"cycles": n, "rounds": rounds, "rate_hz": rate,
                              "switch_interval_s": sys.getswitchinterval()}
    with tempfile.TemporaryDirectory(prefix="cdrpr-bench-telemetry-") as tmp:
        tels = {pace: Telemetry(robot, TelemetrySinks(save=Path(tmp) / f"pace-{pace}.rrd"),
                                rate_hz=rate, pace=pace) for pace in (True, False)}
        cost: dict[str, list[int]] = {"paced": [], "unpaced": []}
        late: dict[str, list[int]] = {"idle": [], "paced": [], "unpaced": []}
        k = 0
        for _ in range(rounds):
            for phase in ("idle", "paced", "unpaced"):
                tel = tels[phase == "paced"]

                def body(i: int, tel: Telemetry = tel, feed: bool = phase != "idle",
                         k0: int = k) -> None:
                    if feed:
                        j = k0 + i
                        tel.log_cycle(inp.t[j], inp.desired[j], inp.estimate[j], inp.truth[j],
                                      inp.u[j], inp.u[j], inp.lengths[j], inp.sliding[j],
                                      100.0, 5.0, 1)

                c, lt = _paced(per, rate, body)
                late[phase] += lt[_SETTLE:]
                if phase != "idle":
                    cost[phase] += c[_SETTLE:]
                    k += per
        t0 = time.perf_counter()
        for tel in tels.values():
            tel.close()
        out["close_s"] = time.perf_counter() - t0
        out["log_cycle_us"] = _stats(cost["paced"] + cost["unpaced"])
        for phase, values in late.items():
            out[f"wake_lateness_{phase}_us"] = _stats(values)
        out["dropped"] = sum(tel.dropped for tel in tels.values())
        out["batches"] = sum(tel.batches for tel in tels.values())
        out["sender"] = {
            name: {"sends": tel.sends, "mean_us": tel.send_seconds / max(tel.sends, 1) * 1e6,
                   "max_us": tel.send_seconds_max * 1e6}
            for name, tel in (("paced", tels[True]), ("unpaced", tels[False]))}
        scene_every = tels[True].scene_every

        m = int(args.baseline_cycles)
        rec = rr.RecordingStream("cdrpr-bench-baseline")
        rec.set_sinks(rr.FileSink(Path(tmp) / "baseline.rrd"))
        base_cost, base_late = _paced(m, rate, _baseline_body(rec, model, inp, scene_every))
        rec.flush()
        rec.disconnect()
        out["baseline_rr_log_us"] = _stats(base_cost)
        out["baseline_cycles"] = m
        out["wake_lateness_baseline_us"] = _stats(base_late)
    lc, bl = out["log_cycle_us"], out["baseline_rr_log_us"]
    assert isinstance(lc, dict) and isinstance(bl, dict)
    out["ratio_p50"] = bl["p50"] / lc["p50"]
    out["ratio_p99"] = bl["p99"] / lc["p99"]
    if args.json:
        print(jsonout.dumps(out))
        return 0
    print(f"telemetry bench: {n} cycles per phase in {rounds} interleaved rounds at {rate:g} Hz "
          f"(baseline {m} cycles), .rrd sinks, GIL switch interval "
          f"{sys.getswitchinterval() * 1e6:.0f} µs")
    for label, key in (("log_cycle (ring buffer)", "log_cycle_us"),
                       ("rr.log per cycle (baseline)", "baseline_rr_log_us"),
                       ("wake lateness, no telemetry", "wake_lateness_idle_us"),
                       ("wake lateness, paced sender", "wake_lateness_paced_us"),
                       ("wake lateness, unpaced", "wake_lateness_unpaced_us"),
                       ("wake lateness, rr.log", "wake_lateness_baseline_us")):
        s = out[key]
        assert isinstance(s, dict)
        print(f"  {label:28s} p50 {s['p50']:8.1f} µs  p99 {s['p99']:8.1f} µs  "
              f"max {s['max']:8.1f} µs  >500 µs {s['over_500us'] * 100:5.2f} %")
    print(f"  baseline / log_cycle: {out['ratio_p50']:.0f}x at p50, {out['ratio_p99']:.0f}x at "
          f"p99; dropped {out['dropped']}, {out['batches']} batches, close "
          f"{out['close_s']:.3f} s")
    senders = out["sender"]
    assert isinstance(senders, dict)
    for name, snd in senders.items():
        print(f"  {name} sender: {snd['sends']} send_columns calls, mean {snd['mean_us']:.0f} µs,"
              f" max {snd['max_us']:.0f} µs each")
    return 0
