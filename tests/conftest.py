"""Shared fixtures: the shipped prototype's config and model."""

from __future__ import annotations

import copy
from typing import Any

import pytest
from cdrpr.config import config_path, schema
from cdrpr.config.robot import RobotConfig, parse_robot_config
from cdrpr.controller.model import RobotModel


@pytest.fixture(scope="session")
def prototype_doc() -> dict[str, Any]:
    return schema.load_yaml(config_path("prototype.yaml"))


@pytest.fixture()
def doc(prototype_doc: dict[str, Any]) -> dict[str, Any]:
    """A fresh, mutable copy of the prototype's config document."""
    return copy.deepcopy(prototype_doc)


@pytest.fixture(scope="session")
def robot(prototype_doc: dict[str, Any]) -> RobotConfig:
    return parse_robot_config(prototype_doc)


@pytest.fixture(scope="session")
def model(robot: RobotConfig) -> RobotModel:
    return RobotModel(robot)
