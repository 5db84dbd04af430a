"""The robot's configuration: geometry, inertia, limits, winch and encoder (the YAML sections
``robot``, ``cables``, ``workspace``, ``winch``, ``encoder``).

Any 6-DOF cable robot with m cables (6 ≤ m ≤ 16) loads from its own YAML: m is the number of
``robot.base_anchors``; ``robot.platform_points`` holds one point per cable, or (the paper's
form) the platform's corners with ``robot.cable_corners`` naming each cable's corner. Both forms
give the same `RobotConfig`: the distinct platform points and each cable's index into them.
Validation raises `ConfigError` naming the key (docs/conventions.md, "Describing a robot").
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from cdrpr.config import schema as s
from cdrpr.config.schema import ConfigError

MIN_CABLES = 6    # a 6-DOF platform needs at least six cables; six: no redundancy
MAX_CABLES = 16
# winch.stretch_max_deviation's default (N): how far a tension reading may pull the stretch
# compensation away from the command (controller/stretch.py)
STRETCH_MAX_DEVIATION_N = 20.0

ROBOT_SECTIONS = frozenset({"robot", "cables", "workspace", "winch", "encoder"})

_ROBOT_KEYS = frozenset({
    "name", "base_anchors", "platform_points", "cable_corners", "dimensions", "mass",
    "inertia", "center_of_mass", "gravity", "home_pose",
})
_DIMENSION_KEYS = frozenset({"l_B1", "l_B2", "w_B1", "w_B2", "w_P", "l_P"})
_MIN_ANCHOR_GAP_M = 1e-3
_MIN_PLATFORM_SPREAD_M = 1e-3
_DIMENSION_TOLERANCE_M = 5e-3


@dataclass(frozen=True)
class WinchFriction:
    """The controller's model of each winch, for the drive-torque feed-forward (identified on
    the rig; the shipped values are the emulator's). Units as in the emulator's winch model:
    rotor inertia kg·m², viscous N·m·s/rad, Coulomb N·m, velocity band rad/s."""

    feedforward: bool = False
    rotor_inertia: float = 0.0
    viscous_friction: float = 0.0
    coulomb_friction: float = 0.0
    friction_velocity_band: float = 0.05


@dataclass(frozen=True)
class RobotConfig:
    """Validated robot parameters (SI units). Arrays are read-only."""

    name: str
    base_anchors: np.ndarray      # (m, 3) B_i in frame B
    platform_points: np.ndarray   # (k, 3) the distinct platform points p_j in frame P, k ≤ m
    cable_corners: tuple[int, ...]  # 0-based index into platform_points of each cable, length m
    mass: float
    inertia: np.ndarray           # (3, 3) about the centroid, in frame P
    center_of_mass: np.ndarray    # (3,) in frame P
    gravity: np.ndarray           # (3,) in frame B
    home_pose: np.ndarray         # (6,) [x, y, z, rx, ry, rz]
    tension_min: np.ndarray       # (m,) N
    tension_max: np.ndarray       # (m,) N
    position_min: np.ndarray      # (3,) m
    position_max: np.ndarray      # (3,) m
    angle_max: np.ndarray         # (3,) rad, |rx|, |ry|, |rz| bounds
    drum_radius: float            # m
    winch_friction: WinchFriction  # the controller's model of the winch (feed-forward)
    metres_per_count: np.ndarray  # (m,)
    length_at_zero: np.ndarray    # (m,) m
    # (m,) N/m, the controller's cable stiffness for the stretch compensation
    # (controller/stretch.py); 0: that cable's drum length is taken as its geometric length
    cable_stiffness: np.ndarray
    stretch_max_deviation_n: float = STRETCH_MAX_DEVIATION_N   # N, controller/stretch.py's B

    def __post_init__(self) -> None:
        """Every array its own read-only copy: the caller's arrays stay the caller's."""
        for name, value in vars(self).items():
            if isinstance(value, np.ndarray):
                own = value.copy()
                own.setflags(write=False)
                object.__setattr__(self, name, own)

    @property
    def n_cables(self) -> int:
        """m, the number of cables (of base anchors)."""
        return int(self.base_anchors.shape[0])

    @property
    def redundancy(self) -> int:
        """m − 6: the dimension of the tensions' null space (0: fully determined)."""
        return self.n_cables - 6

    @property
    def cable_points(self) -> np.ndarray:
        """(m, 3) platform attachment point of each cable, in frame P."""
        return self.platform_points[list(self.cable_corners)]

    @property
    def pairs_at_corners(self) -> bool:
        """Every platform point carries exactly two cables (the tetrahedron FK's geometry)."""
        return all(self.cable_corners.count(j) == 2 for j in range(len(self.platform_points)))

    def corner_cables(self, corner: int) -> tuple[int, int]:
        """The two 0-based cable indices attached to 0-based ``corner`` (`pairs_at_corners`)."""
        a, b = (i for i, c in enumerate(self.cable_corners) if c == corner)
        return a, b


def parse_robot_config(doc: Mapping[str, Any]) -> RobotConfig:
    """Parse and validate the robot sections of a config document (other sections ignored)."""
    robot = s.section(doc, "robot")
    s.reject_unknown(robot, _ROBOT_KEYS, "robot")
    name = s.string(robot, "name", "robot", default="cdrpr")
    m = cable_count(robot)
    anchors = s.array(robot, "base_anchors", "robot", (m, 3))
    points, corners = _platform(robot, m)
    _check_apart(anchors, "robot.base_anchors", "anchors", _MIN_ANCHOR_GAP_M)
    _check_platform(points)
    mass = s.number(robot, "mass", "robot", min=0.0, min_exclusive=True)
    inertia = s.array(robot, "inertia", "robot", (3, 3))
    _check_inertia(inertia)
    com = s.array(robot, "center_of_mass", "robot", (3,), default=[0.0, 0.0, 0.0])
    gravity = s.array(robot, "gravity", "robot", (3,), default=[0.0, 0.0, -9.81])
    home = s.array(robot, "home_pose", "robot", (6,))
    if "dimensions" in robot:
        _check_dimensions(s.section(robot, "dimensions", "robot"), anchors, points)

    cables = s.section(doc, "cables")
    s.reject_unknown(cables, {"tension_min", "tension_max"}, "cables")
    t_min = s.per_cable(cables, "tension_min", "cables", m, min=0.0)
    t_max = s.per_cable(cables, "tension_max", "cables", m)
    if np.any(t_max <= t_min):
        raise ConfigError("cables.tension_max: must exceed cables.tension_min for every cable, "
                          f"got min {t_min.tolist()} max {t_max.tolist()}")

    ws = s.section(doc, "workspace")
    s.reject_unknown(ws, {"position_min", "position_max", "angle_max"}, "workspace")
    p_min = s.array(ws, "position_min", "workspace", (3,))
    p_max = s.array(ws, "position_max", "workspace", (3,))
    if np.any(p_max <= p_min):
        raise ConfigError("workspace.position_max: must exceed workspace.position_min on "
                          f"every axis, got min {p_min.tolist()} max {p_max.tolist()}")
    a_max = s.array(ws, "angle_max", "workspace", (3,), min=0.0, max=np.pi / 2)

    winch = s.section(doc, "winch")
    s.reject_unknown(winch, {"drum_radius", "friction_feedforward", "rotor_inertia",
                             "viscous_friction", "coulomb_friction", "friction_velocity_band",
                             "cable_stiffness", "stretch_max_deviation"},
                     "winch")
    radius = s.number(winch, "drum_radius", "winch", min=0.0, min_exclusive=True)
    friction = WinchFriction(
        feedforward=s.boolean(winch, "friction_feedforward", "winch", default=False),
        rotor_inertia=s.number(winch, "rotor_inertia", "winch", default=0.0, min=0.0),
        viscous_friction=s.number(winch, "viscous_friction", "winch", default=0.0, min=0.0),
        coulomb_friction=s.number(winch, "coulomb_friction", "winch", default=0.0, min=0.0),
        friction_velocity_band=s.number(winch, "friction_velocity_band", "winch",
                                        default=0.05, min=0.0, min_exclusive=True),
    )

    # 0 (or absent): no stretch compensation for that cable
    stiffness = s.per_cable(winch, "cable_stiffness", "winch", m, default=0.0, min=0.0)
    max_deviation = s.number(winch, "stretch_max_deviation", "winch",
                             default=STRETCH_MAX_DEVIATION_N, min=0.0)

    enc = s.section(doc, "encoder")
    s.reject_unknown(enc, {"metres_per_count", "length_at_zero"}, "encoder")
    scale = s.per_cable(enc, "metres_per_count", "encoder", m)
    if np.any(scale == 0.0):
        raise ConfigError("encoder.metres_per_count: every entry must be non-zero, "
                          f"got {scale.tolist()}")
    zero = s.per_cable(enc, "length_at_zero", "encoder", m, default=0.0)

    return RobotConfig(
        name=name,
        base_anchors=anchors,
        platform_points=points,
        cable_corners=corners,
        mass=mass,
        inertia=inertia,
        center_of_mass=com,
        gravity=gravity,
        home_pose=home,
        tension_min=t_min,
        tension_max=t_max,
        position_min=p_min,
        position_max=p_max,
        angle_max=a_max,
        drum_radius=radius,
        winch_friction=friction,
        metres_per_count=scale,
        length_at_zero=zero,
        cable_stiffness=stiffness,
        stretch_max_deviation_n=max_deviation,
    )


def cable_count(robot: Mapping[str, Any]) -> int:
    """m, the number of ``robot.base_anchors``, checked against 6 ≤ m ≤ 16."""
    anchors = robot.get("base_anchors")
    if anchors is None:
        raise ConfigError("robot.base_anchors: missing required key")
    if not isinstance(anchors, (list, tuple)):
        raise ConfigError("robot.base_anchors: must be a list of [x, y, z] (one per cable), got "
                          f"{type(anchors).__name__} {anchors!r}")
    m = len(anchors)
    if m < MIN_CABLES:
        raise ConfigError(f"robot.base_anchors: {m} cables cannot hold a 6-DOF platform (a "
                          f"wrench has 6 components; at least {MIN_CABLES} cables, got {m})")
    if m > MAX_CABLES:
        raise ConfigError(f"robot.base_anchors: at most {MAX_CABLES} cables, got {m}")
    return m


def _platform(robot: Mapping[str, Any], m: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """The distinct platform points and each cable's 0-based index into them.

    With ``cable_corners`` (the paper's form) ``platform_points`` lists the corners and every
    corner must carry a cable; without it, one point per cable, where cables that share a
    point exactly are gathered onto one corner (the two forms describe the same robot)."""
    raw = robot.get("platform_points")
    if "cable_corners" in robot:
        n_points = len(raw) if isinstance(raw, (list, tuple)) else 0
        points = s.array(robot, "platform_points", "robot", (max(n_points, 1), 3))
        k = points.shape[0]
        listed = robot["cable_corners"]
        if isinstance(listed, (list, tuple)) and len(listed) != m:
            raise ConfigError(f"robot.cable_corners: must have {m} entries (one per cable of "
                              f"robot.base_anchors), got {len(listed)}")
        if isinstance(listed, (list, tuple)):
            for i, c in enumerate(listed):
                if isinstance(c, int) and not isinstance(c, bool) and c > k:
                    raise ConfigError(f"robot.platform_points: lists {k} corners, but "
                                      f"robot.cable_corners[{i}] names corner {c}")
        corners = s.int_list(robot, "cable_corners", "robot", m, min=1, max=k)
        for j in range(1, k + 1):
            if corners.count(j) == 0:
                raise ConfigError(f"robot.cable_corners: corner {j} of robot.platform_points "
                                  "carries no cable")
        return points, tuple(c - 1 for c in corners)
    if isinstance(raw, (list, tuple)) and len(raw) != m:
        raise ConfigError(f"robot.platform_points: must have {m} entries (one per cable of "
                          f"robot.base_anchors), got {len(raw)}; or list the corners and give "
                          "robot.cable_corners")
    per_cable = s.array(robot, "platform_points", "robot", (m, 3))
    distinct: list[np.ndarray] = []
    index: list[int] = []
    for p in per_cable:
        same = [j for j, q in enumerate(distinct) if np.array_equal(p, q)]
        if not same:
            distinct.append(p)
        index.append(same[0] if same else len(distinct) - 1)
    return np.array(distinct), tuple(index)


def _check_apart(points: np.ndarray, key: str, noun: str, min_gap_m: float) -> None:
    """No two rows of ``points`` closer than ``min_gap_m``; the error names the pair."""
    for i, j in itertools.combinations(range(points.shape[0]), 2):
        gap = float(np.linalg.norm(points[i] - points[j]))
        if gap < min_gap_m:
            raise ConfigError(f"{key}: {noun} {i + 1} and {j + 1} coincide "
                              f"({gap * 1e3:.3f} mm apart)")


def _check_platform(points: np.ndarray) -> None:
    _check_apart(points, "robot.platform_points", "points", _MIN_PLATFORM_SPREAD_M)
    # The corners must span a plane (at least): collinear corners leave a rotation unobservable.
    centred = points - points.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[1] < _MIN_PLATFORM_SPREAD_M:
        raise ConfigError("robot.platform_points: degenerate platform, the corners are "
                          f"collinear (second singular value {sv[1]:.2e} m)")


def _check_inertia(inertia: np.ndarray) -> None:
    if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-12):
        raise ConfigError("robot.inertia: must be symmetric")
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] <= 0.0:
        raise ConfigError(f"robot.inertia: must be positive definite, eigenvalues {eig.tolist()}")
    # Triangle inequality of principal moments: a physical body has I1 + I2 >= I3.
    if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
        raise ConfigError(f"robot.inertia: principal moments {eig.tolist()} violate "
                          "I1 + I2 >= I3 (no rigid body has them)")


def _check_dimensions(dims: Mapping[str, Any], anchors: np.ndarray, points: np.ndarray) -> None:
    """Table 1's dimensions against the anchor extents (l_B1: x, l_B2: y; w_P: x, l_P: y)."""
    s.reject_unknown(dims, _DIMENSION_KEYS, "robot.dimensions")
    extents = {
        "l_B1": np.ptp(anchors[:, 0]),
        "l_B2": np.ptp(anchors[:, 1]),
        "w_P": np.ptp(points[:, 0]),
        "l_P": np.ptp(points[:, 1]),
    }
    for key in _DIMENSION_KEYS:
        if key not in dims:
            continue
        value = s.number(dims, key, "robot.dimensions", min=0.0, min_exclusive=True)
        if key in extents and abs(value - extents[key]) > _DIMENSION_TOLERANCE_M:
            raise ConfigError(f"robot.dimensions.{key}: {value} m disagrees with the anchors' "
                              f"extent {extents[key]:.4f} m")
