"""The emulator's side of the bus: sending what the devices queued, the CAN log, the counters.

`BusIO.send` sends a list of queued frames and empties it: on a bridge client as one socket
write (drivers/batch.py), else frame by frame; a frame the bus refuses is counted in
`EmulatorStats.send_errors`, not retried. With a CAN log every frame sent and received is
recorded (`drivers.recording.BusRecorder`, timestamps from the emulator's log clock).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
from cdrpr.drivers.batch import batch_sender, is_batching
from cdrpr.drivers.recording import BusRecorder
from cdrpr.sim.bridge import tune_remote_bus


@dataclass
class EmulatorStats:
    """Counters of a run (read them any time; they are updated by the emulator thread)."""

    syncs: int = 0
    physics_steps: int = 0
    busy_ns: int = 0             # wall time spent working (not waiting for frames)
    cpu_ns: int = 0              # CPU time of the emulator's thread since the first SYNC
    physics_ns: int = 0          # of which in the plant's RK4 steps
    started_ns: int = 0          # perf_counter_ns of the first SYNC (wall clock)
    max_lag_ns: int = 0          # wall clock: the largest lateness of a physics deadline
    late_steps: int = 0          # wall clock: steps that ran more than one period late
    frames_sent: int = 0
    frames_received: int = 0
    send_errors: int = 0


class BusIO:
    """Frames out (batched where the bus can), the CAN log, the frame counters."""

    def __init__(self, bus: can.BusABC, stats: EmulatorStats, *,
                 can_log: str | Path | None, log_clock: Callable[[], float],
                 stamp_received: bool) -> None:
        self.bus = bus
        self.stats = stats
        self._log_clock = log_clock
        self._stamp = stamp_received   # lockstep: received frames logged at emulator time
        # one socket write per flush on a bridge client (drivers/batch.py); None: per frame
        self._batch = batch_sender(bus) if is_batching(bus) else None
        tune_remote_bus(bus)   # a bridge client: no Nagle delays on bursts of frames
        self.recorder = (BusRecorder(can_log, clock=log_clock)
                         if can_log is not None else None)

    def send(self, out: list[can.Message], *, batch: bool = True) -> None:
        """Send ``out`` (one batch where the bus can and ``batch``) and empty it."""
        if not out:
            return
        rec = self.recorder
        if batch and self._batch is not None:
            try:
                self._batch(out)
            except can.CanError:
                self.stats.send_errors += len(out)
            else:
                if rec is not None:
                    for msg in out:
                        rec.tx(msg)
                self.stats.frames_sent += len(out)
            out.clear()
            return
        bus = self.bus
        for msg in out:
            try:
                bus.send(msg)
            except can.CanError:
                self.stats.send_errors += 1
                continue
            if rec is not None:
                rec.tx(msg)
            self.stats.frames_sent += 1
        out.clear()

    def received(self, msg: can.Message) -> None:
        """Count a received frame and log it (at the log clock's time with
        ``stamp_received``, else at the bus's own)."""
        self.stats.frames_received += 1
        if self.recorder is not None:
            if self._stamp:
                msg.timestamp = self._log_clock()
            self.recorder.rx(msg)

    def close(self) -> None:
        """Close the CAN log (the bus stays open: it is the caller's)."""
        if self.recorder is not None:
            self.recorder.stop()
