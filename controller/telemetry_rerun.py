"""The Rerun encoding of the telemetry: ring rows → `send_columns` jobs, and the static scene.

A batch of ring rows (the layout below, one row per control cycle) becomes one job per entity
on the timelines ``time`` (duration, the cycle's t) and ``cycle`` (sequence): pose series
(desired, estimate, truth), pose errors, tensions with their limits, cable lengths, sliding
surface, timing, the state code and its changes, dropped samples; and the 3D scene (anchors,
end-effector box, cables coloured by tension, desired pose as a ghost, true pose) decimated to
every ``scene_every``-th cycle. A job is ``(path, index, make_columns)``: the columns are built
when the sender runs the job (controller/telemetry.py paces them into the loop's idle time).
Entity paths, colours and the scene geometry are controller/telemetry_scene.py's.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import rerun as rr
from cdrpr.config.robot import RobotConfig
from cdrpr.controller import telemetry_scene as sc

# Ring buffer columns (float64): one control cycle per row; the per-cable blocks come last
# (`RowLayout`), m columns each.
T_COL, CYCLE_COL = 0, 1
DES = slice(2, 8)
EST = slice(8, 14)
TRU = slice(14, 20)
HAS_TRUTH = 20
SLIDE = slice(21, 27)
COMPUTE, JITTER, STATE = 27, 28, 29
PER_CABLE = 30
NEVER_CYCLES = float(1 << 59)     # a heartbeat age at least this: never heard


@dataclass(frozen=True)
class RowLayout:
    """The per-cable columns of a row for m cables (commanded, measured tensions, lengths),
    then the devices': each drive's torque actual (N·m) and CiA 402 state, each of the 3m
    nodes' (a drive, an encoder and a load cell per cable, in the snapshot's heartbeat_nodes
    order) heartbeat NMT state and age (cycles); NaN where unknown."""

    m: int
    ucmd: slice
    umeas: slice
    length: slice
    width: int
    fields: tuple[tuple[str, slice, int], ...]
    torque: slice
    drive_state: slice
    hb_state: slice
    hb_age: slice


def row_layout(m: int) -> RowLayout:
    ucmd = slice(PER_CABLE, PER_CABLE + m)
    umeas = slice(PER_CABLE + m, PER_CABLE + 2 * m)
    length = slice(PER_CABLE + 2 * m, PER_CABLE + 3 * m)
    fields = (("desired", DES, 6), ("estimate", EST, 6), ("truth", TRU, 6),
              ("tensions_cmd", ucmd, m), ("tensions_meas", umeas, m), ("lengths", length, m),
              ("sliding", SLIDE, 6))
    dev = PER_CABLE + 3 * m
    return RowLayout(m, ucmd, umeas, length, dev + 8 * m, fields, slice(dev, dev + m),
                     slice(dev + m, dev + 2 * m), slice(dev + 2 * m, dev + 5 * m),
                     slice(dev + 5 * m, dev + 8 * m))


Job = tuple[str, list[rr.TimeColumn], Callable[[], Iterable[rr.ComponentColumn]]]


def time_index(t: object, cycle: object) -> list[rr.TimeColumn]:
    """The two timelines of a set of rows."""
    return [rr.TimeColumn("time", duration=np.asarray(t, dtype=float)),
            rr.TimeColumn("cycle", sequence=np.asarray(cycle, dtype=np.int64))]


class RerunEncoding:
    """Rows → jobs for one robot on one recording (see the module docstring)."""

    def __init__(self, robot: RobotConfig, rec: rr.RecordingStream, *, scene_every: int,
                 box_height: float | None = None, rate_hz: float = 200.0) -> None:
        self.robot = robot
        self.rate_hz = rate_hz
        self.rec = rec
        self.scene_every = scene_every
        self.layout = row_layout(robot.n_cables)
        self.jobs: collections.deque[Job] = collections.deque()   # `queue_*` → the sender
        self._last_state: float | None = None
        self._truth_box_sent = False
        self._anchors = np.array(robot.base_anchors, dtype=float)
        self._cable_points = np.array(robot.cable_points, dtype=float)
        self._t_min = np.array(robot.tension_min, dtype=float)
        self._t_max = np.array(robot.tension_max, dtype=float)
        self._box = sc.platform_box(robot, box_height)
        self._radii = sc.scene_radii(robot)   # in proportion to the frame's span
        lo, hi = self._t_min, self._t_max
        if np.all(lo == lo[0]) and np.all(hi == hi[0]):
            self._limits = np.array([lo[0], hi[0]])
            self._limit_names = ["min", "max"]
        else:
            self._limits = np.concatenate([lo, hi])
            self._limit_names = [f"min {i + 1}" for i in range(lo.size)] + \
                                [f"max {i + 1}" for i in range(hi.size)]

    # --- per batch --------------------------------------------------------------------------

    def _emit(self, path: str, idx: list[rr.TimeColumn],
              make_columns: Callable[[], Iterable[rr.ComponentColumn]]) -> None:
        self.jobs.append((path, idx, make_columns))

    def queue_events(self, events: list[tuple[float, int, str, str, str]]) -> None:
        """Supervisor events ``(t, cycle, kind, detail, level)`` as one TextLog job."""
        self._emit(sc.EVENTS, time_index([e[0] for e in events], [e[1] for e in events]),
                   lambda: rr.TextLog.columns(text=[f"{e[2]}: {e[3]}" for e in events],
                                              level=[e[4] for e in events]))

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

    def queue_batch(self, b: np.ndarray, dropped: int) -> int:
        """Queue one batch of rows: one job per entity. Returns the scene rows queued."""
        n = len(b)
        t, cycle = b[:, T_COL], b[:, CYCLE_COL].astype(np.int64)
        idx = time_index(t, cycle)
        has_truth = b[:, HAS_TRUTH] > 0.5
        deg = 180.0 / math.pi
        for k, axis in enumerate(sc.AXES):
            scale = 1.0 if k < 3 else deg
            three = np.stack([b[:, DES][:, k], b[:, EST][:, k], b[:, TRU][:, k]], axis=1)
            self._with_truth(sc.pose_series(axis), idx, three * scale, has_truth, 2)
        for path, part, scale in ((sc.ERROR_POSITION, slice(0, 3), 1e3),
                                  (sc.ERROR_ANGLE, slice(3, 6), deg)):
            d = b[:, DES][:, part]
            e_est = b[:, EST][:, part] - d
            e_tru = b[:, TRU][:, part] - d
            if part.start == 3:
                e_est, e_tru = sc.wrap_angle(e_est), sc.wrap_angle(e_tru)
            self._with_truth(path, idx, np.hstack([e_est, e_tru]) * scale, has_truth, 3)
        lay = self.layout
        m = lay.m
        tension = np.empty((n, 2 * m + self._limits.size))
        tension[:, :m] = b[:, lay.ucmd]
        tension[:, m:2 * m] = b[:, lay.umeas]
        tension[:, 2 * m:] = self._limits
        self._scalars(sc.TENSION, idx, tension)
        self._scalars(sc.CABLE_LENGTH, idx, b[:, lay.length])
        self._scalars(sc.SLIDING, idx, b[:, SLIDE])
        self._scalars(sc.TIMING, idx, b[:, COMPUTE:JITTER + 1])
        self._scalars(sc.STATE_CODE, idx, b[:, STATE])
        self._queue_state_changes(b)
        self._queue_devices(b, idx)
        self._scalars(sc.DROPPED, time_index(t[-1:], cycle[-1:]), np.array([float(dropped)]))
        return self._queue_scene(b)

    def _queue_devices(self, b: np.ndarray, idx: list[rr.TimeColumn]) -> None:
        """Drive torque actual and state, every node's heartbeat age (ms) and NMT state; rows
        without device data (a loop that gave none) are left out."""
        lay = self.layout
        known = np.isfinite(b[:, lay.hb_age]).any(axis=1)
        if not known.any():
            return
        if not known.all():
            b = b[known]
            idx = time_index(b[:, T_COL], b[:, CYCLE_COL].astype(np.int64))
        age = b[:, lay.hb_age]
        age_ms = np.where(age < NEVER_CYCLES, age * (1e3 / self.rate_hz), np.nan)
        self._scalars(sc.DRIVE_TORQUE, idx, b[:, lay.torque])
        self._scalars(sc.DRIVE_STATE, idx, b[:, lay.drive_state])
        self._scalars(sc.HEARTBEAT_AGE, idx, age_ms)
        self._scalars(sc.NMT_STATE, idx, b[:, lay.hb_state])

    def log_node_names(self, names: list[str]) -> None:
        """The node series' legends (the snapshot's heartbeat_nodes order)."""
        for path in (sc.HEARTBEAT_AGE, sc.NMT_STATE):
            self.rec.log(path, rr.SeriesLines(names=names), static=True)

    def _queue_state_changes(self, b: np.ndarray) -> None:
        state = b[:, STATE]
        prev = np.empty_like(state)
        prev[0] = np.nan if self._last_state is None else self._last_state
        prev[1:] = state[:-1]
        changed = state != prev
        self._last_state = float(state[-1])
        if changed.any():
            rows = b[changed]
            labels = [str(int(s)) for s in rows[:, STATE]]
            self._emit(sc.STATE, time_index(rows[:, T_COL], rows[:, CYCLE_COL].astype(np.int64)),
                       lambda: rr.StateChange.columns(state=labels))

    def _queue_transform(self, source: str, rows: np.ndarray, cols: slice) -> None:
        pose = rows[:, cols]
        idx = time_index(rows[:, T_COL], rows[:, CYCLE_COL].astype(np.int64))
        q = sc.quaternions_xyzw(pose[:, 3:])
        self._emit(sc.POSE_FRAME[source], idx,
                   lambda: rr.Transform3D.columns(translation=pose[:, :3], quaternion=q))

    def _queue_scene(self, b: np.ndarray) -> int:
        rows = b[b[:, CYCLE_COL].astype(np.int64) % self.scene_every == 0]
        if not len(rows):
            return 0
        n = len(rows)
        self._queue_transform("estimate", rows, EST)
        self._queue_transform("desired", rows, DES)
        truth_rows = rows[:, HAS_TRUTH] > 0.5
        if truth_rows.any():
            if not self._truth_box_sent:
                self._log_box("truth")
                self._truth_box_sent = True
            self._queue_transform("truth", rows[truth_rows], TRU)
        seg = sc.cable_segments(self._anchors, self._cable_points, rows[:, EST])
        meas, cmd = rows[:, self.layout.umeas], rows[:, self.layout.ucmd]
        colors = sc.tension_colors(np.where(np.isfinite(meas), meas, cmd), self._t_min,
                                   self._t_max)
        m = seg.shape[1]
        self._emit(sc.CABLES, time_index(rows[:, T_COL], rows[:, CYCLE_COL].astype(np.int64)),
                   lambda: rr.LineStrips3D.columns(
                       strips=seg.reshape(n * m, 2, 3),
                       colors=colors.reshape(n * m, 4)).partition([m] * n))
        return n

    # --- static data ------------------------------------------------------------------------

    def log_state_names(self, names: dict[int, str]) -> None:
        """The state timeline's legend: display labels of the supervisor's state codes."""
        codes = sorted(names)
        self.rec.log(sc.STATE, rr.StateConfiguration(
            values=[str(c) for c in codes], labels=[names[c] for c in codes]), static=True)

    def _log_box(self, source: str) -> None:
        fill = (rr.components.FillMode.MajorWireframe if source == "truth"
                else rr.components.FillMode.Solid)
        self.rec.log(sc.BOX[source], rr.Boxes3D(
            half_sizes=[self._box.half_size], centers=[self._box.center],
            colors=[sc.BOX_COLORS[source]], fill_mode=fill, radii=self._radii.box,
            labels=[source] if source != "estimate" else None), static=True)

    def send_static(self) -> None:
        """The scene and the series' names, colours and widths (once, before any row)."""
        rec = self.rec
        limit_names = self._limit_names
        rec.log(sc.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(sc.ANCHORS, rr.Points3D(
            self._anchors, radii=self._radii.anchor, colors=[sc.ANCHOR_COLOR],
            labels=[f"B{i + 1}" for i in range(len(self._anchors))]), static=True)
        self._log_box("estimate")
        self._log_box("desired")
        rec.log(sc.CABLES, rr.LineStrips3D.from_fields(radii=[self._radii.cable]), static=True)
        for axis in sc.AXES:
            rec.log(sc.pose_series(axis), rr.SeriesLines(
                names=list(sc.POSE_SOURCES),
                colors=[sc.SOURCE_COLORS[source] for source in sc.POSE_SOURCES],
                widths=[1.5, 1.0, 1.0]), static=True)
        n_cables = self.robot.base_anchors.shape[0]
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
        drives = [f"drive {i + 1}" for i in range(n_cables)]
        rec.log(sc.DRIVE_TORQUE, rr.SeriesLines(names=drives, colors=cable_colors),
                static=True)
        rec.log(sc.DRIVE_STATE, rr.SeriesLines(names=drives, colors=cable_colors),
                static=True)
        rec.log(sc.DROPPED, rr.SeriesLines(names=["dropped samples"]), static=True)

    def warm_up(self) -> None:
        """Build one column of every kind the sender uses, unsent: the SDK's first-use work
        (lazy imports, ~10–70 ms holding the GIL) happens now, not while the loop runs."""
        two = np.zeros((2, 3))
        time_index([0.0, 0.0], [0, 0])
        rr.Scalars.columns(scalars=two)
        rr.Scalars.columns(scalars=two.ravel()).partition([3, 3])
        rr.Transform3D.columns(translation=two, quaternion=[[0.0, 0.0, 0.0, 1.0]] * 2)
        rr.LineStrips3D.columns(strips=np.zeros((2, 2, 3)),
                                colors=np.zeros((2, 4), dtype=np.uint8)).partition([1, 1])
        rr.TextLog.columns(text=["", ""], level=["INFO", "INFO"])
        rr.StateChange.columns(state=["0", "0"])
        sc.cable_segments(self._anchors, self._cable_points, np.zeros((1, 6)))
        sc.tension_colors(self._t_min, self._t_min, self._t_max)
