"""Load a whole config file: every section parsed by its owner, unknown sections refused."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cdrpr.config import DEFAULT_CONFIG, config_path, schema
from cdrpr.config.robot import ROBOT_SECTIONS, RobotConfig, parse_robot_config
from cdrpr.controller.control_config import SECTION as CONTROL_SECTION
from cdrpr.controller.control_config import ControlConfig, parse_control_config
from cdrpr.controller.loop_config import (
    LoopConfig,
    SafetyConfig,
    parse_loop_config,
    parse_safety_config,
)
from cdrpr.drivers.config import SECTION as CAN_SECTION
from cdrpr.drivers.config import BusSettings, parse_can_config
from cdrpr.sim.config import SECTION as EMULATOR_SECTION
from cdrpr.sim.config import EmulatorConfig, parse_emulator_config
from cdrpr.sim.run_config import (
    EmulatorRunConfig,
    parse_emulator_run_config,
    without_run_keys,
)

# canopen: read on demand by the commands that need it (drivers.canopen_config)
KNOWN_SECTIONS = frozenset(ROBOT_SECTIONS | {EMULATOR_SECTION, CAN_SECTION, "loop", "safety",
                                             CONTROL_SECTION, "canopen"})


@dataclass(frozen=True)
class Config:
    """Every section of a config file, validated."""

    path: Path
    robot: RobotConfig
    emulator: EmulatorConfig
    can: BusSettings
    raw: dict[str, Any]
    loop: LoopConfig = field(default_factory=lambda: parse_loop_config({}))
    safety: SafetyConfig = field(default_factory=lambda: parse_safety_config({}))
    emulator_run: EmulatorRunConfig = field(default_factory=EmulatorRunConfig)  # faults, ...
    control: ControlConfig = field(default_factory=lambda: parse_control_config({}))


def default_config_path() -> Path:
    return config_path(DEFAULT_CONFIG)


def load_config(path: str | Path | None = None) -> Config:
    """Load and validate ``path`` (the shipped prototype when None)."""
    p = Path(path) if path is not None else default_config_path()
    doc = schema.load_yaml(p)
    schema.reject_unknown(doc, KNOWN_SECTIONS, "")
    return Config(path=p, robot=parse_robot_config(doc),
                  emulator=parse_emulator_config(without_run_keys(doc)),
                  can=parse_can_config(doc), raw=doc,
                  emulator_run=parse_emulator_run_config(doc),
                  loop=parse_loop_config(doc), safety=parse_safety_config(doc),
                  control=parse_control_config(doc))
