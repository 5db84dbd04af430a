"""The run report (`cdrpr run --report FILE.json`): tracking, tensions, timing, events, exit.

Tracking errors compare the desired pose with the emulator's true pose (``tracking``) and with
the FK estimate (``tracking_estimate``), over the cycles in which the supervisor was tracking,
starting ``settling_s`` after tracking began (the start-up blend is not judged). The position
error is the Euclidean distance; the angle error is the geodesic angle between the desired and
the actual orientation (not a per-axis Euler difference).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from cdrpr.controller.kinematics import rotation
from cdrpr.controller.loop import RunRecord
from cdrpr.controller.supervisor import State


def _angle_error(a: np.ndarray, b: np.ndarray) -> float:
    r = rotation(*a[3:]) @ rotation(*b[3:]).T
    c = max(-1.0, min(1.0, 0.5 * (float(np.trace(r)) - 1.0)))
    return math.acos(c)


def tracking_errors(desired: np.ndarray, actual: np.ndarray) -> dict[str, Any]:
    """RMS and max of the position (mm) and angle (deg) errors, and per-axis RMS."""
    if desired.shape[0] == 0:
        return {"samples": 0, "rms_position_mm": None, "max_position_mm": None,
                "rms_angle_deg": None, "max_angle_deg": None}
    pos = np.linalg.norm(desired[:, :3] - actual[:, :3], axis=1) * 1e3
    ang = np.degrees([_angle_error(d, a) for d, a in zip(desired, actual, strict=True)])
    diff = desired - actual
    axis_rms = np.sqrt(np.mean(diff * diff, axis=0))
    return {
        "samples": int(desired.shape[0]),
        "rms_position_mm": float(np.sqrt(np.mean(pos * pos))),
        "max_position_mm": float(pos.max()),
        "rms_angle_deg": float(np.sqrt(np.mean(ang * ang))),
        "max_angle_deg": float(ang.max()),
        "rms_per_axis": {
            "x_mm": float(axis_rms[0] * 1e3), "y_mm": float(axis_rms[1] * 1e3),
            "z_mm": float(axis_rms[2] * 1e3), "rx_deg": math.degrees(axis_rms[3]),
            "ry_deg": math.degrees(axis_rms[4]), "rz_deg": math.degrees(axis_rms[5]),
        },
    }


def judged_rows(record: RunRecord, settling_s: float) -> np.ndarray:
    """Indices of the cycles that tracking statistics judge."""
    n = record.cycles
    if not math.isfinite(record.tracking_start_t):
        return np.zeros(0, dtype=np.int64)
    t, state = record.t[:n], record.state[:n]
    mask = (state == State.TRACKING) & (t >= record.tracking_start_t + settling_s)
    return np.flatnonzero(mask)


def build_report(*, record: RunRecord, truth: np.ndarray | None, trajectory: str,
                 duration_s: float, rate_hz: float, settling_s: float,
                 tension_min: np.ndarray, tension_max: np.ndarray,
                 timing: dict[str, Any], events: list[dict[str, Any]], exit: str,
                 extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The report's JSON object. ``truth`` is (cycles, 6) true poses aligned with the record's
    cycles (NaN rows where unknown), or None when no ground truth exists (a real rig)."""
    n = record.cycles
    rows = judged_rows(record, settling_s)
    desired = record.desired[rows]
    report: dict[str, Any] = {
        "trajectory": trajectory,
        "duration_s": duration_s,
        "rate_hz": rate_hz,
        "cycles": int(n),
        "settling_s": settling_s,
    }
    if truth is not None:
        t_rows = rows[np.all(np.isfinite(truth[rows]), axis=1)] if rows.size else rows
        report["tracking"] = tracking_errors(record.desired[t_rows], truth[t_rows])
    else:
        report["tracking"] = None
    report["tracking_estimate"] = tracking_errors(desired, record.estimate[rows])
    on = record.state[:n] >= State.RAMP
    cmd = record.tensions_cmd[:n][on]
    report["tension"] = {
        "min_n": float(cmd.min()) if cmd.size else None,
        "max_n": float(cmd.max()) if cmd.size else None,
        "limit_min_n": float(np.min(tension_min)),
        "limit_max_n": float(np.max(tension_max)),
    }
    report["timing"] = timing
    report["events"] = events
    report["exit"] = exit
    if extra:
        report.update(extra)
    return report
