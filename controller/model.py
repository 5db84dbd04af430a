"""The robot model: inverse kinematics (eq. 2), the structure matrix Aᵀ (w = Aᵀu) and the
length Jacobian. Geometry is taken from `RobotConfig` once; nothing per-cycle is recomputed
that does not depend on the pose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from cdrpr.controller.config import RobotConfig
from cdrpr.controller.rotation import euler_rate_matrix, rotation_matrix


@dataclass(frozen=True)
class CableState:
    """Cable geometry at one pose."""

    lengths: np.ndarray      # (8,) L_i (m)
    units: np.ndarray        # (8, 3) e_i: unit vector from the platform attachment to B_i
    moment_arms: np.ndarray  # (8, 3) R p_j(i): attachment point relative to O_P, frame B
    rotation: np.ndarray     # (3, 3) R


class RobotModel:
    """Kinematics of an 8-cable robot. Pure functions of the pose; geometry precomputed."""

    def __init__(self, config: RobotConfig) -> None:
        self.config = config
        self.anchors = np.array(config.base_anchors)        # (8, 3)
        self.cable_points = np.array(config.cable_points)   # (8, 3) p_j(i) in frame P
        self.n_cables = self.anchors.shape[0]

    def cable_state(self, pose: np.ndarray) -> CableState:
        """IK at ``pose``: L_i = |B_i − x − R p_j| (eq. 2) with unit vectors and moment arms."""
        r = rotation_matrix(pose[3], pose[4], pose[5])
        arms = self.cable_points @ r.T
        vec = self.anchors - pose[:3]
        vec -= arms
        lengths = np.sqrt((vec * vec).sum(axis=1))
        vec /= lengths[:, None]
        return CableState(lengths, vec, arms, r)

    def lengths(self, pose: np.ndarray) -> np.ndarray:
        """Cable lengths at ``pose`` (eq. 2)."""
        return self.cable_state(pose).lengths

    @staticmethod
    def structure_matrix(state: CableState) -> np.ndarray:
        """Aᵀ (6×8): column i is [e_i; (R p_j) × e_i], so the wrench is w = Aᵀ u.

        The cross product is written out per component: np.cross costs ~40 µs at this size,
        the three rows below ~5 µs."""
        e = state.units.T          # (3, 8) views
        a = state.moment_arms.T
        at = np.empty((6, e.shape[1]))
        at[:3] = e
        at[3] = a[1] * e[2] - a[2] * e[1]
        at[4] = a[2] * e[0] - a[0] * e[2]
        at[5] = a[0] * e[1] - a[1] * e[0]
        return at

    def twist_jacobian(self, state: CableState) -> np.ndarray:
        """J_t (8×6) with L̇ = J_t · [ẋ; ω]: J_t = −A (the transpose of Aᵀ, negated)."""
        return -self.structure_matrix(state).T

    def pose_jacobian(self, pose: np.ndarray, state: CableState | None = None) -> np.ndarray:
        """J_X (8×6) with L̇ = J_X · Ẋ for the Euler-angle pose rates: J_t · diag(I, T)."""
        if state is None:
            state = self.cable_state(pose)
        jt = self.twist_jacobian(state)
        jx = jt.copy()
        jx[:, 3:] = jt[:, 3:] @ euler_rate_matrix(pose[3], pose[4], pose[5])
        return jx

    def gravity_wrench(self, pose: np.ndarray) -> np.ndarray:
        """The wrench the cables must supply to hold the platform still: −m g, and the
        moment of the weight about O_P when the centre of mass is offset."""
        cfg = self.config
        r = rotation_matrix(pose[3], pose[4], pose[5])
        weight = cfg.mass * np.asarray(cfg.gravity)
        w = np.empty(6)
        w[:3] = -weight
        w[3:] = -np.cross(r @ cfg.center_of_mass, weight)
        return w
