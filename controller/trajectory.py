"""Reference trajectories: time → desired pose X_d, pose rate Ẋ_d and pose acceleration Ẍ_d
(X = [x, y, z, rx, ry, rz]; the rates of the angles are Euler-angle rates, as in eq. 26's S).

Every trajectory begins with a minimum-jerk (quintic, C²) blend from the pose the platform is
at, so the reference never jumps at start; what follows the blend is one of:

* ``hold`` — the start pose, forever;
* ``heave-step`` — the paper's step of section 5 (Figs. 9–10): z from −1.19 m to −1.04 m (home
  pose + 0.15 m), 1 s after the blend (``step_time``). The step itself is a true step
  (Ẋ_d = Ẍ_d = 0 on both sides), as the paper uses for its c3/q3 sweeps; ``step_s > 0`` turns
  it into a minimum-jerk rise of that length;
* ``sway`` … ``yaw`` — the single-axis periodic motions of Figs. 11–16 about the home pose raised
  by the heave offset, with a C² amplitude envelope at both ends;
* ``wave`` — a multi-sine ship heave (three components, scaled 1:10), forever;
* a CSV file (`controller/trajectory_csv.py`).

Amplitudes, periods and where they come from: docs/trajectories.md. The feasibility check
(workspace box, wrench-feasible set along the path) is `controller/feasibility.py`.

`Trajectory.sample_into` is the hot-path call: scalar math on floats, writes into the caller's
arrays, allocates nothing. `sample_many` is the vectorised form for offline checks and plots.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.config.schema import ConfigError
from cdrpr.controller.trajectory_kernels import (
    _multisine_into,
    _multisine_many_into,
    _smoothstep5_many_into,
    smoothstep5,
)

NAMES: tuple[str, ...] = (
    "hold", "heave-step", "sway", "surge", "heave", "pitch", "roll", "yaw", "wave",
)

# -- the start-up blend --------------------------------------------------------------------
BLEND_S = 3.0                 # default minimum blend length (s)
# The blend is lengthened so that its peaks stay under these (a far start pose blends slowly).
# Minimum-jerk peaks: speed 1.875·d/T, acceleration 5.7735·d/T² for a distance d in time T.
BLEND_MAX_SPEED = 0.15        # m/s   (translation, along the straight line)
BLEND_MAX_ACC = 0.30          # m/s²
BLEND_MAX_RATE = 0.30         # rad/s (Euler-angle rates, norm)
BLEND_MAX_ANG_ACC = 0.50      # rad/s²
_MJ_PEAK_SPEED = 1.875
_MJ_PEAK_ACC = 10.0 / math.sqrt(3.0)   # 5.7735
_SAME_POSE = 1e-9             # m / rad: closer than this, no blend is needed

# -- section 5's motions (docs/trajectories.md says how these were read off the figures) ------
HEAVE_STEP_M = 0.15           # −1.19 → −1.04 m (section 5, Figs. 9–10)
HEAVE_OFFSET_M = 0.15         # the other five motions run about the raised pose z = −1.04 m
PRE_STEP_HOLD_S = 1.0         # hold the step's low pose this long before the step (t = 0 is
                              # the start pose, and the platform settles after a blend)
STEP_AFTER_S = 10.0           # Figs. 9–10 plot 10 s after the step
AXIS_PERIOD_S = 5.0           # two periods in the 10 s window of Figs. 11–16
AXIS_CYCLES = 2               # full-amplitude periods
AXIS_RAMP_S = 2.5             # C² amplitude envelope at each end (half a period)
TRANSLATION_AMPLITUDE_M = 0.10
ROTATION_AMPLITUDE_RAD = math.radians(10.0)

# wave: ship heave at 1:10 scale (Froude: lengths ÷ 10, times ÷ √10); see docs/trajectories.md
WAVE_COMPONENTS: tuple[tuple[float, float, float], ...] = (
    # (amplitude m, period s, phase rad)
    (0.040, 4.5, 0.0),
    (0.025, 3.2, 1.1),
    (0.012, 2.1, 2.3),
)
WAVE_RAMP_S = 4.5             # C² envelope over the longest period
WAVE_CHECK_S = 60.0           # horizon the feasibility check covers after the ramp


class TrajectoryError(ConfigError):
    """A trajectory cannot be built or is refused; the message names the file, line and column,
    or the first offending time and what failed. A `ConfigError` (so a `ValueError`): the CLI
    reports it as a bad input."""


@dataclass(frozen=True)
class AxisMotion:
    """One single-axis motion of Figs. 11–16: ``amplitude · sin(2π t / period)`` on ``axis``."""

    axis: int
    amplitude: float
    period: float
    figure: str


AXIS_MOTIONS: dict[str, AxisMotion] = {
    "sway": AxisMotion(0, TRANSLATION_AMPLITUDE_M, AXIS_PERIOD_S, "Fig. 11"),
    "surge": AxisMotion(1, TRANSLATION_AMPLITUDE_M, AXIS_PERIOD_S, "Fig. 12"),
    "heave": AxisMotion(2, TRANSLATION_AMPLITUDE_M, AXIS_PERIOD_S, "Fig. 13"),
    "pitch": AxisMotion(3, ROTATION_AMPLITUDE_RAD, AXIS_PERIOD_S, "Fig. 14"),
    "roll": AxisMotion(4, ROTATION_AMPLITUDE_RAD, AXIS_PERIOD_S, "Fig. 15"),
    "yaw": AxisMotion(5, ROTATION_AMPLITUDE_RAD, AXIS_PERIOD_S, "Fig. 16"),
}


# -- scalar helpers ------------------------------------------------------------------------

def smoothstep_into(tau: float, duration: float, start: np.ndarray, delta: np.ndarray,
                    pos: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> None:
    """The move start → start + delta over ``duration`` s by `smoothstep5`, at ``tau`` s into
    it (0 < tau < duration): X, Ẋ, Ẍ into the caller's (6,) arrays."""
    h, dh, ddh = smoothstep5(tau / duration)
    dh /= duration
    ddh /= duration * duration
    for k in range(6):
        dk = delta[k]
        pos[k] = start[k] + dk * h
        vel[k] = dk * dh
        acc[k] = dk * ddh


def smoothstep5_many(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`smoothstep5` on an array (its batched form, for offline checks and plots)."""
    s = np.ascontiguousarray(s, dtype=float)
    out = np.empty((s.shape[0], 3))
    _smoothstep5_many_into(s, out)
    return out[:, 0], out[:, 1], out[:, 2]


def blend_duration(start: np.ndarray, target: np.ndarray, minimum: float) -> float:
    """Length of the minimum-jerk blend from ``start`` to ``target``: 0 if they coincide, else
    at least ``minimum`` and long enough to keep the BLEND_MAX_* peaks."""
    d_lin = float(np.linalg.norm(target[:3] - start[:3]))
    d_ang = float(np.linalg.norm(target[3:] - start[3:]))
    if max(d_lin, d_ang) < _SAME_POSE:
        return 0.0
    return max(minimum,
               _MJ_PEAK_SPEED * d_lin / BLEND_MAX_SPEED,
               math.sqrt(_MJ_PEAK_ACC * d_lin / BLEND_MAX_ACC),
               _MJ_PEAK_SPEED * d_ang / BLEND_MAX_RATE,
               math.sqrt(_MJ_PEAK_ACC * d_ang / BLEND_MAX_ANG_ACC))


def _pose(value: np.ndarray | Sequence[float], what: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (6,):
        raise TrajectoryError(f"{what}: must be a pose [x, y, z, rx, ry, rz] of 6 numbers, "
                              f"got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise TrajectoryError(f"{what}: must be finite, got {a.tolist()}")
    return a.copy()


def _duration_arg(value: float, what: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= 0.0):
        raise TrajectoryError(f"{what}: must be a finite number >= 0 s, got {value!r}")
    return v


# -- the base class ------------------------------------------------------------------------

class Trajectory(ABC):
    """A reference pose trajectory that starts with a C² blend from ``start_pose``.

    For ``t < 0`` it returns the start pose, for ``t >= duration`` the final pose with zero
    rate (``duration`` is ``math.inf`` for ``hold`` and ``wave``). The motion after the blend
    is the subclass's ``_motion_into(τ, …)`` with τ = t − blend_duration.
    """

    name: str
    duration: float          # natural length (s), blend included; math.inf if endless
    blend_duration: float    # s; 0 when the start pose is the motion's first pose
    check_horizon: float     # finite length the feasibility check covers (s)
    # The largest jump of the reference (a true step): position (m) and angle (rad). The
    # supervisor's tracking-error limits allow for it; 0 for every continuous reference.
    jump_m: float = 0.0
    jump_rad: float = 0.0

    def __init__(self, name: str, start_pose: np.ndarray, entry_pose: np.ndarray,
                 blend_s: float) -> None:
        self.name = name
        self.start_pose = _pose(start_pose, "start_pose")
        self.entry_pose = _pose(entry_pose, f"{name}: first pose")
        self.blend_duration = blend_duration(self.start_pose, self.entry_pose,
                                             _duration_arg(blend_s, "blend_s"))
        self._a = [float(v) for v in self.start_pose]
        self._d = [float(v) for v in self.entry_pose - self.start_pose]
        self._start_arr = self.start_pose.copy()
        self.start_pose.setflags(write=False)
        self.entry_pose.setflags(write=False)

    # -- the public calls ------------------------------------------------------------------

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(X_d, Ẋ_d, Ẍ_d) at time ``t`` (s), each (6,). Allocates: use `sample_into` per cycle."""
        pos, vel, acc = np.empty(6), np.empty(6), np.empty(6)
        self.sample_into(t, pos, vel, acc)
        return pos, vel, acc

    def sample_into(self, t: float, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> None:
        """Write X_d, Ẋ_d, Ẍ_d at ``t`` into the caller's (6,) float arrays (no allocation)."""
        tb = self.blend_duration
        if t < tb:
            if t <= 0.0:
                pos[:] = self._start_arr
                vel.fill(0.0)
                acc.fill(0.0)
                return
            smoothstep_into(t, tb, self._a, self._d, pos, vel, acc)
            return
        self._motion_into(t - tb, pos, vel, acc)

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised `sample`: (N, 6) arrays of X_d, Ẋ_d, Ẍ_d at ``times`` (offline use)."""
        t = np.asarray(times, dtype=float).reshape(-1)
        n = t.shape[0]
        pos, vel, acc = np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6))
        tb = self.blend_duration
        in_blend = t < tb
        if tb == 0.0:          # no blend: before t = 0 the start pose, at rest
            pos[in_blend] = self.start_pose
            vel[in_blend] = 0.0
            acc[in_blend] = 0.0
        elif np.any(in_blend):
            h, dh, ddh = smoothstep5_many(t[in_blend] / tb)
            d = self.entry_pose - self.start_pose
            pos[in_blend] = self.start_pose + h[:, None] * d
            vel[in_blend] = (dh / tb)[:, None] * d
            acc[in_blend] = (ddh / (tb * tb))[:, None] * d
        rest = ~in_blend
        if np.any(rest):
            p, v, a = self._motion_many(t[rest] - tb)
            pos[rest], vel[rest], acc[rest] = p, v, a
        return pos, vel, acc

    def jump_times(self) -> tuple[float, ...]:
        """Times (s) where the reference jumps (a true step, at rest on both sides)."""
        return ()

    def key_poses(self) -> list[tuple[str, np.ndarray]]:
        """Poses the reference passes through by construction, each named for a message (a
        CSV file's rows): the check tests them against the workspace before anything else."""
        return []

    def refusal_hint(self, t: float) -> str:
        """What to change when the check refuses the wrench at ``t`` ("" when nothing
        specific; a CSV that ends while moving says so)."""
        return ""

    def __repr__(self) -> str:
        return (f"<{type(self).__name__} {self.name!r} duration={self.duration:g} s "
                f"blend={self.blend_duration:g} s>")

    # -- the motion after the blend --------------------------------------------------------

    @abstractmethod
    def _motion_into(self, tau: float, pos: np.ndarray, vel: np.ndarray,
                     acc: np.ndarray) -> None:
        """The motion at τ >= 0 s after the blend (starts at entry_pose)."""

    @abstractmethod
    def _motion_many(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised `_motion_into`."""


class HoldTrajectory(Trajectory):
    """``hold``: the start pose, forever."""

    def __init__(self, start_pose: np.ndarray) -> None:
        super().__init__("hold", start_pose, start_pose, 0.0)
        self.duration = math.inf
        self.check_horizon = 1.0

    def _motion_into(self, tau: float, pos: np.ndarray, vel: np.ndarray,
                     acc: np.ndarray) -> None:
        pos[:] = self._start_arr
        vel.fill(0.0)
        acc.fill(0.0)

    def _motion_many(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = tau.shape[0]
        return np.tile(self.start_pose, (n, 1)), np.zeros((n, 6)), np.zeros((n, 6))


class StepTrajectory(Trajectory):
    """Blend to ``low``, hold ``pre_s``, then step to ``high`` and hold for ``after_s``.

    ``step_s == 0``: a true step (the reference jumps; its rate and acceleration are zero on
    both sides), as the paper's Figs. 9–10. ``step_s > 0``: a minimum-jerk rise of that length.
    ``step_time`` is the time of the step (its start, for a smooth rise).
    """

    def __init__(self, name: str, start_pose: np.ndarray, low: np.ndarray, high: np.ndarray,
                 *, blend_s: float = BLEND_S, step_s: float = 0.0,
                 pre_s: float = PRE_STEP_HOLD_S, after_s: float = STEP_AFTER_S) -> None:
        super().__init__(name, start_pose, low, blend_s)
        self.high = _pose(high, f"{name}: step target")
        self.step_s = _duration_arg(step_s, "step_s")
        self.pre_s = _duration_arg(pre_s, "pre_step_s")
        self.step_time = self.blend_duration + self.pre_s
        self.duration = self.step_time + self.step_s + _duration_arg(after_s, "after_s")
        self.check_horizon = self.duration
        self._low = self.entry_pose.copy()
        self._high = self.high.copy()
        self._lo = [float(v) for v in self.entry_pose]
        self._dh = [float(v) for v in self.high - self.entry_pose]
        if self.step_s == 0.0:
            jump = self.high - self.entry_pose
            self.jump_m = float(np.linalg.norm(jump[:3]))
            self.jump_rad = float(np.max(np.abs(jump[3:])))

    def jump_times(self) -> tuple[float, ...]:
        return (self.step_time,) if self.step_s == 0.0 else ()

    def _motion_into(self, tau: float, pos: np.ndarray, vel: np.ndarray,
                     acc: np.ndarray) -> None:
        tau -= self.pre_s
        ts = self.step_s
        if tau < 0.0 or tau >= ts:
            pos[:] = self._low if tau < 0.0 else self._high
            vel.fill(0.0)
            acc.fill(0.0)
            return
        smoothstep_into(tau, ts, self._lo, self._dh, pos, vel, acc)

    def _motion_many(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = tau - self.pre_s
        d = self.high - self.entry_pose
        if self.step_s > 0.0:
            h, dh, ddh = smoothstep5_many(tau / self.step_s)
            dh = dh / self.step_s
            ddh = ddh / self.step_s ** 2
        else:
            h = (tau >= 0.0).astype(float)
            dh = ddh = np.zeros_like(tau)
        return (self.entry_pose + h[:, None] * d, dh[:, None] * d, ddh[:, None] * d)


class MultiSineTrajectory(Trajectory):
    """Blend to ``centre``, then ``centre + e(τ) · Σ A_k sin(ω_k τ + φ_k)`` on each component's
    axis, with a C² envelope e rising over ``ramp_s`` and, for a finite ``motion_s``, falling
    over the last ``ramp_s`` back to the centre (so the reference ends at rest)."""

    def __init__(self, name: str, start_pose: np.ndarray, centre: np.ndarray,
                 components: Sequence[tuple[int, float, float, float]], *,
                 blend_s: float = BLEND_S, ramp_s: float, motion_s: float = math.inf,
                 check_s: float | None = None) -> None:
        super().__init__(name, start_pose, centre, blend_s)
        self.ramp_s = _duration_arg(ramp_s, "ramp_s")
        if self.ramp_s <= 0.0:
            raise TrajectoryError(f"{name}: ramp_s must be > 0 s, got {ramp_s!r}")
        if not (motion_s == math.inf or motion_s >= 2.0 * self.ramp_s):
            raise TrajectoryError(f"{name}: motion length {motion_s!r} s must be at least "
                                  f"twice ramp_s = {self.ramp_s} s")
        self.motion_s = float(motion_s)
        self.components = tuple((int(a), float(amp), float(w), float(ph))
                                for a, amp, w, ph in components)
        for axis, amp, w, ph in self.components:
            if not (0 <= axis < 6 and all(map(math.isfinite, (amp, w, ph)))):
                raise TrajectoryError(f"{name}: bad component (axis {axis}, amplitude {amp}, "
                                      f"ω {w}, phase {ph})")
        self.duration = self.blend_duration + self.motion_s
        if math.isfinite(self.duration):
            self.check_horizon = self.duration
        else:
            extra = WAVE_CHECK_S if check_s is None else check_s
            self.check_horizon = self.blend_duration + self.ramp_s + extra
        self._centre = self.entry_pose.copy()
        # the components as `_multisine_into` takes them: rows (axis, A, ω, φ), grouped by
        # axis in ascending order, each axis's in the given order
        order = sorted(range(len(self.components)), key=lambda i: self.components[i][0])
        self._by_axis = np.array([self.components[i] for i in order],
                                 dtype=float).reshape(-1, 4)

    def _motion_into(self, tau: float, pos: np.ndarray, vel: np.ndarray,
                     acc: np.ndarray) -> None:
        _multisine_into(tau, self._centre, self._by_axis, self.ramp_s, self.motion_s, pos, vel,
                        acc)

    def _motion_many(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = tau.shape[0]
        pos, vel, acc = np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6))
        _multisine_many_into(np.ascontiguousarray(tau, dtype=float), self._centre,
                             self._by_axis, self.ramp_s, self.motion_s, pos, vel, acc)
        return pos, vel, acc


# -- the named trajectories -----------------------------------------------------------------

def raised_home(robot: RobotConfig, raise_m: float = HEAVE_OFFSET_M) -> np.ndarray:
    """The robot's home pose moved up (z += raise_m): the centre of the section 5 motions."""
    pose = np.array(robot.home_pose, dtype=float)
    pose[2] += raise_m
    return pose


def make_trajectory(name_or_csv: str | Path, start_pose: np.ndarray, robot: RobotConfig, *,
                    blend_s: float = BLEND_S, step_s: float = 0.0) -> Trajectory:
    """The trajectory called ``name_or_csv`` (one of `NAMES`, or a path to a CSV file with the
    header ``t,x,y,z,rx,ry,rz``), starting with a C² blend from ``start_pose``.

    ``blend_s`` is the blend's minimum length (lengthened for a far start pose, 0 when the start
    pose already is the first pose); ``step_s`` is the rise time of ``heave-step`` (0: a true
    step, as the paper). Raises `TrajectoryError` for an unknown name or a bad file.
    """
    start = _pose(start_pose, "start_pose")
    name = str(name_or_csv)
    if name == "hold":
        return HoldTrajectory(start)
    if name == "heave-step":
        low = np.array(robot.home_pose, dtype=float)
        high = low.copy()
        high[2] += HEAVE_STEP_M
        return StepTrajectory(name, start, low, high, blend_s=blend_s, step_s=step_s)
    if name in AXIS_MOTIONS:
        m = AXIS_MOTIONS[name]
        w = 2.0 * math.pi / m.period
        return MultiSineTrajectory(
            name, start, raised_home(robot), [(m.axis, m.amplitude, w, 0.0)], blend_s=blend_s,
            ramp_s=AXIS_RAMP_S, motion_s=2.0 * AXIS_RAMP_S + AXIS_CYCLES * m.period)
    if name == "wave":
        comps = [(2, amp, 2.0 * math.pi / period, phase)
                 for amp, period, phase in WAVE_COMPONENTS]
        return MultiSineTrajectory(name, start, raised_home(robot), comps, blend_s=blend_s,
                                   ramp_s=WAVE_RAMP_S)
    if name.lower().endswith(".csv") or Path(name).is_file():
        from cdrpr.controller.trajectory_csv import csv_trajectory
        return csv_trajectory(name, start, blend_s=blend_s)
    raise TrajectoryError(f"trajectory {name!r}: unknown name (known: {', '.join(NAMES)}; "
                          "or a CSV file ending in .csv)")


def load_csv_trajectory(path: str | Path) -> Trajectory:
    """A CSV trajectory (header ``t,x,y,z,rx,ry,rz``), from its first row at t = 0, no blend.
    See `controller/trajectory_csv.py`."""
    from cdrpr.controller.trajectory_csv import load_csv_trajectory as load
    return load(path)


def check_trajectory(traj: Trajectory, robot: RobotConfig, dynamics: object, *,
                     step_s: float = 0.01, duration: float | None = None,
                     margin: float = 0.05) -> None:
    """Refuse ``traj`` if it leaves the workspace or the wrench-feasible set; see
    `controller/feasibility.py` (`check_trajectory` there)."""
    from cdrpr.controller.feasibility import check_trajectory as check
    check(traj, robot, dynamics, step_s=step_s, duration=duration,  # type: ignore[arg-type]
          margin=margin)
