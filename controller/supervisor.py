"""The safety supervisor: the start-up sequence, the watchdogs, and the safe states.

A pure state machine. The loop feeds it what it observed in a cycle; the supervisor answers with
its state, and the first fault it sees becomes an event with a reason that the loop reports,
logs and streams. It never commands anything itself.

States and what the loop commands in each:

- WAIT_NODES: nothing (drives stay disabled, brakes on) until every node's heartbeat is seen.
- ENABLING: FK converged on the first lengths; the drives are walked through CiA 402
  (shutdown → switch on → enable operation) with the target torque already at the ramp's start,
  so a brake that opens finds the load carried.
- RAMP: tensions ramp from their start (the measured tensions clipped into the limits: the
  pretension on a rig resting on its deck, the hanging load's tensions otherwise) to the static
  distribution of the gravity wrench at the estimated pose, over `safety.ramp_s`.
- TRACKING: the SMC follows the trajectory.
- HOLD: a fault while the pose estimate is trustworthy: the SMC regulates to the pose where the
  fault was seen (the static distribution plus feedback, integrator frozen) for `safety.hold_s`.
- STOPPING: tensions ramp to the static distribution at the last trustworthy pose (no feedback),
  then the drives are disabled (their brakes close under load: no drop, no yank).
- STOPPED: drives disabled; the run is over.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from cdrpr.controller.loop_config import SafetyConfig


class State(enum.IntEnum):
    WAIT_NODES = 0
    ENABLING = 1
    RAMP = 2
    TRACKING = 3
    HOLD = 4
    STOPPING = 5
    STOPPED = 6


STATE_NAMES = {s.value: s.name.lower() for s in State}


class Outcome(enum.Enum):
    COMPLETED = "completed"
    SAFE_STOP = "safe_stop"
    ABORTED = "aborted"


@dataclass(frozen=True)
class Event:
    t: float
    kind: str
    detail: str

    def to_dict(self) -> dict[str, object]:
        return {"t": round(self.t, 6), "kind": self.kind, "detail": self.detail}


class Supervisor:
    """Start-up, watchdogs and safe states (see the module docstring)."""

    def __init__(self, cfg: SafetyConfig, period_s: float) -> None:
        self.cfg = cfg
        self.period_s = period_s
        self.state = State.WAIT_NODES
        self.state_since = 0.0
        self.events: list[Event] = []
        self.outcome: Outcome | None = None
        self.fault: Event | None = None
        self.estimate_trusted = False
        self._fk_failures = 0
        self._infeasible = 0     # cycles in a row the static wrench is infeasible
        self._saturated = 0      # cycles of the present saturated spell
        self._last_residual: float | None = None

    # -- transitions -------------------------------------------------------------------
    def _enter(self, state: State, t: float) -> None:
        self.state = state
        self.state_since = t

    def event(self, t: float, kind: str, detail: str) -> Event:
        e = Event(t, kind, detail)
        self.events.append(e)
        return e

    def time_in_state(self, t: float) -> float:
        return t - self.state_since

    def nodes_ready(self, t: float) -> None:
        self.event(t, "nodes", "every node's heartbeat seen")
        self._enter(State.ENABLING, t)

    def drives_enabled(self, t: float) -> None:
        self.event(t, "enabled", "every drive in operation enabled")
        self._enter(State.RAMP, t)

    def ramp_done(self, t: float) -> None:
        self.event(t, "tracking", "tension ramp done, tracking starts")
        self._enter(State.TRACKING, t)

    def complete(self, t: float) -> None:
        """The run reached its duration: a controlled stop, outcome completed."""
        if self.state in (State.STOPPING, State.STOPPED):
            return
        self.outcome = self.outcome or Outcome.COMPLETED
        self.event(t, "complete", "duration reached, controlled stop")
        self._enter(State.STOPPING, t)

    def interrupt(self, t: float, why: str) -> None:
        """SIGINT/SIGTERM: a controlled stop, outcome aborted."""
        if self.state in (State.STOPPING, State.STOPPED):
            return
        self.outcome = Outcome.ABORTED
        self.fault = self.fault or self.event(t, "interrupted", why)
        self._enter(State.STOPPING, t)

    def abort_startup(self, t: float, kind: str, detail: str) -> None:
        """A start-up check failed: nothing was tracking; stop, outcome aborted."""
        self.outcome = Outcome.ABORTED
        self.fault = self.event(t, kind, detail)
        self._enter(State.STOPPING, t)

    def trip(self, t: float, kind: str, detail: str, *, estimate_ok: bool) -> None:
        """A watchdog fired while running: hold if the estimate is trustworthy, else stop."""
        if self.state in (State.STOPPING, State.STOPPED) or self.fault is not None:
            if self.state == State.HOLD and not estimate_ok:
                self.event(t, kind, detail + " (during hold: stopping)")
                self.estimate_trusted = False
                self._enter(State.STOPPING, t)
            return
        self.fault = self.event(t, kind, detail)
        self.outcome = Outcome.SAFE_STOP
        self.estimate_trusted = estimate_ok
        if self.state in (State.WAIT_NODES, State.ENABLING):
            self.outcome = Outcome.ABORTED
        if estimate_ok and self.state in (State.RAMP, State.TRACKING):
            self._enter(State.HOLD, t)
        else:
            self._enter(State.STOPPING, t)

    def hold_done(self, t: float) -> None:
        self._enter(State.STOPPING, t)

    def stopped(self, t: float) -> None:
        self.event(t, "stopped", "drives disabled")
        self._enter(State.STOPPED, t)

    # -- watchdogs: each returns a fault reason or None ------------------------------------
    def watch_fk(self, converged: bool, residual_m: float, failure: str | None) -> str | None:
        if not converged:
            self._fk_failures += 1
            self._last_residual = None
            if self._fk_failures >= self.cfg.fk_failures:
                return f"FK failed {self._fk_failures} cycles in a row: {failure}"
            return None
        self._fk_failures = 0
        last, self._last_residual = self._last_residual, residual_m
        if last is not None and residual_m - last > self.cfg.fk_residual_jump_m:
            return (f"FK residual jumped from {last * 1e3:.2f} mm to {residual_m * 1e3:.2f} mm "
                    "(a cable length is inconsistent)")
        return None

    def watch_distribution(self, t: float, met: bool, where: str,
                           miss: tuple[float, float] | None) -> str | None:
        """Saturation or infeasibility (docs/control.md). ``met``: the tensions produce the
        control law's wrench. ``miss``: None when the static wrench (gravity and the
        reference's feed-forward) is feasible at the estimated and the reference pose, else
        by how much (N, N·m) bounded tensions miss it at the ``where`` pose. Not met but
        holdable is saturation: the closest feasible wrench is commanded, no fault; a
        saturated spell of ``infeasible_cycles`` or more becomes one event when it ends. Not
        holdable ``infeasible_cycles`` cycles in a row is the fault."""
        if met:
            self._infeasible = 0
            n, self._saturated = self._saturated, 0
            if n >= self.cfg.infeasible_cycles:
                self.event(t, "saturation", f"tensions saturated for {n * self.period_s:.3f} s "
                           f"({n} cycles): the closest feasible wrench was commanded")
            return None
        self._saturated += 1
        self._infeasible = 0 if miss is None else self._infeasible + 1
        if miss is not None and self._infeasible >= self.cfg.infeasible_cycles:
            return (f"the robot cannot hold itself: the static wrench at the {where} pose "
                    f"(gravity and the reference's feed-forward) is infeasible "
                    f"{self._infeasible} cycles in a row (the closest bounded tensions miss it "
                    f"by {miss[0]:.1f} N and {miss[1]:.2f} N·m)")
        return None

    def watch_overruns(self, overruns_in_a_row: int) -> str | None:
        if overruns_in_a_row >= self.cfg.overruns_in_a_row:
            return f"{overruns_in_a_row} cycles in a row took longer than a period"
        return None

    def watch_stall(self, late_s: float, skipped: int) -> str | None:
        """A wake-up ``late_s`` after its deadline that skipped ``skipped`` cycles: ridden
        through up to ``max_stall_s`` (the drives hold the last command meanwhile)."""
        if late_s > self.cfg.max_stall_s:
            return (f"the loop woke up {late_s * 1e3:.1f} ms late ({skipped} cycles skipped), "
                    f"over the {self.cfg.max_stall_s * 1e3:g} ms stall limit")
        return None
