"""What each supervisor state commands (controller/supervisor.py has the sequence): one small
object per state with ``step(t)``, called once a cycle after the safety monitor, on the loop's
context. A handler asks the control law (controller/control_law.py) for tensions and hands the
wanted ones to the command gate (controller/gate.py); it tells the supervisor where the
sequence is (nodes ready, drives enabled, ramp done, hold over, stopped) and the start-up's
timeouts (no heartbeat, a drive that does not enable), never a fault of its own.

Drive enabling is the hardware's lifecycle (drivers/drive_lifecycle.py): the start-up asks
``hardware.enable_drives()`` once a cycle until the hardware reports every drive enabled, the
stop asks ``hardware.disable_drives()``; no handler knows a controlword. Each request is one
cycle's work in the hardware's write, so enabling still takes as many cycles, with SYNCs,
receive windows and records, as the drives take.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from cdrpr.controller.context import LoopContext
from cdrpr.controller.control_law import ControlLaw
from cdrpr.controller.gate import CommandGate
from cdrpr.controller.loop_config import SafetyConfig
from cdrpr.controller.supervisor import Supervisor
from cdrpr.controller.trajectory import Trajectory
from cdrpr.controller.winch import WinchTorques
from cdrpr.drivers.hardware import Hardware


@dataclass(frozen=True)
class Parts:
    """What the handlers share: the context, the supervisor, the hardware's snapshot, the
    control law, the gate, the safety configuration, the hardware (its drives' lifecycle:
    ``enable_drives``, ``disable_drives``, the view ``drives``)."""

    ctx: LoopContext
    sup: Supervisor
    snap: Any
    law: ControlLaw
    gate: CommandGate
    cfg: SafetyConfig
    hw: Hardware


class Handler:
    """A state's handler on the shared `Parts`."""

    def __init__(self, parts: Parts) -> None:
        self.ctx, self.sup, self.snap = parts.ctx, parts.sup, parts.snap
        self.law, self.gate, self.cfg = parts.law, parts.gate, parts.cfg
        self.hw = parts.hw

    def hold_reference(self) -> None:
        """The reference: the hold pose, at rest."""
        ctx = self.ctx
        ctx.desired[:] = ctx.hold_pose
        ctx.desired_rate[:] = 0.0
        ctx.desired_acc[:] = 0.0


class StartUp(Handler):
    """Nothing is commanded until every node's heartbeat is seen and FK converged; then the
    trajectory is built from the pose the platform is at, the ramp's start and target set,
    and the commands go out (``ctx.commanding``). ``resync_at``: after that set-up, the cycle
    the clock resumes at (not timed). From the next cycle on, the hardware is asked to enable
    the drives (its lifecycle, one step a cycle, the target torque already the ramp's start);
    all enabled: the ramp; not within ``safety.enable_timeout_s``: the start-up is aborted,
    naming the first drive not enabled and its state."""

    def __init__(self, parts: Parts, node_names: dict[int, str],
                 trajectory_factory: Any) -> None:
        super().__init__(parts)
        self.node_names = node_names
        self.trajectory_factory = trajectory_factory
        rec = self.snap
        self._required = np.array([s for s, n in enumerate(rec.heartbeat_nodes)
                                   if n in node_names])
        self.resync_at: int | None = None
        self._enabling_since = 0.0

    def step(self, t: float) -> None:
        if self.ctx.commanding:
            self._enable(t)
        else:
            self._wait(t)

    def _wait(self, t: float) -> None:
        sup, rec, ctx = self.sup, self.snap, self.ctx
        seen = rec.heartbeat_seen[self._required]
        missing = [rec.heartbeat_nodes[s] for s, c in zip(self._required, seen, strict=True)
                   if c == 0]
        if not missing and ctx.pose_ok:
            sup.nodes_ready(t)
            ctx.commanding = True
            self._enabling_since = t
            try:  # build and check the trajectory from the pose the platform is at
                ctx.trajectory = self.trajectory_factory(ctx.pose.copy())
            except ValueError as exc:
                sup.abort_startup(t, "trajectory", str(exc))
                return
            finally:   # a deliberate pause before the drives are on
                self.resync_at = round(t / ctx.period) + 1
            ctx.hold_pose[:] = ctx.pose
            ctx.u_start[:] = np.clip(rec.tensions, ctx.u_min, ctx.u_max)
            self.gate.reset(ctx.u_start)
            ctx.u_target[:] = self.law.static_tensions(ctx.pose)
            return
        timeout = self.cfg.heartbeat_timeout_s
        if t >= timeout:
            if missing:
                names = ", ".join(self.node_names.get(n, f"0x{n:02X}") for n in missing[:4])
                more = f" and {len(missing) - 4} more" if len(missing) > 4 else ""
                sup.abort_startup(t, "startup", f"no heartbeat from {names}{more} within "
                                  f"{timeout} s")
            else:
                sup.abort_startup(t, "startup", "FK did not converge on the first lengths "
                                  f"(residual {ctx.residual * 1e3:.2f} mm; check the geometry, "
                                  "encoder.length_at_zero and, for a platform hanging far "
                                  "from the middle of its tension range, "
                                  "winch.stretch_max_deviation)")

    def _enable(self, t: float) -> None:
        sup, hw = self.sup, self.hw
        hw.enable_drives()
        self.ctx.drives_on = True
        if hw.drives.all_enabled:
            sup.drives_enabled(t)
            self.law.reset(self.snap.lengths)
        elif t - self._enabling_since >= self.cfg.enable_timeout_s:
            drive, name = hw.drives.first_not_enabled()
            sup.abort_startup(t, "startup", f"drive {drive} did not reach operation "
                              f"enabled within {self.cfg.enable_timeout_s} s (state {name})")


class Ramp(Handler):
    """Closed loop from the first cycle: the regulator holds the start pose while its share of
    the command grows from 0 to 1 over ``safety.ramp_s`` (torque-controlled winches do not
    hold position by themselves: an open-loop ramp lets the platform drift); then tracking."""

    def __init__(self, parts: Parts, record: Any) -> None:
        super().__init__(parts)
        self.record = record

    def step(self, t: float) -> None:
        ctx, ramp = self.ctx, self.cfg.ramp_s
        s = 1.0 if ramp <= 0 else min(1.0, self.sup.time_in_state(t) / ramp)
        self.hold_reference()
        u = self.law.tensions(t, self.snap.lengths) if ctx.pose_ok else ctx.u_target
        self.gate.tensions(ctx.u_start + smoothstep(s) * (u - ctx.u_start))
        if s >= 1.0:
            self.sup.ramp_done(t)
            ctx.tracking_t0 = t
            self.record.tracking_start_t = t
            trajectory: Trajectory = ctx.trajectory  # type: ignore[assignment]
            trajectory.sample_into(0.0, ctx.desired, ctx.desired_rate, ctx.desired_acc)


class Track(Handler):
    """The SMC follows the trajectory; the winch feed-forward follows its reference."""

    def __init__(self, parts: Parts, winch: WinchTorques) -> None:
        super().__init__(parts)
        self.winch = winch

    def step(self, t: float) -> None:
        ctx = self.ctx
        trajectory: Trajectory = ctx.trajectory  # type: ignore[assignment]
        trajectory.sample_into(t - ctx.tracking_t0, ctx.desired, ctx.desired_rate,
                               ctx.desired_acc)
        self.gate.tensions(self.law.tensions(t, self.snap.lengths, self.winch))


class Hold(Handler):
    """After a fault with a trustworthy estimate: the SMC regulates to the pose where the fault
    was seen (`enter`: captured, integrator frozen) for ``safety.hold_s``; then stopping."""

    def enter(self) -> None:
        self.ctx.hold_pose[:] = self.ctx.pose
        self.law.smc.freeze_integrator(True)

    def step(self, t: float) -> None:
        self.hold_reference()
        if self.ctx.pose_ok:
            self.gate.tensions(self.law.tensions(t, self.snap.lengths))
        if self.sup.time_in_state(t) >= self.cfg.hold_s:
            self.sup.hold_done(t)


class Stop(Handler):
    """Tensions blend to the static distribution at the last trustworthy pose (no feedback)
    over ``safety.stop_ramp_s``, then the hardware disables every drive (their brakes close
    under load: no drop, no yank) — stopped once none is in operation enabled, or 0.2 s
    later. The blend's ends are taken on the first cycle of the state, whether the state
    began in this cycle (a trip in the safety monitor) or in the previous one (the end of a
    hold)."""

    def __init__(self, parts: Parts) -> None:
        super().__init__(parts)
        self._blend_of = math.nan    # `state_since` of the STOPPING whose blend ends are set

    def step(self, t: float) -> None:
        sup, ctx = self.sup, self.ctx
        in_state = sup.time_in_state(t)
        if sup.state_since != self._blend_of:
            self._blend_of = sup.state_since
            ctx.u_start[:] = ctx.u_cmd
            pose = ctx.pose if ctx.pose_ok else ctx.hold_pose
            ctx.u_target[:] = self.law.static_tensions(pose) if ctx.drives_on else ctx.u_cmd
        ramp = self.cfg.stop_ramp_s
        s = 1.0 if ramp <= 0 else min(1.0, in_state / ramp)
        self.gate.tensions(ctx.u_start + smoothstep(s) * (ctx.u_target - ctx.u_start))
        if s >= 1.0:
            self.hw.disable_drives()
            if not ctx.drives_on or self.hw.drives.none_enabled:
                ctx.drives_on = False
                sup.stopped(t)
            elif in_state >= ramp + 0.2:
                ctx.drives_on = False
                sup.stopped(t)


def smoothstep(s: float) -> float:
    """C¹ ramp 0 → 1."""
    return s * s * (3.0 - 2.0 * s)
