"""The fault spec parser (CLI and YAML) and the per-cycle fault schedule."""

from __future__ import annotations

import math

import pytest
from cdrpr.config.schema import ConfigError
from cdrpr.sim.faults import (
    FAULT_KINDS,
    FaultSchedule,
    FaultSpec,
    FaultSpecError,
    FaultState,
    check_devices,
    parse_fault,
    parse_faults,
)


def test_parse_every_kind() -> None:
    for kind in FAULT_KINDS:
        text = f"{kind}@1.5" if kind == "bus-silence" else f"{kind}:3@1.5"
        spec = parse_fault(text)
        assert spec.kind == kind
        assert spec.at == 1.5
        assert spec.duration is None
        assert spec.device == (None if kind == "bus-silence" else 3)
        assert parse_fault(str(spec)) == spec


def test_parse_duration_and_whitespace() -> None:
    spec = parse_fault("  drop:8@0+0.25 ")
    assert spec == FaultSpec("drop", 8, 0.0, 0.25)
    assert spec.index == 7
    assert spec.until == 0.25
    assert spec.active(0.0) and spec.active(0.2) and not spec.active(0.25)
    assert parse_fault("tension-bias:1@2").until == math.inf


@pytest.mark.parametrize(("text", "needle"), [
    ("explode:1@1", "unknown fault kind 'explode'"),
    ("drop:0@1", "device 0 out of range 1..16"),
    ("drop:17@1", "device 17 out of range 1..16"),
    ("drop:x@1", "device must be an integer"),
    ("drop:1.5@1", "device must be an integer"),
    ("drop@1", "drop needs a device number"),
    ("bus-silence:2@1", "takes no device"),
    ("drop:1@-1", "time must be >= 0"),
    ("drop:1@soon", "time is not a number: 'soon'"),
    ("drop:1@", "time is empty"),
    ("drop:1@nan", "time must be finite"),
    ("drop:1@inf", "time must be finite"),
    ("drop:1", "expected KIND[:N]@T"),
    ("", "expected KIND[:N]@T"),
    ("drop:1@1+0", "duration must be > 0"),
    ("drop:1@1+x", "duration is not a number"),
    ("cable-break:1@1+2", "latches and takes no duration"),
    ("drive-fault:1@1+2", "latches and takes no duration"),
])
def test_parse_errors_name_the_problem(text: str, needle: str) -> None:
    with pytest.raises(FaultSpecError, match="fault") as info:
        parse_fault(text)
    assert needle in str(info.value)


def test_dataclass_validates_itself() -> None:
    with pytest.raises(FaultSpecError, match="out of range"):
        FaultSpec("drop", 17, 0.0)
    with pytest.raises(FaultSpecError, match="unknown fault kind"):
        FaultSpec("melt", 1, 0.0)


def test_yaml_list() -> None:
    faults = parse_faults([
        {"kind": "cable-break", "device": 2, "at": 1},
        {"kind": "bus-silence", "at": 3.0, "duration": 0.5},
        "tension-dead:4@0.1",
    ])
    assert faults == (FaultSpec("cable-break", 2, 1.0), FaultSpec("bus-silence", None, 3.0, 0.5),
                      FaultSpec("tension-dead", 4, 0.1))
    assert parse_faults(None) == ()


@pytest.mark.parametrize(("items", "needle"), [
    ({"kind": "drop"}, "emulator.faults: must be a list"),
    ([{"kind": "drop", "device": 1}], "emulator.faults[0].at: missing required key"),
    ([{"kind": "nope", "device": 1, "at": 0}], "emulator.faults[0].kind: must be one of"),
    ([{"kind": "drop", "device": 9, "at": 0}], "emulator.faults[0].device: must be <= 8"),
    (["drop:9@1"], "emulator.faults[0]: fault drop:9@1: device 9 out of range 1..8"),
    ([{"kind": "drop", "device": True, "at": 0}], "emulator.faults[0].device: must be an integer"),
    ([{"kind": "drop", "at": 0}], "emulator.faults[0].device: missing required key"),
    ([{"kind": "drop", "device": 1, "at": -2}], "emulator.faults[0].at: must be >= 0"),
    ([{"kind": "drop", "device": 1, "at": "x"}], "emulator.faults[0].at: must be a number"),
    ([{"kind": "drop", "device": 1, "at": 0, "when": 1}], "emulator.faults[0].when: unknown"),
    ([{"kind": "bus-silence", "device": 1, "at": 0}], "emulator.faults[0].device: bus-silence"),
    ([{"kind": "cable-break", "device": 1, "at": 0, "duration": 1}], "latches"),
    ([42], "emulator.faults[0]: must be a mapping"),
    (["drop:1@x"], "emulator.faults[0]: fault 'drop:1@x': time is not a number"),
])
def test_yaml_errors_name_the_key(items: object, needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_faults(items, m=8)
    assert needle in str(info.value)


def test_a_fault_names_one_of_the_robots_winches() -> None:
    assert parse_faults(["drop:12@1"], m=12) == (FaultSpec("drop", 12, 1.0),)
    check_devices([FaultSpec("drop", 12, 1.0)], 12)
    with pytest.raises(FaultSpecError, match=r"device 12 out of range 1\.\.6"):
        check_devices([FaultSpec("drop", 12, 1.0)], 6)
    check_devices([FaultSpec("node-absent", 0x2C, 0.0), FaultSpec("bus-silence", None, 1.0)], 6)


def _any_active(st: FaultState) -> bool:
    return st.bus_silence or any(any(f) for f in (
        st.drop, st.delay, st.corrupt, st.stuck_encoder, st.encoder_jump, st.tension_dead,
        st.tension_bias))


def test_schedule_by_cycle() -> None:
    sched = FaultSchedule([parse_fault("drop:2@0.01+0.01"), parse_fault("cable-break:5@0.02"),
                           parse_fault("bus-silence@0.03"), parse_fault("drive-fault:1@0.02")],
                          rate_hz=200.0)
    # 0.01 s = cycle 2 .. 4 (exclusive); break and drive fault at cycle 4; silence from 6
    assert not _any_active(sched.state(0))
    assert not sched.state(1).drop[1]
    s2 = sched.state(2)
    assert s2.drop == (False, True) + (False,) * 14
    assert sched.state(3) is s2  # cached while nothing changes
    assert not sched.state(4).drop[1]
    assert not _any_active(sched.state(5))
    assert sched.state(6).bus_silence and sched.state(10_000).bus_silence
    assert sched.due_events(3) == ()
    assert [f.kind for f in sched.due_events(7)] == ["cable-break", "drive-fault"]
    assert sched.due_events(8) == ()  # handed out once


def test_schedule_rejects_bad_rate() -> None:
    with pytest.raises(ValueError, match="rate must be a positive number"):
        FaultSchedule([], 0.0)
