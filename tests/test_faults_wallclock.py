"""Faults that only exist on the wall clock: a stalled loop (deadline misses → trip).

The emulator runs in its own process over the loopback bridge (as `cdrpr run --emulate`
runs it); a telemetry sink stalls the loop for a few cycles, as a page fault or a hung logger would.
"""

from __future__ import annotations

import time

import numpy as np
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.faultlab import CommandTap, FaultRun, command_violations
from cdrpr.tools.service import ControllerChoice, build_loop
from cdrpr.tools.session import RunResult, emulator_process

CFG = load_config(None)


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


def test_a_stalled_loop_trips_on_overruns_in_a_row() -> None:
    start = 260                       # 1.3 s: tracking since 0.515 s
    sink = StallingSink(start, 10, 0.006)
    with emulator_process(CFG, rate_hz=CFG.loop.rate_hz) as emu:
        bus = emu.connect()
        try:
            loop = build_loop(CFG, bus, choice=ControllerChoice(trajectory="hold"),
                              lockstep=False, duration_s=1.2, telemetry=sink)
            tap = CommandTap(loop.bus, loop.codec)
            loop.bus = tap
            loop.run()
        finally:
            bus.shutdown()
        emu.finish()
    sup = loop.supervisor
    run = FaultRun(RunResult(loop, None, "wall_clock"), tap.commands, tap.undecodable)
    assert command_violations(run, np.array(CFG.robot.tension_min),
                              np.array(CFG.robot.tension_max), CFG.robot.drum_radius) == []
    assert sup.fault is not None, [e.to_dict() for e in sup.events]
    # Either watchdog may see a stall first: five deadline misses in a row, or — when the
    # late loop no longer finds its cycle's frames in time — three cycles without fresh
    # sensor frames, whose reason then says the loop is late.
    f = sup.fault
    assert f.kind == "overrun" or (f.kind == "sensor_stale" and "the loop is late" in f.detail), f
    k = round(f.t / loop.period)
    overruns = CFG.safety.overruns_in_a_row
    assert start <= k <= start + overruns + 1, (k, f)
    assert loop.timer.deadline_misses >= min(overruns, 3)
    assert sup.outcome is not None and sup.outcome.value == "safe_stop"
    assert sup.state.name == "STOPPED"
    # the operator sees it in the telemetry too
    assert any(kind == f.kind and detail == f.detail for _, kind, detail in sink.events), \
        sink.events
