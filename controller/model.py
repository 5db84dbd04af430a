"""The robot model: inverse kinematics (eq. 2), the structure matrix Aᵀ (w = Aᵀu) and the
length Jacobian, on the kinematics kernels (controller/kinematics.py). Geometry is taken from
`RobotConfig` once; nothing per-cycle is recomputed that does not depend on the pose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller import kinematics as kin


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
        # writable float64 copies: the kernels' one specialisation (config arrays are read-only)
        self.anchors = np.array(config.base_anchors, dtype=float)        # (8, 3)
        self.cable_points = np.array(config.cable_points, dtype=float)   # (8, 3) p_j(i), frame P
        self.n_cables = self.anchors.shape[0]

    def cable_state(self, pose: np.ndarray) -> CableState:
        """IK at ``pose``: L_i = |B_i − x − R p_j| (eq. 2) with unit vectors and moment arms."""
        n = self.n_cables
        r, arms, units, lengths = np.empty((3, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
        kin.cable_state_into(self.anchors, self.cable_points, np.array(pose, dtype=float), r,
                             arms, units, lengths)
        return CableState(lengths, units, arms, r)

    def lengths(self, pose: np.ndarray) -> np.ndarray:
        """Cable lengths at ``pose`` (eq. 2)."""
        return self.cable_state(pose).lengths

    @staticmethod
    def structure_matrix(state: CableState) -> np.ndarray:
        """Aᵀ (6×8): column i is [e_i; (R p_j) × e_i], so the wrench is w = Aᵀ u."""
        return kin.structure_into(state.moment_arms, state.units,
                                  np.empty((6, state.units.shape[0])))

    def twist_jacobian(self, state: CableState) -> np.ndarray:
        """J_t (8×6) with L̇ = J_t · [ẋ; ω]: J_t = −A (the transpose of Aᵀ, negated)."""
        return -self.structure_matrix(state).T

    def pose_jacobian(self, pose: np.ndarray, state: CableState | None = None) -> np.ndarray:
        """J_X (8×6) with L̇ = J_X · Ẋ for the Euler-angle pose rates: J_t · diag(I, T)."""
        if state is None:
            state = self.cable_state(pose)
        return kin.pose_jacobian_into(self.structure_matrix(state), float(pose[4]),
                                      float(pose[5]), np.empty((self.n_cables, 6)))

    def gravity_wrench(self, pose: np.ndarray) -> np.ndarray:
        """The wrench the cables must supply to hold the platform still: −m g, and the
        moment of the weight about O_P when the centre of mass is offset."""
        cfg = self.config
        r = kin.rotation(float(pose[3]), float(pose[4]), float(pose[5]))
        weight = cfg.mass * np.asarray(cfg.gravity)
        w = np.empty(6)
        w[:3] = -weight
        w[3:] = -np.cross(r @ cfg.center_of_mass, weight)
        return w
