"""The emulated prototype's physics: a pure, deterministic plant (no CAN, no clock).

Model (SI units, frame B; see ``config/prototype.yaml`` for every parameter):

- End-effector: a rigid body, Newton–Euler about its centre of mass (eqs. 23–24):
  ``m a_c = Σ f_i + m g + f_ext`` and ``I ω̇ + ω × I ω = Σ (R(p_j − c)) × f_i + m_ext`` with the
  inertia I given in frame P about the centroid (integrated in the body frame, so I is constant).
  The centre of mass c (frame P) is ``robot.center_of_mass`` — the paper gives none; its eqs. take
  O_P as the centroid, which is the shipped default. A non-zero offset is handled exactly: the
  state is the centre of mass; the pose of O_P is ``x = p_c − R c``.
  State: p_c, v_c (frame B), unit quaternion q (P→B, renormalised every step), ω in frame P,
  and per winch the paid-out length L_w and its rate (the drum angle is (L_w − L_0) / r).
- Cables: massless, unilateral springs ``T = max(0, k s + c ṡ)`` while the stretch
  ``s = L_geo − L_w > 0`` (else 0): L_geo = |B_i − x − R p_j| (eq. 2), L_w the paid-out length.
- Winches: ``L_w = length_at_zero + r θ`` (θ grows as cable pays out, the encoder's direction);
  ``J θ̈ = r T − τ_m − b θ̇ − τ_c tanh(θ̇ / v_band)``. Positive motor torque τ_m reels cable in
  (raises the tension): a static cable needs ``τ_m = r T``. The Coulomb sign is smoothed over the
  band v_band so that RK4 sees a Lipschitz right-hand side; the band's slope τ_c / v_band is part
  of the RK4 stability check below.
- Drives: first-order torque loop ``τ̇_m = (sat(τ_cmd) − τ_m) / T_d`` (integrated exactly over a
  step); a disabled drive's power stage is off: τ_m = 0 at once. Optional holding brake on a
  disabled drive: a stick–slip clamp (locked while |r T| ≤ brake torque, else slipping against
  the brake torque).
- Floor: penalty contact (spring–damper, regularised Coulomb friction) at contact points of the
  platform, so a dropped platform lands and its cables go slack.
- Integration: classical RK4 at a fixed step (``emulator.physics_rate_hz``). At construction the
  linearisation at the initial state is checked to lie inside RK4's stability region; a
  configuration that would blow up is refused with a message. With the shipped values the
  fastest mode is the friction band's (λ ≈ −1960 1/s, |λh| = 0.98 at 2 kHz) and the cable–winch
  oscillations are at 440–580 rad/s (|λh| ≤ 0.3): RK4's limit is |λh| ≈ 2.8.
- Start: at rest at ``emulator.initial_pose`` (default ``robot.home_pose``) in static
  equilibrium: tensions from a bounded least-squares distribution of the gravity wrench, cables
  pre-stretched by T/k, every drive enabled and commanding r·T until told otherwise.

The hot path is scalar Python on lists (eight cables: far cheaper than NumPy's per-call cost).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from cdrpr.controller.config import N_CABLES, RobotConfig
from cdrpr.controller.kinematics import angles_from_rotation, rotation
from cdrpr.controller.model import RobotModel
from cdrpr.controller.schema import ConfigError
from cdrpr.sim.config import EmulatorConfig
from cdrpr.sim.disturbance import WaveDisturbance
from cdrpr.sim.sensors import AbsoluteEncoders, TensionSensors
from scipy.optimize import lsq_linear

# State layout (a flat list of floats).
_PC, _VC, _Q, _WB, _LW, _LWD = 0, 3, 6, 10, 13, 13 + N_CABLES
N_STATE = 13 + 2 * N_CABLES
_FLOOR_FRICTION_BAND = 0.01   # m/s: regularisation of the floor's Coulomb friction
_RK4_LIMIT = 1.0 + 1e-9       # |amplification| allowed for every linearised mode


@dataclass(frozen=True)
class Truth:
    """Ground truth at one instant (for evaluation, never for the controller's inputs)."""

    time: float
    pose: np.ndarray           # (6,) [x, y, z, rx, ry, rz] of O_P (eq. 12 angles)
    twist: np.ndarray          # (6,) [v of O_P; ω], frame B
    pose_rate: np.ndarray      # (6,) [ẋ, ẏ, ż, ṙx, ṙy, ṙz]
    tensions: np.ndarray       # (8,) N, true cable tensions
    cable_lengths: np.ndarray  # (8,) m, geometric lengths (eq. 2)
    paid_out: np.ndarray       # (8,) m, winch paid-out lengths L_w
    winch_angles: np.ndarray   # (8,) rad
    winch_velocities: np.ndarray  # (8,) rad/s
    motor_torques: np.ndarray  # (8,) N·m, actual
    mass: float                # kg, the true mass now (mismatch and payload included)


def quaternion_from_matrix(r: np.ndarray) -> list[float]:
    """Unit quaternion [w, x, y, z] of a rotation matrix (Shepperd's method)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    n = math.sqrt(sum(v * v for v in q))
    return [float(v / n) for v in q]


def matrix_from_quaternion(q: list[float] | np.ndarray) -> np.ndarray:
    """Rotation matrix of a (not necessarily unit) quaternion [w, x, y, z]."""
    w, x, y, z = (float(v) for v in q)
    s = 2.0 / (w * w + x * x + y * y + z * z)
    return np.array([
        [1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
        [s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x)],
        [s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)],
    ])


def tension_distribution(at: np.ndarray, wrench: np.ndarray, t_min: np.ndarray,
                         t_max: np.ndarray) -> np.ndarray:
    """Tensions u with ``Aᵀ u = w`` inside [t_min, t_max], near the minimum-norm solution.

    Bounded least squares (scipy's lsq_linear) on ``[Aᵀ; ε I] u ≈ [w; 0]``, then the small
    residual is removed along the pseudo-inverse. Raises ValueError when the wrench cannot be
    produced within the limits.
    """
    eps = 1e-4
    n = at.shape[1]
    a = np.vstack([at, eps * np.eye(n)])
    b = np.concatenate([wrench, np.zeros(n)])
    sol = lsq_linear(a, b, bounds=(t_min, t_max), method="bvls", tol=1e-12)
    u = sol.x + np.linalg.pinv(at) @ (wrench - at @ sol.x)
    scale = max(1.0, float(np.linalg.norm(wrench)))
    if (np.linalg.norm(at @ u - wrench) > 1e-6 * scale or np.any(u < t_min - 1e-6)
            or np.any(u > t_max + 1e-6)):
        raise ValueError(f"the wrench {np.round(wrench, 4).tolist()} cannot be held with "
                         f"tensions within [{t_min.min():g}, {t_max.max():g}] N")
    return np.clip(u, t_min, t_max)


class Plant:
    """The emulated robot: rigid body + cables + winches + drives + sensors (see module doc)."""

    def __init__(self, robot: RobotConfig, cfg: EmulatorConfig, seed: int = 0) -> None:
        self.robot = robot
        self.cfg = cfg
        self.model = RobotModel(robot)
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.physics_dt = cfg.physics_dt
        self._steps = 0

        # Constant parameters as Python floats / tuples (the hot path is scalar).
        self._anchors = tuple(tuple(float(v) for v in b) for b in robot.base_anchors)
        self._points_p = np.array(robot.cable_points, dtype=float)   # (8, 3) frame P
        self._corner_points_p = np.array(robot.platform_points, dtype=float)  # (4, 3)
        self._anchors_arr = np.array(robot.base_anchors, dtype=float)        # (8, 3)
        self._r = float(robot.drum_radius)
        self._zero = tuple(float(v) for v in robot.length_at_zero)
        self._zero_arr = np.array(self._zero)
        self._k = cfg.cable.stiffness
        self._c = cfg.cable.damping
        w = cfg.winch
        self._inv_j = 1.0 / w.rotor_inertia
        r, inv_j = self._r, self._inv_j
        self._winch_coeffs = (r * r * inv_j, r * inv_j, w.viscous_friction * inv_j,
                              r * w.coulomb_friction * inv_j,
                              1.0 / (r * w.friction_velocity_band))
        self._tau_max = w.torque_limit
        self._g = tuple(float(v) for v in robot.gravity)
        td = cfg.drive.torque_time_constant
        h = self.physics_dt
        self._decay_half = math.exp(-0.5 * h / td) if td > 0.0 else 0.0
        self._decay_full = math.exp(-h / td) if td > 0.0 else 0.0
        self._disturbance = WaveDisturbance(cfg.disturbance)
        self._floor = cfg.floor.enabled
        self._floor_z = cfg.floor.height
        self._floor_k = cfg.floor.stiffness
        self._floor_c = cfg.floor.damping
        self._floor_mu = cfg.floor.friction
        if cfg.floor.contact_points is not None:
            contacts = np.array(cfg.floor.contact_points, dtype=float)
        else:
            contacts = np.array(robot.platform_points, dtype=float)
            contacts[:, 2] = 0.0
        self._contacts_p = contacts

        # Mass properties (true plant: mismatch applied), set by _set_mass_properties.
        self._base_mass = robot.mass * cfg.mismatch.mass_scale
        self._base_inertia = np.array(robot.inertia, dtype=float) * cfg.mismatch.inertia_scale
        self._base_com = np.array(robot.center_of_mass, dtype=float)
        self._payload_mass = 0.0
        self._payload_pending = cfg.payload.mass > 0.0 and cfg.payload.time is not None
        self._mass = 0.0
        self._com = np.zeros(3)
        self._contacts: tuple[tuple[float, float, float], ...] = ()
        self._contact_reach = 0.0
        self._corners: tuple[tuple, ...] = ()
        self._weight = (0.0, 0.0, 0.0)
        self._inv_mass = 0.0
        self._disturbance_on = self._disturbance.active
        self._ip: tuple[float, ...] = ()
        self._ip_inv: tuple[float, ...] = ()

        # Drive inputs and per-winch modes.
        self._alive = [True] * N_CABLES
        self._enabled = [True] * N_CABLES
        self._tau = [0.0] * N_CABLES          # actual motor torque
        self._tau_cmd = [0.0] * N_CABLES      # saturated command
        self._locked = [False] * N_CABLES     # brake clamped
        self._clamped: tuple[int, ...] = ()   # drums clamped by their brakes
        self._brake = [0.0] * N_CABLES        # slipping brake torque (constant over a step)
        self._tensions = [0.0] * N_CABLES     # at the current state
        self._k1: list[float] | None = None   # derivative at the current state (FSAL)
        self._y = [0.0] * N_STATE
        self._zeros = [0.0] * N_STATE

        pose = robot.home_pose if cfg.initial_pose is None else cfg.initial_pose
        self._set_mass_properties(self._base_mass, self._base_com, self._base_inertia,
                                  keep_state=False)
        self._init_equilibrium(np.asarray(pose, dtype=float))
        self.encoders = AbsoluteEncoders(robot.metres_per_count, robot.length_at_zero,
                                         cfg.encoder, self.rng)
        self._refresh()
        self.sensors = TensionSensors(cfg.tension_sensor, h, np.array(self._tensions),
                                      self.rng)
        self.max_eigen_step = self._check_rk4_stability()

    # ------------------------------------------------------------------ set-up
    def _set_mass_properties(self, mass: float, com: np.ndarray, inertia: np.ndarray,
                             keep_state: bool = True) -> None:
        """Install mass, centre of mass (frame P) and inertia about it (frame P). With
        ``keep_state`` the pose and twist of O_P are preserved (the state is re-based)."""
        if keep_state:
            pose_o, v_o = self._origin_state()
        self._mass = float(mass)
        self._inv_mass = 1.0 / self._mass
        self._weight = tuple(self._mass * v for v in self._g)
        self._com = np.array(com, dtype=float)
        self._contacts = tuple(tuple(float(v) for v in p - self._com) for p in self._contacts_p)
        self._contact_reach = float(np.max(np.linalg.norm(self._contacts_p - self._com,
                                                          axis=1))) + 1e-9
        self._rebuild_cables()
        self._ip = tuple(float(v) for v in np.asarray(inertia).ravel())
        self._ip_inv = tuple(float(v) for v in np.linalg.inv(inertia).ravel())
        if keep_state:
            r = matrix_from_quaternion(self._y[_Q:_Q + 4])
            rc = r @ self._com
            w_b = np.array(self._y[_WB:_WB + 3])
            pc = pose_o + rc
            vc = v_o + np.cross(r @ w_b, rc)
            self._y[_PC:_PC + 3] = pc.tolist()
            self._y[_VC:_VC + 3] = vc.tolist()
            self._k1 = None

    def _rebuild_cables(self) -> None:
        """Constants of the hot loop per corner: its arm (frame P, from the centre of mass) and
        its cables' index, anchor, stiffness and damping (both 0 once broken)."""
        corners = []
        for j in range(len(self._corner_points_p)):
            members = tuple(
                (i, *self._anchors[i],
                 self._k if self._alive[i] else 0.0, self._c if self._alive[i] else 0.0)
                for i in range(N_CABLES) if self.robot.cable_corners[i] == j)
            arm = tuple(float(v) for v in self._corner_points_p[j] - self._com)
            corners.append((*arm, members))
        self._corners = tuple(corners)

    def _origin_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity of O_P (frame B)."""
        pos, vel, _, _ = self._origin_kinematics()
        return pos, vel

    def _origin_kinematics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position of O_P, its velocity, ω, R), all frame B; small-vector math in scalars."""
        y = self._y
        r = matrix_from_quaternion(y[_Q:_Q + 4])
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r.tolist()
        cx, cy, cz = self._com.tolist()
        rcx = r00 * cx + r01 * cy + r02 * cz
        rcy = r10 * cx + r11 * cy + r12 * cz
        rcz = r20 * cx + r21 * cy + r22 * cz
        wbx, wby, wbz = y[_WB:_WB + 3]
        wx = r00 * wbx + r01 * wby + r02 * wbz
        wy = r10 * wbx + r11 * wby + r12 * wbz
        wz = r20 * wbx + r21 * wby + r22 * wbz
        pos = np.array([y[0] - rcx, y[1] - rcy, y[2] - rcz])
        # v_O = v_c + ω × (−R c)
        vel = np.array([y[3] - (wy * rcz - wz * rcy), y[4] - (wz * rcx - wx * rcz),
                        y[5] - (wx * rcy - wy * rcx)])
        return pos, vel, np.array([wx, wy, wz]), r

    def _init_equilibrium(self, pose: np.ndarray) -> None:
        """Rest at ``pose``: tensions from a distribution of the gravity wrench, cables
        pre-stretched by T/k, drives enabled and commanding the holding torques r·T."""
        tensions = self.static_tensions(pose)
        r = rotation(pose[3], pose[4], pose[5])
        lengths = self.model.lengths(pose)
        paid = lengths - tensions / self._k
        y = self._y
        y[_PC:_PC + 3] = (pose[:3] + r @ self._com).tolist()
        y[_VC:_VC + 3] = [0.0, 0.0, 0.0]
        y[_Q:_Q + 4] = quaternion_from_matrix(r)
        y[_WB:_WB + 3] = [0.0, 0.0, 0.0]
        for i in range(N_CABLES):
            y[_LW + i] = float(paid[i])
            y[_LWD + i] = 0.0
        torques = self._r * tensions
        self._tau = [float(v) for v in torques]
        self._tau_cmd = list(self._tau)
        self._k1 = None

    def _check_rk4_stability(self) -> float:
        """max |λ h| of the linearisation at the initial state; refuses an unstable step."""
        y0 = list(self._y)
        tau = list(self._tau)
        zeros = [0.0] * N_STATE
        f0 = self._deriv(y0, zeros, 0.0, 0.0, tau)
        f0 = np.array(f0)
        jac = np.empty((N_STATE, N_STATE))
        for j in range(N_STATE):
            d = 1e-7 * max(1.0, abs(y0[j]))
            yp = list(y0)
            yp[j] += d
            jac[:, j] = (np.array(self._deriv(yp, zeros, 0.0, 0.0, tau)) - f0) / d
        z = np.linalg.eigvals(jac) * self.physics_dt
        amp = np.abs(1.0 + z + z * z / 2.0 + z ** 3 / 6.0 + z ** 4 / 24.0)
        worst = int(np.argmax(amp))
        if amp[worst] > _RK4_LIMIT:
            raise ConfigError(
                f"emulator.physics_rate_hz: RK4 at {self.cfg.physics_rate_hz:g} Hz is unstable "
                f"for a mode with λ = {z[worst] / self.physics_dt:.4g} 1/s "
                f"(|λh| = {abs(z[worst]):.3g}); lower emulator.cable.stiffness, "
                "widen emulator.winch.friction_velocity_band or raise the physics rate")
        self._refresh()
        return float(np.max(np.abs(z)))

    # ------------------------------------------------------------------ physics
    def _deriv(self, y: list[float], k: list[float], hs: float, t: float,
               tau: list[float]) -> list[float]:
        """dy/dt at the stage state ``y + hs·k`` (eqs. 2, 23, 24 plus the winch and contact
        models); records the tensions. ``tau``: net shaft torque of motor and brake (N·m,
        reeling in). Fusing the stage sum saves a list pass per stage."""
        if hs == 0.0:
            pcx, pcy, pcz, vx, vy, vz, qw, qx, qy, qz, wbx, wby, wbz = y[:13]
        else:
            pcx = y[0] + hs * k[0]
            pcy = y[1] + hs * k[1]
            pcz = y[2] + hs * k[2]
            vx = y[3] + hs * k[3]
            vy = y[4] + hs * k[4]
            vz = y[5] + hs * k[5]
            qw = y[6] + hs * k[6]
            qx = y[7] + hs * k[7]
            qy = y[8] + hs * k[8]
            qz = y[9] + hs * k[9]
            wbx = y[10] + hs * k[10]
            wby = y[11] + hs * k[11]
            wbz = y[12] + hs * k[12]
        s2 = 2.0 / (qw * qw + qx * qx + qy * qy + qz * qz)
        r00 = 1.0 - s2 * (qy * qy + qz * qz)
        r01 = s2 * (qx * qy - qw * qz)
        r02 = s2 * (qx * qz + qw * qy)
        r10 = s2 * (qx * qy + qw * qz)
        r11 = 1.0 - s2 * (qx * qx + qz * qz)
        r12 = s2 * (qy * qz - qw * qx)
        r20 = s2 * (qx * qz - qw * qy)
        r21 = s2 * (qy * qz + qw * qx)
        r22 = 1.0 - s2 * (qx * qx + qy * qy)
        # ω in frame B
        wx = r00 * wbx + r01 * wby + r02 * wbz
        wy = r10 * wbx + r11 * wby + r12 * wbz
        wz = r20 * wbx + r21 * wby + r22 * wbz
        fx, fy, fz = self._weight
        mx = my = mz = 0.0
        # winch in cable units (L_w = length_at_zero + r θ): L̈_w = r θ̈ =
        # (r² T − r τ − b L̇_w − r τ_c tanh(L̇_w / (r v_band))) / J
        a_t, a_m, a_v, a_c, inv_band = self._winch_coeffs
        hypot = math.hypot
        tanh = math.tanh
        lw_y = y[13:21]
        lw_k = k[13:21]
        lwd_y = y[21:29]
        lwd_k = k[21:29]
        tensions = [0.0] * N_CABLES
        vel = [0.0] * N_CABLES
        acc = [0.0] * N_CABLES
        for px, py, pz, cables in self._corners:
            # attachment point relative to the centre of mass, and its velocity (frame B)
            ax = r00 * px + r01 * py + r02 * pz
            ay = r10 * px + r11 * py + r12 * pz
            az = r20 * px + r21 * py + r22 * pz
            ox = pcx + ax
            oy = pcy + ay
            oz = pcz + az
            pvx = vx + wy * az - wz * ay
            pvy = vy + wz * ax - wx * az
            pvz = vz + wx * ay - wy * ax
            cfx = cfy = cfz = 0.0
            for i, bx, by, bz, kc, cc in cables:
                lw = lw_y[i] + hs * lw_k[i]
                lwd = lwd_y[i] + hs * lwd_k[i]
                vel[i] = lwd
                dx = bx - ox
                dy = by - oy
                dz = bz - oz
                length = hypot(dx, dy, dz)
                stretch = length - lw
                tension = 0.0
                if stretch > 0.0:
                    inv_l = 1.0 / length
                    # L̇ = −e · (v_c + ω × a), e = d / L
                    ldot = -(dx * pvx + dy * pvy + dz * pvz) * inv_l
                    tension = kc * stretch + cc * (ldot - lwd)
                    if tension > 0.0:
                        s = tension * inv_l
                        cfx += s * dx
                        cfy += s * dy
                        cfz += s * dz
                    else:
                        tension = 0.0
                tensions[i] = tension
                acc[i] = (a_t * tension - a_m * tau[i] - a_v * lwd
                          - a_c * tanh(lwd * inv_band))
            fx += cfx
            fy += cfy
            fz += cfz
            mx += ay * cfz - az * cfy
            my += az * cfx - ax * cfz
            mz += ax * cfy - ay * cfx
        self._tensions = tensions
        for i in self._clamped:   # drums held by their brakes do not accelerate
            acc[i] = 0.0
        if self._disturbance_on:
            dw = self._disturbance.wrench_list(t)
            fx += dw[0]
            fy += dw[1]
            fz += dw[2]
            mx += dw[3]
            my += dw[4]
            mz += dw[5]
        if self._floor and pcz - self._contact_reach < self._floor_z:
            zf = self._floor_z
            kf = self._floor_k
            cf = self._floor_c
            mu = self._floor_mu
            for px, py, pz in self._contacts:
                az = r20 * px + r21 * py + r22 * pz
                depth = zf - pcz - az
                if depth <= 0.0:
                    continue
                ax = r00 * px + r01 * py + r02 * pz
                ay = r10 * px + r11 * py + r12 * pz
                pvx = vx + wy * az - wz * ay
                pvy = vy + wz * ax - wx * az
                pvz = vz + wx * ay - wy * ax
                fn = kf * depth - cf * pvz
                if fn <= 0.0:
                    continue
                scale = -mu * fn / hypot(pvx, pvy, _FLOOR_FRICTION_BAND)
                cfx = scale * pvx
                cfy = scale * pvy
                fx += cfx
                fy += cfy
                fz += fn
                mx += ay * fn - az * cfy
                my += az * cfx - ax * fn
                mz += ax * cfy - ay * cfx
        inv_m = self._inv_mass
        # Euler's equation in frame P (eq. 24): I ω̇ = Rᵀ m − ω × I ω
        ip = self._ip
        hx = ip[0] * wbx + ip[1] * wby + ip[2] * wbz
        hy = ip[3] * wbx + ip[4] * wby + ip[5] * wbz
        hz = ip[6] * wbx + ip[7] * wby + ip[8] * wbz
        ex = r00 * mx + r10 * my + r20 * mz - (wby * hz - wbz * hy)
        ey = r01 * mx + r11 * my + r21 * mz - (wbz * hx - wbx * hz)
        ez = r02 * mx + r12 * my + r22 * mz - (wbx * hy - wby * hx)
        ii = self._ip_inv
        out = [
            vx, vy, vz,
            # Newton's equation (eq. 23): m a_c = f + m g + f_ext
            fx * inv_m, fy * inv_m, fz * inv_m,
            # q̇ = ½ q ⊗ (0, ω_P)
            -0.5 * (qx * wbx + qy * wby + qz * wbz),
            0.5 * (qw * wbx + qy * wbz - qz * wby),
            0.5 * (qw * wby + qz * wbx - qx * wbz),
            0.5 * (qw * wbz + qx * wby - qy * wbx),
            ii[0] * ex + ii[1] * ey + ii[2] * ez,
            ii[3] * ex + ii[4] * ey + ii[5] * ez,
            ii[6] * ex + ii[7] * ey + ii[8] * ez,
        ]
        out += vel
        out += acc
        return out

    def _refresh(self) -> None:
        """Derivative (and tensions) at the current state, kept for the next step's k1."""
        net = [a - b for a, b in zip(self._tau, self._brake, strict=True)]
        self._k1 = self._deriv(self._y, self._zeros, 0.0, self.time, net)

    def _update_brakes(self) -> None:
        """Stick–slip holding brakes of disabled drives (decided once per step)."""
        brake_t = self.cfg.drive.brake_torque
        stop_speed = brake_t * self.physics_dt * self._inv_j * self._r   # of L̇_w
        y = self._y
        changed = False
        for i in range(N_CABLES):
            if self._enabled[i]:
                if self._locked[i] or self._brake[i] != 0.0:
                    self._locked[i] = False
                    self._brake[i] = 0.0
                    changed = True
                continue
            load = self._r * self._tensions[i]
            if self._locked[i]:
                if abs(load) > brake_t:
                    self._locked[i] = False
                    self._brake[i] = -math.copysign(brake_t, load)
                    changed = True
            elif abs(y[_LWD + i]) <= stop_speed and abs(load) <= brake_t:
                self._locked[i] = True
                self._brake[i] = 0.0
                y[_LWD + i] = 0.0
                changed = True
            else:
                speed = y[_LWD + i]
                new = -math.copysign(brake_t, speed if speed != 0.0 else load)
                if new != self._brake[i]:
                    self._brake[i] = new
                    changed = True
        if changed:
            self._clamped = tuple(i for i, lk in enumerate(self._locked) if lk)
            self._k1 = None

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps of ``physics_dt`` (classical RK4)."""
        h = self.physics_dt
        h2 = 0.5 * h
        h6 = h / 6.0
        dh = self._decay_half
        df = self._decay_full
        brakes = self.cfg.drive.holding_brake
        deriv = self._deriv
        zeros = self._zeros
        sensors = self.sensors
        for _ in range(n):
            if self._payload_pending and self.time >= self.cfg.payload.time - 1e-12:
                self._payload_pending = False
                self.set_payload(self.cfg.payload.mass)
            if brakes:
                self._update_brakes()
            y = self._y
            t = self._steps * h
            tau = self._tau
            cmd = self._tau_cmd
            tau_full = [c + (a - c) * df for a, c in zip(tau, cmd, strict=False)]
            if brakes:   # the brake's (constant) torque joins the motor's on the shaft
                br = self._brake
                tau_net = [a - b for a, b in zip(tau, br, strict=False)]
                tau_half = [c + (a - c) * dh - b for a, c, b in zip(tau, cmd, br, strict=False)]
                tau_end = [a - b for a, b in zip(tau_full, br, strict=False)]
            else:
                tau_net = tau
                tau_half = [c + (a - c) * dh for a, c in zip(tau, cmd, strict=False)]
                tau_end = tau_full
            k1 = self._k1 if self._k1 is not None else deriv(y, zeros, 0.0, t, tau_net)
            k2 = deriv(y, k1, h2, t + h2, tau_half)
            k3 = deriv(y, k2, h2, t + h2, tau_half)
            k4 = deriv(y, k3, h, t + h, tau_end)
            y = [a + h6 * (d1 + 2.0 * (d2 + d3) + d4)
                 for a, d1, d2, d3, d4 in zip(y, k1, k2, k3, k4, strict=False)]
            if not self._steps & 15:
                # renormalise q every 16 steps: R is computed scale-free and q̇ is linear in
                # q, so only |q| drifts meanwhile, by RK4's local error ~(|ω| h)⁵ per step
                qw, qx, qy, qz = y[6:10]
                inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
                y[6] = qw * inv
                y[7] = qx * inv
                y[8] = qy * inv
                y[9] = qz * inv
            for i in self._clamped:
                y[_LWD + i] = 0.0
            self._y = y
            self._tau = tau_full
            self._steps += 1
            self._k1 = deriv(y, zeros, 0.0, self._steps * h, tau_end)
            sensors.update(self._tensions)

    # ------------------------------------------------------------------ inputs
    def set_drive_inputs(self, torque_command: np.ndarray, enabled: np.ndarray) -> None:
        """Torque command (N·m at the drum shaft; positive reels in) and enable flag per drive.

        The command saturates at ``emulator.winch.torque_limit``; a disabled drive produces no
        torque (its power stage is off) and re-enables from zero torque.
        """
        cmd = np.asarray(torque_command, dtype=float)
        en = np.asarray(enabled)
        if cmd.shape != (N_CABLES,) or en.shape != (N_CABLES,):
            raise ValueError(f"torque_command and enabled must have shape ({N_CABLES},), "
                             f"got {cmd.shape} and {en.shape}")
        if not np.all(np.isfinite(cmd)):
            raise ValueError(f"torque_command must be finite, got {cmd.tolist()}")
        lim = self._tau_max
        cmd_list = cmd.tolist()
        tau = self._tau
        tau_cmd = self._tau_cmd
        for i, on in enumerate(en.tolist()):
            if not on:
                tau_cmd[i] = 0.0
                if tau[i] != 0.0:
                    tau[i] = 0.0
                    self._k1 = None
            else:
                tau_cmd[i] = min(lim, max(-lim, cmd_list[i]))
            self._enabled[i] = bool(on)

    def break_cable(self, i: int) -> None:
        """Cable ``i`` (0-based) breaks: its tension is zero for ever."""
        if not 0 <= i < N_CABLES:
            raise ValueError(f"cable index must be in 0..{N_CABLES - 1}, got {i}")
        self._alive[i] = False
        self._rebuild_cables()
        self._refresh()

    def set_payload(self, extra_mass: float) -> None:
        """Carry ``extra_mass`` kg (0 removes it) at ``emulator.payload.offset`` (frame P; default
        the centre of mass). Pose and twist of O_P are kept; mass, centre of mass and inertia
        (parallel-axis theorem) change."""
        if not (math.isfinite(extra_mass) and extra_mass >= 0.0):
            raise ValueError(f"payload mass must be finite and >= 0 kg, got {extra_mass}")
        m0, c0, i0 = self._base_mass, self._base_com, self._base_inertia
        off = self.cfg.payload.offset
        o = c0 if off is None else np.asarray(off, dtype=float)
        mt = m0 + extra_mass
        ct = (m0 * c0 + extra_mass * o) / mt

        def shift(mass: float, d: np.ndarray) -> np.ndarray:
            return mass * (float(d @ d) * np.eye(3) - np.outer(d, d))

        it = i0 + shift(m0, c0 - ct) + shift(extra_mass, o - ct)
        self._payload_mass = float(extra_mass)
        self._set_mass_properties(mt, ct, it)
        self._refresh()

    # ------------------------------------------------------------------ outputs
    @property
    def time(self) -> float:
        """Physics time (s): steps × physics_dt, exact."""
        return self._steps * self.physics_dt

    @property
    def steps(self) -> int:
        """Physics steps taken since the start."""
        return self._steps

    @property
    def payload_mass(self) -> float:
        """The extra mass carried now (kg)."""
        return self._payload_mass

    def paid_out_lengths(self) -> np.ndarray:
        return np.array(self._y[_LW:_LW + N_CABLES])

    def encoder_counts(self) -> np.ndarray:
        """Absolute encoder readings (int64, (8,)) of the paid-out lengths."""
        return self.encoders.read(self.paid_out_lengths())

    def measured_tensions(self) -> np.ndarray:
        """Tension sensor readings (N, (8,)): filtered, offset, noisy, saturated."""
        return self.sensors.read()

    def motor_torques(self) -> np.ndarray:
        """Actual motor torques after the torque loop (N·m, (8,))."""
        return np.array(self._tau)

    def true_tensions(self) -> np.ndarray:
        return np.array(self._tensions)

    def truth(self) -> Truth:
        """A snapshot of the true state."""
        if self._k1 is None:
            self._refresh()
        y = self._y
        pos, vel, omega, r = self._origin_kinematics()
        rx, ry, rz = angles_from_rotation(r)
        pose = np.array([pos[0], pos[1], pos[2], rx, ry, rz])
        # Euler-angle rates: the inverse of ω = T(angles) · rates (controller/rotation.py)
        wx, wy, wz = omega.tolist()
        sy, cy = math.sin(ry), math.cos(ry)
        sz, cz = math.sin(rz), math.cos(rz)
        drx = (cz * wx + sz * wy) / cy
        rates = [drx, -sz * wx + cz * wy, wz + sy * drx]
        # eq. 2 from R itself
        d = self._anchors_arr - pos - self._points_p @ r.T
        return Truth(
            time=self.time,
            pose=pose,
            twist=np.concatenate([vel, omega]),
            pose_rate=np.concatenate([vel, rates]),
            tensions=np.array(self._tensions),
            cable_lengths=np.sqrt(np.einsum("ij,ij->i", d, d)),
            paid_out=self.paid_out_lengths(),
            winch_angles=(np.array(y[_LW:_LW + N_CABLES]) - self._zero_arr) / self._r,
            winch_velocities=np.array(y[_LWD:_LWD + N_CABLES]) / self._r,
            motor_torques=np.array(self._tau),
            mass=self._mass,
        )

    def mass_properties(self) -> tuple[float, np.ndarray, np.ndarray]:
        """The true (mass kg, centre of mass (3,) frame P, inertia about it (3, 3) frame P)."""
        return self._mass, self._com.copy(), np.array(self._ip).reshape(3, 3)

    def state_vector(self) -> np.ndarray:
        """The integrator's state: [p_c (3), v_c (3), q (4: w, x, y, z), ω in frame P (3),
        paid-out lengths L_w (8), their rates (8)] — a copy."""
        return np.array(self._y)

    @property
    def cable_intact(self) -> np.ndarray:
        """(8,) bool: False for a broken cable."""
        return np.array(self._alive)

    def static_tensions(self, pose: np.ndarray | None = None) -> np.ndarray:
        """Cable tensions (N) that hold ``pose`` (default: the current pose) still against
        gravity with the plant's true mass: a distribution of the gravity wrench within
        ``cables.tension_min/max``."""
        if pose is None:
            pose = self.truth().pose
        pose = np.asarray(pose, dtype=float)
        state = self.model.cable_state(pose)
        at = RobotModel.structure_matrix(state)
        weight = self._mass * np.asarray(self.robot.gravity)
        wrench = np.concatenate([-weight, -np.cross(state.rotation @ self._com, weight)])
        try:
            return tension_distribution(at, wrench, np.asarray(self.robot.tension_min),
                                        np.asarray(self.robot.tension_max))
        except ValueError as exc:
            raise ValueError(f"pose {np.round(pose, 4).tolist()}: {exc}") from None

    def static_torques(self, pose: np.ndarray | None = None) -> np.ndarray:
        """Motor torques (N·m) that hold ``pose`` still: r · T of `static_tensions`."""
        return self._r * self.static_tensions(pose)
