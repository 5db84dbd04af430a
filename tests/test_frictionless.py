"""The closed loop without winch friction (a rig with better bearings): the emulator's viscous
and Coulomb friction and the controller's friction feed-forward all at 0. Before the cable-
stretch compensation (controller/stretch.py) and the default's Δ = 1 on rx and rz, the
commanded tensions oscillated with growing amplitude during the start ramp and a cable went
slack at 0.485 s (docs/control.md, "Stability without winch friction")."""

from __future__ import annotations

import dataclasses

import pytest
from cdrpr.tools.config_loader import Config, load_config
from cdrpr.tools.service import ControllerChoice
from cdrpr.tools.session import make_report, run_lockstep

# Measured (lockstep, true pose after the report's settling window): hold 0.033 mm / 0.006°,
# yaw 0.022 mm / 0.008° RMS; commanded tensions 14.6-38.6 N. Asserted with a 6x margin, still
# an order of magnitude below the friction-on bounds of tests/test_service.py.
POSITION_BOUND_MM = 0.2
ANGLE_BOUND_DEG = 0.05


@pytest.fixture(scope="module")
def frictionless() -> Config:
    cfg = load_config()
    emu = cfg.emulator
    emu = dataclasses.replace(emu, winch=dataclasses.replace(
        emu.winch, viscous_friction=0.0, coulomb_friction=0.0))
    model = dataclasses.replace(cfg.robot.winch_friction, viscous_friction=0.0,
                                coulomb_friction=0.0)
    robot = dataclasses.replace(cfg.robot, winch_friction=model)
    return dataclasses.replace(cfg, emulator=emu, robot=robot)


@pytest.mark.parametrize(("trajectory", "duration"), [("hold", 4.0), ("yaw", 12.0)])
def test_the_loop_is_stable_without_winch_friction(frictionless: Config, trajectory: str,
                                                   duration: float) -> None:
    cfg = frictionless
    result = run_lockstep(cfg, ControllerChoice(trajectory=trajectory), duration)
    report = make_report(cfg, result, trajectory=trajectory, duration_s=duration,
                         rate_hz=200.0)
    assert report["exit"] == "completed", report["events"]
    tr = report["tracking"]
    assert tr["rms_position_mm"] <= POSITION_BOUND_MM, tr
    assert tr["rms_angle_deg"] <= ANGLE_BOUND_DEG, tr
    rec = result.loop.record
    n = rec.cycles
    on = rec.commanding[:n]
    u = rec.tensions_cmd[:n][on]
    assert u.min() >= cfg.robot.tension_min.min() - 1e-9
    assert u.max() <= cfg.robot.tension_max.max() + 1e-9
