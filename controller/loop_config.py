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
    return SafetyConfig(
        stale_cycles=s.integer(sec, "stale_cycles", p, default=3, min=1),
        fk_failures=s.integer(sec, "fk_failures", p, default=2, min=1),
        fk_residual_jump_m=s.number(sec, "fk_residual_jump_m", p, default=0.005, min=0.0,
                                    min_exclusive=True),
        infeasible_cycles=s.integer(sec, "infeasible_cycles", p, default=10, min=1),
        overruns_in_a_row=s.integer(sec, "overruns_in_a_row", p, default=5, min=1),
        max_stall_s=s.number(sec, "max_stall_s", p, default=0.04, min=0.0),
        heartbeat_timeout_s=s.number(sec, "heartbeat_timeout_s", p, default=1.0, min=0.0,
                                     min_exclusive=True),
        node_lost_s=s.number(sec, "node_lost_s", p, default=0.5, min=0.0, min_exclusive=True),
        enable_timeout_s=s.number(sec, "enable_timeout_s", p, default=1.0, min=0.0,
                                  min_exclusive=True),
        ramp_s=s.number(sec, "ramp_s", p, default=0.5, min=0.0),
        stop_ramp_s=s.number(sec, "stop_ramp_s", p, default=0.5, min=0.0),
        hold_s=s.number(sec, "hold_s", p, default=0.5, min=0.0),
        max_position_error_m=s.number(sec, "max_position_error_m", p, default=0.05, min=0.0,
                                      min_exclusive=True),
        max_angle_error_rad=s.number(sec, "max_angle_error_rad", p, default=0.1, min=0.0,
                                     min_exclusive=True),
        max_speed_m_s=s.number(sec, "max_speed_m_s", p, default=1.0, min=0.0,
                               min_exclusive=True),
        max_angular_rate_rad_s=s.number(sec, "max_angular_rate_rad_s", p, default=3.0,
                                        min=0.0, min_exclusive=True),
        tension_rate_limit_n_per_cycle=s.number(sec, "tension_rate_limit_n_per_cycle", p,
                                                default=10.0, min=0.0, min_exclusive=True),
    )
