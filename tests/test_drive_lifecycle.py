"""The drives' lifecycle, the hardware's (drivers/drive_lifecycle.py): enabling from each
CiA 402 state (a fault reset first) against the emulated drive's state machine, a drive that
never enables (the start-up's message), disabling until none is enabled, ERROR on a fault
while enabled with the healthy drives left enabled, a broken cable's drive isolated; and that
the loop's side knows no controlword."""

from __future__ import annotations

import ast
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.drive_lifecycle import DriveLifecycle, LifecycleState
from cdrpr.sim.drive import Drive

S = cia402.DriveState
L = LifecycleState
ROOT = Path(__file__).resolve().parents[1]


def _drives(*states: S) -> tuple[DriveLifecycle, SimpleNamespace]:
    snap = SimpleNamespace(drive_states=np.array([int(s) for s in states], dtype=np.int16))
    return DriveLifecycle(snap, len(states)), snap


def test_disabled_before_any_request_sends_shutdown() -> None:
    life, _ = _drives(S.SWITCH_ON_DISABLED, S.SWITCH_ON_DISABLED)
    assert life.state == L.DISABLED
    assert life.words() == [cia402.SHUTDOWN] * 2
    assert life.none_enabled and not life.all_enabled


@pytest.mark.parametrize("start", [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON,
                                   S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE, S.FAULT])
def test_enabling_reaches_operation_enabled_from_every_state(start: S) -> None:
    """One `enable` a cycle, the words into the emulated drive's CiA 402 machine
    (sim/drive.py), its state in the next cycle's snapshot: operation enabled from any state
    a drive rests in (a fault reset by its edge first)."""
    drive = Drive(0, timeout_steps=10**6)
    if start == S.FAULT:
        drive.fault(cia402.ERROR_OVERCURRENT)
    else:
        drive.state = start
    life, snap = _drives(start)
    seen = []
    for step in range(12):
        snap.drive_states[0] = int(drive.state)
        seen.append(S(drive.state).name)
        if life.state == L.ENABLED:
            break
        life.enable()
        drive.command(0.5, int(life.words()[0]), step)
    assert drive.state == S.OPERATION_ENABLED and drive.torque == 0.5, seen
    assert life.state == L.ENABLED and life.words() == [cia402.ENABLE_OPERATION]
    if start == S.FAULT:
        assert seen[:2] == ["FAULT", "SWITCH_ON_DISABLED"], seen     # the reset first


@pytest.mark.parametrize("start", [S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE])
def test_no_enabling_command_while_a_drive_passes_a_state_by_itself(start: S) -> None:
    """Not ready to switch on and fault reaction active end by themselves (CiA 402
    transitions 1 and 13): the walk sends disable voltage until they have."""
    life, _ = _drives(start)
    life.enable()
    assert life.words() == [cia402.DISABLE_VOLTAGE]


def test_a_cycle_without_a_request_walks_no_drive_further() -> None:
    life, snap = _drives(S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON)
    life.enable()
    assert life.words() == [cia402.SHUTDOWN, cia402.SWITCH_ON]
    snap.drive_states[:] = [int(S.READY_TO_SWITCH_ON), int(S.SWITCHED_ON)]
    assert life.words() == [cia402.SHUTDOWN, cia402.SWITCH_ON]   # not asked: kept
    assert life.state == L.ENABLING


def test_a_drive_that_never_enables_is_named_with_its_state() -> None:
    life, snap = _drives(S.OPERATION_ENABLED, S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED)
    for _ in range(5):
        life.enable()
        life.words()                    # drive 2 does not follow its switch on
    assert life.state == L.ENABLING and not life.all_enabled
    assert life.first_not_enabled() == (2, "ready_to_switch_on")
    snap.drive_states[1] = -1
    assert life.first_not_enabled() == (2, "never heard")


def test_disable_until_none_is_enabled() -> None:
    life, snap = _drives(S.OPERATION_ENABLED, S.OPERATION_ENABLED)
    life.enable()
    life.words()
    assert life.state == L.ENABLED
    life.disable()
    assert life.state == L.DISABLING
    assert life.words() == [cia402.DISABLE_OPERATION] * 2
    snap.drive_states[0] = int(S.SWITCHED_ON)
    life.words()
    assert life.state == L.DISABLING and not life.none_enabled
    snap.drive_states[1] = int(S.SWITCHED_ON)
    assert life.none_enabled
    assert life.words() == [cia402.DISABLE_OPERATION] * 2
    assert life.state == L.DISABLED
    life.disable()                      # none enabled: disabled at once
    assert life.state == L.DISABLED


def test_a_fault_while_enabled_is_error_and_the_healthy_drives_stay_enabled() -> None:
    life, snap = _drives(S.OPERATION_ENABLED, S.OPERATION_ENABLED, S.OPERATION_ENABLED)
    life.enable()
    life.words()
    snap.drive_states[1] = int(S.FAULT)
    words = life.words()
    assert life.state == L.ERROR
    assert words == [cia402.ENABLE_OPERATION] * 3   # no reset, no disable: a hold
    assert life.first_not_enabled() == (2, "fault")


def test_an_isolated_drive_is_disabled_and_left_out_of_the_walk() -> None:
    life, _ = _drives(S.SWITCH_ON_DISABLED, S.SWITCH_ON_DISABLED)
    life.isolate(np.array([True, False]))
    life.enable()
    assert life.words() == [cia402.SHUTDOWN, cia402.DISABLE_OPERATION]


@pytest.mark.parametrize("path", ["controller/handlers.py", "controller/loop.py",
                                  "controller/supervisor.py", "controller/context.py",
                                  "controller/gate.py"])
def test_the_loop_side_knows_no_controlword(path: str) -> None:
    """Enabling is the hardware's: the loop, the supervisor, the handlers, the context and
    the gate import no CiA 402 and name no controlword."""
    tree = ast.parse((ROOT / path).read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any("cia402" in (m or "") for m in imported)
    names = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert "controlword" not in names and "command_towards_enabled" not in names
