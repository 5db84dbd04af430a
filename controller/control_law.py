"""The control law a state's handler asks for tensions: the SMC wrench (eq. 30) distributed
over the cables, Aᵀ(X̂)·u = w within [u_min, u_max] (controller/tension.py) — or a tension law
in their place (e.g. controller/joint_space.py) — and the static tensions of a pose (gravity
only, for ramps and stops). The distribution's outcome goes to the safety monitor's watchdog;
the tensions returned still pass the command gate (controller/gate.py)."""

from __future__ import annotations

import math
import time
from typing import Protocol

import numpy as np
from cdrpr.controller.context import LoopContext
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.kinematics import structure_at_pose_into
from cdrpr.controller.model import RobotModel
from cdrpr.controller.safety import SafetyMonitor
from cdrpr.controller.smc import SlidingModeController, _update_into
from cdrpr.controller.tension import TensionDistributor
from cdrpr.controller.timing import DIST, SMC, CycleTimer
from cdrpr.controller.winch import WinchTorques, _feedforward_into
from numba import njit


@njit(cache=True)
def _wrench_step(anchors: np.ndarray, points: np.ndarray, ik: np.ndarray, lengths: np.ndarray,
                 at: np.ndarray, new_pose: bool, motion: np.ndarray, feedforward: bool,
                 coefficients: np.ndarray, dt: float, have_rate: bool, t_scratch: np.ndarray,
                 rate: np.ndarray, ff_out: np.ndarray, axes: np.ndarray, estimate: bool,
                 integrate: bool, law: np.ndarray, mass: float, inertia_p: np.ndarray,
                 com_p: np.ndarray, weight: np.ndarray, work: np.ndarray,
                 vec: np.ndarray) -> None:
    """The wrench stage of one cycle in one call, each kernel as it is, in the loop's order:
    Aᵀ at the pose estimate when ``new_pose`` (kinematics.structure_at_pose_into), the winch
    feed-forward along the reference when ``feedforward`` (winch._feedforward_into), the SMC
    wrench of eq. (30) (smc._update_into). ``ik``: R and the IK's arms and unit vectors, rows
    of one block (3 + 2m, 3); ``motion``: the context's X̂, X̂̇, X_d, Ẋ_d, Ẍ_d
    (`LoopContext.motion`); ``law``: the SMC's vectors and M (`SlidingModeController.block`,
    w in its row 8)."""
    m = anchors.shape[0]
    pose, pose_rate = motion[0], motion[1]
    desired, desired_rate, desired_acc = motion[2], motion[3], motion[4]
    if new_pose:
        structure_at_pose_into(anchors, points, pose, ik[:3], ik[3:3 + m], ik[3 + m:],
                               lengths, at)
    if feedforward:
        _feedforward_into(at, desired, desired_rate, coefficients, dt, have_rate, t_scratch,
                          rate, ff_out)
    _update_into(desired, desired_rate, desired_acc, pose, pose_rate, axes, estimate,
                 integrate, law[0], law[1], law[2], law[3], law[4], law[5], mass, inertia_p,
                 com_p, weight, work, vec, law[9:], law[6], law[7], law[8])


class TensionLaw(Protocol):
    """A control law that maps the reference and the measured cable lengths straight to
    tensions, in place of SMC + distribution (e.g. controller/joint_space.py). The loop still
    runs FK for its watchdogs, and every tension it returns passes the command gate."""

    def reset(self, lengths: np.ndarray) -> None: ...

    def update(self, desired: np.ndarray, desired_rate: np.ndarray, desired_acc: np.ndarray,
               lengths: np.ndarray) -> np.ndarray: ...


class ControlLaw:
    """SMC + distribution (or ``tension_law``) on the loop's context."""

    def __init__(self, ctx: LoopContext, model: RobotModel, dynamics: TaskSpaceDynamics,
                 smc: SlidingModeController, distributor: TensionDistributor,
                 monitor: SafetyMonitor, timer: CycleTimer,
                 tension_law: TensionLaw | None = None) -> None:
        self.ctx, self.model, self.dynamics = ctx, model, dynamics
        self.smc, self.distributor, self.monitor, self.timer = smc, distributor, monitor, timer
        self.tension_law = tension_law
        # the infeasibility watchdog's own distribution of the static wrench (full limits)
        self._holding = TensionDistributor(model.config)
        m = model.n_cables
        self._at = np.zeros((6, m))   # Aᵀ at the pose estimate of cycle `_at_k`
        self._at_k = -1
        ik = np.zeros((3 + 2 * m, 3))      # R, the arms, the unit vectors (`_wrench_step`)
        self._ik = (ik[:3], ik[3:3 + m], ik[3 + m:], np.zeros(m))
        self._pose_args = (model.anchors, model.cable_points, ik, self._ik[3], self._at)
        # `_wrench_step`'s feed-forward arguments when there is none (never read)
        self._no_feedforward = (np.zeros(4), 0.0, False, np.zeros((3, 3)), np.zeros(m),
                                np.zeros(m))

    def set_active(self, active: np.ndarray) -> None:
        """Distribute over the ``active`` cables only (a broken one left out)."""
        self.distributor.set_active(active)
        self._holding.set_active(active)

    def reset(self, lengths: np.ndarray) -> None:
        """The drives are on: the law starts from the pose (and ``lengths``) it is at."""
        self.smc.reset(self.ctx.pose)
        if self.tension_law is not None:
            self.tension_law.reset(lengths)

    def structure(self) -> np.ndarray:
        """Aᵀ at this cycle's pose estimate, computed once per cycle (the winch feed-forward
        and the distribution share it)."""
        ctx = self.ctx
        if self._at_k != ctx.k:
            structure_at_pose_into(self.model.anchors, self.model.cable_points, ctx.pose,
                                   *self._ik, self._at)
            self._at_k = ctx.k
        return self._at

    def tensions(self, t: float, lengths: np.ndarray, winch: WinchTorques | None = None
                 ) -> np.ndarray:
        """This cycle's tensions toward the context's reference (``lengths``: the measured
        ones, for a tension law); with ``winch``, its feed-forward along the reference too
        (while tracking). The SMC time (Aᵀ and the feed-forward included) and the
        distribution's go to the timer; the returned array may be reused by the next call."""
        ctx = self.ctx
        if self.tension_law is not None:
            if winch is not None:
                winch.update_reference(self.structure(), ctx.desired, ctx.desired_rate,
                                       ctx.steps)
            return self.tension_law.update(ctx.desired, ctx.desired_rate, ctx.desired_acc,
                                           lengths)
        clock = time.perf_counter_ns
        a = clock()
        smc, at = self.smc, self._at
        ff = winch is not None and winch.enabled
        estimate = smc.disturbance_estimate
        _wrench_step(*self._pose_args, self._at_k != ctx.k, ctx.motion, ff,
                     *(winch.call_args(ctx.steps) if ff else self._no_feedforward),  # type: ignore[union-attr]
                     smc._axes, estimate, smc.integrating, smc.block, *smc.dynamics_args)
        self._at_k = ctx.k
        w = smc.wrench
        b = clock()
        u = self.distributor.solve_inside(at, w)
        timer = self.timer
        timer.record_stage(SMC, (b - a) * 1e-3)
        if u is not None:   # the common cycle: the unconstrained optimum met the wrench
            timer.record_stage(DIST, (clock() - b) * 1e-3)
            smc.note_saturation(None)
            self.monitor.distribution(t, True, "estimated", None)
            return u
        dist = self.distributor.solve(at, w)
        timer.record_stage(DIST, (clock() - b) * 1e-3)
        if dist.feasible:
            self.smc.note_saturation(None)
            self.monitor.distribution(t, True, "estimated", None)
        else:   # saturated: the SMC learns the shortfall; a fault only if it cannot hold itself
            self.smc.note_saturation(w - at.dot(dist.tensions))
            where, miss = "estimated", self._static_miss(ctx.pose, at)
            if miss is None:
                where, miss = "reference", self._static_miss(ctx.desired, None)
            self.monitor.distribution(t, False, where, miss)
        return dist.tensions

    def static_tensions(self, pose: np.ndarray) -> np.ndarray:
        """The distribution of the gravity wrench at ``pose`` (no feedback)."""
        at = self.model.structure_matrix(self.model.cable_state(pose))
        return self.distributor.solve(at, self.dynamics.static_wrench(pose)).tensions

    def _static_miss(self, pose: np.ndarray, at: np.ndarray | None
                     ) -> tuple[float, float] | None:
        """The static wrench at ``pose`` — gravity and the reference's feed-forward,
        M·Ẍ_d + C·Ẋ_d − G (eq. 25, no feedback) — against the full tension limits: by how much
        (N, N·m) the closest bounded tensions miss it, None when they meet it."""
        if at is None:
            at = self.model.structure_matrix(self.model.cable_state(pose))
        ctx = self.ctx
        mm, c_term, g_term = self.dynamics.terms(pose, ctx.desired_rate)
        static = mm.dot(ctx.desired_acc) + c_term - g_term
        held = self._holding.solve(at, static)
        if held.feasible:
            return None
        r = static - at.dot(held.tensions)
        return math.sqrt(float(r[:3].dot(r[:3]))), math.sqrt(float(r[3:].dot(r[3:])))
