"""Faults that only exist on the wall clock: an overloaded loop (cycles longer than a period
→ trip) and a single stall (ridden through by skipping to the current cycle, up to
``safety.max_stall_s``; longer → trip).

The emulator runs in its own process over the loopback bridge (as `cdrpr run --emulate`
runs it); a telemetry sink stalls the loop, as a page fault, a hung logger or a host that
does not schedule the process would.

A shared 2-core VM now and then stalls the emulator too, and three late answers in a row are
a `sensor_stale` stop (docs/emulator.md). A run whose first fault is such a stop away from
the injected stall — before it, or more than 10 cycles after it — says nothing about the
loop's policy and is run again, at most three times in all; every other outcome is judged.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from cdrpr.controller.loop import ControlLoop
from cdrpr.tools.config_loader import Config, load_config
from cdrpr.tools.faultlab import CommandTap, FaultRun, command_violations
from cdrpr.tools.service import ControllerChoice, build_loop
from cdrpr.tools.session import RunResult, emulator_process

CFG = load_config(None)
pytestmark = pytest.mark.xdist_group("wall_clock")   # pyproject.toml: one worker, in turn


class StallingSink:
    """A telemetry sink that sleeps ``stall_s`` in cycles [start, start + n)."""

    def __init__(self, start: int, n: int, stall_s: float) -> None:
        self.start, self.n, self.stall_s = start, n, stall_s
        self.k = 0
        self.events: list[tuple[float, str, str]] = []

    def log_cycle(self, *args: object) -> None:
        if self.start <= self.k < self.start + self.n:
            time.sleep(self.stall_s)
        self.k += 1

    def log_event(self, t: float, kind: str, detail: str) -> None:
        self.events.append((t, kind, detail))


ATTEMPTS = 3


def run_stalled(start: int, n: int, stall_s: float, cfg: Config = CFG, duration_s: float = 1.2
                ) -> tuple[ControlLoop, StallingSink, list[str]]:
    """A wall-clock `hold` run stalled in rows [start, start + n) by ``stall_s`` each, run
    again when the host disturbed it (module docstring); (loop, sink, command violations)."""
    host_stops: list[str] = []
    for _ in range(ATTEMPTS):
        sink = StallingSink(start, n, stall_s)
        loop, violations = _run_once(sink, cfg, duration_s)
        f = loop.supervisor.fault
        if f is None or f.kind != "sensor_stale" or violations:
            return loop, sink, violations
        row = _row_of(loop, f.t)
        if start <= row <= start + n + 10:
            return loop, sink, violations
        host_stops.append(f"row {row}: {f.detail}")
    raise AssertionError(f"the host stopped all {ATTEMPTS} runs away from the stall: "
                         f"{host_stops}")


def _row_of(loop: ControlLoop, t: float) -> int:
    """The record's row of the cycle at time ``t`` (rows part from cycles after a skip)."""
    rec = loop.record
    return int(np.flatnonzero(rec.t[:rec.cycles] == t)[0])


def _run_once(sink: StallingSink, cfg: Config, duration_s: float
              ) -> tuple[ControlLoop, list[str]]:
    with emulator_process(cfg, rate_hz=cfg.loop.rate_hz) as emu:
        bus = emu.connect()
        try:
            loop = build_loop(cfg, bus, choice=ControllerChoice(trajectory="hold"),
                              lockstep=False, duration_s=duration_s, telemetry=sink)
            tap = CommandTap(loop.hardware.bus, loop.hardware.codec)
            loop.hardware.bus = tap
            loop.run()
        finally:
            bus.shutdown()
        emu.finish()
    run = FaultRun(RunResult(loop, None, "wall_clock"), tap.commands, tap.undecodable)
    violations = command_violations(run, np.array(cfg.robot.tension_min),
                                    np.array(cfg.robot.tension_max), cfg.robot.drum_radius)
    return loop, violations


def test_an_overloaded_loop_trips_on_overruns_in_a_row() -> None:
    start = 260                       # 1.3 s: tracking since 0.515 s
    # every cycle 6 ms longer: more than a period
    loop, sink, violations = run_stalled(start, 10, 0.006)
    sup = loop.supervisor
    assert violations == []
    assert sup.fault is not None, [e.to_dict() for e in sup.events]
    # Either watchdog may see the overload first: five cycles in a row longer than a period,
    # or — when the late loop no longer finds its cycle's frames in time — three cycles
    # without fresh sensor frames, whose reason then says the loop is late.
    f = sup.fault
    assert f.kind == "overrun" or (f.kind == "sensor_stale" and "the loop is late" in f.detail), f
    # the sink counts the cycles run: the record's row of the trip (a late loop skips cycles
    # whose deadlines passed, so rows and cycle numbers part after the first skip)
    row = _row_of(loop, f.t)
    overruns = CFG.safety.overruns_in_a_row
    assert start <= row <= start + overruns + 1, (row, f)
    assert loop.timer.deadline_misses >= 3
    assert sup.outcome is not None and sup.outcome.value == "safe_stop"
    assert sup.state.name == "STOPPED"
    # the operator sees it in the telemetry too
    assert any(kind == f.kind and detail == f.detail for _, kind, detail in sink.events), \
        sink.events


def test_a_single_stall_is_ridden_through_as_one_late_cycle() -> None:
    # 20 ms without the loop (4 periods, under the 40 ms limit): the next cycle is the one
    # whose deadline last passed, with this cycle's frames, not a burst of late cycles
    start = 260
    loop, _, violations = run_stalled(start, 1, 0.020)
    sup, timer, rec = loop.supervisor, loop.timer, loop.record
    assert violations == []
    assert sup.fault is None, [e.to_dict() for e in sup.events]
    assert sup.outcome is not None and sup.outcome.value == "completed"
    assert timer.stalls >= 1 and timer.skipped_cycles >= 3
    assert timer.longest_stall_us >= 15_000
    stalls = [e for e in sup.events if e.kind == "stall"]
    assert 1 <= len(stalls) <= timer.stalls and "ridden through" in stalls[0].detail, stalls
    jumps = np.diff(rec.cycle[:rec.cycles])
    assert int(jumps[start]) >= 4, jumps[start - 2:start + 3]   # the row after the stall
    assert int(np.count_nonzero(jumps > 1)) == timer.stalls
    assert not np.any(jumps < 1)


def test_a_stall_over_the_limit_trips() -> None:
    cfg = dataclasses.replace(CFG, safety=dataclasses.replace(CFG.safety, max_stall_s=0.01))
    start = 260
    loop, sink, violations = run_stalled(start, 1, 0.030, cfg)
    sup = loop.supervisor
    assert violations == []
    f = sup.fault
    assert f is not None and f.kind == "overrun", [e.to_dict() for e in sup.events]
    assert "stall limit" in f.detail and "10 ms" in f.detail, f.detail
    assert sup.outcome is not None and sup.outcome.value == "safe_stop"
    assert sup.state.name == "STOPPED"
    assert any(kind == "overrun" and detail == f.detail for _, kind, detail in sink.events)


def test_a_delayed_node_trips_sensor_stale_on_the_wall_clock() -> None:
    """`delay` at the wall clock: the emulator (its own process) sends the slow node's PDOs
    with the controller's commands, after the window; the receiver finds them before its
    next SYNC, counts them late, and three cycles without a fresh one stop the run."""
    from cdrpr.sim.faults import parse_fault

    with emulator_process(CFG, rate_hz=CFG.loop.rate_hz,
                          faults=(parse_fault("delay:4@1.0"),)) as emu:
        bus = emu.connect()
        try:
            loop = build_loop(CFG, bus, choice=ControllerChoice(trajectory="hold"),
                              lockstep=False, duration_s=1.5, telemetry=None)
            loop.run()
        finally:
            bus.shutdown()
        emu.finish()
    f = loop.supervisor.fault
    assert f is not None and f.kind == "sensor_stale", [e.to_dict() for e in
                                                         loop.supervisor.events]
    assert f.detail.startswith(("encoder 4:", "tension 4:")), f.detail
    assert 1.0 - loop.period <= f.t <= 1.0 + 8 * loop.period    # a few cycles after 1.0 s
    assert loop.hardware.snapshot.stats.to_dict()["errors"]["late"] >= 4
