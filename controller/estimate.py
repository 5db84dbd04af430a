"""The controller's estimate stage of one cycle in one compiled call: cable-stretch
compensation (controller/stretch.py), the cable monitor's per-cable screen
(controller/fault_monitor.py), the warm FK solve (controller/fk.py, eq. 3 by LM) and the pose
rate's dirty derivative (controller/velocity.py), each kernel called as it is, in the order the
loop calls them, on the loop's preallocated buffers — the same arithmetic, without the Python
glue between four calls.

The call stops and says where whenever the rest is for Python: a screen that found a suspect
cable or an implausible reading, incomplete encoders, no warm start (no pose yet, or the
tetrahedron method), or a warm solve that did not end on an accepted pose.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from cdrpr.controller.context import LoopContext
from cdrpr.controller.fault_monitor import CableMonitor, Finding, _screen
from cdrpr.controller.fk import _SOLVED, ForwardKinematics, _warm_solve
from cdrpr.controller.fk_direct import lm_buffers
from cdrpr.controller.model import RobotModel
from cdrpr.controller.stretch import CableStretch, _geometric_into
from cdrpr.controller.supervisor import State
from cdrpr.controller.velocity import VelocityEstimator, _pose_rate_into
from cdrpr.drivers import cia402
from numba import njit

# `_estimate_step`'s stages
SCREENED, INCOMPLETE, COLD, FK_DONE, ESTIMATED, ESTIMATED_NO_RATE = range(6)


@njit(cache=True)
def _estimate_step(drum: np.ndarray, measured: np.ndarray, tension_fresh: np.ndarray,
                   commanded: np.ndarray, bound: float, stretch_on: bool, stretch: np.ndarray,
                   monitor: bool, drive_states: np.ndarray, enabled: int, flags: np.ndarray,
                   limits: np.ndarray, counters: np.ndarray, means: np.ndarray,
                   complete: bool, warm: bool, anchors: np.ndarray, points: np.ndarray,
                   motion: np.ndarray, tol: float, max_iterations: int, lm: np.ndarray,
                   trace: np.ndarray, limit_ss: float, side: np.ndarray, rate_on: bool,
                   previous: np.ndarray, rate: np.ndarray, alpha: float,
                   gain: float) -> tuple[int, int, bool, int, int, int, float]:
    """Returns (stage, n_low, high, outcome, LM code, iterations, cost). ``stretch``: the
    compliance, tension and length rows of `CableStretch.block`; ``flags``, ``counters``,
    ``means``: the cable monitor's blocks (`CableMonitor`), the watched mask (row 1 of
    ``flags``) receiving the fresh readings of enabled drives; ``motion``: the context's
    (`LoopContext.motion`), its pose (row 0) the warm start and, at `ESTIMATED*`, the new
    pose, its rate (row 1) the new rate at `ESTIMATED` (``rate_on``: the filter runs on);
    ``lm``: the FK's LM buffers as one block (`fk_direct.lm_buffers`)."""
    compliance, stretch_tensions, stretch_lengths = stretch[0], stretch[1], stretch[2]
    bad, watched = flags[0], flags[1]
    collapsed, dead, implausible, low = counters[0], counters[1], counters[2], counters[3]
    mean_meas, mean_cmd = means[0], means[1]
    pose, pose_rate = motion[0], motion[1]
    vec, lens, mats_n, mats6, scratch, arms, units, at = lm_buffers(lm, anchors.shape[0])
    if stretch_on:
        _geometric_into(drum, measured, tension_fresh, commanded, compliance, bound,
                        stretch_tensions, stretch_lengths)
        lengths = stretch_lengths
    else:
        lengths = drum
    if monitor:
        for i in range(watched.shape[0]):
            watched[i] = tension_fresh[i] and drive_states[i] == enabled
        n_low, high = _screen(commanded, measured, watched, bad, limits, collapsed, dead,
                              implausible, mean_meas, mean_cmd, low)
        if n_low > 0 or high:
            return SCREENED, n_low, high, 0, 0, 0, 0.0
    if not complete:
        return INCOMPLETE, 0, False, 0, 0, 0, 0.0
    if not warm:
        return COLD, 0, False, 0, 0, 0, 0.0
    code, lm_code, iterations, cost = _warm_solve(anchors, points, lengths, pose, tol,
                                                  max_iterations, vec, lens, mats_n, mats6,
                                                  scratch, arms, units, at, trace, limit_ss,
                                                  side)
    if code != _SOLVED:
        return FK_DONE, 0, False, code, lm_code, iterations, cost
    for k in range(6):
        pose[k] = vec[0, k]
    if not rate_on or not _pose_rate_into(pose, previous, rate, alpha, gain):
        return ESTIMATED_NO_RATE, 0, False, code, lm_code, iterations, cost
    for k in range(6):
        pose_rate[k] = rate[k]
    return ESTIMATED, 0, False, code, lm_code, iterations, cost


_ENABLED = int(cia402.DriveState.OPERATION_ENABLED)
_MONITORED = (State.RAMP, State.TRACKING, State.HOLD)   # the cable monitor watches these


class Estimator:
    """The loop's estimate stage: FK on this cycle's lengths (drum lengths + stretch,
    controller/stretch.py), warm-started from the last pose; the rate from it; the cable
    monitor's screen on the way. The common cycle is one `_estimate_step`; the rest continues
    here. It judges nothing: what it found (``finding``: the cable monitor's; ``solved``: the
    FK outcome, None when no solve ran; ``failure``) goes to the safety monitor
    (controller/safety.py), which may still withdraw ``ctx.pose_ok``."""

    def __init__(self, ctx: LoopContext, model: RobotModel, fk: ForwardKinematics,
                 velocity: VelocityEstimator, stretch: CableStretch,
                 cables: CableMonitor) -> None:
        self.ctx, self.model, self.fk, self.velocity = ctx, model, fk, velocity
        self.stretch, self.cables = stretch, cables
        self.finding: Finding | None = None
        self.solved: bool | None = None
        self.failure: str | None = None
        st, cm = stretch, cables
        # `_estimate_step`'s fixed arguments
        self._stretch_args = (st.max_deviation_n, st.enabled, st.block)
        self._monitor_args = (cm.flags, cm._limits, cm.counters, cm.means)
        self._fk_args = (model.anchors, model.cable_points, ctx.motion, *fk.warm_block_args)
        self._direct = fk._ta is None          # a warm start is one `_warm_solve`
        self._pose_rate = velocity.source == "pose"

    def update(self, rec: Any, state: State) -> None:
        """This cycle's estimate from the snapshot ``rec`` in supervisor state ``state``."""
        ctx, vel = self.ctx, self.velocity
        self.finding = None
        self.solved = None
        steps = ctx.steps
        monitor = ctx.drives_on and state in _MONITORED and self.cables.broken is None
        warm = ctx.have_pose and self._direct
        previous = vel._previous
        rate_on = ctx.pose_ok and self._pose_rate and previous is not None
        if rate_on:
            alpha, gain = vel._coefficients(steps)
        else:
            previous, alpha, gain = ctx.pose, 0.0, 0.0
        stage, n_low, high, code, lm_code, iterations, cost = _estimate_step(
            rec.lengths, rec.tensions, rec.tension_fresh, ctx.u_cmd, *self._stretch_args,
            monitor, rec.drive_states, _ENABLED, *self._monitor_args, rec.encoders_complete(),
            warm, *self._fk_args, rate_on, previous, vel._rate, alpha, gain)
        if stage >= ESTIMATED:
            ctx.residual = math.sqrt(cost / self.model.n_cables)
            self.solved, self.failure = True, None
            if stage == ESTIMATED_NO_RATE:
                if not ctx.pose_ok:
                    vel.reset(ctx.pose)
                ctx.pose_rate[:] = vel.update(ctx.pose, self._lengths(rec), steps)
            ctx.have_pose = True
            ctx.pose_ok = True
            return
        lengths = self._lengths(rec)
        if stage == SCREENED:
            found = self.cables.conclude(n_low, high, ctx.u_cmd, rec.tensions, lengths,
                                         rec.encoder_fresh,
                                         ctx.pose if ctx.have_pose else None)
            self.finding = found
            if found is not None and found.kind == "cable_break":
                return   # the last pose stays the trustworthy one
            if not rec.encoders_complete():
                stage = INCOMPLETE
        if stage == INCOMPLETE:
            ctx.pose_ok = False
            return
        if stage == FK_DONE:
            result = self.fk.warm_result(lengths, code, lm_code, iterations, cost)
        else:
            result = self.fk.solve(lengths, ctx.pose if ctx.have_pose else None)
        ctx.residual = result.residual_m
        self.solved, self.failure = result.converged, result.failure
        if not result.converged:
            ctx.pose_ok = False
            return
        if not ctx.pose_ok:
            vel.reset(result.pose)
        ctx.have_pose = True
        ctx.pose[:] = result.pose
        ctx.pose_rate[:] = vel.update(ctx.pose, lengths, steps)
        ctx.pose_ok = True

    def _lengths(self, rec: Any) -> np.ndarray:
        """This cycle's lengths as FK takes them: stretch-compensated when on."""
        return self.stretch.lengths if self.stretch.enabled else rec.lengths
