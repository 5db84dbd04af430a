"""Fault detectors beside the supervisor's watchdogs: a broken cable, an implausible tension
sensor, a node that restarted, a drive that left operation enabled (docs/faults.md).

Cable break (`CableMonitor`). The SMC does not use the tension sensors; this detector does.
A cable whose measured tension collapses while it is commanded (reading below
``collapse_n`` and below ``collapse_fraction`` of the commanded tension) is a *suspect*. A
suspect is confirmed broken when its length reading no longer fits the pose of the other
seven: the pose is solved from the seven (Levenberg–Marquardt on eq. 3's residuals, the
same solver as the all-cable FK) and the suspect's measured length compared with eq. (2)'s
length at that pose; a broken cable's winch, pulling on nothing, reels in at once: its
length reads *shorter* than the pose says by more than ``break_length_m`` within a cycle or
two, with the reading collapsed for `BREAK_CYCLES` cycles in a row. A cable that merely went
slack for a moment (the tensions of a hard-working loop touch zero now and then) reads
*longer* than the pose says, and only for a cycle: no break. The lengths tested are the
stretch-compensated ones (controller/stretch.py: L_drum + T/k, T the measured tension held
within 20 N of the command, so a dead sensor shifts its cable's length by at most 0.1 mm).
The threshold, 0.5 mm, is ~2× the largest shortfall an intact cable with a dead sensor
showed under the loop's tension swings before that compensation (−0.28 mm, its whole
stretch T/k); with it the margin is larger. A suspect whose length keeps fitting while it
is commanded at least ``sensor_min_n`` for ``sensor_cycles`` cycles has a dead tension
sensor, not a broken cable (a cable commanded near u_min may be truly slack: friction eats
~3 N), reported
(an event, no stop — nothing in the control law needs the sensor) and the cable is no longer
watched by tension (a later break of it is caught by the all-cable FK residual instead).
A reading far above the command (its 5-cycle average over ``implausible_factor`` × the
command's + ``implausible_n``) for ``sensor_cycles`` cycles is reported the same way.

Node restart (`NodeWatch`): a CiA 301 boot-up heartbeat after start-up (the receiver counts
them per node). Drive drop-out (`drives_not_enabled`): a drive that should be in operation
enabled and is in any other state but FAULT (FAULT has its own watchdog).

Everything here is per-cycle and allocation-light; the seven-cable solve runs only while a
cable is a suspect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from cdrpr.controller.fk_direct import DirectLM
from cdrpr.controller.model import RobotModel
from cdrpr.drivers import cia402
from numba import njit

COLLAPSE_N = 1.0            # a reading below this (and below the fraction) has collapsed
COLLAPSE_FRACTION = 0.2     # ... of the commanded tension
BREAK_LENGTH_M = 5e-4       # the suspect reads shorter than the seven-cable pose by more: broken
BREAK_CYCLES = 2            # collapsed this many cycles in a row (a slack transient is one)
SENSOR_CYCLES = 10          # a collapsed / implausible reading this long with a fitting length
SENSOR_MIN_N = 10.0         # a collapsed reading counts against the sensor from this command on
IMPLAUSIBLE_FACTOR = 3.0    # a reading above factor × command + offset is implausible
IMPLAUSIBLE_N = 20.0
AVERAGE = 0.2               # weight of a new sample in the high-reading averages
RESIDUAL_LIMIT_M = 5e-4     # the seven-cable fit must be consistent to judge the suspect


@njit(cache=True)
def _screen(applied: np.ndarray, tensions: np.ndarray, fresh: np.ndarray, bad: np.ndarray,
            limits: np.ndarray, collapsed: np.ndarray, dead: np.ndarray,
            implausible: np.ndarray, mean_meas: np.ndarray, mean_cmd: np.ndarray,
            low: np.ndarray) -> tuple[int, bool]:
    """The per-cable counters of one cycle (`CableMonitor.check`): collapsed readings (their
    cables into ``low``) and readings implausibly high on 5-cycle averages. ``limits`` =
    [collapse_n, collapse_fraction, implausible_factor, implausible_n]. Returns (number of
    collapsed cables, any implausible)."""
    cn, cf, hf, hn = limits[0], limits[1], limits[2], limits[3]
    n_low = 0
    high = False
    for i in range(applied.shape[0]):
        if not fresh[i]:
            collapsed[i] = 0
            dead[i] = 0
            implausible[i] = 0
            continue
        t, a = tensions[i], applied[i]
        thr = cf * a
        if thr < cn:
            thr = cn
        if t < thr and not bad[i]:
            collapsed[i] += 1
            low[n_low] = i
            n_low += 1
        else:
            collapsed[i] = 0
            dead[i] = 0
        # high readings judged on 5-cycle averages: a working loop's tensions swing widely
        mi = mean_meas[i]
        if mi != mi:   # NaN: the first reading
            mean_meas[i] = mi = t
            mean_cmd[i] = ci = a
        else:
            mean_meas[i] = mi = mi + AVERAGE * (t - mi)
            mean_cmd[i] = ci = mean_cmd[i] + AVERAGE * (a - mean_cmd[i])
        if mi > hf * ci + hn and not bad[i]:
            implausible[i] += 1
            high = True
        else:
            implausible[i] = 0
    return n_low, high


@dataclass(frozen=True)
class Finding:
    """What a detector found this cycle: ``kind`` is ``cable_break`` or ``tension_sensor``;
    ``index`` the 0-based cable."""

    kind: str
    index: int
    detail: str


class ReducedFK:
    """The pose from seven cable lengths (cable ``excluded`` left out), warm-started."""

    def __init__(self, model: RobotModel, excluded: int, *, tol: float = 1e-8,
                 max_iterations: int = 30) -> None:
        mask = np.ones(model.n_cables, dtype=bool)
        mask[excluded] = False
        self.mask = mask
        self.excluded = excluded
        self.n = int(mask.sum())
        self._lm = DirectLM(model.anchors[mask], model.cable_points[mask], tol=tol,
                            max_iterations=max_iterations)
        self._full = DirectLM(model.anchors, model.cable_points, tol=tol,
                              max_iterations=1)

    def solve(self, lengths: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, bool, float]:
        """(pose, converged, RMS residual of the seven) from ``guess``."""
        out = self._lm.run(lengths[self.mask], guess.tolist())
        pose = np.array(out.pose)
        if not out.converged or not np.all(np.isfinite(pose)):
            return pose, False, math.nan
        return pose, True, math.sqrt(max(out.cost, 0.0) / self.n)

    def length_of_excluded(self, pose: np.ndarray) -> float:
        """Eq. (2): the excluded cable's length at ``pose``."""
        return float(self._full.lengths(pose.tolist())[self.excluded])


class CableMonitor:
    """Cable-break and tension-sensor plausibility detector (module docstring)."""

    def __init__(self, model: RobotModel, *, collapse_n: float = COLLAPSE_N,
                 collapse_fraction: float = COLLAPSE_FRACTION,
                 break_length_m: float = BREAK_LENGTH_M, sensor_cycles: int = SENSOR_CYCLES,
                 implausible_factor: float = IMPLAUSIBLE_FACTOR,
                 implausible_n: float = IMPLAUSIBLE_N,
                 residual_limit_m: float = RESIDUAL_LIMIT_M,
                 sensor_min_n: float = SENSOR_MIN_N) -> None:
        self.n = model.n_cables
        self.collapse_n = collapse_n
        self.collapse_fraction = collapse_fraction
        self.break_length_m = break_length_m
        self.sensor_cycles = sensor_cycles
        self.implausible_factor = implausible_factor
        self.implausible_n = implausible_n
        self.residual_limit_m = residual_limit_m
        self.sensor_min_n = sensor_min_n
        self._reduced = [ReducedFK(model, i) for i in range(self.n)]
        # per-cable state, updated in place by the compiled `_screen`
        self._limits = np.array([collapse_n, collapse_fraction, implausible_factor,
                                 implausible_n], dtype=float)
        # rows of three blocks by dtype (`counters`, `means`, `flags`: three arguments for
        # the fused estimate, controller/estimate.py): cycles in a row collapsed, ... with a
        # fitting length, implausible, the low readings' indices; the low-passed reading and
        # command; reported (no longer watched), and the estimate's watched mask
        self.counters = np.zeros((4, self.n), dtype=np.int64)
        self.collapsed, self.dead, self.implausible, self._low = self.counters
        self.means = np.zeros((2, self.n))
        self._mean_meas, self._mean_cmd = self.means
        self._mean_meas[:] = math.nan
        self.flags = np.zeros((2, self.n), dtype=bool)
        self.sensor_bad = self.flags[0]
        self.broken: int | None = None
        self.last_gap_m = math.nan

    def check(self, applied: np.ndarray, tensions: np.ndarray, tension_fresh: np.ndarray,
              lengths: np.ndarray, encoder_fresh: np.ndarray,
              guess: np.ndarray | None) -> Finding | None:
        """One cycle: ``applied`` the tensions the drives were commanded (N), the receiver's
        readings, ``guess`` the last trustworthy pose (None: no pose to judge lengths by).
        Returns a new finding (each at most once per cable), or None."""
        if self.broken is not None:
            return None
        implausible, m, c, bad = self.implausible, self._mean_meas, self._mean_cmd, self.sensor_bad
        n_low, high = _screen(applied, tensions, tension_fresh, bad, self._limits,
                              self.collapsed, self.dead, implausible, m, c, self._low)
        return self.conclude(n_low, high, applied, tensions, lengths, encoder_fresh, guess)

    def conclude(self, n_low: int, high: bool, applied: np.ndarray, tensions: np.ndarray,
                 lengths: np.ndarray, encoder_fresh: np.ndarray,
                 guess: np.ndarray | None) -> Finding | None:
        """The rest of `check` after `_screen` returned (``n_low``, ``high``) on this cycle's
        readings and this monitor's counters."""
        implausible, m, c, bad = self.implausible, self._mean_meas, self._mean_cmd, self.sensor_bad
        for i in self._low[:n_low].tolist():
            found = self._judge(i, applied, tensions, lengths, encoder_fresh, guess)
            if found is not None:
                return found
        if high:
            i = int(np.argmax(implausible))
            if implausible[i] >= self.sensor_cycles:
                bad[i] = True
                return Finding("tension_sensor", i,
                               f"tension sensor {i + 1} implausible: reads "
                               f"{m[i]:.1f} N on average with {c[i]:.1f} N commanded for "
                               f"{implausible[i]} cycles; riding through, cable "
                               f"{i + 1} no longer watched by tension")
        return None

    def _judge(self, i: int, applied: np.ndarray, tensions: np.ndarray, lengths: np.ndarray,
               encoder_fresh: np.ndarray, guess: np.ndarray | None) -> Finding | None:
        red = self._reduced[i]
        if guess is not None and bool(np.all(encoder_fresh[red.mask])):
            pose, ok, rms = red.solve(lengths, guess)
            if ok and rms <= self.residual_limit_m and bool(encoder_fresh[i]):
                gap = float(lengths[i]) - red.length_of_excluded(pose)
                self.last_gap_m = gap
                if gap < -self.break_length_m and self.collapsed[i] >= BREAK_CYCLES:
                    self.broken = i
                    return Finding("cable_break", i,
                                   f"cable {i + 1} broken: tension {tensions[i]:.1f} N with "
                                   f"{applied[i]:.1f} N commanded, its length "
                                   f"{gap * 1e3:+.1f} mm off the pose of the other seven")
                if abs(gap) <= self.break_length_m and applied[i] >= self.sensor_min_n:
                    self.dead[i] += 1      # pulled hard, reads nothing, length fits
        if self.dead[i] >= self.sensor_cycles:
            self.sensor_bad[i] = True
            return Finding("tension_sensor", i,
                           f"tension sensor {i + 1} reads {tensions[i]:.1f} N with "
                           f"{applied[i]:.1f} N commanded for {self.collapsed[i]} cycles while "
                           f"its cable length fits the others: a sensor fault, riding through; "
                           f"cable {i + 1} no longer watched by tension")
        return None


class NodeWatch:
    """Boot-up heartbeats (CiA 301 NMT state 0) after start-up: a node restarted."""

    def __init__(self, n_slots: int) -> None:
        self._boots = [0] * n_slots
        self._armed = False

    def arm(self, boots: np.ndarray) -> None:
        """Start watching: the boot-ups counted so far are the start-up's."""
        self._boots = [int(b) for b in boots]
        self._armed = True

    def check(self, boots: np.ndarray) -> int | None:
        """The slot of a node with a new boot-up heartbeat since the last call, or None."""
        if not self._armed:
            self.arm(boots)
            return None
        now = boots.tolist()
        if now == self._boots:
            return None
        s = next(i for i, (a, b) in enumerate(zip(now, self._boots, strict=True)) if a != b)
        self._boots = now
        return s


_ENABLED = int(cia402.DriveState.OPERATION_ENABLED)
_FAULT = int(cia402.DriveState.FAULT)


def drives_not_enabled(drive_states: np.ndarray, active: np.ndarray) -> int | None:
    """The first active drive in neither operation enabled nor fault, or None."""
    for i, (s, a) in enumerate(zip(drive_states.tolist(), active.tolist(), strict=True)):
        if a and s != _ENABLED and s != _FAULT:
            return i
    return None
