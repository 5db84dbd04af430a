"""The fault matrix of docs/faults.md, one lockstep run per row (tools/faultlab.py).

Every row: the expected outcome and first fault event, detected within the row's cycle
budget (hard faults: 3), no command outside [u_min, u_max] in the record or on the bus
(decoded drive commands), and a run that ends with every drive disabled. "At rest" is the
``hold`` trajectory with the fault at T = 1.0 s (tracking from 0.515 s); "mid-trajectory"
is ``sway`` with the fault at T = 1.8 s, 1.3 s into its start-up blend (moving at ~4 cm/s).
Fault times are emulator time from its first SYNC; event times are the loop's k · period;
the two are one clock (the loop sends SYNC k at t = k · period from k = 0).
"""

from __future__ import annotations

import numpy as np
import pytest
from cdrpr.drivers import cia402
from cdrpr.sim.faults import parse_fault
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.faultlab import (
    MATRIX,
    Extras,
    command_violations,
    run_fault,
)

CFG = load_config(None)
U_MIN = np.array(CFG.robot.tension_min)
U_MAX = np.array(CFG.robot.tension_max)
ROWS = MATRIX


def _ends_disabled(run) -> bool:  # type: ignore[no-untyped-def]
    last = {}
    for i, _, cw in run.commands:
        last[i] = cw
    return len(last) == 8 and not any(cia402.is_enable_operation(cw) for cw in last.values())


def _check_common(run) -> None:  # type: ignore[no-untyped-def]
    assert command_violations(run, U_MIN, U_MAX, CFG.robot.drum_radius) == []
    assert _ends_disabled(run), "the run must end with every drive disabled"
    sup = run.loop.supervisor
    assert sup.state.name == "STOPPED"


@pytest.mark.parametrize(("fault", "where", "outcome", "kind", "within"), ROWS,
                         ids=[f"{r[0]}-{r[1][0]}" for r in ROWS])
def test_fault_matrix_row(fault, where, outcome, kind, within) -> None:  # type: ignore[no-untyped-def]
    trajectory, duration, at = where
    spec = parse_fault(f"{fault}@{at}")
    run = run_fault(CFG, trajectory, duration, [spec])
    _check_common(run)
    sup = run.loop.supervisor
    assert run.result.outcome.value == outcome, [e.to_dict() for e in sup.events]
    faults = [e for e in sup.events if e.kind not in
              ("nodes", "enabled", "tracking", "complete", "stopped")]
    if kind is None:
        assert faults == []
        return
    first = faults[0]
    assert first.kind == kind, [e.to_dict() for e in faults]
    cycles = round((first.t - at) / run.loop.period)
    assert 0 <= cycles <= within, f"detected {cycles} cycles after the fault: {first}"
    if outcome == "safe_stop":
        assert sup.fault is first


def test_hard_faults_detected_within_three_cycles_but_one_documented_row() -> None:
    rows = [r for r in ROWS if r[0].split(":")[0] in ("bus-silence", "cable-break",
                                                      "drive-fault")]
    assert len(rows) == 7
    assert [r[0] for r in rows if r[4] > 3] == ["cable-break:4"]


def test_random_frame_loss_of_ten_percent_stops_on_three_missing_in_a_row() -> None:
    run = run_fault(CFG, "hold", 2.0, (), Extras(loss=0.10, loss_seed=3, loss_start_s=1.0))
    _check_common(run)
    loss = run.wrappers["loss"]
    fault = run.loop.supervisor.fault
    assert fault is not None and fault.kind == "sensor_stale"
    assert run.result.outcome.value == "safe_stop"
    # isolated losses were ridden through before three in a row came
    lost_before = loss.dropped
    assert lost_before > 16 and fault.t > 1.0
    assert "3 cycles" in fault.detail


def test_junk_bursts_are_counted_and_do_not_starve_the_loop() -> None:
    run = run_fault(CFG, "hold", 1.0, (), Extras(junk_unknown=40, junk_wrong_length=40,
                                                  junk_start_s=0.8))
    _check_common(run)
    assert run.result.outcome.value == "completed"
    junk = run.wrappers["junk"]
    errors = run.loop.hardware.snapshot.stats.to_dict()["errors"]
    assert junk.injected_unknown > 0
    assert errors["unknown_id"] == junk.injected_unknown
    assert errors["wrong_length"] == junk.injected_wrong_length
    # the loop still sees every sensor frame of every cycle
    assert not any(e.kind == "sensor_stale" for e in run.loop.supervisor.events)


def test_emulator_restart_mid_run_is_a_safe_stop() -> None:
    run = run_fault(CFG, "hold", 1.5, (), Extras(restart_at_s=1.0))
    _check_common(run)
    fault = run.loop.supervisor.fault
    assert fault is not None and fault.kind == "node_reset", fault
    assert round((fault.t - 1.0) / run.loop.period) == 0
    assert run.result.outcome.value == "safe_stop"


def test_cable_break_stops_on_seven_with_the_broken_cable_out() -> None:
    run = run_fault(CFG, "hold", 1.5, [parse_fault("cable-break:3@1.0")])
    loop = run.loop
    assert loop.active.tolist() == [True, True, False, True, True, True, True, True]
    assert loop.distributor.active.tolist() == loop.active.tolist()
    # the broken cable's drive goes off in the cycle of the detection
    k = round(loop.supervisor.fault.t / loop.period)
    rows = [cw for n, (i, _, cw) in enumerate(run.commands) if i == 2]
    assert not cia402.is_enable_operation(rows[-1])
    # the true tensions of the seven stay inside the limits until the drives are disabled
    truth = run.result.truth_arrays
    assert truth is not None
    rec = loop.record
    stop_k = int(np.flatnonzero(rec.state[:rec.cycles] == 6)[0])
    ten = truth["tensions"][k:stop_k]
    seven = np.delete(ten, 2, axis=1)
    assert seven.max() <= U_MAX.max()


def test_a_delayed_node_is_late_and_stale_the_same_way_every_run() -> None:
    """`delay`: the slow node's PDOs come after the window, before the next SYNC — counted
    late and dropped, `sensor_stale` names its encoder within 4 cycles; two lockstep runs
    give the same events, records and frame counts."""
    runs = [run_fault(CFG, "hold", 1.5, [parse_fault("delay:5@1.0")]) for _ in range(2)]
    events = []
    for run in runs:
        _check_common(run)
        sup = run.loop.supervisor
        first = next(e for e in sup.events if e.kind not in ("nodes", "enabled", "tracking"))
        assert first.kind == "sensor_stale" and first.detail.startswith("encoder 5:")
        assert 0 <= round((first.t - 1.0) / run.loop.period) <= 4
        stats = run.loop.hardware.snapshot.stats.to_dict()
        assert stats["errors"]["late"] >= 2 * 3          # encoder 5 and tension sensor 5
        events.append(([e.to_dict() for e in sup.events], stats))
    assert events[0] == events[1]
    a, b = (r.loop.record for r in runs)
    assert a.cycles == b.cycles
    for name in ("state", "estimate", "tensions_cmd", "tensions_meas", "lengths"):
        assert np.array_equal(getattr(a, name)[:a.cycles], getattr(b, name)[:b.cycles],
                              equal_nan=True), name
