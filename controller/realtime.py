"""Real-time scheduling for the loop thread (Linux SCHED_FIFO), and for the threads on its data
path: every thread of the emulator and bridge processes (`set_fifo_all`), the controller
process's other threads one priority below the loop (`set_fifo_threads`) — a thread that holds
the GIL must not be preempted by ordinary jobs while the loop waits for it.

On a loaded machine a normally scheduled loop is preempted for milliseconds; with SCHED_FIFO
the measured SYNC → all-sensor-frames latency over the loopback bridge dropped from p99 10.7 ms
(24 % of cycles incomplete within 4 ms) to p99 1.6 ms (none incomplete) at load average 4.7
on the 2-core development machine. It needs root or CAP_SYS_NICE; without it the loop runs
with normal scheduling and says so once.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import threading
from collections.abc import Callable, Iterator

# The GIL switch interval while a wall-clock loop runs: another thread of the process (the
# telemetry sender) holds the GIL at most this long when the loop wants it (Python's default,
# 5 ms, is a whole period at 200 Hz).
SWITCH_INTERVAL_S = 2e-4


def set_fifo(priority: int, pid: int = 0) -> str | None:
    """Put thread/process ``pid`` (0: the calling thread) under SCHED_FIFO at ``priority``
    (1..99; 0 leaves the scheduling alone). Returns None on success, else why not."""
    if priority <= 0:
        return None
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling is not available on this platform"
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        return (f"cannot use SCHED_FIFO priority {priority} ({exc.strerror or exc}); "
                "running with normal scheduling (needs root or CAP_SYS_NICE)")
    return None


def set_normal(pid: int = 0) -> None:
    """Back to normal (SCHED_OTHER) scheduling."""
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def _tasks(pid: int) -> list[int]:
    """The thread ids of process ``pid`` (just ``pid`` where /proc is not there)."""
    try:
        return sorted(int(t) for t in os.listdir(f"/proc/{pid}/task"))
    except (FileNotFoundError, PermissionError, ValueError):
        return [pid]


def set_fifo_all(priority: int, pid: int) -> str | None:
    """SCHED_FIFO at ``priority`` for every thread process ``pid`` has now (`set_fifo` on a
    pid reaches only its main thread). Returns the first refusal, or None."""
    warning = None
    for tid in _tasks(pid):
        w = set_fifo(priority, tid)
        if w is not None and warning is None:
            warning = w
    return warning


def set_fifo_threads(priority: int) -> list[int]:
    """SCHED_FIFO at ``priority`` for the calling process's other Python threads (telemetry
    sender, recorder, an in-process emulator); returns their thread ids for `set_normal`."""
    done = []
    me = threading.get_native_id()
    for t in threading.enumerate():
        tid = t.native_id
        if tid is None or tid == me or not t.is_alive():
            continue
        if set_fifo(priority, tid) is None:
            done.append(tid)
    return done


def freeze_heap() -> None:
    """Collect once, then move every object alive now to the permanent generation
    (`gc.freeze`). A full collection of a process with NumPy, SciPy and cantools loaded
    scans ~65 000 objects: ~50 ms on the 2-core development VM, ten control periods, and the
    collector starts one whenever enough long-lived objects have piled up. After the freeze a
    collection scans only what was allocated since (µs). For the start of a long-running
    process on the data path (the emulator, the bridge), after its imports and set-up; the
    loop itself freezes and disables the collector while it runs (`loop.gc_freeze`)."""
    gc.collect()
    gc.freeze()


@contextlib.contextmanager
def loop_policy(priority: int, wall_clock: bool, gc_freeze: bool,
                warn: Callable[[str], None]) -> Iterator[None]:
    """The OS policy around a control loop's run, set once and undone on exit: on the wall
    clock SCHED_FIFO at ``priority`` for the loop thread (its process's other threads one
    below; ``warn`` gets the reason once when refused) and the short GIL switch interval;
    with ``gc_freeze`` the heap frozen and the collector off (nothing is collected mid-run)."""
    gc_was_enabled = gc.isenabled()
    fifo = wall_clock and priority > 0
    helpers: list[int] = []
    if fifo:
        warning = set_fifo(priority)
        if warning is not None:
            warn(warning)
            fifo = False
        else:   # the process's other threads below the loop, above ordinary jobs
            helpers = set_fifo_threads(max(1, priority - 1))
    switch_interval = sys.getswitchinterval()
    if wall_clock:
        sys.setswitchinterval(min(switch_interval, SWITCH_INTERVAL_S))
    if gc_freeze:
        gc.collect()
        gc.freeze()
        gc.disable()
    try:
        yield
    finally:
        sys.setswitchinterval(switch_interval)
        for tid in helpers:
            set_normal(tid)
        if fifo:
            set_normal()
        if gc_freeze:
            gc.unfreeze()
            if gc_was_enabled:
                gc.enable()
