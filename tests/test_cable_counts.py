"""A wrong cable count anywhere (issue: any robot by configuration) → exit 2 and one line
naming the key and both counts: every per-cable key of the robot sections, the emulator's and
the CANopen network's node lists, checked through the CLI as a user meets them."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml
from cdrpr.config import config_path, schema
from cdrpr.tools.cli import main

CRANE = schema.load_yaml(config_path("crane_8.yaml"))      # m = 8, one point per cable


def _set(doc: dict[str, Any], path: str, value: Any) -> None:
    *head, last = path.split(".")
    for key in head:
        doc = doc[key]
    doc[last] = value


def _get(doc: dict[str, Any], path: str) -> Any:
    for key in path.split("."):
        doc = doc[key]
    return doc


# (key, its 8-entry list shortened to 7 or grown to 9)
PER_CABLE = [
    ("cables.tension_min", 7), ("cables.tension_max", 9), ("winch.cable_stiffness", 7),
    ("encoder.metres_per_count", 9), ("encoder.length_at_zero", 7),
    ("emulator.tension_sensor.offset", 9),
    ("canopen.devices.drive.nodes", 7), ("canopen.devices.encoder.nodes", 9),
    ("canopen.devices.tension.nodes", 7),
]


def _listed(value: Any, n: int) -> list[Any]:
    """``value`` (one for every cable or a list of 8) as a list of ``n`` entries; node ids
    grow with new unique ids."""
    if isinstance(value, list):
        extra = [value[-1] + 0x30 + i for i in range(max(0, n - len(value)))]
        return (value + extra)[:n]
    return [value] * n


@pytest.mark.parametrize(("key", "count"), PER_CABLE)
def test_a_per_cable_list_of_the_wrong_length_exits_2_naming_key_and_counts(
        key: str, count: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    doc = copy.deepcopy(CRANE)
    doc["winch"].setdefault("cable_stiffness", 0.0)
    _set(doc, key, _listed(_get(doc, key), count))
    path = tmp_path / "wrong.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    assert main(["can-map", "--no-frames", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"{key}: must have 8 entries" in err and f"got {count}" in err, err


@pytest.mark.parametrize(("config", "mutate", "needle"), [
    # nine anchors, eight platform points: the points are named with both counts
    ("crane_8.yaml", lambda r: r["base_anchors"].append([0.5, 0.5, 9.0]),
     "robot.platform_points: must have 9 entries (one per cable of robot.base_anchors), "
     "got 8"),
    # the paper's form: a corner per cable
    ("prototype.yaml", lambda r: r["cable_corners"].pop(),
     "robot.cable_corners: must have 8 entries (one per cable of robot.base_anchors), got 7"),
])
def test_the_geometry_counts_exit_2(config: str, mutate: Any, needle: str, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    doc = schema.load_yaml(config_path(config))
    mutate(doc["robot"])
    path = tmp_path / "wrong.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    assert main(["ik", "--config", str(path), "--pose", "0", "0", "2", "0", "0", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
