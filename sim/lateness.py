"""The wall-clock emulator's own wake-up lateness: how late after a physics deadline it got to
serve it (its thread woke late: a host stall of the emulator, not of the controller).

Every wake-up that finds its due step passed (the step the event-driven loop slept for: a
control-period boundary, a heartbeat, a status frame, a command timeout) records its lateness
behind it into a preallocated ring (no allocation per wake-up); the percentiles are over the
ring (the last `CAPACITY` wake-ups), the maximum and the count of late wake-ups over the whole run.
Wake-ups later than one control period are kept as stalls — emulator time and lateness, the
first `MAX_STALLS` — so a safe stop in a run report can be matched to a stall of the
emulator, or found to have none (then the controller's side was late).
"""

from __future__ import annotations

import numpy as np

CAPACITY = 1 << 18          # wake-ups kept for percentiles (~22 min at ~200 a second)
MAX_STALLS = 32


class WakeLateness:
    """Lateness of the emulator's physics wake-ups (ns in, µs / ms out)."""

    def __init__(self, period_ns: int) -> None:
        self.period_ns = int(period_ns)
        self._ns = np.zeros(CAPACITY, dtype=np.int64)
        self.count = 0
        self.max_ns = 0
        self.late = 0                      # wake-ups more than a control period late
        self.stalls: list[tuple[float, float]] = []   # (emulator time s, lateness ms)

    def record(self, late_ns: int, t_s: float) -> None:
        """One wake-up, ``late_ns`` behind its physics deadline, at emulator time ``t_s``."""
        self._ns[self.count % CAPACITY] = late_ns
        self.count += 1
        if late_ns > self.max_ns:
            self.max_ns = late_ns
        if late_ns > self.period_ns:
            self.late += 1
            if len(self.stalls) < MAX_STALLS:
                self.stalls.append((round(t_s, 4), round(late_ns * 1e-6, 3)))

    def to_dict(self) -> dict[str, object]:
        """``{"wakeups", "p50_us", "p99_us", "max_us", "late_wakeups", "stalls": [{"t_s",
        "late_ms"}]}`` (``late_wakeups``: more than a control period late)."""
        w = self._ns[:min(self.count, CAPACITY)]
        p50, p99 = (np.percentile(w, [50, 99]) * 1e-3) if w.size else (0.0, 0.0)
        return {"wakeups": self.count, "p50_us": round(float(p50), 1),
                "p99_us": round(float(p99), 1), "max_us": round(self.max_ns * 1e-3, 1),
                "late_wakeups": self.late,
                "stalls": [{"t_s": t, "late_ms": ms} for t, ms in self.stalls]}
