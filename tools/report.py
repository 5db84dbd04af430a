"""The run report (`cdrpr run --report FILE.json`): tracking, tensions, timing, events, exit.

Tracking errors compare the desired pose with the emulator's true pose (``tracking``) and with
the FK estimate (``tracking_estimate``), over the cycles in which the supervisor was tracking,
starting ``settling_s`` after tracking began (the start-up blend is not judged); when no cycle
is judged every figure is null and ``note`` says why. ``tracking`` is null without a true
pose (a rig, or a controller on a remote bus). ``monitoring`` says whether every detector
watched every cable to the end; ``warnings`` repeats, one line per kind, what the run rode
through (the CLI prints them on stderr). The position
error is the Euclidean distance; the angle error is the geodesic angle between the desired and
the actual orientation (not a per-axis Euler difference).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from cdrpr.controller.kinematics import rotation
from cdrpr.controller.record import RunRecord
from cdrpr.controller.supervisor import State
from cdrpr.controller.tension import redundancy_note
from cdrpr.drivers.cia402 import DriveState, NmtState
from cdrpr.drivers.pdo_receiver import NEVER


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


#: the supervisor's life-cycle events: everything else in a run's events was ridden through
#: (a sensor given up, a stall, a scheduling fallback) and is repeated as a warning
LIFECYCLE_EVENTS = frozenset({"nodes", "enabled", "tracking", "complete", "interrupted",
                              "stopped"})
#: findings after which a cable is no longer watched by a fault detector
DEGRADING_EVENTS = frozenset({"tension_sensor"})


def event_warnings(events: list[dict[str, Any]], reason: str | None) -> list[str]:
    """One line per kind of ridden-through event (the first, and how often), in order."""
    first: dict[str, dict[str, Any]] = {}
    count: dict[str, int] = {}
    for e in events:
        kind = str(e["kind"])
        if kind in LIFECYCLE_EVENTS or f"{kind}: {e['detail']}" == reason:
            continue
        first.setdefault(kind, e)
        count[kind] = count.get(kind, 0) + 1
    out = []
    for kind, e in first.items():
        more = f" ({count[kind]} times; the first shown)" if count[kind] > 1 else ""
        what = "monitoring degraded: " if kind in DEGRADING_EVENTS else ""
        out.append(f"t = {float(e['t']):.3f} s: {what}{kind}: {e['detail']}{more}")
    return out


def monitoring(events: list[dict[str, Any]]) -> dict[str, Any]:
    """Whether every fault detector watched every cable to the end of the run."""
    lost = [f"t = {float(e['t']):.3f} s: {e['detail']}" for e in events
            if e["kind"] in DEGRADING_EVENTS]
    return {"degraded": bool(lost), "lost": lost}


def tracking_not_judged(record: RunRecord, settling_s: float) -> str | None:
    """Why no cycle was judged (every tracking figure null), or None when some were."""
    n = record.cycles
    if not math.isfinite(record.tracking_start_t):
        return "no tracking figures: the run never reached tracking"
    tracked = float(np.sum(record.state[:n] == State.TRACKING)) * _period(record)
    return (f"no tracking figures: the run tracked {tracked:.2f} s, all within the "
            f"{settling_s:g} s settling window that is not judged (loop.settling_s); "
            f"run longer than {settling_s:g} s (--duration)")


def _period(record: RunRecord) -> float:
    n = record.cycles
    return float(np.median(np.diff(record.t[:n]))) if n > 1 else 0.0


def _name(enum_type: Any, code: int) -> str:
    try:
        return str(enum_type(code).name.lower())
    except ValueError:
        return "never heard" if code < 0 else str(code)


def devices_summary(record: RunRecord, heartbeat_nodes: tuple[int, ...],
                    node_names: dict[int, str]) -> dict[str, Any]:
    """The report's ``devices``: per drive its torque actual 0x6077 range (N·m, null where not
    mapped or never heard) and the CiA 402 states it went through in order, once the drives
    were being enabled; per node (by name) the longest time without a heartbeat while the run was on
    (ms) and its last NMT state."""
    n = record.cycles
    period = _period(record)
    on = record.commanding[:n]
    drives = []
    for i in range(record.torque_actual.shape[1]):
        tq = record.torque_actual[:n, i][on]
        tq = tq[np.isfinite(tq)]
        states = record.drive_state[:n, i][on]
        seen = [int(v) for j, v in enumerate(states) if j == 0 or v != states[j - 1]]
        drives.append({"drive": i + 1,
                       "torque_actual_nm": ({"min": round(float(tq.min()), 6),
                                             "max": round(float(tq.max()), 6)}
                                            if tq.size else None),
                       "states": [_name(DriveState, v) for v in seen]})
    nodes = {}
    for s, node in enumerate(heartbeat_nodes):
        age = record.heartbeat_age[:n, s][on]
        heard = age[age < NEVER]
        last = int(record.heartbeat_state[n - 1, s]) if n else -1
        nodes[node_names.get(node, f"node 0x{node:02X}")] = {
            "node_id": node,
            "heartbeat_age_max_ms": (round(float(heard.max()) * period * 1e3, 3)
                                     if heard.size else None),
            "never_heard": bool(age.size and heard.size < age.size),
            "nmt_state": _name(NmtState, last)}
    return {"drives": drives, "nodes": nodes}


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
    warnings = event_warnings(events, (extra or {}).get("reason"))
    no_redundancy = redundancy_note(len(tension_min))
    if no_redundancy is not None:
        warnings.append(no_redundancy)
    if rows.size == 0:
        note = tracking_not_judged(record, settling_s)
        report["tracking_estimate"]["note"] = note
        if report["tracking"] is not None:
            report["tracking"]["note"] = note
        warnings.append(str(note))
    report["monitoring"] = monitoring(events)
    report["warnings"] = warnings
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
