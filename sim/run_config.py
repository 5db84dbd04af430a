"""The emulator runner's keys of the YAML section ``emulator`` (the physics keys are
`sim.config`'s): fault schedule, drive command timeout, random seed.

    emulator:
      faults:                      # scheduled faults (also --fault KIND[:N]@T[+D])
        - {kind: tension-dead, device: 3, at: 2.5}
        - {kind: bus-silence, at: 4.0, duration: 0.1}
      command_timeout_cycles: 10   # a drive enabled without a command this long faults
      seed: 0                      # sensor noise (numpy PCG64)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from cdrpr.config import schema as s
from cdrpr.config.robot import cable_count
from cdrpr.sim.faults import N_DEVICES, FaultSpec, parse_faults

SECTION = "emulator"
RUN_KEYS = frozenset({"faults", "command_timeout_cycles", "seed"})
DEFAULT_COMMAND_TIMEOUT_CYCLES = 10


@dataclass(frozen=True)
class EmulatorRunConfig:
    faults: tuple[FaultSpec, ...] = ()
    command_timeout_cycles: int = DEFAULT_COMMAND_TIMEOUT_CYCLES
    seed: int = 0


def parse_emulator_run_config(doc: Mapping[str, Any]) -> EmulatorRunConfig:
    """The runner keys of ``emulator`` (absent: defaults); errors name the key."""
    sec = s.section(doc, SECTION, default={})
    robot = doc.get("robot")
    m = cable_count(robot) if isinstance(robot, Mapping) else N_DEVICES
    return EmulatorRunConfig(
        faults=parse_faults(sec.get("faults"), f"{SECTION}.faults", m),
        command_timeout_cycles=s.integer(sec, "command_timeout_cycles", SECTION,
                                         default=DEFAULT_COMMAND_TIMEOUT_CYCLES, min=1,
                                         max=100_000),
        seed=s.integer(sec, "seed", SECTION, default=0, min=0, max=2**63 - 1),
    )


def without_run_keys(doc: Mapping[str, Any]) -> Mapping[str, Any]:
    """``doc`` with the runner keys taken out of ``emulator`` (for the physics parser)."""
    sec = doc.get(SECTION)
    if not isinstance(sec, Mapping) or not RUN_KEYS & set(sec):
        return doc
    out = dict(doc)
    out[SECTION] = {k: v for k, v in sec.items() if k not in RUN_KEYS}
    return out
