"""The supervisor, the one who decides: the start-up sequence, the first fault's reaction
(hold with a trustworthy estimate, else stop), a later untrustworthy finding ending a hold,
and `on_enter` telling the handlers a state began."""

from __future__ import annotations

from cdrpr.controller.supervisor import Outcome, State, Supervisor
from cdrpr.tools.config_loader import load_config

CFG = load_config(None)


def _running() -> tuple[Supervisor, list[tuple[State, float]]]:
    entered: list[tuple[State, float]] = []
    sup = Supervisor(CFG.safety, 0.005, on_enter=lambda s, t: entered.append((s, t)))
    sup.nodes_ready(0.1)
    sup.drives_enabled(0.2)
    sup.ramp_done(0.7)
    return sup, entered


def test_the_start_up_sequence_enters_each_state_once() -> None:
    sup, entered = _running()
    assert entered == [(State.RAMP, 0.2), (State.TRACKING, 0.7)]   # enabling: the hardware's
    assert not hasattr(State, "ENABLING")
    assert [e.kind for e in sup.events] == ["nodes", "enabled", "tracking"]


def test_a_fault_with_a_good_estimate_holds_a_later_bad_one_stops() -> None:
    sup, entered = _running()
    sup.trip(1.0, "tracking", "position error", estimate_ok=True)
    assert sup.state == State.HOLD and entered[-1] == (State.HOLD, 1.0)
    assert sup.outcome == Outcome.SAFE_STOP and sup.fault.kind == "tracking"
    sup.trip(1.1, "emcy", "another", estimate_ok=True)   # already holding: nothing new
    assert sup.state == State.HOLD and len(sup.events) == 4
    sup.trip(1.2, "fk", "FK failed", estimate_ok=False)
    assert sup.state == State.STOPPING and sup.fault.kind == "tracking"
    assert sup.events[-1].detail == "FK failed (during hold: stopping)"


def test_a_fault_before_tracking_aborts_and_completion_stops() -> None:
    sup = Supervisor(CFG.safety, 0.005)
    sup.trip(0.05, "node_reset", "restarted", estimate_ok=True)
    assert sup.state == State.STOPPING and sup.outcome == Outcome.ABORTED
    sup, _ = _running()
    sup.complete(9.0)
    assert sup.state == State.STOPPING and sup.outcome == Outcome.COMPLETED
    sup.stopped(9.6)
    assert sup.state == State.STOPPED and sup.events[-1].kind == "stopped"
