"""The loop's clocks and its per-cycle timing record.

The loop owns time. Both clocks give cycle k the reference time k·period, so the control code
path is the same; they differ only in whether they wait:

- `WallClock`: absolute deadlines t0 + k·period from `time.perf_counter_ns` (no drift: a late
  cycle does not shift the ones after it); sleeps until shortly before the deadline, then spins.
  `resume_after(k, wake)` is the stall policy: a loop that wakes up more than a period late
  (a host stall) resumes at the next deadline on the schedule instead of running a burst of
  late cycles.
- `LockstepClock`: never waits; the emulator advances exactly one period per SYNC.

`CycleTimer` keeps compute time and period jitter in a preallocated ring buffer (no allocation on
the hot path) and summarises them as medians, p99s and maxima.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

# Sleep until this close to the deadline, then spin (a sleep overshoots by ~50-100 µs).
_SPIN_NS = 300_000


class WallClock:
    """Absolute deadlines k·period after `start()`."""

    lockstep = False

    def __init__(self, period_s: float) -> None:
        self.period_ns = round(period_s * 1e9)
        self._t0 = 0

    def start(self) -> None:
        self._t0 = time.perf_counter_ns()

    def deadline_ns(self, k: int) -> int:
        return self._t0 + k * self.period_ns

    def resync(self, k: int) -> None:
        """Re-anchor the schedule so cycle k is one period from now (after a deliberate
        pause outside the control phase, e.g. checking the trajectory at start-up; a late
        cycle otherwise never shifts the schedule)."""
        self._t0 = time.perf_counter_ns() + self.period_ns - k * self.period_ns

    def cycle_at(self, now_ns: int) -> int:
        """The cycle whose deadline is the last one at or before ``now_ns``."""
        return (now_ns - self._t0) // self.period_ns

    def resume_after(self, k: int, wake_ns: int) -> int:
        """The cycle to run after waking at ``wake_ns`` for cycle ``k``: ``k`` itself, or —
        woken more than a period late — the next cycle on the schedule (the stall policy)."""
        resume = self.cycle_at(wake_ns) + 1
        return resume if resume > k + 1 else k

    def wait_until(self, k: int) -> int:
        """Wait for cycle k's deadline; returns the wake-up time (ns, perf_counter clock)."""
        deadline = self._t0 + k * self.period_ns
        now = time.perf_counter_ns()
        remaining = deadline - now
        if remaining > _SPIN_NS:
            time.sleep((remaining - _SPIN_NS) * 1e-9)
        while (now := time.perf_counter_ns()) < deadline:
            pass
        return now

    def receive_deadline_ns(self, k: int, fraction: float) -> int:
        """When cycle k stops waiting for sensor frames: a fraction of the period after SYNC."""
        return self._t0 + k * self.period_ns + round(fraction * self.period_ns)


class LockstepClock:
    """Cycle k happens as soon as cycle k−1 is done; sensor frames are awaited up to a generous
    timeout (the emulator computes one period of physics per SYNC)."""

    lockstep = True

    def __init__(self, period_s: float, receive_timeout_s: float = 2.0) -> None:
        self.period_ns = round(period_s * 1e9)
        self._timeout_ns = round(receive_timeout_s * 1e9)
        self._t0 = 0

    def start(self) -> None:
        self._t0 = time.perf_counter_ns()

    def deadline_ns(self, k: int) -> int:
        return time.perf_counter_ns()

    def resync(self, k: int) -> None:
        pass

    def resume_after(self, k: int, wake_ns: int) -> int:
        """Always ``k``: lockstep has no late cycles."""
        return k

    def wait_until(self, k: int) -> int:
        return time.perf_counter_ns()

    def receive_deadline_ns(self, k: int, fraction: float) -> int:
        return time.perf_counter_ns() + self._timeout_ns


Clock = WallClock | LockstepClock


@dataclass(frozen=True)
class Percentiles:
    p50: float
    p99: float
    max: float

    def to_dict(self) -> dict[str, float]:
        return {"p50": self.p50, "p99": self.p99, "max": self.max}


#: the control loop's breakdown (`CycleTimer.set_breakdown`): its stages in cycle order, with
#: the SMC and the distribution measured inside the state handler's stage and "supervisor" the
#: rest of the safety monitor and the handler
STAGES = ("decode", "fk", "supervisor", "smc", "distribution", "encode", "telemetry")
DECODE, FK, SUPERVISOR, SMC, DIST, ENCODE, TELEMETRY = range(len(STAGES))


class CycleTimer:
    """Per-cycle compute time, period jitter and deadline misses in a preallocated ring."""

    def __init__(self, capacity: int = 1 << 17) -> None:
        self.capacity = capacity
        self._compute_us = np.zeros(capacity)
        self._jitter_us = np.zeros(capacity)
        self._breakdown_us = np.zeros((capacity, 0))
        self.count = 0
        self.deadline_misses = 0
        self.overruns = 0           # cycles whose own work took longer than a period
        self.overruns_in_a_row = 0
        self.skipped_cycles = 0     # cycles not run: their deadlines passed during a stall
        self.stalls = 0             # late wake-ups that skipped cycles
        self.longest_stall_us = 0.0  # the latest wake-up after a deadline, of those
        self.max_compute_us = 0.0
        self.max_jitter_us = 0.0
        self._sync_us = np.zeros(capacity)   # SYNC sent → last sensor frame in
        self.sync_count = 0
        self.max_sync_us = 0.0

    def set_breakdown(self, names: tuple[str, ...]) -> None:
        """Enable a per-stage breakdown (decode, FK, SMC, ...) in µs."""
        self.breakdown_names = names
        self._breakdown_us = np.zeros((self.capacity, len(names)))

    def record(self, compute_us: float, jitter_us: float, missed: bool) -> None:
        i = self.count % self.capacity
        self._compute_us[i] = compute_us
        self._jitter_us[i] = jitter_us
        self.count += 1
        if compute_us > self.max_compute_us:
            self.max_compute_us = compute_us
        if abs(jitter_us) > self.max_jitter_us:
            self.max_jitter_us = abs(jitter_us)
        if missed:
            self.deadline_misses += 1

    def record_overrun(self, overran: bool) -> None:
        """Whether a cycle's own work (decoding, estimation, control, encoding, telemetry: all
        but the waits for its sensor frames) took longer than a period: ``overruns_in_a_row``
        is the overload watchdog's count. A stall while the loop sleeps makes its next cycle
        late, not long: a deadline miss, not an overrun."""
        if overran:
            self.overruns += 1
            self.overruns_in_a_row += 1
        else:
            self.overruns_in_a_row = 0

    def record_skip(self, cycles: int, late_us: float) -> None:
        """A wake-up ``late_us`` after a cycle's deadline skipped ``cycles`` cycles (the cycle
        run instead is recorded as a deadline miss by `record`)."""
        self.skipped_cycles += cycles
        self.stalls += 1
        if late_us > self.longest_stall_us:
            self.longest_stall_us = late_us

    def record_sync_to_last_frame(self, us: float) -> None:
        """A complete cycle's latency: SYNC sent → its 16th sensor frame received."""
        self._sync_us[self.sync_count % self.capacity] = us
        self.sync_count += 1
        if us > self.max_sync_us:
            self.max_sync_us = us

    def record_stage(self, stage: int, us: float) -> None:
        """This cycle's time in ``stage`` (the row `record` closes)."""
        self._breakdown_us[self.count % self.capacity, stage] = us

    def stage_us(self, stage: int) -> float:
        """What this cycle recorded for ``stage`` so far."""
        return float(self._breakdown_us[self.count % self.capacity, stage])

    def _window(self, a: np.ndarray) -> np.ndarray:
        return a[: min(self.count, self.capacity)]

    @staticmethod
    def _summary(values: np.ndarray, overall_max: float) -> Percentiles:
        if values.size == 0:
            return Percentiles(0.0, 0.0, 0.0)
        p50, p99 = np.percentile(values, [50, 99])
        return Percentiles(float(p50), float(p99), float(overall_max))

    def compute(self) -> Percentiles:
        return self._summary(self._window(self._compute_us), self.max_compute_us)

    def jitter(self) -> Percentiles:
        w = np.abs(self._window(self._jitter_us))
        return self._summary(w, self.max_jitter_us)

    def sync_to_last_frame(self) -> Percentiles:
        """SYNC → last sensor frame over the complete cycles (µs)."""
        return self._summary(self._sync_us[: min(self.sync_count, self.capacity)],
                             self.max_sync_us)

    def breakdown(self) -> dict[str, Percentiles]:
        names = getattr(self, "breakdown_names", ())
        out = {}
        for j, name in enumerate(names):
            col = self._window(self._breakdown_us[:, j])
            out[name] = self._summary(col, float(col.max()) if col.size else 0.0)
        return out
