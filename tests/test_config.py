"""Config loading: the prototype loads; each kind of bad value names its key."""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
import pytest
from cdrpr.config.robot import parse_robot_config
from cdrpr.config.schema import ConfigError
from cdrpr.tools.config_loader import load_config


def test_prototype_matches_the_paper(robot) -> None:
    assert robot.mass == pytest.approx(16.576)
    np.testing.assert_allclose(robot.base_anchors[0], [0.888, 0.053, 0.0])
    np.testing.assert_allclose(robot.platform_points[2], [-0.090, -0.240, 0.098])
    assert robot.cable_corners == (0, 0, 1, 1, 2, 2, 3, 3)
    assert robot.corner_cables(2) == (4, 5)
    np.testing.assert_allclose(robot.home_pose, [0, 0, -1.19, 0, 0, 0])
    assert not robot.base_anchors.flags.writeable


def test_robot_config_keeps_read_only_copies_not_the_callers_arrays(robot) -> None:
    """Building a RobotConfig (here by `dataclasses.replace`) copies every array: the
    config's is read-only, the array the caller passed stays writable and its own."""
    import dataclasses

    mine = np.array(robot.tension_max)
    other = dataclasses.replace(robot, tension_max=mine)
    assert mine.flags.writeable
    assert not other.tension_max.flags.writeable
    mine[0] = -1.0
    assert other.tension_max[0] == robot.tension_max[0]


def test_full_loader_works_from_the_shipped_file() -> None:
    cfg = load_config(None)
    assert cfg.robot.name


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda d: d["robot"].pop("mass"), "robot.mass: missing"),
        (lambda d: d["robot"].__setitem__("mass", "heavy"), "robot.mass: must be a number"),
        (lambda d: d["robot"].__setitem__("mass", -1.0), "robot.mass: must be >"),
        (lambda d: d["robot"].__setitem__("mass", math.nan), "robot.mass: must be finite"),
        (lambda d: d["robot"]["base_anchors"].pop(), "robot.cable_corners: must have 7 entries"),
        (lambda d: d["robot"]["base_anchors"][2].__setitem__(1, math.inf),
         "robot.base_anchors[2][1]: must be finite"),
        (lambda d: d["robot"].__setitem__("base_anchors",
                                          [d["robot"]["base_anchors"][0]] * 8),
         "coincide"),
        (lambda d: d["robot"].__setitem__("platform_points",
                                          [[0.1 * k, 0.0, 0.0] for k in range(4)]),
         "degenerate platform"),
        (lambda d: d["robot"].__setitem__("colour", "red"), "robot.colour: unknown key"),
        (lambda d: d["robot"].__setitem__("cable_corners", [1, 1, 1, 1, 3, 3, 4, 4]),
         "corner 2 of robot.platform_points carries no cable"),
        (lambda d: d["robot"].__setitem__("inertia", [[1, 0, 0], [0, -1, 0], [0, 0, 1]]),
         "positive definite"),
        (lambda d: d["cables"].__setitem__("tension_max", 1.0), "must exceed"),
        (lambda d: d.pop("cables"), "cables: missing required section"),
        (lambda d: d["robot"]["dimensions"].__setitem__("l_B1", 2.5), "robot.dimensions.l_B1"),
        (lambda d: d["encoder"].__setitem__("metres_per_count", [0.0] * 8), "non-zero"),
    ],
)
def test_bad_values_name_the_key(doc: dict[str, Any], mutate, needle: str) -> None:
    mutate(doc)
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        parse_robot_config(doc)


def test_unknown_top_level_section_is_refused(tmp_path, doc) -> None:
    import yaml

    doc["robots"] = {}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="robots: unknown key"):
        load_config(path)


def test_another_rig_loads_from_its_own_yaml(doc) -> None:
    """Nothing about the paper's numbers is hard-coded: a larger rig with another pairing."""
    doc["robot"]["base_anchors"] = [[2 * x for x in b] for b in doc["robot"]["base_anchors"]]
    doc["robot"]["cable_corners"] = [1, 2, 2, 3, 3, 4, 4, 1]
    del doc["robot"]["dimensions"]
    cfg = parse_robot_config(doc)
    assert cfg.corner_cables(0) == (0, 7)


def test_cable_stiffness_is_optional_per_cable_and_validated(doc: dict[str, Any]) -> None:
    robot = parse_robot_config(doc)
    np.testing.assert_allclose(robot.cable_stiffness, np.full(8, 2.0e5))
    assert not robot.cable_stiffness.flags.writeable
    del doc["winch"]["cable_stiffness"]
    np.testing.assert_array_equal(parse_robot_config(doc).cable_stiffness, np.zeros(8))
    doc["winch"]["cable_stiffness"] = [1e5] * 7 + [0.0]
    assert parse_robot_config(doc).cable_stiffness[7] == 0.0
    for bad, needle in ((-1.0, "winch.cable_stiffness: every entry must be >= 0"),
                        ([1e5] * 7, "winch.cable_stiffness: must have 8"),
                        ("stiff", "winch.cable_stiffness"),
                        (math.nan, "winch.cable_stiffness")):
        doc["winch"]["cable_stiffness"] = bad
        with pytest.raises(ConfigError, match=re.escape(needle)):
            parse_robot_config(doc)
