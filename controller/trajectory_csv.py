"""User trajectories from CSV: header exactly ``t,x,y,z,rx,ry,rz`` (s, m, rad), one pose a row.

Rules (each violation raises `TrajectoryError` naming the file, line and column):

* the first line is exactly the header (surrounding spaces and a UTF-8 BOM are tolerated);
* every row has 7 finite numbers; blank lines are skipped;
* t starts at 0 and increases strictly; at least 2 rows.

Interpolation: a cubic spline per axis with clamped ends (zero rate at the first and last row),
so the pose is C² between the rows and passes exactly through them, and the rate is continuous
into and out of the file. The acceleration may step at the first and the last row (a clamped
cubic has a non-zero end curvature); before the first row the reference is the start-up blend
(`make_trajectory`), after the last it holds the last pose.
"""

from __future__ import annotations

import bisect
import math
from pathlib import Path

import numpy as np
from cdrpr.controller.trajectory import BLEND_S, Trajectory, TrajectoryError
from scipy.interpolate import CubicSpline

HEADER: tuple[str, ...] = ("t", "x", "y", "z", "rx", "ry", "rz")
MIN_ROWS = 2
_T0_TOLERANCE_S = 1e-9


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
            if row[0] <= rows[-1][0]:
                raise TrajectoryError(f"{p}: line {lineno}, column 1 (t): time must increase "
                                      f"strictly, got {row[0]:g} s after {rows[-1][0]:g} s")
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
    """A clamped cubic spline through ``poses`` at ``times`` (times[0] = 0), preceded by the
    start-up blend from ``start_pose`` to the first row."""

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
        self.spline = CubicSpline(times, poses, axis=0, bc_type="clamped")
        self._d1 = self.spline.derivative(1)
        self._d2 = self.spline.derivative(2)
        self.motion_s = float(times[-1])
        self.duration = self.blend_duration + self.motion_s
        self.check_horizon = self.duration
        # Hot path: plain Python floats, coefficients per interval as 6 (c3, c2, c1, c0).
        self._knots = [float(v) for v in times]
        c = self.spline.c   # (4, n-1, 6), highest power first
        self._coef = [[(float(c[0, i, k]), float(c[1, i, k]), float(c[2, i, k]),
                        float(c[3, i, k])) for k in range(6)] for i in range(c.shape[1])]
        self._last = self.poses[-1].copy()
        self._n_int = c.shape[1]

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
        pos, vel, acc = self.spline(t), self._d1(t), self._d2(t)
        vel[end] = 0.0
        acc[end] = 0.0
        return pos, vel, acc


def load_csv_trajectory(path: str | Path) -> SplineTrajectory:
    """The CSV trajectory at ``path`` from its first row at t = 0 (no blend)."""
    times, poses = parse_csv(path)
    return SplineTrajectory(Path(path).name, times, poses)


def csv_trajectory(path: str | Path, start_pose: np.ndarray, *,
                   blend_s: float = BLEND_S) -> SplineTrajectory:
    """The CSV trajectory at ``path``, after a C² blend from ``start_pose`` to its first row."""
    times, poses = parse_csv(path)
    return SplineTrajectory(Path(path).name, times, poses, start_pose, blend_s=blend_s)
