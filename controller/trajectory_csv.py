"""User trajectories from CSV: header exactly ``t,x,y,z,rx,ry,rz`` (s, m, rad), one pose a row.

Rules (each violation raises `TrajectoryError` naming the file, line and column):

* the first line is exactly the header (surrounding spaces and a UTF-8 BOM are tolerated);
* every row has 7 finite numbers; blank lines are skipped;
* t starts at 0 and increases; at least 2 rows;
* a row may repeat the time of the row before it (not of the first row, at most two rows a
  time): a step, the reference jumps there from the first pose to the second, at rest on both
  sides (as ``heave-step``; `cdrpr trajectory heave-step --export` writes its step so).

Interpolation: a cubic spline per axis with clamped ends (zero rate at the first and last row,
and on both sides of a step), so the pose is C² between the rows and passes exactly through
them, and the rate is continuous into and out of the file. The acceleration may step at the
first and the last row (a clamped cubic has a non-zero end curvature); before the first row the
reference is the start-up blend (`make_trajectory`), after the last it holds the last pose.
A file that ends (or starts) while moving must stop dead at its last row: the check before
start refuses that with `refusal_hint`, which names the last rows' speed and what to add.
"""

from __future__ import annotations

import bisect
import itertools
import math
from pathlib import Path

import numpy as np
from cdrpr.controller.trajectory import (
    BLEND_MAX_ACC,
    BLEND_MAX_ANG_ACC,
    BLEND_S,
    Trajectory,
    TrajectoryError,
)
from scipy.interpolate import CubicSpline

HEADER: tuple[str, ...] = ("t", "x", "y", "z", "rx", "ry", "rz")
MIN_ROWS = 2
_T0_TOLERANCE_S = 1e-9
_MOVING = 1e-3        # m/s, rad/s: slower than this between the end rows is at rest
_MJ_PEAK_ACC = 1.875  # a minimum-jerk stop from speed v in T peaks at 1.875·v/T


def parse_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(t (N,), poses (N, 6)) from a trajectory CSV file, validated."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise TrajectoryError(f"{p}: cannot read trajectory file ({exc.strerror or exc})"
                              ) from exc
    except UnicodeDecodeError as exc:
        raise TrajectoryError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})"
                              ) from exc
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise TrajectoryError(f"{p}: line 1: missing header, expected "
                              f"'{','.join(HEADER)}'")
    fields = [f.strip() for f in lines[0].split(",")]
    for col, want in enumerate(HEADER, start=1):
        got = fields[col - 1] if col <= len(fields) else None
        if got != want:
            shown = "nothing" if got is None else repr(got)
            raise TrajectoryError(f"{p}: line 1, column {col}: header must be exactly "
                                  f"'{','.join(HEADER)}', got {shown} where {want!r} belongs")
    if len(fields) > len(HEADER):
        raise TrajectoryError(f"{p}: line 1, column {len(HEADER) + 1}: header must be exactly "
                              f"'{','.join(HEADER)}', got the extra column {fields[7]!r}")

    rows: list[list[float]] = []
    last_line = 1
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        last_line = lineno
        cells = line.split(",")
        if len(cells) != len(HEADER):
            col = min(len(cells) + 1, len(HEADER) + 1)
            raise TrajectoryError(f"{p}: line {lineno}, column {col}: expected "
                                  f"{len(HEADER)} values ({','.join(HEADER)}), "
                                  f"got {len(cells)}")
        row = []
        for col, (cell, label) in enumerate(zip(cells, HEADER, strict=True), start=1):
            where = f"{p}: line {lineno}, column {col} ({label})"
            s = cell.strip()
            try:
                v = float(s)
            except ValueError:
                raise TrajectoryError(f"{where}: not a number: {s!r}") from None
            if not math.isfinite(v):
                raise TrajectoryError(f"{where}: must be finite, got {s!r}")
            row.append(v)
        if rows:
            if row[0] < rows[-1][0]:
                raise TrajectoryError(f"{p}: line {lineno}, column 1 (t): time must increase "
                                      f"strictly, got {row[0]:g} s after {rows[-1][0]:g} s")
            if row[0] == rows[-1][0] and (len(rows) == 1 or rows[-2][0] == row[0]):
                what = ("the first row's" if len(rows) == 1 else "two rows'")
                raise TrajectoryError(f"{p}: line {lineno}, column 1 (t): time must increase "
                                      f"strictly, got {row[0]:g} s again after {what} time (a "
                                      "repeated time is a step: two rows, after the first row)")
        elif abs(row[0]) > _T0_TOLERANCE_S:
            raise TrajectoryError(f"{p}: line {lineno}, column 1 (t): the first row must be at "
                                  f"t = 0 s, got {row[0]:g} s")
        rows.append(row)
    if len(rows) < MIN_ROWS:
        raise TrajectoryError(f"{p}: line {last_line}, column 1 (t): need at least "
                              f"{MIN_ROWS} data rows, the file ends after {len(rows)}")
    data = np.array(rows)
    return data[:, 0], data[:, 1:]


class SplineTrajectory(Trajectory):
    """Clamped cubic splines through ``poses`` at ``times`` (times[0] = 0), one per stretch
    between steps (a repeated time), preceded by the start-up blend from ``start_pose`` to the
    first row."""

    def __init__(self, name: str, times: np.ndarray, poses: np.ndarray,
                 start_pose: np.ndarray | None = None, *, blend_s: float = BLEND_S) -> None:
        times = np.asarray(times, dtype=float)
        poses = np.asarray(poses, dtype=float)
        if start_pose is None:
            start_pose = poses[0]
        super().__init__(name, start_pose, poses[0], blend_s)
        self.times = times.copy()
        self.poses = poses.copy()
        self.times.setflags(write=False)
        self.poses.setflags(write=False)
        self.motion_s = float(times[-1])
        self.duration = self.blend_duration + self.motion_s
        self.check_horizon = self.duration
        steps = np.flatnonzero(np.diff(times) == 0.0) + 1     # row k repeats row k-1's time
        jumps = poses[steps] - poses[steps - 1]
        if steps.size:
            self.jump_m = float(np.linalg.norm(jumps[:, :3], axis=1).max())
            self.jump_rad = float(np.abs(jumps[:, 3:]).max())
        self.step_times = tuple(float(times[k]) for k in steps)
        # (n_intervals, 4, 6): per interval between neighbouring rows, (c3, c2, c1, c0) of
        # each axis; a step's zero-length interval is never evaluated (a knot search that
        # lands on a repeated time takes the later row)
        coef = np.zeros((len(times) - 1, 4, 6))
        bounds = [0, *steps.tolist(), len(times)]
        for a, b in itertools.pairwise(bounds):
            if b - a >= 2:
                spline = CubicSpline(times[a:b], poses[a:b], axis=0, bc_type="clamped")
                coef[a:b - 1] = spline.c.transpose(1, 0, 2)
            if b < len(times):   # the step interval: the pose after it, at rest
                coef[b - 1, 3] = poses[b]
        self._coef_arr = coef
        # Hot path: plain Python floats, coefficients per interval as 6 (c3, c2, c1, c0).
        self._knots = [float(v) for v in times]
        self._coef = [[tuple(float(v) for v in coef[i, :, k]) for k in range(6)]
                      for i in range(coef.shape[0])]
        self._last = self.poses[-1].copy()
        self._n_int = coef.shape[0]

    def _motion_into(self, tau: float, pos: np.ndarray, vel: np.ndarray,
                     acc: np.ndarray) -> None:
        if tau >= self.motion_s:
            pos[:] = self._last
            vel.fill(0.0)
            acc.fill(0.0)
            return
        knots = self._knots
        i = bisect.bisect_right(knots, tau) - 1
        if i < 0:
            i = 0
        elif i >= self._n_int:
            i = self._n_int - 1
        dt = tau - knots[i]
        for k, (c3, c2, c1, c0) in enumerate(self._coef[i]):
            pos[k] = ((c3 * dt + c2) * dt + c1) * dt + c0
            vel[k] = (3.0 * c3 * dt + 2.0 * c2) * dt + c1
            acc[k] = 6.0 * c3 * dt + 2.0 * c2

    def _motion_many(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        end = tau >= self.motion_s
        t = np.clip(tau, 0.0, self.motion_s)
        i = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self._n_int - 1)
        c = self._coef_arr[i]                       # (N, 4, 6)
        dt = (t - self.times[i])[:, None]
        pos = ((c[:, 0] * dt + c[:, 1]) * dt + c[:, 2]) * dt + c[:, 3]
        vel = (3.0 * c[:, 0] * dt + 2.0 * c[:, 1]) * dt + c[:, 2]
        acc = 6.0 * c[:, 0] * dt + 2.0 * c[:, 1]
        pos[end] = self._last
        vel[end] = 0.0
        acc[end] = 0.0
        return pos, vel, acc

    def jump_times(self) -> tuple[float, ...]:
        return tuple(self.blend_duration + t for t in self.step_times)

    def key_poses(self) -> list[tuple[str, np.ndarray]]:
        return [(f"its row at t = {t:g} s", p) for t, p in zip(self.times.tolist(), self.poses,
                                                              strict=True)]

    def refusal_hint(self, t: float) -> str:
        """A file that ends (or starts) while moving: the clamped spline stops it dead within
        its last (first) interval, and rings over the next. Names the speed between the last
        (first) two rows and what to add."""
        tau = t - self.blend_duration
        times, poses = self.times, self.poses
        near = min(2, len(times) - 1)
        if tau >= times[-1 - near] and times[-1] > times[-2]:
            a, b, where = -2, -1, "ends"
        elif 0.0 <= tau <= times[near] and times[1] > times[0]:
            a, b, where = 0, 1, "starts"
        else:
            return ""
        dt = times[b] - times[a]
        speed = float(np.linalg.norm(poses[b, :3] - poses[a, :3])) / dt
        rate = float(np.abs(poses[b, 3:] - poses[a, 3:]).max()) / dt
        if speed < _MOVING and rate < _MOVING:
            return ""
        stop = max(_MJ_PEAK_ACC * speed / BLEND_MAX_ACC, _MJ_PEAK_ACC * rate / BLEND_MAX_ANG_ACC)
        rows = f"t = {times[a]:g} → {times[b]:g} s"
        add = ("add rows after the last one that slow the motion to rest" if where == "ends"
               else "begin the file at rest and add rows that speed up to the motion")
        moving = " and ".join(([f"{speed:.3f} m/s"] if speed >= _MOVING else [])
                              + ([f"{rate:.3f} rad/s"] if rate >= _MOVING else []))
        return (f"; the file {where} while moving ({moving} between its rows at {rows}) and "
                f"the reference must be at rest there: {add} over at least {stop:.1f} s "
                f"(≤ {BLEND_MAX_ACC:g} m/s², {BLEND_MAX_ANG_ACC:g} rad/s²)")


def load_csv_trajectory(path: str | Path) -> SplineTrajectory:
    """The CSV trajectory at ``path`` from its first row at t = 0 (no blend)."""
    times, poses = parse_csv(path)
    return SplineTrajectory(Path(path).name, times, poses)


def csv_trajectory(path: str | Path, start_pose: np.ndarray, *,
                   blend_s: float = BLEND_S) -> SplineTrajectory:
    """The CSV trajectory at ``path``, after a C² blend from ``start_pose`` to its first row."""
    times, poses = parse_csv(path)
    return SplineTrajectory(Path(path).name, times, poses, start_pose, blend_s=blend_s)
