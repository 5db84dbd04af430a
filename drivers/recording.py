"""Bus recording with python-can's writers (format by extension), off the hot path.

``--can-log FILE.blf|.asc|.log`` (also .trc, .csv): every frame the process sends (``tx``)
and receives (``rx``) goes into a queue; a writer thread hands them to `can.Logger`, so the
control loop pays one queue append per frame. The file replays with python-can's player::

    python -m can.player -i virtual -c cdrpr FILE.blf

and reads back with `can.LogReader`. Sent frames are marked Tx (``is_rx = False``) in the
formats that record a direction (ASC, BLF, TRC).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

import can

FORMATS = (".blf", ".asc", ".log", ".trc", ".csv")
_STOP = object()


class RecordingError(RuntimeError):
    """The recording file cannot be written."""


def _copy(msg: can.Message, timestamp: float, is_rx: bool) -> can.Message:
    # no channel: a file records one bus, and the writers turn a channel name into a number
    # (BLF's is 16 bits: the digits of "cdrpr-lockstep-<pid>-<ns>" overflowed it)
    return can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                       is_error_frame=msg.is_error_frame, channel=None, dlc=msg.dlc,
                       data=bytes(msg.data), is_fd=msg.is_fd, is_rx=is_rx,
                       bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator)


class BusRecorder(can.Listener):
    """Records frames to ``path``; also a `can.Listener` (received frames) for a Notifier.

    ``clock``: the timestamp source for sent frames and for received frames without one
    (default `time.time`, the clock python-can's virtual bus stamps with). ``restamp``: stamp
    received frames with ``clock`` too, whatever the bus stamped — a lockstep run records on
    the emulator's time, and the virtual bus stamps with the wall clock, which runs at
    another pace: mixed, the two left the file's timestamps out of order and BLF's writer
    refused them.
    """

    def __init__(self, path: str | Path, *, clock: Callable[[], float] | None = None,
                 restamp: bool = False) -> None:
        p = Path(path)
        if p.suffix.lower() not in FORMATS:
            raise RecordingError(f"{p}: unknown CAN log format {p.suffix!r} "
                                 f"(use one of {', '.join(FORMATS)})")
        try:
            self._writer = can.Logger(str(p))
        except (OSError, ValueError) as exc:
            raise RecordingError(f"{p}: cannot write a CAN log ({exc})") from exc
        self.path = p
        self._clock = clock or time.time
        self._restamp = restamp
        self._q: queue.SimpleQueue[object] = queue.SimpleQueue()
        self.frames = 0
        self.error: BaseException | None = None
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name="can-recorder", daemon=True)
        self._thread.start()

    # -- hot path ------------------------------------------------------------------------
    def tx(self, msg: can.Message) -> None:
        """Record a frame this process sent."""
        self._q.put((msg, self._clock(), False))

    def rx(self, msg: can.Message) -> None:
        """Record a frame this process received."""
        ts = self._clock() if self._restamp else (msg.timestamp or self._clock())
        self._q.put((msg, ts, True))

    def on_message_received(self, msg: can.Message) -> None:
        self.rx(msg)

    def send(self, bus: can.BusABC, msg: can.Message, timeout: float | None = None) -> None:
        """``bus.send(msg)`` and record it."""
        bus.send(msg, timeout)
        self.tx(msg)

    # -- writer thread -------------------------------------------------------------------
    def _run(self) -> None:
        q = self._q
        writer = self._writer
        while True:
            item = q.get()
            if item is _STOP:
                break
            if self.error is not None:
                continue
            msg, ts, is_rx = item  # type: ignore[misc]
            try:
                writer.on_message_received(_copy(msg, ts, is_rx))
                self.frames += 1
            except Exception as exc:  # disk full, closed file: keep the loop alive
                self.error = exc

    def stop(self) -> None:
        """Write what is queued and close the file (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self._q.put(_STOP)
        self._thread.join()
        try:
            self._writer.stop()
        except Exception as exc:
            self.error = self.error or exc
        if self.error is not None:
            raise RecordingError(f"{self.path}: recording failed ({self.error})")

    def __enter__(self) -> BusRecorder:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

