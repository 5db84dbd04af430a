"""The wall-clock emulator records its own wake-up lateness (sim/lateness.py): percentiles,
the maximum, and the wake-ups later than a control period with their emulator time, so a
safe stop can be told apart — a stall of the emulator, or of the controller."""

from __future__ import annotations

import sys
import time

import can
import pytest
from cdrpr.drivers.virtual import FastVirtualBus
from cdrpr.sim.emulator import Emulator
from cdrpr.sim.lateness import MAX_STALLS, WakeLateness
from cdrpr.tools.config_loader import load_config


def _sync(k: int) -> can.Message:
    """SYNC k with its counter (1..240, as the shipped 0x1019 runs it)."""
    return can.Message(arbitration_id=0x080, data=bytes((k % 240 + 1,)), is_extended_id=False)


def test_lateness_percentiles_maximum_and_stalls() -> None:
    w = WakeLateness(period_ns=5_000_000)
    for i in range(1000):
        w.record(10_000 + 10 * i, 0.0005 * i)     # 10 .. 20 µs
    w.record(12_000_000, 0.6)                     # one 12 ms stall at t = 0.6 s
    d = w.to_dict()
    assert d["wakeups"] == 1001 and d["late_wakeups"] == 1
    assert d["p50_us"] == pytest.approx(15.0, abs=0.1)
    assert 19.0 < d["p99_us"] < 20.1 and d["max_us"] == 12000.0
    assert d["stalls"] == [{"t_s": 0.6, "late_ms": 12.0}]
    for i in range(2 * MAX_STALLS):
        w.record(6_000_000, 1.0 + i)
    d = w.to_dict()
    assert d["late_wakeups"] == 1 + 2 * MAX_STALLS and len(d["stalls"]) == MAX_STALLS
    assert WakeLateness(1).to_dict()["p99_us"] == 0.0


@pytest.mark.xdist_group("wall_clock")
def test_a_stalled_emulator_thread_records_its_own_lateness() -> None:
    cfg = load_config(None)
    channel = f"lateness-{time.monotonic_ns()}"
    ctrl, bus = FastVirtualBus(channel=channel), FastVirtualBus(channel=channel)
    emu = Emulator.from_config(cfg, bus, rate_hz=200.0, lockstep=False,
                               keep_truth=False)
    interval = sys.getswitchinterval()
    try:
        emu.start()
        k = 0
        stalled_at = None
        while k < 80:    # SYNCs, not seconds: a loaded machine makes each one take longer
            ctrl.send(_sync(k))
            k += 1
            while ctrl.recv(0.0) is not None:
                pass
            if k == 40 and stalled_at is None:   # hold the GIL ~60 ms: the emulator's
                stalled_at = emu.time            # thread cannot run (a host stall of it;
                sys.setswitchinterval(0.2)       # its due steps are up to a period apart
                end = time.perf_counter() + 0.06  # and a GIL wait begun before the new
                #                                   switch interval may still get in once)
                while time.perf_counter() < end:
                    pass
                sys.setswitchinterval(interval)
            time.sleep(0.005)
    finally:
        sys.setswitchinterval(interval)
        emu.stop()
        ctrl.shutdown()
        bus.shutdown()
    d = emu.lateness.to_dict()
    assert d["wakeups"] > 20 and d["p50_us"] <= d["p99_us"] <= d["max_us"]
    assert d["max_us"] > 20_000 and d["late_wakeups"] >= 1
    # the stall of the emulator's thread is there, at the emulator time it happened (a
    # loaded machine may add stalls of its own: they are recorded too)
    assert stalled_at is not None
    assert any(s["late_ms"] > 20.0 and s["t_s"] >= stalled_at - 0.01 for s in d["stalls"])


@pytest.mark.xdist_group("wall_clock")
def test_the_wall_clock_loop_wakes_per_period_not_per_physics_step() -> None:
    """Event-driven: the timed wake-ups come per control period (10 physics steps at 2 kHz /
    200 Hz), not per step, while the physics still follows the wall clock."""
    cfg = load_config(None)
    channel = f"wakeups-{time.monotonic_ns()}"
    ctrl, bus = FastVirtualBus(channel=channel), FastVirtualBus(channel=channel)
    emu = Emulator.from_config(cfg, bus, rate_hz=200.0, lockstep=False,
                               keep_truth=False)
    try:
        emu.start()
        for k in range(60):
            ctrl.send(_sync(k))
            while ctrl.recv(0.0) is not None:
                pass
            time.sleep(0.005)
        first = emu.stats.started_ns
        elapsed_steps = (time.perf_counter_ns() - first) // round(1e9 / 2000.0)
    finally:
        emu.stop()
        ctrl.shutdown()
        bus.shutdown()
    steps = emu.stats.physics_steps
    assert steps >= 0.8 * elapsed_steps - 20          # the physics kept up with the clock
    assert 0 < emu.lateness.count <= steps / 5        # ~one timed wake-up per 10 steps
