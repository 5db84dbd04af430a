"""The check a trajectory passes before it starts: it must stay in the workspace box, and the
wrench it needs must be producible by bounded cable tensions all along its path.

At each sample (every ``step_s``, and the end) the reference (X_d, Ẋ_d, Ẍ_d) must satisfy

* ``workspace.position_min <= x, y, z <= workspace.position_max`` and ``|rx|, |ry|, |rz| <=
  workspace.angle_max``;
* the required wrench w = M·Ẍ_d + C·Ẋ_d − G (eq. 25, D = 0, `TaskSpaceDynamics`) lies in the
  wrench-feasible set: some u with Aᵀ(X_d)·u = w and u_min + m <= u <= u_max − m, where the
  margin m = ``margin`` · (u_max − u_min) per cable (default 5 %: 5.75 N on the prototype's
  5…120 N) leaves the sliding-mode controller headroom for its feedback and the disturbance
  compensation D_c.

The wrench test is fast: a closed-form candidate (the tensions closest to mid-range, batched
over all samples) settles almost every sample; only the samples it cannot settle go to a linear
feasibility program (SciPy's HiGHS), all at once in one block-diagonal LP, and in chunks only
when that LP is infeasible, to find the first offending sample. A 10 s trajectory at 10 ms
takes a few tens of milliseconds.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller import kinematics as kin
from cdrpr.controller.trajectory import Trajectory, TrajectoryError
from scipy import sparse
from scipy.optimize import linprog, lsq_linear

DEFAULT_STEP_S = 0.01
DEFAULT_MARGIN = 0.05
_CHUNK = 50
_AXES = ("x", "y", "z", "rx", "ry", "rz")
_QUICK_TOL = 1e-9


class WrenchModel(Protocol):
    def required_wrench(self, pose: np.ndarray, pose_rate: np.ndarray,
                        pose_acc: np.ndarray) -> np.ndarray: ...


def structure_matrices(robot: RobotConfig, poses: np.ndarray) -> np.ndarray:
    """Aᵀ (N, 6, m) at each pose (N, 6): column i is [e_i; (R p_j) × e_i] (the batched
    kinematics kernel)."""
    anchors = np.array(robot.base_anchors, dtype=float)
    poses = np.array(poses, dtype=float)
    return kin.structure_matrices_into(anchors, np.array(robot.cable_points, dtype=float),
                                       poses, np.empty((poses.shape[0], 6, anchors.shape[0])))


def tension_window(robot: RobotConfig, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """[u_min + m, u_max − m] with m = margin · (u_max − u_min)."""
    if not (math.isfinite(margin) and 0.0 <= margin < 0.5):
        raise ValueError(f"margin: must be a fraction in [0, 0.5), got {margin!r}")
    lo = np.asarray(robot.tension_min, dtype=float)
    hi = np.asarray(robot.tension_max, dtype=float)
    m = margin * (hi - lo)
    return lo + m, hi - m


def _quick_feasible(at: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray
                    ) -> np.ndarray:
    """Sufficient test, batched: the solution of Aᵀu = w closest to mid-range lies in bounds."""
    mid = 0.5 * (lo + hi)
    resid = w - at @ mid                                     # (N, 6)
    gram = at @ at.transpose(0, 2, 1)                        # (N, 6, 6)
    y = np.linalg.solve(gram, resid[..., None])[..., 0]
    u = mid + np.einsum("nij,ni->nj", at, y)
    return np.all((u >= lo - _QUICK_TOL) & (u <= hi + _QUICK_TOL), axis=1)


def _lp_feasible(at: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Exact test for a batch: one block-diagonal LP, zero cost, bounded tensions."""
    n, _, nc = at.shape
    a_eq = sparse.block_diag(list(at), format="csr")
    res = linprog(np.zeros(n * nc), A_eq=a_eq, b_eq=w.reshape(-1),
                  bounds=np.column_stack([np.tile(lo, n), np.tile(hi, n)]), method="highs")
    if res.status == 0:
        return True
    if res.status == 2:
        return False
    raise RuntimeError(f"tension feasibility LP failed: {res.message}")


def is_wrench_feasible(structure_matrix: np.ndarray, wrench: np.ndarray, u_min: np.ndarray,
                       u_max: np.ndarray) -> bool:
    """Whether some u_min ≤ u ≤ u_max has Aᵀu = w: `_lp_feasible` on one sample (HiGHS, its
    default tolerance ~1e-7; for offline checks, not per cycle)."""
    at = np.asarray(structure_matrix, dtype=float)
    n = at.shape[1]
    lo = np.broadcast_to(np.asarray(u_min, dtype=float), (n,))
    hi = np.broadcast_to(np.asarray(u_max, dtype=float), (n,))
    return _lp_feasible(at[None], np.asarray(wrench, dtype=float)[None], lo, hi)

def first_infeasible(at: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray
                     ) -> int | None:
    """Index of the first sample whose wrench ``w[k]`` no tensions in [lo, hi] produce through
    ``at[k]``, or None if every sample is feasible."""
    if at.shape[0] == 0:
        return None
    doubtful = np.flatnonzero(~_quick_feasible(at, w, lo, hi))
    if doubtful.size == 0 or _lp_feasible(at[doubtful], w[doubtful], lo, hi):
        return None
    for start in range(0, doubtful.size, _CHUNK):
        chunk = doubtful[start:start + _CHUNK]
        if _lp_feasible(at[chunk], w[chunk], lo, hi):
            continue
        for k in chunk:
            if not _lp_feasible(at[k:k + 1], w[k:k + 1], lo, hi):
                return int(k)
    raise RuntimeError("tension feasibility: the batch LP is infeasible but no sample is")


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def workspace_violation(robot: RobotConfig, pos: np.ndarray) -> tuple[int, str] | None:
    """(index, what failed: axis, value, limit) of the first pose of ``pos`` (N, 6) outside
    the workspace box, or None."""
    p_min = np.asarray(robot.position_min)
    p_max = np.asarray(robot.position_max)
    a_max = np.asarray(robot.angle_max)
    bad = np.zeros(pos.shape[0], dtype=bool)
    bad |= ~np.all(np.isfinite(pos), axis=1)
    bad |= np.any(pos[:, :3] < p_min, axis=1) | np.any(pos[:, :3] > p_max, axis=1)
    bad |= np.any(np.abs(pos[:, 3:]) > a_max, axis=1)
    k = _first(bad)
    if k is None:
        return None
    p = pos[k]
    for i in range(6):
        v = p[i]
        if not math.isfinite(v):
            return k, f"{_AXES[i]} is not finite ({v})"
        if i < 3 and v < p_min[i]:
            return k, (f"{_AXES[i]} = {v:.4f} m is below workspace.position_min[{i}] = "
                       f"{p_min[i]:.4f} m")
        if i < 3 and v > p_max[i]:
            return k, (f"{_AXES[i]} = {v:.4f} m is above workspace.position_max[{i}] = "
                       f"{p_max[i]:.4f} m")
        if i >= 3 and abs(v) > a_max[i - 3]:
            return k, (f"|{_AXES[i]}| = {abs(v):.4g} rad ({math.degrees(abs(v)):.2f}°) exceeds "
                       f"workspace.angle_max[{i - 3}] = {a_max[i - 3]:.4g} rad "
                       f"({math.degrees(a_max[i - 3]):.2f}°)")
    return k, "outside the workspace"  # pragma: no cover - bad[k] implies one branch above


def sample_times(duration: float, step_s: float) -> np.ndarray:
    """0, step_s, 2·step_s, … and ``duration`` itself."""
    n = math.floor(duration / step_s + 1e-9)
    times = np.arange(n + 1) * step_s
    if times[-1] < duration - 1e-12:
        times = np.append(times, duration)
    return times


def check_trajectory(traj: Trajectory, robot: RobotConfig, dynamics: WrenchModel, *,
                     step_s: float = DEFAULT_STEP_S, duration: float | None = None,
                     margin: float = DEFAULT_MARGIN) -> None:
    """Refuse ``traj`` (TrajectoryError naming the offending row or time and what failed) if
    over [0, duration] it leaves the workspace box or needs a wrench that tensions in
    [u_min + m, u_max − m] cannot produce. The workspace comes first (the poses the reference
    is made of, then the sampled path), the wrench after it, so a pose out of range (angles in
    degrees) is named as such, not as the wrench it would need. ``duration`` defaults to the
    trajectory's natural length, or its ``check_horizon`` when endless."""
    if not (math.isfinite(step_s) and step_s > 0.0):
        raise TrajectoryError(f"check step: must be a positive number of seconds, got {step_s!r}")
    if duration is None:
        duration = traj.duration if math.isfinite(traj.duration) else traj.check_horizon
    if not (math.isfinite(duration) and duration >= 0.0):
        raise TrajectoryError(f"check duration: must be a finite number >= 0 s, got {duration!r}")
    lo, hi = tension_window(robot, margin)
    times = sample_times(duration, step_s)
    pos, vel, acc = traj.sample_many(times)
    name = traj.name

    # the workspace first: the poses the reference is made of (a file's rows), then the path
    key = traj.key_poses()
    row = workspace_violation(robot, np.array([p for _, p in key])) if key else None
    if row is not None:
        where, pose = key[row[0]]
        raise TrajectoryError(f"trajectory {name!r} refused: {where} leaves the workspace: "
                              f"{row[1]}{_radians_hint(pose)}")
    ws = workspace_violation(robot, pos)
    if ws is not None:
        k, what = ws
        raise TrajectoryError(f"trajectory {name!r} refused at t = {times[k]:.3f} s: leaves the "
                              f"workspace: {what}")
    if not (np.all(np.isfinite(vel)) and np.all(np.isfinite(acc))):
        k = _first(~(np.all(np.isfinite(vel), axis=1) & np.all(np.isfinite(acc), axis=1)))
        raise TrajectoryError(f"trajectory {name!r} refused at t = {times[k]:.3f} s: "
                              "its rate or acceleration is not finite")
    at = structure_matrices(robot, pos)
    w = np.array([dynamics.required_wrench(pos[k], vel[k], acc[k])
                  for k in range(pos.shape[0])])
    k = first_infeasible(at, w, lo, hi)
    if k is not None:
        raise TrajectoryError(
            f"trajectory {name!r} refused at t = {times[k]:.3f} s: wrench infeasible: "
            f"{_wrench_detail(at[k], w[k], lo, hi, pos[k], margin)}"
            f"{traj.refusal_hint(float(times[k]))}")


def _radians_hint(pose: np.ndarray) -> str:
    """A note for an angle no rotation of a platform has (|angle| > π): degrees, likely."""
    big = [f"{_AXES[3 + i]} = {v:g}" for i, v in enumerate(pose[3:].tolist()) if abs(v) > math.pi]
    if not big:
        return ""
    return (f" ({', '.join(big)} read as radians: angles are in radians, "
            "is the file in degrees?)")


def _wrench_detail(at: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   pose: np.ndarray, margin: float) -> str:
    best = lsq_linear(at, w, bounds=(lo, hi), method="bvls")
    miss = at @ best.x - w
    fmt = ", ".join(f"{v:.2f}" for v in w)
    pfmt = ", ".join(f"{v:.4f}" for v in pose)
    return (f"w = [{fmt}] (N, N·m) at pose [{pfmt}] needs tensions outside "
            f"[{lo.min():.2f}, {hi.max():.2f}] N (the limits less a {margin:.0%} margin); the "
            f"closest bounded tensions miss it by {np.linalg.norm(miss[:3]):.2f} N and "
            f"{np.linalg.norm(miss[3:]):.3f} N·m")
