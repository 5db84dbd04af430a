"""The emulator's two clocks: what the one run loop (`Emulator.run`) does about time.

The loop waits for a frame, lets the devices take it, answers a SYNC; a clock says how long to
wait and moves the physics (as the controller's loop over controller/timing.py):

- `LockstepClock`: the physics advances exactly one control period per SYNC (after the
  first, which starts the emulator's time at 0) and nothing reads a clock, so two runs with the
  same inputs are bit-identical at any load. Frames queued by a command wait for the next SYNC.
- `WallClock`: step j is due at ``t0 + j · physics_dt`` of `time.perf_counter_ns` (t0: the
  first SYNC; no drift). The loop sleeps until a frame arrives or the next due step (the next
  control-period boundary, or an earlier heartbeat, drive status or command timeout), then
  runs every step due by now in one kernel call per period: a frame acts from the step at
  which it arrived. Each wake-up's delay behind the due step it slept for goes into the
  lateness record (`Emulator.lateness`).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cdrpr.sim.emulator import Emulator

POLL_S = 0.05          # how often a waiting loop looks at its stop flag


class LockstepClock:
    """One control period of physics per SYNC; reads no clock."""

    lockstep = True

    def __init__(self, emulator: Emulator) -> None:
        self._emu = emulator

    def start(self, now_ns: int) -> None:
        """The first SYNC: emulator time 0 (no physics yet)."""

    def wait_s(self) -> float:
        """How long the loop waits for the next frame."""
        return POLL_S

    def frame_arrived(self, now_ns: int) -> None:
        """Lockstep physics does not follow frames."""

    def sync(self) -> None:
        """A SYNC after the first: the commands so far reach the plant, one period of physics."""
        emu = self._emu
        emu.apply_inputs()
        emu.advance(emu.steps_per_cycle)

    def frame_done(self, acted: bool) -> None:
        """Frames queued meanwhile go out with the next SYNC's answer."""


class WallClock:
    """Physics in real time from the first SYNC, event-driven (see the module docstring)."""

    lockstep = False

    def __init__(self, emulator: Emulator) -> None:
        self._emu = emulator
        self._dt_ns = round(1e9 / emulator.config.physics_rate_hz)
        self._poll_ns = round(POLL_S * 1e9)
        self._t0 = 0
        self._deadline = 0

    def start(self, now_ns: int) -> None:
        """The first SYNC, at ``now_ns``: step 0."""
        self._t0 = now_ns

    def wait_s(self) -> float:
        """Run the physics due by now if the due step passed (and send what it queued); how
        long the loop may then wait for a frame."""
        emu = self._emu
        now = time.perf_counter_ns()
        if now >= self._deadline:
            self._catch_up(now)
            emu.flush()
            self._schedule()
            emu.stats.busy_ns += time.perf_counter_ns() - now
            now = time.perf_counter_ns()
        return max(0.0, min(self._deadline, now + self._poll_ns) - now) * 1e-9

    def frame_arrived(self, now_ns: int) -> None:
        """A frame acts from the step at which it arrived: the physics catches up first."""
        self._catch_up(now_ns)

    def sync(self) -> None:
        """The physics is already at the SYNC's step (`frame_arrived`)."""

    def frame_done(self, acted: bool) -> None:
        """After a SYNC or an NMT / SDO frame (``acted``) the next due step may be earlier;
        what the frame queued goes out at once. A drive command (an RPDO) only moves its own
        timeout later: the due step it leaves stale is early, never late (one wake-up more),
        so the emulator does not reschedule for it."""
        if acted:
            self._schedule()
        self._emu.flush()

    def _schedule(self) -> None:
        self._deadline = self._t0 + self._emu.next_due_step() * self._dt_ns

    def _catch_up(self, now: int) -> None:
        """Advance the physics to wall time ``now`` (every step due, in one kernel call per
        control period); a passed deadline (the event the loop slept for) is recorded as this
        wake-up's lateness."""
        emu = self._emu
        plant = emu.plant
        dt_ns = self._dt_ns
        if now >= self._deadline:
            lag = now - self._deadline
            emu.lateness.record(lag, plant.time)
            stats = emu.stats
            if lag > stats.max_lag_ns:
                stats.max_lag_ns = lag
            if lag > emu.steps_per_cycle * dt_ns:
                stats.late_steps += int((now - self._t0) // dt_ns - plant.steps)
        due = (now - self._t0) // dt_ns
        if due > plant.steps:
            if emu.devices.inputs_changed:   # commands, timeouts, faults since the last steps
                emu.apply_inputs()
            emu.advance(int(due - plant.steps))


EmulatorClock = LockstepClock | WallClock
