"""CPU share of processes over a phase: each process's CPU time (user + system, every
thread) during the phase divided by the phase's wall time — 1.0 is one core busy throughout.

The calling process is read with `time.process_time`; other processes (the emulator, the
bridge) from ``/proc/<pid>/stat`` (Linux; clock-tick resolution, 10 ms: over a phase of
seconds that is well under 1 % of a core). A process that cannot be read gives None.
"""

from __future__ import annotations

import os
import time

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01


def process_cpu_s(pid: int | None) -> float | None:
    """CPU time (s) of process ``pid`` so far (None: this process), or None if unreadable."""
    if pid is None or pid == os.getpid():
        return time.process_time()
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            fields = f.read().rpartition(")")[2].split()
        return (int(fields[11]) + int(fields[12])) * _TICK_S   # utime, stime (fields 14, 15)
    except (OSError, ValueError, IndexError):
        return None


class CpuMeter:
    """``start()`` … ``stop()`` around a phase; ``shares()``: {name: share or None}."""

    def __init__(self, pids: dict[str, int | None]) -> None:
        """``pids``: name → pid (None: this process); a name mapped to ``-1`` is absent
        (its share is None: e.g. no bridge process)."""
        self.pids = dict(pids)
        self._cpu0: dict[str, float | None] = {}
        self._cpu1: dict[str, float | None] = {}
        self._wall = 0.0

    def _read(self) -> dict[str, float | None]:
        return {name: None if pid == -1 else process_cpu_s(pid)
                for name, pid in self.pids.items()}

    def start(self) -> None:
        self._cpu0 = self._read()
        self._wall = time.perf_counter()

    def stop(self) -> None:
        self._wall = time.perf_counter() - self._wall
        self._cpu1 = self._read()

    def shares(self) -> dict[str, float | None]:
        out: dict[str, float | None] = {}
        for name in self.pids:
            a, b = self._cpu0.get(name), self._cpu1.get(name)
            out[name] = (None if a is None or b is None or self._wall <= 0
                         else round((b - a) / self._wall, 3))
        return out
