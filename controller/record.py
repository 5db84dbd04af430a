"""The cycle's last stage: a row of the run's record, and a copy to telemetry (a ring buffer;
Rerun off the hot path, controller/telemetry.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from cdrpr.controller.context import LoopContext
from cdrpr.controller.supervisor import Supervisor


class TelemetrySink:
    """What the loop needs of telemetry (controller/telemetry.py's Telemetry is one)."""

    def log_cycle(self, t: float, desired: np.ndarray, estimate: np.ndarray,
                  truth: np.ndarray | None, tensions_cmd: np.ndarray,
                  tensions_meas: np.ndarray, lengths: np.ndarray, sliding: np.ndarray,
                  compute_us: float, jitter_us: float, state: int,
                  devices: Any = None) -> None: ...

    def log_event(self, t: float, kind: str, detail: str) -> None: ...


@dataclass
class RunRecord:
    """Per-cycle history of a run (preallocated; rows 0..cycles-1 are valid)."""

    t: np.ndarray            # (n,) s
    cycle: np.ndarray        # (n,) the loop's un-wrapped cycle number (a stall skips some)
    state: np.ndarray        # (n,) supervisor state
    desired: np.ndarray      # (n, 6)
    estimate: np.ndarray     # (n, 6)
    tensions_cmd: np.ndarray  # (n, m)
    tensions_meas: np.ndarray  # (n, m)
    lengths: np.ndarray      # (n, m)
    # the devices as the snapshot saw them: drive torque actual 0x6077 (N·m, NaN where not
    # mapped or never heard), CiA 402 drive state (-1 never heard), per node in the
    # snapshot's heartbeat_nodes order its heartbeat's NMT state (-1 never) and age (cycles
    # since it was last heard, ≥ 2⁶⁰ never), the CAN controller's state (BusErrorState)
    torque_actual: np.ndarray    # (n, m)
    drive_state: np.ndarray      # (n, m) int8
    heartbeat_state: np.ndarray  # (n, nodes) int8
    heartbeat_age: np.ndarray    # (n, nodes) int64
    bus_state: np.ndarray        # (n,) int8
    # the loop wrote the drives' commands in the cycle (from the one every node was seen in:
    # the start-up's enabling and everything after it; `LoopContext.commanding`)
    commanding: np.ndarray       # (n,) bool
    cycles: int = 0
    tracking_start_t: float = math.nan

    @classmethod
    def allocate(cls, n: int, m: int, nodes: int = 0) -> RunRecord:
        return cls(np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int8),
                   np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, m)), np.zeros((n, m)),
                   np.zeros((n, m)), np.zeros((n, m)), np.zeros((n, m), dtype=np.int8),
                   np.zeros((n, nodes), dtype=np.int8), np.zeros((n, nodes), dtype=np.int64),
                   np.zeros(n, dtype=np.int8), np.zeros(n, dtype=bool))

    @property
    def capacity(self) -> int:
        return self.t.shape[0]

    def store(self, k: int, t: float, state: int, ctx: LoopContext, snap: Any) -> None:
        """The next row (``cycles``): cycle ``k`` (rows are the cycles run, so rows and cycle
        numbers part after a skip); nothing once full."""
        i = self.cycles
        if i >= self.capacity:
            return
        self.t[i] = t
        self.cycle[i] = k
        self.state[i] = state
        self.desired[i] = ctx.desired
        self.estimate[i] = ctx.pose
        self.tensions_cmd[i] = ctx.u_cmd
        self.tensions_meas[i] = snap.tensions
        self.lengths[i] = snap.lengths
        self.torque_actual[i] = snap.drive_torque_actual
        self.drive_state[i] = snap.drive_states
        self.heartbeat_state[i] = snap.heartbeat_state
        self.heartbeat_age[i] = snap.heartbeat_age
        self.bus_state[i] = snap.bus_state
        self.commanding[i] = ctx.commanding
        self.cycles = i + 1


class TelemetryFeed:
    """This cycle's copy to ``sink``, and the supervisor's events not yet sent."""

    def __init__(self, sink: TelemetrySink, supervisor: Supervisor,
                 truth: Any = None) -> None:
        self.sink, self.sup, self.truth = sink, supervisor, truth
        self._events_sent = 0

    def send(self, k: int, t: float, ctx: LoopContext, snap: Any, sliding: np.ndarray,
             compute_us: float, jitter_us: float) -> None:
        sink, sup = self.sink, self.sup
        truth = self.truth(k) if self.truth is not None else None
        sink.log_cycle(t, ctx.desired, ctx.pose, truth, ctx.u_cmd, snap.tensions, snap.lengths,
                       sliding, compute_us, jitter_us, int(sup.state), snap)
        if len(sup.events) != self._events_sent:
            for e in sup.events[self._events_sent:]:
                sink.log_event(e.t, e.kind, e.detail)
            self._events_sent = len(sup.events)
