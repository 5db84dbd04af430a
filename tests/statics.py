"""The platform's statics written out for tests: an independent check of the controller's
task-space dynamics (`TaskSpaceDynamics.static_wrench`, eq. 25 at rest)."""

from __future__ import annotations

import numpy as np
from cdrpr.controller import kinematics as kin
from cdrpr.controller.model import RobotModel


def gravity_wrench(model: RobotModel, pose: np.ndarray) -> np.ndarray:
    """The wrench the cables must supply to hold the platform still: −m g, and the moment of
    the weight about O_P when the centre of mass is offset."""
    cfg = model.config
    r = kin.rotation(float(pose[3]), float(pose[4]), float(pose[5]))
    weight = cfg.mass * np.asarray(cfg.gravity)
    w = np.empty(6)
    w[:3] = -weight
    w[3:] = -np.cross(r @ cfg.center_of_mass, weight)
    return w
