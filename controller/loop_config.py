"""The YAML sections `loop` (rate, deadlines) and `safety` (watchdogs, start-up, stop)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from cdrpr.config import schema as s


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float            # control rate (SYNC rate)
    receive_fraction: float   # wall clock: wait for sensor frames up to this fraction of a period
    lockstep_timeout_s: float  # lockstep: give up waiting for sensor frames after this long
    gc_freeze: bool           # freeze and disable the garbage collector while the loop runs
    settling_s: float         # tracking statistics start this long after tracking begins
    realtime_priority: int = 0  # wall clock: SCHED_FIFO priority of the loop thread (0: off)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class SafetyConfig:
    stale_cycles: int                 # a sensor missing or stale this many cycles in a row
    fk_failures: int                  # FK failures in a row
    fk_residual_jump_m: float         # a jump of the FK residual between cycles
    infeasible_cycles: int            # infeasible tension distributions in a row
    overruns_in_a_row: int            # cycles in a row longer than a period (overload)
    max_stall_s: float                # wall clock: the latest wake-up ridden through (s)
    heartbeat_timeout_s: float        # start-up: every node's heartbeat within this
    node_lost_s: float                # running: a node's heartbeat older than this is a trip
    enable_timeout_s: float           # start-up: every drive in "operation enabled" within this
    ramp_s: float                     # start-up tension ramp
    stop_ramp_s: float                # controlled stop: ramp to the stop tensions
    hold_s: float                     # safe hold before the run ends
    max_position_error_m: float       # |X_d − X̂| position bound while tracking
    max_angle_error_rad: float
    max_speed_m_s: float
    max_angular_rate_rad_s: float
    tension_rate_limit_n_per_cycle: float  # largest change of a commanded tension per cycle


# each section's YAML keys are its dataclass's fields
_LOOP_KEYS = frozenset(f.name for f in fields(LoopConfig))
_SAFETY_KEYS = frozenset(f.name for f in fields(SafetyConfig))


def parse_loop_config(doc: Mapping[str, Any]) -> LoopConfig:
    sec = s.section(doc, "loop", default={})
    s.reject_unknown(sec, _LOOP_KEYS, "loop")
    return LoopConfig(
        rate_hz=s.number(sec, "rate_hz", "loop", default=200.0, min=1.0, max=10_000.0),
        receive_fraction=s.number(sec, "receive_fraction", "loop", default=0.8, min=0.05,
                                  max=0.9),
        lockstep_timeout_s=s.number(sec, "lockstep_timeout_s", "loop", default=2.0, min=0.01),
        gc_freeze=s.boolean(sec, "gc_freeze", "loop", default=True),
        settling_s=s.number(sec, "settling_s", "loop", default=1.0, min=0.0),
        realtime_priority=s.integer(sec, "realtime_priority", "loop", default=20, min=0,
                                    max=99),
    )


def parse_safety_config(doc: Mapping[str, Any]) -> SafetyConfig:
    sec = s.section(doc, "safety", default={})
    p = "safety"
    s.reject_unknown(sec, _SAFETY_KEYS, p)

    def count(key: str, default: int) -> int:            # an integer >= 1
        return s.integer(sec, key, p, default=default, min=1)

    def positive(key: str, default: float) -> float:     # a number > 0
        return s.number(sec, key, p, default=default, min=0.0, min_exclusive=True)

    def non_negative(key: str, default: float) -> float:  # a number >= 0
        return s.number(sec, key, p, default=default, min=0.0)

    return SafetyConfig(
        stale_cycles=count("stale_cycles", 3),
        fk_failures=count("fk_failures", 2),
        fk_residual_jump_m=positive("fk_residual_jump_m", 0.005),
        infeasible_cycles=count("infeasible_cycles", 10),
        overruns_in_a_row=count("overruns_in_a_row", 5),
        max_stall_s=non_negative("max_stall_s", 0.04),
        heartbeat_timeout_s=positive("heartbeat_timeout_s", 1.0),
        node_lost_s=positive("node_lost_s", 0.5),
        enable_timeout_s=positive("enable_timeout_s", 1.0),
        ramp_s=non_negative("ramp_s", 0.5),
        stop_ramp_s=non_negative("stop_ramp_s", 0.5),
        hold_s=non_negative("hold_s", 0.5),
        max_position_error_m=positive("max_position_error_m", 0.05),
        max_angle_error_rad=positive("max_angle_error_rad", 0.1),
        max_speed_m_s=positive("max_speed_m_s", 1.0),
        max_angular_rate_rad_s=positive("max_angular_rate_rad_s", 3.0),
        tension_rate_limit_n_per_cycle=positive("tension_rate_limit_n_per_cycle", 10.0),
    )
