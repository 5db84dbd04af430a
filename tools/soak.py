"""`cdrpr soak [--minutes M]`: the wall-clock hardware-in-the-loop set-up (the emulator in its
own process over the loopback bridge, as `cdrpr run --emulate` runs it) for M minutes, one
short run after another, each with a fault injected at random and recovered by restarting
the emulator process and the controller's run. Prints cycles, deadline misses, faults
injected / detected, and the controller process's memory (RSS) at start and end.

Not in CI (it runs for minutes). What counts as detected, per fault kind, is the matrix of
docs/faults.md: the run's events must hold one of the kinds listed in `EXPECTED`, at or after
the fault's time. A fault-free run is injected now and then to count false trips. RSS
growth is measured from the end of the first run (imports, caches and the first record are
the start-up's, not a leak) and, as ``growth_after_warm_up``, from the end of the first run
by which every fault kind and a fault-free run have run once (each fault kind's first run
exercises code and allocates caches — the seven-cable solver, the stop paths — for good;
growth after that is what a leak would show).
"""

from __future__ import annotations

import gc
import random
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from cdrpr.sim.faults import FAULT_KINDS, NO_DEVICE_KINDS, FaultSpec
from cdrpr.tools import interrupt
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.service import ControllerChoice
from cdrpr.tools.session import run_wall_emulated

# fault kind -> event kinds that detect it (docs/faults.md)
EXPECTED: dict[str, frozenset[str]] = {
    "drop": frozenset({"sensor_stale"}),
    "delay": frozenset({"sensor_stale"}),
    "corrupt": frozenset({"sensor_stale"}),
    "stuck-encoder": frozenset({"fk"}),
    "encoder-jump": frozenset({"fk"}),
    "tension-dead": frozenset({"tension_sensor"}),
    "tension-bias": frozenset({"tension_sensor"}),
    "drive-fault": frozenset({"drive_fault", "emcy"}),
    "cable-break": frozenset({"cable_break", "fk"}),
    "bus-silence": frozenset({"sensor_stale"}),
}
RSS_GROWTH_LIMIT = 0.10   # a leak shows as growth after the warm-up; 10 % is far above noise
_STARTUP = frozenset({"nodes", "enabled", "tracking", "complete", "stopped", "scheduling"})
NONE = "none"


def rss_kib() -> int:
    """This process's resident set size (KiB), from /proc/self/status."""
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise OSError("VmRSS not found in /proc/self/status")


@dataclass
class SoakStats:
    runs: int = 0
    cycles: int = 0
    deadline_misses: int = 0
    injected: dict[str, int] = field(default_factory=dict)
    detected: dict[str, int] = field(default_factory=dict)
    undetected: list[str] = field(default_factory=list)
    false_trips: list[str] = field(default_factory=list)
    latency_cycles: dict[str, list[int]] = field(default_factory=dict)
    outcomes: dict[str, int] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    interrupted_by: str | None = None   # SIGINT / SIGTERM stopped the soak

    def summary(self, rss_start: int, rss_first: int, rss_end: int, wall_s: float, *,
                rss_warm: int | None = None, warm_runs: int = 0) -> dict[str, Any]:
        lat = {k: {"median": sorted(v)[len(v) // 2], "max": max(v)}
               for k, v in sorted(self.latency_cycles.items()) if v}
        faults = sum(n for k, n in self.injected.items() if k != NONE)
        return {
            "aborted": self.interrupted_by is not None, "interrupted_by": self.interrupted_by,
            "wall_s": round(wall_s, 1), "runs": self.runs, "cycles": self.cycles,
            "deadline_misses": self.deadline_misses,
            "faults_injected": faults,
            "faults_detected": sum(n for k, n in self.detected.items() if k != NONE),
            "undetected": self.undetected, "false_trips": self.false_trips,
            "injected": dict(sorted(self.injected.items())),
            "detected": dict(sorted(self.detected.items())),
            "latency_cycles": lat, "outcomes": self.outcomes, "errors": self.errors,
            "rss_kib": {"start": rss_start, "after_first_run": rss_first,
                        "after_warm_up": rss_warm, "warm_up_runs": warm_runs, "end": rss_end,
                        "growth": round((rss_end - rss_first) / rss_first, 4),
                        "growth_after_warm_up": (None if rss_warm is None else
                                                 round((rss_end - rss_warm) / rss_warm, 4))},
        }


def _emulator_clock(arrays: dict[str, Any] | None, period: float) -> Any:
    """Loop time t (= cycle · period) → the emulator's time when it answered that cycle's
    SYNC (its truth log); the loop's own t when there is no log."""
    if arrays is None or len(arrays.get("cycle", ())) == 0:
        return lambda t: t
    times = dict(zip(arrays["cycle"].tolist(), arrays["time"].tolist(), strict=True))

    def at(t: float) -> float:
        return float(times.get(round(t / period), t))

    return at


def _pick(rng: random.Random) -> tuple[str, FaultSpec | None, str, float]:
    """(label, fault or None, trajectory, tracking duration s)."""
    kind = rng.choice((*FAULT_KINDS, NONE))
    at = round(rng.uniform(1.5, 3.0), 3)
    # a stuck encoder is only visible when the platform moves (at rest it reads right)
    trajectory = "sway" if kind == "stuck-encoder" else rng.choice(("hold", "sway"))
    if kind == NONE:
        return NONE, None, trajectory, 2.5
    device = None if kind in NO_DEVICE_KINDS else rng.randrange(1, 9)
    duration = at + 1.0 if kind in ("tension-dead", "tension-bias") else at + 0.5
    return kind, FaultSpec(kind, device, at), trajectory, duration


def run_soak(minutes: float, seed: int, config: str | None, out: Any = sys.stderr
             ) -> dict[str, Any]:
    cfg = load_config(config)
    rng = random.Random(seed)
    stats = SoakStats()
    rss_start = rss_kib()
    rss_first = rss_start
    rss_warm: int | None = None   # once every fault kind (and a fault-free run) has run
    warm_runs = 0
    t_end = time.monotonic() + 60.0 * minutes
    t0 = time.monotonic()
    period = 1.0 / cfg.loop.rate_hz
    try:   # a signal between runs stops the soak there; within a run, after its stop
        while time.monotonic() < t_end or stats.runs == 0:
            label, fault, trajectory, duration = _pick(rng)
            try:
                with interrupt.reports_aborted_runs():
                    result = run_wall_emulated(cfg, ControllerChoice(trajectory=trajectory),
                                               duration, config_path=config,
                                               faults=[fault] if fault else [],
                                               seed=rng.randrange(1 << 16))
            except Exception as exc:   # reported, counted, the soak goes on
                stats.injected[label] = stats.injected.get(label, 0) + 1
                stats.errors.append(f"run {stats.runs + 1} ({label}): {exc!r}")
                stats.runs += 1
                continue
            signum = interrupt.requested()
            if signum is not None:   # this run was cut short by the signal: not judged
                stats.interrupted_by = interrupt.name(signum)
                stats.runs += 1
                stats.outcomes["aborted"] = stats.outcomes.get("aborted", 0) + 1
                break
            stats.injected[label] = stats.injected.get(label, 0) + 1
            loop = result.loop
            sup = loop.supervisor
            stats.runs += 1
            stats.cycles += loop.record.cycles
            stats.deadline_misses += loop.timer.deadline_misses
            outcome = result.outcome.value
            stats.outcomes[outcome] = stats.outcomes.get(outcome, 0) + 1
            events = [e for e in sup.events if e.kind not in _STARTUP]
            emu_time = _emulator_clock(result.truth_arrays, period)
            what = f"{fault}" if fault else "none"
            if fault is None:
                if sup.fault is not None:
                    stats.false_trips.append(f"{what} ({trajectory}): {sup.fault.kind}: "
                                             f"{sup.fault.detail}")
                else:
                    stats.detected[NONE] = stats.detected.get(NONE, 0) + 1
            else:
                # on the wall clock the loop's t = k·period lags the emulator's time by the
                # start-up pauses: judge each event at the emulator's time of its cycle
                early = [e for e in events if emu_time(e.t) < fault.at - period / 2]
                hits = [e for e in events if e.kind in EXPECTED[fault.kind]
                        and emu_time(e.t) >= fault.at - period / 2]
                if early:
                    stats.false_trips.append(f"{what} ({trajectory}): {early[0].kind} at "
                                             f"t = {early[0].t:.3f} s, before the fault")
                if hits:
                    stats.detected[label] = stats.detected.get(label, 0) + 1
                    stats.latency_cycles.setdefault(label, []).append(
                        round((emu_time(hits[0].t) - fault.at) / period))
                elif not early:
                    got = f"{sup.fault.kind}: {sup.fault.detail}" if sup.fault else outcome
                    stats.undetected.append(f"{what} ({trajectory}): {got}")
            del result, loop, sup, events, emu_time
            gc.collect()
            if stats.runs == 1:
                rss_first = rss_kib()
            if rss_warm is None and all(stats.injected.get(k, 0) for k in (*FAULT_KINDS, NONE)):
                rss_warm, warm_runs = rss_kib(), stats.runs
            print(progress_line(stats, what, trajectory, outcome), file=out, flush=True)
    except interrupt.Interrupted as exc:
        stats.interrupted_by = str(exc)
    rss_end = rss_kib()
    return stats.summary(rss_start, rss_first, rss_end, time.monotonic() - t0,
                         rss_warm=rss_warm, warm_runs=warm_runs)


def verdict(summary: dict[str, Any]) -> dict[str, Any]:
    """What the exit status judges: every fault detected, no false trip, no run ended in an
    error, RSS growth below `RSS_GROWTH_LIMIT` (after the warm-up when the soak was long
    enough for every fault kind to run once, else from the first run)."""
    rss = summary["rss_kib"]
    growth = rss["growth_after_warm_up"]
    growth_from = "warm-up"
    if growth is None:
        growth, growth_from = rss["growth"], "first run"
    checks = {
        "every fault detected": not summary["undetected"],
        "no false trip": not summary["false_trips"],
        "no run ended in an error": not summary["errors"],
        f"RSS growth below {RSS_GROWTH_LIMIT:.0%} (since the {growth_from})":
            growth < RSS_GROWTH_LIMIT,
    }
    failed = [k for k, ok in checks.items() if not ok]
    if summary["aborted"]:
        failed.append(f"interrupted by {summary['interrupted_by']} before the end")
    return {"ok": not failed, "checks": checks, "failed": failed,
            "rss_growth": growth, "rss_growth_limit": RSS_GROWTH_LIMIT}


def progress_line(stats: SoakStats, what: str, trajectory: str, outcome: str) -> str:
    return (f"soak: run {stats.runs}: {what} on {trajectory}: {outcome}; cycles "
            f"{stats.cycles}, deadline misses {stats.deadline_misses}, undetected "
            f"{len(stats.undetected)}, false trips {len(stats.false_trips)}, "
            f"RSS {rss_kib()} KiB")
