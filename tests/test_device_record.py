"""The devices in the run's record and report: each drive's torque actual (0x6077) and CiA 402
state, every node's heartbeat NMT state and age, the CAN controller's state, cycle by cycle,
as the snapshot had them; the report's ``devices`` block sums them up."""

from __future__ import annotations

import numpy as np
import pytest
from cdrpr.controller.supervisor import State
from cdrpr.drivers import cia402
from cdrpr.tools.config_loader import Config, load_config
from cdrpr.tools.service import ControllerChoice
from cdrpr.tools.session import make_report, run_lockstep


@pytest.fixture(scope="module")
def run() -> tuple[Config, object, dict]:
    cfg = load_config()
    result = run_lockstep(cfg, ControllerChoice(trajectory="hold"), 1.0)
    report = make_report(cfg, result, trajectory="hold", duration_s=1.0, rate_hz=200.0)
    return cfg, result, report


def test_the_record_holds_drive_torque_state_and_heartbeats(run) -> None:
    cfg, result, report = run
    assert report["exit"] == "completed"
    rec, snap = result.loop.record, result.loop.hardware.snapshot
    n, m = rec.cycles, cfg.robot.n_cables
    assert rec.torque_actual.shape == (rec.capacity, m)
    assert rec.heartbeat_age.shape == (rec.capacity, len(snap.heartbeat_nodes)) == \
        (rec.capacity, 3 * m)
    tracking = rec.state[:n] == State.TRACKING
    assert tracking.sum() > 150
    assert np.all(rec.drive_state[:n][tracking] == cia402.DriveState.OPERATION_ENABLED)
    torque = rec.torque_actual[:n][tracking]
    window = cfg.robot.tension_max.max() * cfg.robot.drum_radius
    assert np.all(np.isfinite(torque)) and np.all(np.abs(torque) <= window)
    assert np.ptp(torque, axis=0).max() > 0               # it follows the drives, not a constant
    # heartbeats every 200 ms: no node older than that while the run was on
    on = rec.commanding[:n]
    assert int(rec.heartbeat_age[:n][on].max()) <= round(0.2 / 0.005)
    assert np.all(rec.heartbeat_state[:n][on] == cia402.NmtState.OPERATIONAL)
    assert np.all(rec.bus_state[:n] == 0)                  # error active throughout
    np.testing.assert_array_equal(rec.torque_actual[n - 1], snap.drive_torque_actual)


def test_the_report_sums_up_the_devices(run) -> None:
    cfg, _, report = run
    dev = report["devices"]
    assert [d["drive"] for d in dev["drives"]] == list(range(1, cfg.robot.n_cables + 1))
    d1 = dev["drives"][0]
    assert d1["states"][-2:] == ["operation_enabled", "switched_on"]   # enabled, then disabled
    assert 0.0 <= d1["torque_actual_nm"]["min"] < d1["torque_actual_nm"]["max"]
    nodes = dev["nodes"]
    assert len(nodes) == 3 * cfg.robot.n_cables
    assert nodes["encoder 5"]["node_id"] == 0x15
    for name, node in nodes.items():
        assert node["nmt_state"] == "operational" and not node["never_heard"], name
        assert 0.0 < node["heartbeat_age_max_ms"] <= 200.0, name
