"""Telemetry to Rerun, off the control loop's hot path: the ring buffer and its sender.

`Telemetry.log_cycle` copies one cycle into a preallocated ring buffer (numpy rows, no rerun
call, never blocks; a full ring drops the sample and counts it). A background thread drains the
ring every ``drain_interval`` seconds and sends each entity's rows as one `send_columns` call
(the jobs of controller/telemetry_rerun.py, the Rerun encoding). Those calls hold the GIL for
~0.1–0.5 ms each, so with ``pace`` (the default) the sender runs them in the loop's idle time:
right after the loop logs a cycle, at most ``pace_budget`` seconds per cycle. The 3D scene is
decimated to ``scene_hz``. A blueprint goes with the recording so the viewer opens laid out.

Where the recording goes is the ``sinks`` object's business (`SinkSet`; the CLI's is
tools/telemetry_sinks.py: a .rrd file, a spawned viewer, a gRPC client or server).

The ring is single-producer (the loop) single-consumer (the drain thread); it relies on the
GIL for the ordering of the row writes and the head counter (CPython with the GIL).
"""

from __future__ import annotations

import collections
import logging
import math
import numbers
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, Protocol

import numpy as np
import rerun as rr
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.telemetry_blueprint import build_blueprint
from cdrpr.controller.telemetry_rerun import (
    COMPUTE,
    CYCLE_COL,
    DES,
    EST,
    HAS_TRUTH,
    JITTER,
    SLIDE,
    STATE,
    T_COL,
    TRU,
    RerunEncoding,
    row_layout,
)

log = logging.getLogger("cdrpr.telemetry")

_PACE_POLL_S = 2e-4


class TelemetryError(ValueError):
    """A telemetry sink cannot be set up (bad path, URL, address, or a port in use)."""


class SinkSet(Protocol):
    """Where a recording goes (tools/telemetry_sinks.TelemetrySinks)."""

    def open(self, warn: Callable[[str], None]) -> tuple[list[object], str | None]:
        """The Rerun sinks and a gRPC server's URI (or None); raises `TelemetryError`."""
        ...


class Telemetry:
    """Rerun telemetry of the control loop; see the module docstring."""

    def __init__(self, robot: RobotConfig, sinks: SinkSet, *, rate_hz: float,
                 scene_hz: float = 30.0, buffer_cycles: int = 4096,
                 application_id: str = "cdrpr", drain_interval: float = 0.1,
                 box_height: float | None = None, recording_name: str | None = None,
                 pace: bool = True, pace_budget: float | None = None) -> None:
        for name, value in (("rate_hz", rate_hz), ("scene_hz", scene_hz),
                            ("drain_interval", drain_interval)):
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise ValueError(f"telemetry {name}: must be a positive number, got {value!r}")
        if scene_hz > rate_hz:
            raise ValueError(f"telemetry scene_hz: {scene_hz} exceeds the loop rate {rate_hz}")
        if not isinstance(buffer_cycles, int) or buffer_cycles < 2:
            raise ValueError(f"telemetry buffer_cycles: must be an integer >= 2, got "
                             f"{buffer_cycles!r}")
        self.robot = robot
        self.sinks = sinks
        self.rate_hz = float(rate_hz)
        self.scene_every = max(1, int(rate_hz // scene_hz))
        self.drain_interval = float(drain_interval)
        self.pace = bool(pace)
        self.pace_budget = 0.3 / self.rate_hz if pace_budget is None else float(pace_budget)
        if not (math.isfinite(self.pace_budget) and self.pace_budget > 0):
            raise ValueError(f"telemetry pace_budget: must be a positive number of seconds, "
                             f"got {pace_budget!r}")
        self.sends = 0                # send_columns calls made by the sender
        self.send_seconds = 0.0       # their total duration
        self.send_seconds_max = 0.0   # the longest (the longest the sender holds the GIL)
        self.warnings: list[str] = []
        self.dropped = 0
        self.rows_sent = 0
        self.scene_rows_sent = 0
        self.batches = 0

        self._cap = buffer_cycles
        lay = self._layout = row_layout(robot.n_cables)
        self._buf = np.zeros((buffer_cycles, lay.width))
        self._views = [(row, row[DES], row[EST], row[TRU], row[lay.ucmd], row[lay.umeas],
                        row[lay.length], row[SLIDE]) for row in self._buf]
        self._device_views = [(row[lay.torque], row[lay.drive_state], row[lay.hb_state],
                               row[lay.hb_age]) for row in self._buf]
        self._node_names: list[str] | None = None     # from the first snapshot given
        self._nodes_named = False
        self._head = 0       # rows written (producer)
        self._tail = 0       # rows taken (consumer)
        self._cycle = 0      # log_cycle calls, dropped included
        self._closed = False
        self._events: collections.deque[tuple[float, int, str, str, str]] = collections.deque()

        self._rec: rr.RecordingStream | None = None
        self._encoding: RerunEncoding | None = None
        sink_list, self.server_uri = sinks.open(self._warn)
        self.enabled = bool(sink_list)
        if not self.enabled:
            self._thread: threading.Thread | None = None
            return
        self._rec = rr.RecordingStream(application_id)
        self._rec.set_sinks(*sink_list, default_blueprint=build_blueprint())
        if recording_name:
            self._rec.send_recording_name(recording_name)
        self._encoding = RerunEncoding(robot, self._rec, scene_every=self.scene_every,
                                       box_height=box_height, rate_hz=self.rate_hz)
        self._encoding.send_static()
        self._encoding.warm_up()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cdrpr-telemetry", daemon=True)
        self._thread.start()

    def _warn(self, message: str) -> None:
        self.warnings.append(message)
        log.warning(message)

    # --- hot path ---------------------------------------------------------------------------

    def log_cycle(self, t: float, desired: np.ndarray, estimate: np.ndarray,
                  truth: np.ndarray | None, tensions_cmd: np.ndarray, tensions_meas: np.ndarray,
                  lengths: np.ndarray, sliding: np.ndarray, compute_us: float, jitter_us: float,
                  state: int, devices: Any = None) -> None:
        """Copy one cycle into the ring (no rerun call, never blocks). A full ring, a closed
        or disabled telemetry drops the sample and counts it in `dropped`. ``devices``: the
        hardware's snapshot (drive_torque_actual, drive_states, heartbeat_state,
        heartbeat_age, heartbeat_nodes and node_names), or None (no device columns)."""
        cycle = self._cycle
        self._cycle = cycle + 1
        head = self._head
        if head - self._tail >= self._cap or self._closed or not self.enabled:
            self.dropped += 1
            return
        row, v_des, v_est, v_tru, v_ucmd, v_umeas, v_len, v_slide = self._views[head % self._cap]
        try:
            v_des[...] = desired
            v_est[...] = estimate
            if truth is None:
                row[HAS_TRUTH] = 0.0
            else:
                v_tru[...] = truth
                row[HAS_TRUTH] = 1.0
            v_ucmd[...] = tensions_cmd
            v_umeas[...] = tensions_meas
            v_len[...] = lengths
            v_slide[...] = sliding
            row[T_COL] = t
            row[CYCLE_COL] = cycle
            row[COMPUTE] = compute_us
            row[JITTER] = jitter_us
            row[STATE] = state
            torque, drive, hb_state, hb_age = self._device_views[head % self._cap]
            if devices is None:
                torque.fill(math.nan)
                drive.fill(math.nan)
                hb_state.fill(math.nan)
                hb_age.fill(math.nan)
            else:
                if self._node_names is None:
                    self._name_nodes(devices)
                torque[...] = devices.drive_torque_actual
                drive[...] = devices.drive_states
                hb_state[...] = devices.heartbeat_state
                hb_age[...] = devices.heartbeat_age
        except (ValueError, TypeError):
            self._raise_bad_input(t, desired, estimate, truth, tensions_cmd, tensions_meas,
                                  lengths, sliding, compute_us, jitter_us, state)
            raise
        self._head = head + 1

    def _name_nodes(self, devices: Any) -> None:
        """Once: the node series' legends, from the snapshot (sent by the drain thread); a
        snapshot with another node count than the layout's 3m is refused naming both."""
        nodes = len(devices.heartbeat_nodes)
        if nodes != 3 * self._layout.m:
            raise ValueError(f"log_cycle devices: {nodes} nodes, the telemetry records "
                             f"{3 * self._layout.m} (a drive, an encoder and a load cell per "
                             "cable)")
        names = devices.node_names
        self._node_names = [names.get(n, f"node 0x{n:02X}") for n in devices.heartbeat_nodes]

    def _raise_bad_input(self, t: object, *args: object) -> None:
        fields = self._layout.fields
        arrays = dict(zip((name for name, _, _ in fields), args[:7], strict=True))
        for name, _, n in fields:
            value = arrays[name]
            if name == "truth" and value is None:
                continue
            shape = np.shape(value) if not isinstance(value, str) else None
            if shape != (n,):
                raise ValueError(f"log_cycle {name}: expected shape ({n},), got "
                                 f"{'a string' if shape is None else shape}")
        for name, value in zip(("t", "compute_us", "jitter_us", "state"), (t, *args[7:]),
                               strict=True):
            try:
                float(value)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise ValueError(f"log_cycle {name}: expected a number, got {value!r}") from None

    # --- rare calls -------------------------------------------------------------------------

    def log_event(self, t: float, kind: str, detail: str, *, level: str = "WARN") -> None:
        """A supervisor event (rare): a TextLog row at t, sent by the drain thread."""
        if not self.enabled or self._closed:
            return
        self._events.append((float(t), self._cycle, str(kind), str(detail), str(level)))

    def set_state_names(self, names: dict[int, str]) -> None:
        """Display labels of the supervisor's state codes (the state timeline's legend)."""
        if not isinstance(names, dict) or not all(
                isinstance(k, int) and isinstance(v, str) for k, v in names.items()):
            raise ValueError(f"set_state_names: expected a dict of int -> str, got {names!r}")
        if self._encoding is not None:
            self._encoding.log_state_names(names)

    # --- background thread ------------------------------------------------------------------

    def _run(self) -> None:
        stopping = False
        while not stopping:
            stopping = self._stop.wait(self.drain_interval)
            try:
                self._drain_once(paced=self.pace and not stopping)
            except Exception as exc:  # telemetry must never take the loop down
                assert self._encoding is not None
                self._encoding.jobs.clear()
                self._warn(f"telemetry: a batch could not be sent ({type(exc).__name__}: {exc})")

    def _take(self) -> np.ndarray:
        """Copy the pending rows out of the ring and free them."""
        head, tail = self._head, self._tail
        n = head - tail
        if n <= 0:
            return self._buf[:0].copy()
        start, stop = tail % self._cap, head % self._cap
        if start < stop:
            batch = self._buf[start:stop].copy()
        else:
            batch = np.concatenate([self._buf[start:], self._buf[:stop]])
        self._tail = head
        return batch

    def _drain_once(self, paced: bool = False) -> None:
        """Take the pending rows and send them, one `send_columns` job per entity. Paced, the
        jobs run in the loop's idle time: right after it logs a cycle, for at most
        ``pace_budget`` seconds per cycle (the sender then holds the GIL while the loop
        sleeps, not when its deadline comes)."""
        enc = self._encoding
        assert enc is not None and self._rec is not None
        batch = self._take()
        if self._node_names is not None and not self._nodes_named:
            enc.log_node_names(self._node_names)
            self._nodes_named = True
        if len(batch):
            self.scene_rows_sent += enc.queue_batch(batch, self.dropped)
            self.rows_sent += len(batch)
            self.batches += 1
        if self._events:
            events = []
            while self._events:
                events.append(self._events.popleft())
            enc.queue_events(events)
        jobs = enc.jobs
        window_end = 0.0
        while jobs:
            if paced and time.perf_counter() > window_end:
                self._await_cycle()
                window_end = time.perf_counter() + self.pace_budget
            path, idx, make_columns = jobs.popleft()
            t0 = time.perf_counter()
            self._rec.send_columns(path, indexes=idx, columns=make_columns())
            dt = time.perf_counter() - t0
            self.sends += 1
            self.send_seconds += dt
            self.send_seconds_max = max(self.send_seconds_max, dt)

    def _await_cycle(self) -> None:
        """Return just after the loop logs its next cycle (or after two periods without one:
        no live loop to keep out of the way)."""
        head = self._head
        give_up = time.perf_counter() + 2.0 / self.rate_hz
        while self._head == head and time.perf_counter() < give_up and not self._stop.is_set():
            time.sleep(_PACE_POLL_S)

    # --- shutdown ---------------------------------------------------------------------------

    def close(self, timeout: float = 30.0) -> None:
        """Send what is pending, stop the thread and close the sinks (the .rrd is complete)."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout)
            if self._thread.is_alive():
                self._warn(f"telemetry: the sender did not finish within {timeout} s; "
                           "the recording may be incomplete")
        if self._rec is not None:
            try:
                self._rec.flush(timeout_sec=timeout)
            except Exception as exc:
                self._warn(f"telemetry: flush failed ({exc})")
            self._rec.disconnect()
            self._rec = None

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def pending(self) -> int:
        """Rows in the ring not yet taken by the sender."""
        return self._head - self._tail
