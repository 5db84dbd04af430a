"""The safety supervisor: the start-up sequence and the safe states.

A pure state machine, the only one who decides transitions: the safety monitor
(controller/safety.py) hands it every finding of the watchdogs and detectors (`trip`), the
state handlers (controller/handlers.py) report where the sequence is (`nodes_ready`,
`ramp_done`, ...); the first fault becomes an event with a reason that the loop reports, logs
and streams. It never commands anything itself; `on_enter` tells the handlers a state began.

States and what the loop commands in each:

- STARTUP: nothing commanded (drives stay disabled, brakes on) until every node's heartbeat is
  seen and FK converged on the first lengths (`nodes_ready`: the trajectory is built from that
  pose); then the hardware enables the drives (its lifecycle, drivers/drive_lifecycle.py: the
  supervisor knows no CiA 402) with the target torque already at the ramp's start, so a brake
  that opens finds the load carried, until all report operation enabled (`drives_enabled`).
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
from collections.abc import Callable
from dataclasses import dataclass

from cdrpr.controller.loop_config import SafetyConfig


class State(enum.IntEnum):
    # 1 was ENABLING (now the hardware's lifecycle, within STARTUP): the numbers a record
    # holds keep their meaning
    STARTUP = 0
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

    def __init__(self, cfg: SafetyConfig, period_s: float,
                 on_enter: Callable[[State, float], None] | None = None) -> None:
        self.cfg = cfg
        self.period_s = period_s
        self.on_enter = on_enter
        self.state = State.STARTUP
        self.state_since = 0.0
        self.events: list[Event] = []
        self.outcome: Outcome | None = None
        self.fault: Event | None = None

    # -- transitions -------------------------------------------------------------------
    def _enter(self, state: State, t: float) -> None:
        self.state = state
        self.state_since = t
        if self.on_enter is not None:
            self.on_enter(state, t)

    def event(self, t: float, kind: str, detail: str) -> Event:
        e = Event(t, kind, detail)
        self.events.append(e)
        return e

    def time_in_state(self, t: float) -> float:
        return t - self.state_since

    def nodes_ready(self, t: float) -> None:
        """Every node seen, FK converged: the start-up goes on with the drives' enabling."""
        self.event(t, "nodes", "every node's heartbeat seen")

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
                self._enter(State.STOPPING, t)
            return
        self.fault = self.event(t, kind, detail)
        self.outcome = Outcome.SAFE_STOP
        if self.state == State.STARTUP:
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
