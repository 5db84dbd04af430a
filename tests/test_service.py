"""The controller service end to end, in lockstep against the emulator (issue: controller
service). Every run goes through the same code path as `cdrpr run --emulate --lockstep`."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cdrpr.controller.supervisor import State
from cdrpr.tools.cli import main
from cdrpr.tools.config_loader import Config, load_config
from cdrpr.tools.service import ControllerChoice
from cdrpr.tools.session import RunResult, make_report, run_lockstep

SINGLE_AXIS = ("sway", "surge", "heave", "pitch", "roll", "yaw")
POSITION_BOUND_MM = 2.0
ANGLE_BOUND_DEG = 0.2
# Single-axis runs are judged over 12 s of tracking (the 3 s start blend plus most of the
# two full periods of the 5 s motion), after the report's settling window.
SINGLE_AXIS_S = 12.0


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config()


def heavier(cfg: Config, scale: float) -> Config:
    emu = cfg.emulator
    emu = dataclasses.replace(emu, mismatch=dataclasses.replace(emu.mismatch, mass_scale=scale))
    return dataclasses.replace(cfg, emulator=emu)


def with_waves(cfg: Config) -> Config:
    emu = cfg.emulator
    emu = dataclasses.replace(emu, disturbance=dataclasses.replace(emu.disturbance, enabled=True))
    return dataclasses.replace(cfg, emulator=emu)


def run(cfg: Config, trajectory: str, duration: float, **choice: object) -> tuple[RunResult, dict]:
    result = run_lockstep(cfg, ControllerChoice(trajectory=trajectory, **choice), duration)
    report = make_report(cfg, result, trajectory=trajectory, duration_s=duration, rate_hz=200.0)
    return result, report


def assert_tensions_within_limits(cfg: Config, result: RunResult) -> None:
    rec = result.loop.record
    u = rec.tensions_cmd[: rec.cycles][rec.commanding[: rec.cycles]]
    assert u.min() >= cfg.robot.tension_min.min() - 1e-9
    assert u.max() <= cfg.robot.tension_max.max() + 1e-9


def test_heave_step_settles_with_the_paper_gains(cfg: Config) -> None:
    result, report = run(cfg, "heave-step", 10.0, preset="paper-heave-step")
    assert report["exit"] == "completed", report["events"]
    rec, truth = result.loop.record, result.truth
    n = rec.cycles
    tracking = (rec.state[:n] == State.TRACKING)
    t = rec.t[:n] - rec.tracking_start_t
    z_err = np.abs(truth[:n, 2] - rec.desired[:n, 2])
    step = 0.15
    step_time = result.loop.trajectory.step_time  # after the start blend and a 1 s hold
    after = tracking & (t >= step_time + 3.0)       # settled within 3 s of the step
    assert after.sum() > 100
    assert z_err[after].max() <= 0.02 * step      # inside the 2 % band
    assert_tensions_within_limits(cfg, result)


def test_heave_step_settles_with_the_default_gains(cfg: Config) -> None:
    """The default preset's stiff surface would demand ~4.5 m/s for the 150 mm step and
    saturate; its braking-curve approach (docs/control.md) completes it, no watchdog trips,
    within the 2 % band well inside a second of the step, tensions within their limits."""
    result, report = run(cfg, "heave-step", 10.0)
    assert report["exit"] == "completed", report["events"]
    assert not any(e["kind"] == "infeasible" for e in report["events"])
    rec, truth = result.loop.record, result.truth
    n = rec.cycles
    tracking = rec.state[:n] == State.TRACKING
    t = rec.t[:n] - rec.tracking_start_t
    step_time = result.loop.trajectory.step_time
    z_err = np.abs(truth[:n, 2] - rec.desired[:n, 2])
    after = tracking & (t >= step_time + 1.0)
    assert after.sum() > 900
    assert z_err[after].max() <= 0.02 * 0.15
    speed = np.abs(np.diff(truth[:n, 2])) / np.diff(rec.t[:n])
    assert speed[tracking[1:]].max() < cfg.safety.max_speed_m_s
    assert truth[:n, 2][tracking].max() < -1.04 + 0.02 * 0.15    # no overshoot past the band
    assert_tensions_within_limits(cfg, result)


def test_a_reference_the_cables_cannot_hold_trips_the_infeasible_watchdog(
        cfg: Config, tmp_path: Path) -> None:
    """Past x ≈ 0.26 m at the home height no bounded tensions hold the platform's weight. A
    reference that goes there (the pre-start check skipped) saturates the tensions, and the
    watchdog stops it as infeasible: the static wrench at the reference pose cannot be held."""
    from cdrpr.controller.trajectory import make_trajectory

    csv = tmp_path / "beyond.csv"
    csv.write_text("t,x,y,z,rx,ry,rz\n0,0,0,-1.19,0,0,0\n4,0.3,0,-1.19,0,0,0\n")

    def unchecked(loop, emu) -> None:   # run_lockstep's configure hook
        loop.trajectory_factory = lambda start: make_trajectory(csv, start, cfg.robot)

    # the 3 s start blend, then 4 s to x = 0.3 m
    result = run_lockstep(cfg, ControllerChoice(trajectory="hold"), 8.0, configure=unchecked)
    fault = result.loop.supervisor.fault
    assert result.outcome.value == "safe_stop"
    assert fault is not None and fault.kind == "infeasible", result.loop.supervisor.events
    assert "cannot hold itself" in fault.detail and " N and " in fault.detail
    assert "N·m" in fault.detail
    rec = result.loop.record
    n = rec.cycles
    x_at_trip = rec.desired[:n, 0][rec.t[:n] <= fault.t].max()
    assert 0.25 < x_at_trip < 0.3
    # the hold regulates to the pose where the fault was seen, not to an older one (the
    # trip cycle's row, already HOLD, still carries that cycle's reference)
    held = rec.desired[:n, 0][rec.state[:n] == State.HOLD][1:]
    assert held.size > 0 and np.all(np.abs(held - rec.estimate[:n, 0][rec.t[:n] == fault.t])
                                    < 1e-12)


PLANTS = {"as configured": lambda c: c, "20 % heavier": lambda c: heavier(c, 1.2),
          "with waves": with_waves}


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("trajectory", SINGLE_AXIS)
def test_single_axis_tracking_meets_the_bounds(cfg: Config, trajectory: str, plant: str
                                               ) -> None:
    """Default settings: 0.1 mm encoders, sensor noise, winch friction all on in the
    emulator; true pose vs desired. The same bounds hold on a 20 % heavier plant and under
    the wave disturbance (rejected by the disturbance estimate)."""
    result, report = run(PLANTS[plant](cfg), trajectory, SINGLE_AXIS_S)
    assert report["exit"] == "completed", report["events"]
    tr = report["tracking"]
    assert tr["rms_position_mm"] <= POSITION_BOUND_MM, tr
    assert tr["rms_angle_deg"] <= ANGLE_BOUND_DEG, tr
    assert_tensions_within_limits(cfg, result)


def test_without_the_disturbance_estimate_a_heavier_plant_sags(cfg: Config) -> None:
    """The paper's controller (no integral action) leaves a steady sag under an unknown
    +20 % payload; the estimate removes it."""
    _, off = run(heavier(cfg, 1.2), "hold", 4.0, disturbance_estimate=False,
                 preset="paper-heave-step")
    _, on = run(heavier(cfg, 1.2), "hold", 4.0, preset="paper-heave-step")
    sag_off = off["tracking"]["rms_per_axis"]["z_mm"]
    sag_on = on["tracking"]["rms_per_axis"]["z_mm"]
    assert sag_off > 3.0
    assert sag_on < 0.5 * sag_off


def test_lockstep_runs_are_reproducible_to_the_bit(cfg: Config) -> None:
    a, _ = run(cfg, "sway", 1.5)
    b, _ = run(cfg, "sway", 1.5)
    n = a.loop.record.cycles
    assert n == b.loop.record.cycles
    np.testing.assert_array_equal(a.loop.record.estimate[:n], b.loop.record.estimate[:n])
    np.testing.assert_array_equal(a.loop.record.tensions_cmd[:n], b.loop.record.tensions_cmd[:n])
    np.testing.assert_array_equal(a.truth, b.truth)


def test_the_cli_run_writes_the_report_and_a_verifiable_recording(tmp_path: Path,
                                                                  monkeypatch) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / ".config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / ".local"))
    monkeypatch.setenv("CI", "1")
    report_path, rrd = tmp_path / "r.json", tmp_path / "run.rrd"
    code = main(["run", "--emulate", "--lockstep", "--trajectory", "sway", "--duration", "1.5",
                 "--report", str(report_path), "--rerun-save", str(rrd)])
    assert code == 0
    report = json.loads(report_path.read_text())
    for key in ("trajectory", "duration_s", "rate_hz", "cycles", "tracking",
                "tracking_estimate", "tension", "timing", "events", "exit"):
        assert key in report
    assert report["exit"] == "completed"
    assert set(report["tracking"]) >= {"rms_position_mm", "max_position_mm", "rms_angle_deg",
                                       "max_angle_deg"}
    assert set(report["tension"]) == {"min_n", "max_n", "limit_min_n", "limit_max_n"}
    assert set(report["timing"]) >= {"compute_us", "period_jitter_us", "deadline_misses"}
    rerun = Path(sys.executable).with_name("rerun")
    verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True,
                            text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr


def test_a_real_bus_needs_the_arming_flag(capsys) -> None:
    code = main(["run", "--interface", "virtual", "--channel", "rig-without-arm",
                 "--duration", "1", "--no-rerun"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--arm" in err[0]


def test_a_rate_the_bus_cannot_carry_is_refused(capsys) -> None:
    code = main(["run", "--emulate", "--lockstep", "--rate", "400", "--no-rerun"])
    assert code == 2
    err = capsys.readouterr().err
    assert "400" in err and "load" in err


def test_a_trajectory_leaving_the_workspace_is_refused_before_start(tmp_path: Path,
                                                                    capsys) -> None:
    csv = tmp_path / "far.csv"
    csv.write_text("t,x,y,z,rx,ry,rz\n0,0,0,-1.19,0,0,0\n2,0.6,0,-1.19,0,0,0\n")
    code = main(["run", "--emulate", "--lockstep", "--trajectory", str(csv), "--no-rerun"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    # the file's rows are checked against the workspace first, and the row is named
    assert len(err) == 1 and "refused: its row at t = 2 s leaves the workspace: x = 0.6000 m" \
        in err[0], err
