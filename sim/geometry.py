"""Where the emulated rig's floor is, and where the platform touches it, for any robot.

Both follow the robot's geometry unless ``emulator.floor`` sets them:

- contact points: the platform's distinct attachment points dropped onto its bottom plane,
  z_P = min(0, lowest point) (the paper's prototype: its four corners at z_P = 0);
- floor height: below the lowest pose of the workspace by the platform's reach (the farthest
  contact or attachment point from O_P, whatever the rotation) and a clearance.
"""

from __future__ import annotations

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.sim.config import FloorParams

FLOOR_CLEARANCE_M = 0.1   # the derived floor's gap under the platform's lowest reach


def contact_points(robot: RobotConfig, floor: FloorParams) -> np.ndarray:
    """(k, 3) floor contact points in frame P."""
    if floor.contact_points is not None:
        return np.array(floor.contact_points, dtype=float)
    contacts = np.array(robot.platform_points, dtype=float)
    contacts[:, 2] = min(0.0, float(contacts[:, 2].min()))
    return contacts


def floor_height(robot: RobotConfig, floor: FloorParams, contacts: np.ndarray) -> float:
    """z of the floor in frame B (m)."""
    if floor.height is not None:
        return float(floor.height)
    points = np.vstack([contacts, robot.platform_points])
    reach = float(np.max(np.linalg.norm(points, axis=1)))
    return float(robot.position_min[2]) - reach - FLOOR_CLEARANCE_M
