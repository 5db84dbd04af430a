"""Telemetry to Rerun, off the control loop's hot path.

`Telemetry.log_cycle` copies one cycle into a preallocated ring buffer (numpy rows, no rerun
call, never blocks; a full ring drops the sample and counts it). A background thread drains the
ring every ``drain_interval`` seconds and sends each entity's rows as one `send_columns` call on
the timelines ``time`` (duration, the cycle's t) and ``cycle`` (sequence). Those calls hold the
GIL for ~0.1–0.5 ms each, so with ``pace`` (the default) the sender runs them in the loop's idle
time: right after the loop logs a cycle, at most ``pace_budget`` seconds per cycle. The 3D scene
(anchors, end-effector box, cables coloured by tension, desired pose as a ghost, true pose) is
decimated to ``scene_hz``. A blueprint goes with the recording so the viewer opens laid out.

Sinks (several at once, `RecordingStream.set_sinks`): a .rrd file, a spawned local viewer, a
gRPC client to a running viewer, a gRPC server for a remote viewer (127.0.0.1 by default).

The ring is single-producer (the loop) single-consumer (the drain thread); it relies on the
GIL for the ordering of the row writes and the head counter (CPython with the GIL).
"""

from __future__ import annotations

import collections
import logging
import math
import numbers
import os
import shutil
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np
import rerun as rr
from cdrpr.config.robot import RobotConfig
from cdrpr.controller import telemetry_scene as sc
from cdrpr.controller.telemetry_blueprint import build_blueprint

log = logging.getLogger("cdrpr.telemetry")

DEFAULT_GRPC_PORT = 9876
_PACE_POLL_S = 2e-4
DEFAULT_SERVE_HOST = "127.0.0.1"
_URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")

# Ring buffer columns (float64).
_T, _CYCLE = 0, 1
_DES = slice(2, 8)
_EST = slice(8, 14)
_TRU = slice(14, 20)
_HAS_TRUTH = 20
_UCMD = slice(21, 29)
_UMEAS = slice(29, 37)
_LEN = slice(37, 45)
_SLIDE = slice(45, 51)
_COMPUTE, _JITTER, _STATE = 51, 52, 53
N_COLUMNS = 54

_FIELDS = (("desired", _DES, 6), ("estimate", _EST, 6), ("truth", _TRU, 6),
           ("tensions_cmd", _UCMD, 8), ("tensions_meas", _UMEAS, 8), ("lengths", _LEN, 8),
           ("sliding", _SLIDE, 6))


class TelemetryError(ValueError):
    """A telemetry sink cannot be set up (bad path, URL, address, or a port in use)."""


@dataclass(frozen=True)
class TelemetrySinks:
    """Where the recording goes; any combination."""

    save: Path | None = None     # --rerun-save FILE.rrd
    spawn: bool = False          # --rerun-spawn (local viewer)
    connect: str | None = None   # --rerun-connect URL (rerun+http://HOST:PORT/proxy)
    serve: str | None = None     # --rerun-serve [ADDR]: "" = 127.0.0.1:9876; HOST, :PORT, HOST:PORT

    @property
    def any(self) -> bool:
        return self.save is not None or self.spawn or self.connect is not None \
            or self.serve is not None


def parse_serve_address(addr: str) -> tuple[str, int]:
    """``--rerun-serve`` address: "" → 127.0.0.1:9876; "HOST", ":PORT", "HOST:PORT",
    "[IPv6]:PORT"."""
    text = addr.strip()
    host, port_text = DEFAULT_SERVE_HOST, ""
    if text.startswith("["):
        end = text.find("]")
        if end < 0:
            raise TelemetryError(f"--rerun-serve: unclosed '[' in address {addr!r}")
        host, rest = text[1:end], text[end + 1:]
        if rest and not rest.startswith(":"):
            raise TelemetryError(f"--rerun-serve: expected ':PORT' after ']' in {addr!r}")
        port_text = rest[1:]
    elif text.count(":") == 1:
        h, port_text = text.split(":")
        host = h or DEFAULT_SERVE_HOST
    elif text.count(":") > 1:
        raise TelemetryError(f"--rerun-serve: write an IPv6 address as [ADDR]:PORT, got {addr!r}")
    elif text:
        host = text
    port = DEFAULT_GRPC_PORT
    if port_text:
        try:
            port = int(port_text)
        except ValueError:
            raise TelemetryError(f"--rerun-serve: port is not an integer: {port_text!r}") from None
        if not 0 < port < 65536:
            raise TelemetryError(f"--rerun-serve: port must be in 1..65535, got {port}")
    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise TelemetryError(f"--rerun-serve: cannot resolve host {host!r}: {exc}") from None
    return host, port


def _check_port_free(host: str, port: int, flag: str) -> None:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            raise TelemetryError(f"{flag}: cannot listen on {host}:{port}: "
                                 f"{exc.strerror}") from None


def _check_url(url: str) -> None:
    if not url.startswith(_URL_SCHEMES):
        raise TelemetryError("--rerun-connect: URL must start with one of "
                             f"{', '.join(_URL_SCHEMES)}, got {url!r} (e.g. rerun+http://127.0.0.1:9876/proxy)")
    if not url.rstrip("/").endswith("/proxy"):
        raise TelemetryError(f"--rerun-connect: URL path must be /proxy, got {url!r}")


def _viewer_executable() -> str | None:
    """The viewer binary shipped with rerun-sdk, else `rerun` on PATH."""
    try:
        import rerun_cli
        bundled = Path(rerun_cli.__file__).with_name("rerun")
        if bundled.is_file() and os.access(bundled, os.X_OK):
            return str(bundled)
    except ImportError:
        pass
    return shutil.which("rerun")


def _display_problem() -> str | None:
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    return None


class Telemetry:
    """Rerun telemetry of the control loop; see the module docstring."""

    def __init__(self, robot: RobotConfig, sinks: TelemetrySinks, *, rate_hz: float,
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
        self._jobs: collections.deque[tuple[str, list[rr.TimeColumn],
                                            Callable[[], Iterable[rr.ComponentColumn]]]] = \
            collections.deque()
        self.warnings: list[str] = []
        self.server_uri: str | None = None
        self.dropped = 0
        self.rows_sent = 0
        self.scene_rows_sent = 0
        self.batches = 0

        self._cap = buffer_cycles
        self._buf = np.zeros((buffer_cycles, N_COLUMNS))
        self._views = [(row, row[_DES], row[_EST], row[_TRU], row[_UCMD], row[_UMEAS],
                        row[_LEN], row[_SLIDE]) for row in self._buf]
        self._head = 0       # rows written (producer)
        self._tail = 0       # rows taken (consumer)
        self._cycle = 0      # log_cycle calls, dropped included
        self._closed = False
        self._events: collections.deque[tuple[float, int, str, str, str]] = collections.deque()
        self._last_state: float | None = None
        self._truth_box_sent = False
        self._anchors = np.array(robot.base_anchors, dtype=float)
        self._cable_points = np.array(robot.cable_points, dtype=float)
        self._t_min = np.array(robot.tension_min, dtype=float)
        self._t_max = np.array(robot.tension_max, dtype=float)
        self._box = sc.platform_box(robot, box_height)

        self._rec: rr.RecordingStream | None = None
        sink_list = self._make_sinks(sinks)
        self.enabled = bool(sink_list)
        if not self.enabled:
            self._thread: threading.Thread | None = None
            return
        self._rec = rr.RecordingStream(application_id)
        self._rec.set_sinks(*sink_list, default_blueprint=build_blueprint())
        if recording_name:
            self._rec.send_recording_name(recording_name)
        self._send_static()
        self._warm_up()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cdrpr-telemetry", daemon=True)
        self._thread.start()

    # --- sinks ------------------------------------------------------------------------------

    def _warn(self, message: str) -> None:
        self.warnings.append(message)
        log.warning(message)

    def _make_sinks(self, sinks: TelemetrySinks) -> list[object]:
        out: list[object] = []
        serve_port: int | None = None
        if sinks.save is not None:
            path = Path(sinks.save)
            if not path.parent.is_dir():
                raise TelemetryError(f"--rerun-save: directory {str(path.parent)!r} does not "
                                     "exist")
            if path.is_dir():
                raise TelemetryError(f"--rerun-save: {str(path)!r} is a directory, give a "
                                     "file name")
            out.append(rr.FileSink(path))
        if sinks.serve is not None:
            host, serve_port = parse_serve_address(sinks.serve)
            _check_port_free(host, serve_port, "--rerun-serve")
            server = rr.GrpcServerSink(bind_ip=host, port=serve_port)
            self.server_uri = server.uri
            out.append(server)
        urls: list[str] = []
        if sinks.connect is not None:
            _check_url(sinks.connect)
            urls.append(sinks.connect)
        if sinks.spawn:
            url = self._spawn_viewer(avoid_port=serve_port)
            if url is not None and url not in urls:
                urls.append(url)
        for url in urls:
            try:
                out.append(rr.GrpcSink(url))
            except RuntimeError as exc:
                raise TelemetryError(f"--rerun-connect: {exc}") from None
        if sinks.any and not out:
            self._warn("telemetry: no sink could be opened; telemetry is off for this run")
        return out

    def _spawn_viewer(self, avoid_port: int | None) -> str | None:
        problem = _display_problem()
        exe = _viewer_executable()
        if problem is None and exe is None:
            problem = "no viewer binary (rerun-sdk's `rerun` not found)"
        if problem is not None:
            self._warn(f"--rerun-spawn: {problem}; not spawning a viewer. Save the run with "
                       "--rerun-save FILE.rrd or serve it with --rerun-serve and view it "
                       "elsewhere (docs/telemetry.md)")
            return None
        port = DEFAULT_GRPC_PORT + 1 if avoid_port == DEFAULT_GRPC_PORT else DEFAULT_GRPC_PORT
        try:
            rr.spawn(port=port, connect=False, executable_path=exe,
                     recording=rr.RecordingStream("cdrpr-spawn"))
        except Exception as exc:
            self._warn(f"--rerun-spawn: the viewer did not start ({exc}); continuing without it")
            return None
        return f"rerun+http://127.0.0.1:{port}/proxy"

    # --- hot path ---------------------------------------------------------------------------

    def log_cycle(self, t: float, desired: np.ndarray, estimate: np.ndarray,
                  truth: np.ndarray | None, tensions_cmd: np.ndarray, tensions_meas: np.ndarray,
                  lengths: np.ndarray, sliding: np.ndarray, compute_us: float, jitter_us: float,
                  state: int) -> None:
        """Copy one cycle into the ring (no rerun call, never blocks). A full ring, a closed
        or disabled telemetry drops the sample and counts it in `dropped`."""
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
                row[_HAS_TRUTH] = 0.0
            else:
                v_tru[...] = truth
                row[_HAS_TRUTH] = 1.0
            v_ucmd[...] = tensions_cmd
            v_umeas[...] = tensions_meas
            v_len[...] = lengths
            v_slide[...] = sliding
            row[_T] = t
            row[_CYCLE] = cycle
            row[_COMPUTE] = compute_us
            row[_JITTER] = jitter_us
            row[_STATE] = state
        except (ValueError, TypeError):
            self._raise_bad_input(t, desired, estimate, truth, tensions_cmd, tensions_meas,
                                  lengths, sliding, compute_us, jitter_us, state)
            raise
        self._head = head + 1

    @staticmethod
    def _raise_bad_input(t: object, *args: object) -> None:
        arrays = dict(zip((name for name, _, _ in _FIELDS), args[:7], strict=True))
        for name, _, n in _FIELDS:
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
        if self._rec is None:
            return
        codes = sorted(names)
        self._rec.log(sc.STATE, rr.StateConfiguration(
            values=[str(c) for c in codes], labels=[names[c] for c in codes]), static=True)

    # --- background thread ------------------------------------------------------------------

    def _run(self) -> None:
        stopping = False
        while not stopping:
            stopping = self._stop.wait(self.drain_interval)
            try:
                self._drain_once(paced=self.pace and not stopping)
            except Exception as exc:  # telemetry must never take the loop down
                self._jobs.clear()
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
        batch = self._take()
        if len(batch):
            self._queue_batch(batch)
        if self._events:
            self._queue_events()
        window_end = 0.0
        while self._jobs:
            if paced and time.perf_counter() > window_end:
                self._await_cycle()
                window_end = time.perf_counter() + self.pace_budget
            path, idx, make_columns = self._jobs.popleft()
            assert self._rec is not None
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

    def _emit(self, path: str, idx: list[rr.TimeColumn],
              make_columns: Callable[[], Iterable[rr.ComponentColumn]]) -> None:
        self._jobs.append((path, idx, make_columns))

    def _queue_events(self) -> None:
        events = []
        while self._events:
            events.append(self._events.popleft())
        self._emit(sc.EVENTS, self._index([e[0] for e in events], [e[1] for e in events]),
                   lambda: rr.TextLog.columns(text=[f"{e[2]}: {e[3]}" for e in events],
                                              level=[e[4] for e in events]))

    @staticmethod
    def _index(t: object, cycle: object) -> list[rr.TimeColumn]:
        return [rr.TimeColumn("time", duration=np.asarray(t, dtype=float)),
                rr.TimeColumn("cycle", sequence=np.asarray(cycle, dtype=np.int64))]

    def _scalars(self, path: str, idx: list[rr.TimeColumn], values: np.ndarray,
                 keep: np.ndarray | None = None) -> None:
        """One `send_columns` job: row i of ``values`` (n, k) is one row of k instances;
        with ``keep`` (n, k) bool, only the kept instances (a prefix of each row)."""
        if keep is None:
            self._emit(path, idx, lambda: rr.Scalars.columns(scalars=values))
        else:
            self._emit(path, idx, lambda: rr.Scalars.columns(scalars=values[keep]).partition(
                keep.sum(axis=1)))

    def _with_truth(self, path: str, idx: list[rr.TimeColumn], values: np.ndarray,
                    has_truth: np.ndarray, n_base: int) -> None:
        """Rows of [base instances, truth instances]; truth only where the row has one."""
        if has_truth.all():
            self._scalars(path, idx, values)
        elif not has_truth.any():
            self._scalars(path, idx, values[:, :n_base])
        else:
            keep = np.ones(values.shape, dtype=bool)
            keep[:, n_base:] = has_truth[:, None]
            self._scalars(path, idx, values, keep)

    def _queue_batch(self, b: np.ndarray) -> None:
        """Queue one batch: one `send_columns` job per entity."""
        n = len(b)
        t, cycle = b[:, _T], b[:, _CYCLE].astype(np.int64)
        idx = self._index(t, cycle)
        has_truth = b[:, _HAS_TRUTH] > 0.5
        deg = 180.0 / math.pi
        for k, axis in enumerate(sc.AXES):
            scale = 1.0 if k < 3 else deg
            three = np.stack([b[:, _DES][:, k], b[:, _EST][:, k], b[:, _TRU][:, k]], axis=1)
            self._with_truth(sc.pose_series(axis), idx, three * scale, has_truth, 2)
        for path, part, scale in ((sc.ERROR_POSITION, slice(0, 3), 1e3),
                                  (sc.ERROR_ANGLE, slice(3, 6), deg)):
            d = b[:, _DES][:, part]
            e_est = b[:, _EST][:, part] - d
            e_tru = b[:, _TRU][:, part] - d
            if part.start == 3:
                e_est, e_tru = sc.wrap_angle(e_est), sc.wrap_angle(e_tru)
            self._with_truth(path, idx, np.hstack([e_est, e_tru]) * scale, has_truth, 3)
        tension = np.empty((n, 16 + self._limits.size))
        tension[:, :8] = b[:, _UCMD]
        tension[:, 8:16] = b[:, _UMEAS]
        tension[:, 16:] = self._limits
        self._scalars(sc.TENSION, idx, tension)
        self._scalars(sc.CABLE_LENGTH, idx, b[:, _LEN])
        self._scalars(sc.SLIDING, idx, b[:, _SLIDE])
        self._scalars(sc.TIMING, idx, b[:, _COMPUTE:_JITTER + 1])
        self._scalars(sc.STATE_CODE, idx, b[:, _STATE])
        self._queue_state_changes(b)
        self._scalars(sc.DROPPED, self._index(t[-1:], cycle[-1:]),
                      np.array([float(self.dropped)]))
        self._queue_scene(b)
        self.rows_sent += n
        self.batches += 1

    def _queue_state_changes(self, b: np.ndarray) -> None:
        state = b[:, _STATE]
        prev = np.empty_like(state)
        prev[0] = np.nan if self._last_state is None else self._last_state
        prev[1:] = state[:-1]
        changed = state != prev
        self._last_state = float(state[-1])
        if changed.any():
            rows = b[changed]
            labels = [str(int(s)) for s in rows[:, _STATE]]
            self._emit(sc.STATE, self._index(rows[:, _T], rows[:, _CYCLE].astype(np.int64)),
                       lambda: rr.StateChange.columns(state=labels))

    def _queue_transform(self, source: str, rows: np.ndarray, cols: slice) -> None:
        pose = rows[:, cols]
        idx = self._index(rows[:, _T], rows[:, _CYCLE].astype(np.int64))
        q = sc.quaternions_xyzw(pose[:, 3:])
        self._emit(sc.POSE_FRAME[source], idx,
                   lambda: rr.Transform3D.columns(translation=pose[:, :3], quaternion=q))

    def _queue_scene(self, b: np.ndarray) -> None:
        rows = b[b[:, _CYCLE].astype(np.int64) % self.scene_every == 0]
        if not len(rows):
            return
        n = len(rows)
        self._queue_transform("estimate", rows, _EST)
        self._queue_transform("desired", rows, _DES)
        truth_rows = rows[:, _HAS_TRUTH] > 0.5
        if truth_rows.any():
            if not self._truth_box_sent:
                self._log_box("truth")
                self._truth_box_sent = True
            self._queue_transform("truth", rows[truth_rows], _TRU)
        seg = sc.cable_segments(self._anchors, self._cable_points, rows[:, _EST])
        meas, cmd = rows[:, _UMEAS], rows[:, _UCMD]
        colors = sc.tension_colors(np.where(np.isfinite(meas), meas, cmd), self._t_min,
                                   self._t_max)
        m = seg.shape[1]
        self._emit(sc.CABLES, self._index(rows[:, _T], rows[:, _CYCLE].astype(np.int64)),
                   lambda: rr.LineStrips3D.columns(
                       strips=seg.reshape(n * m, 2, 3),
                       colors=colors.reshape(n * m, 4)).partition([m] * n))
        self.scene_rows_sent += n

    # --- static data ------------------------------------------------------------------------

    def _log_box(self, source: str) -> None:
        assert self._rec is not None
        fill = (rr.components.FillMode.MajorWireframe if source == "truth"
                else rr.components.FillMode.Solid)
        self._rec.log(sc.BOX[source], rr.Boxes3D(
            half_sizes=[self._box.half_size], centers=[self._box.center],
            colors=[sc.BOX_COLORS[source]], fill_mode=fill, radii=0.002,
            labels=[source] if source != "estimate" else None), static=True)

    def _send_static(self) -> None:
        rec = self._rec
        assert rec is not None
        robot = self.robot
        lo, hi = self._t_min, self._t_max
        if np.all(lo == lo[0]) and np.all(hi == hi[0]):
            self._limits = np.array([lo[0], hi[0]])
            limit_names = ["min", "max"]
        else:
            self._limits = np.concatenate([lo, hi])
            limit_names = [f"min {i + 1}" for i in range(lo.size)] + \
                          [f"max {i + 1}" for i in range(hi.size)]
        rec.log(sc.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(sc.ANCHORS, rr.Points3D(
            self._anchors, radii=0.012, colors=[sc.ANCHOR_COLOR],
            labels=[f"B{i + 1}" for i in range(len(self._anchors))]), static=True)
        self._log_box("estimate")
        self._log_box("desired")
        rec.log(sc.CABLES, rr.LineStrips3D.from_fields(radii=[0.003]), static=True)
        for axis in sc.AXES:
            rec.log(sc.pose_series(axis), rr.SeriesLines(
                names=list(sc.POSE_SOURCES),
                colors=[sc.SOURCE_COLORS[source] for source in sc.POSE_SOURCES],
                widths=[1.5, 1.0, 1.0]), static=True)
        n_cables = robot.base_anchors.shape[0]
        for path, axes in ((sc.ERROR_POSITION, ("x", "y", "z")),
                           (sc.ERROR_ANGLE, ("rx", "ry", "rz"))):
            rec.log(path, rr.SeriesLines(
                names=[f"estimate {a}" for a in axes] + [f"true {a}" for a in axes]),
                static=True)
        cable_colors = [sc.CABLE_PALETTE[i % len(sc.CABLE_PALETTE)] for i in range(n_cables)]
        rec.log(sc.TENSION, rr.SeriesLines(
            names=[f"cmd {i + 1}" for i in range(n_cables)]
            + [f"meas {i + 1}" for i in range(n_cables)] + limit_names,
            colors=cable_colors * 2 + [(0, 0, 0, 255)] * len(limit_names),
            widths=[1.0] * n_cables + [2.0] * n_cables + [2.5] * len(limit_names)), static=True)
        rec.log(sc.CABLE_LENGTH, rr.SeriesLines(
            names=[f"cable {i + 1}" for i in range(n_cables)], colors=cable_colors), static=True)
        rec.log(sc.SLIDING, rr.SeriesLines(names=[f"S {a}" for a in sc.AXES]), static=True)
        rec.log(sc.TIMING, rr.SeriesLines(names=["compute", "period jitter"]), static=True)
        rec.log(sc.STATE_CODE, rr.SeriesLines(names=["state code"]), static=True)
        rec.log(sc.DROPPED, rr.SeriesLines(names=["dropped samples"]), static=True)

    def _warm_up(self) -> None:
        """Build one column of every kind the sender uses, unsent: the SDK's first-use work
        (lazy imports, ~10–70 ms holding the GIL) happens now, not while the loop runs."""
        two = np.zeros((2, 3))
        idx = self._index([0.0, 0.0], [0, 0])
        rr.Scalars.columns(scalars=two)
        rr.Scalars.columns(scalars=two.ravel()).partition([3, 3])
        rr.Transform3D.columns(translation=two, quaternion=[[0.0, 0.0, 0.0, 1.0]] * 2)
        rr.LineStrips3D.columns(strips=np.zeros((2, 2, 3)),
                                colors=np.zeros((2, 4), dtype=np.uint8)).partition([1, 1])
        rr.TextLog.columns(text=["", ""], level=["INFO", "INFO"])
        rr.StateChange.columns(state=["0", "0"])
        sc.cable_segments(self._anchors, self._cable_points, np.zeros((1, 6)))
        sc.tension_colors(self._t_min, self._t_min, self._t_max)
        del idx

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

    def wait_drained(self, timeout: float = 5.0) -> bool:
        """Block (not for the loop!) until the sender has taken every row; False on timeout."""
        deadline = time.monotonic() + timeout
        while self.pending and time.monotonic() < deadline:
            time.sleep(0.005)
        return not self.pending
