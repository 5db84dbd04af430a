"""Geometry and colours of the telemetry's 3D scene, and the entity paths of every stream.

Pure functions, vectorised over rows (a batch of cycles): quaternions from the pose's Euler
angles (R = Rz Ry Rx, eq. 12), the end-effector box from the platform points, the cables'
end points (eq. 2's B_i and x + R p_j, controller/kinematics.py's batched kernel) and a
blue→red tension colormap."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller import kinematics as kin

AXES = ("x", "y", "z", "rx", "ry", "rz")
POSE_SOURCES = ("desired", "estimate", "truth")

# --- entity paths -------------------------------------------------------------------------
WORLD = "world"
ANCHORS = "world/anchors"
CABLES = "world/cables"
POSE_FRAME = {"estimate": "world/estimate", "desired": "world/desired", "truth": "world/truth"}
BOX = {source: f"{path}/box" for source, path in POSE_FRAME.items()}


def pose_series(axis: str) -> str:
    """Time series of one pose axis: instances [desired, estimate, truth] (m for x, y, z;
    degrees for the angles); rows without a true pose carry the first two only."""
    return f"pose/{axis}"


# Instances [estimate − desired (x, y, z), truth − desired (x, y, z)]: mm and degrees.
ERROR_POSITION = "error/position"
ERROR_ANGLE = "error/angle"
# Instances [commanded 1..m, measured 1..m, limits (min, max, or per cable)] (N).
TENSION = "tension"
CABLE_LENGTH = "cable/length"
SLIDING = "smc/sliding"
TIMING = "timing"  # [compute µs, period jitter µs]
STATE = "supervisor/state"
STATE_CODE = "supervisor/state_code"
DROPPED = "telemetry/dropped"
# Per drive: torque actual 0x6077 (N·m), CiA 402 state code; per node (heartbeat_nodes order):
# heartbeat age (ms since last heard), NMT state of its last heartbeat.
DRIVE_TORQUE = "drives/torque_actual"
DRIVE_STATE = "drives/state"
HEARTBEAT_AGE = "nodes/heartbeat_age"
NMT_STATE = "nodes/nmt_state"
EVENTS = "events"

# Colours (RGBA).
SOURCE_COLORS = {"desired": (150, 150, 150, 255), "estimate": (40, 110, 230, 255),
                 "truth": (30, 170, 70, 255)}
BOX_COLORS = {"estimate": (40, 110, 230, 255), "desired": (200, 200, 200, 70),
              "truth": (30, 170, 70, 255)}
ANCHOR_COLOR = (230, 160, 20, 255)
# Per-cable series colours (qualitative; in the 3D scene a cable's colour is its tension).
CABLE_PALETTE = ((31, 119, 180, 255), (255, 127, 14, 255), (44, 160, 44, 255),
                 (214, 39, 40, 255), (148, 103, 189, 255), (140, 86, 75, 255),
                 (227, 119, 194, 255), (127, 127, 127, 255))

# Coolwarm end points and midpoint: blue at the lower limit, grey midway, red at the upper.
_COLORMAP_STOPS = np.array([[59, 76, 192], [221, 221, 221], [180, 4, 38]], dtype=float)
_LUT_SIZE = 256


def _build_lut() -> np.ndarray:
    s = np.linspace(0.0, 1.0, _LUT_SIZE)
    lut = np.empty((_LUT_SIZE, 4), dtype=np.uint8)
    for c in range(3):
        lut[:, c] = np.round(np.interp(s, [0.0, 0.5, 1.0], _COLORMAP_STOPS[:, c]))
    lut[:, 3] = 255
    return lut


TENSION_LUT = _build_lut()


def tension_colors(tensions: np.ndarray, t_min: np.ndarray, t_max: np.ndarray) -> np.ndarray:
    """RGBA (…, 4) uint8 per tension: blue at ``t_min``, red at ``t_max`` (clipped outside)."""
    s = (np.asarray(tensions, dtype=float) - t_min) / (t_max - t_min)
    s = np.nan_to_num(s, nan=0.0)
    idx = np.clip(np.round(s * (_LUT_SIZE - 1)), 0, _LUT_SIZE - 1).astype(np.intp)
    return TENSION_LUT[idx]


def quaternions_xyzw(angles: np.ndarray) -> np.ndarray:
    """Unit quaternions [x, y, z, w] (n, 4) of R = Rz(rz) Ry(ry) Rx(rx) (eq. 12), rows of
    ``angles`` (n, 3) = [rx, ry, rz]: q = q_z ⊗ q_y ⊗ q_x."""
    half = 0.5 * np.asarray(angles, dtype=float)
    cx, sx = np.cos(half[:, 0]), np.sin(half[:, 0])
    cy, sy = np.cos(half[:, 1]), np.sin(half[:, 1])
    cz, sz = np.cos(half[:, 2]), np.sin(half[:, 2])
    q = np.empty((half.shape[0], 4))
    q[:, 0] = cz * cy * sx - sz * sy * cx
    q[:, 1] = cz * sy * cx + sz * cy * sx
    q[:, 2] = sz * cy * cx - cz * sy * sx
    q[:, 3] = cz * cy * cx + sz * sy * sx
    return q


def cable_segments(anchors: np.ndarray, cable_points: np.ndarray,
                   poses: np.ndarray) -> np.ndarray:
    """Cable end points (n, m, 2, 3): [B_i, x + R p_j(i)] in frame B for each pose row (eq. 2's
    points, the batched kinematics kernel)."""
    poses = np.array(poses, dtype=float)
    points = np.array(cable_points, dtype=float)
    seg = np.empty((poses.shape[0], anchors.shape[0], 2, 3))
    seg[:, :, 0] = anchors
    seg[:, :, 1] = kin.attachments_into(points, poses,
                                        np.empty((poses.shape[0], points.shape[0], 3)))
    return seg


@dataclass(frozen=True)
class BoxGeometry:
    """The end-effector drawn as a box in frame P."""

    half_size: np.ndarray  # (3,)
    center: np.ndarray     # (3,) in frame P


def platform_box(robot: RobotConfig, height: float | None = None) -> BoxGeometry:
    """Box spanning the platform points' x/y extents; along z from O_P's plane to the
    attachment points' plane (the prototype: 0.180 × 0.480 × 0.098 m). ``height`` overrides
    the z extent, centred on the points' mid-plane; if the points lie in O_P's plane and no
    height is given, it is a fifth of the smaller x/y extent."""
    pts = np.asarray(robot.platform_points, dtype=float)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    half = 0.5 * (hi - lo)
    center = 0.5 * (hi + lo)
    if height is not None:
        if not np.isfinite(height) or height <= 0.0:
            raise ValueError(f"box height: must be a positive number of metres, got {height!r}")
        half[2] = 0.5 * height
    else:
        z_lo, z_hi = min(0.0, lo[2]), max(0.0, hi[2])
        if z_hi - z_lo < 1e-3:
            z_half = 0.1 * min(hi[0] - lo[0], hi[1] - lo[1])
            z_lo, z_hi = center[2] - z_half, center[2] + z_half
        half[2] = 0.5 * (z_hi - z_lo)
        center[2] = 0.5 * (z_hi + z_lo)
    return BoxGeometry(half_size=half, center=center)


@dataclass(frozen=True)
class SceneRadii:
    """Line and point radii of the 3D scene (m)."""

    box: float
    anchor: float
    cable: float


# the radii drawn for the prototype's 1.776 m frame; another robot's scale with its frame span
_PROTOTYPE_SPAN_M = 1.776
_PROTOTYPE_RADII = (0.002, 0.012, 0.003)


def scene_radii(robot: RobotConfig) -> SceneRadii:
    """Radii in proportion to the frame's span (the anchors' largest extent along an axis), so
    a 12 m crane is drawn as legibly as the 1.8 m prototype."""
    span = float(np.max(np.ptp(np.asarray(robot.base_anchors), axis=0)))
    scale = span / _PROTOTYPE_SPAN_M
    return SceneRadii(*(scale * r for r in _PROTOTYPE_RADII))


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into [−π, π)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
