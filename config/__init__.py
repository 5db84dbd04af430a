"""The configuration package that controller/, drivers/ and sim/ all read.

- `cdrpr.config.schema`: the strict readers every section parser is built from (errors name the
  key path) and `ConfigError`;
- `cdrpr.config.robot`: the robot itself (geometry, cable count m, inertia, limits, winch and
  encoder): the one source of m for every layer;
- the shipped files as package data: robot YAMLs, EDS files of the emulated devices, the frame
  map, example trajectories.

Each layer's own knobs (``loop``, ``control``, ``can``, ``canopen``, ``emulator``) are parsed
beside their owner, with these readers and against this robot.
"""

from importlib.resources import files
from pathlib import Path


def config_path(name: str) -> Path:
    """Path of a file shipped in this package (works from any working directory)."""
    return Path(str(files(__name__).joinpath(name)))


DEFAULT_CONFIG = "prototype.yaml"
