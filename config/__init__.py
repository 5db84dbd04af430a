"""Shipped configuration: the prototype's YAML, the CAN frame map (DBC), example trajectories."""

from importlib.resources import files
from pathlib import Path


def config_path(name: str) -> Path:
    """Path of a file shipped in this package (works from any working directory)."""
    return Path(str(files(__name__).joinpath(name)))


DEFAULT_CONFIG = "prototype.yaml"
