"""The loop's OS policy (controller/realtime.py `loop_policy`): set for the run, undone after,
even when the run raises."""

from __future__ import annotations

import gc
import sys

import pytest
from cdrpr.controller.realtime import SWITCH_INTERVAL_S, loop_policy


def test_the_heap_is_frozen_and_the_collector_off_during_the_run_only() -> None:
    assert gc.isenabled()
    warnings: list[str] = []
    with loop_policy(0, wall_clock=False, gc_freeze=True, warn=warnings.append):
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert warnings == []


def test_the_switch_interval_is_short_on_the_wall_clock_and_restored() -> None:
    before = sys.getswitchinterval()
    with pytest.raises(RuntimeError):
        with loop_policy(0, wall_clock=True, gc_freeze=False, warn=lambda w: None):
            assert sys.getswitchinterval() <= SWITCH_INTERVAL_S
            raise RuntimeError("the run failed")
    assert sys.getswitchinterval() == before
    with loop_policy(0, wall_clock=False, gc_freeze=False, warn=lambda w: None):
        assert sys.getswitchinterval() == before   # lockstep: nothing to win
