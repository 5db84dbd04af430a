"""The emulated prototype's physics: a pure, deterministic plant (no CAN, no clock).

Model (SI units, frame B; see ``config/prototype.yaml`` for every parameter):

- End-effector: a rigid body, Newton–Euler about its centre of mass (eqs. 23–24):
  ``m a_c = Σ f_i + m g + f_ext`` and ``I ω̇ + ω × I ω = Σ (R(p_j − c)) × f_i + m_ext`` with the
  inertia I given in frame P about the centroid (integrated in the body frame, so I is constant).
  The centre of mass c (frame P) is ``robot.center_of_mass`` — the paper gives none; its eqs. take
  O_P as the centroid, which is the shipped default. A non-zero offset is handled exactly: the
  state is the centre of mass; the pose of O_P is ``x = p_c − R c``.
  State: p_c, v_c (frame B), unit quaternion q (P→B, renormalised every 16 steps), ω in frame P,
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
  platform, so a dropped platform lands and its cables go slack (`sim.geometry`: where the
  floor and the contact points are when the configuration does not say).
- Integration: classical RK4 at a fixed step (``emulator.physics_rate_hz``). At construction the
  linearisation at the initial state is checked to lie inside RK4's stability region; a
  configuration that would blow up is refused with a message. With the shipped values the
  fastest mode is the friction band's (λ ≈ −1960 1/s, |λh| = 0.98 at 2 kHz) and the cable–winch
  oscillations are at 440–580 rad/s (|λh| ≤ 0.3): RK4's limit is |λh| ≈ 2.8.
- Start: at rest at ``emulator.initial_pose`` (default ``robot.home_pose``) in static
  equilibrium: tensions from a bounded least-squares distribution of the gravity wrench, cables
  pre-stretched by T/k, every drive enabled and commanding r·T until told otherwise.

The physics is compiled (`sim.plant_kernel`, numba): one call runs every RK4 step of a control
period, with the torque loop, the brakes and the tension sensors' filter; this object owns the
state and the constants, decides the payload's arrival and answers the outputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.config.schema import ConfigError
from cdrpr.controller import kinematics as kin
from cdrpr.controller import numba_cache
from cdrpr.controller.model import RobotModel
from cdrpr.sim import plant_kernel as kernel
from cdrpr.sim import sensors
from cdrpr.sim.config import EmulatorConfig, check_cable_count
from cdrpr.sim.disturbance import WaveDisturbance
from cdrpr.sim.equilibrium import tension_distribution
from cdrpr.sim.geometry import contact_points, floor_height
from cdrpr.sim.sensors import AbsoluteEncoders, TensionSensors

# State layout (a flat float64 array, `plant_kernel`'s).
_PC, _VC, _Q, _WB, _LW = 0, 3, 6, 10, kernel.LW
_RK4_LIMIT = 1.0 + 1e-9       # |amplification| allowed for every linearised mode


@dataclass(frozen=True)
class Truth:
    """Ground truth at one instant (for evaluation, never for the controller's inputs)."""

    time: float
    pose: np.ndarray           # (6,) [x, y, z, rx, ry, rz] of O_P (eq. 12 angles)
    twist: np.ndarray          # (6,) [v of O_P; ω], frame B
    pose_rate: np.ndarray      # (6,) [ẋ, ẏ, ż, ṙx, ṙy, ṙz]
    tensions: np.ndarray       # (m,) N, true cable tensions
    cable_lengths: np.ndarray  # (m,) m, geometric lengths (eq. 2)
    paid_out: np.ndarray       # (m,) m, winch paid-out lengths L_w
    winch_angles: np.ndarray   # (m,) rad
    winch_velocities: np.ndarray  # (m,) rad/s
    motor_torques: np.ndarray  # (m,) N·m, actual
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
    """Rotation matrix of a (not necessarily unit) quaternion [w, x, y, z] (a new array)."""
    w, x, y, z = (float(v) for v in q)
    return kin.rotation_from_quaternion_into(w, x, y, z, np.empty((3, 3)))


class Plant:
    """The emulated robot: rigid body + cables + winches + drives + sensors (see module doc).

    It owns the state and the constants as arrays; the physics is `sim.plant_kernel`'s
    (compiled, or loaded from numba's cache, by the first construction)."""

    def __init__(self, robot: RobotConfig, cfg: EmulatorConfig, seed: int = 0) -> None:
        self.robot = robot
        self.cfg = cfg
        self.model = RobotModel(robot)
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.physics_dt = cfg.physics_dt
        self._steps = 0
        self.n_cables = n = robot.n_cables
        self._lwd = _LW + n                      # the paid-out lengths' rates in the state
        n_state = kernel.n_state(n)
        check_cable_count(cfg, n)

        self._points_p = np.array(robot.cable_points, dtype=float)   # (m, 3) frame P
        self._anchors_arr = np.array(robot.base_anchors, dtype=float)        # (m, 3)
        self._r = float(robot.drum_radius)
        self._zero_arr = np.array(robot.length_at_zero, dtype=float)
        self._k = cfg.cable.stiffness
        self._c = cfg.cable.damping
        self._inv_j = 1.0 / cfg.winch.rotor_inertia
        self._tau_max = cfg.winch.torque_limit
        self._g = np.array(robot.gravity, dtype=float)
        contacts = contact_points(robot, cfg.floor)
        self._contacts_p = contacts
        self.floor_z = floor_height(robot, cfg.floor, contacts)
        self._dist_axis, self._dist_coef = WaveDisturbance(cfg.disturbance).as_arrays()

        # Mass properties (true plant: mismatch applied), set by _set_mass_properties.
        self._base_mass = robot.mass * cfg.mismatch.mass_scale
        self._base_inertia = np.array(robot.inertia, dtype=float) * cfg.mismatch.inertia_scale
        self._base_com = np.array(robot.center_of_mass, dtype=float)
        self._payload_mass = 0.0
        self._payload_pending = cfg.payload.mass > 0.0 and cfg.payload.time is not None
        self._mass = 0.0
        self._com = np.zeros(3)
        self._inertia = np.eye(3)
        self._params = np.zeros(kernel.N_PARAMS)
        self._points_c = np.zeros((n, 3))   # cable points from the centre of mass
        self._contacts = np.zeros_like(contacts)   # contact points from it
        self._stiff = np.zeros(n)
        self._damp = np.zeros(n)
        # the kernel's constants and the kinematics kernels' outputs (`plant_kernel`)
        self._model = (self._params, self._anchors_arr, self._points_c, self._stiff,
                       self._damp, self._contacts, self._dist_axis, self._dist_coef)
        self._scratch = (np.zeros((3, 3)), np.zeros((n, 3)), np.zeros((n, 3)),
                         np.zeros(n), np.zeros((6, n)))
        self._truth_scratch = (np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((n, 3)),
                               np.zeros((n, 3)))

        # State, drive inputs and per-winch modes (the kernel's arrays, updated in place).
        self._alive = np.ones(n, dtype=bool)
        self._drives = np.zeros((5, n))
        self._drives[kernel.ENABLED] = 1.0
        self._tensions = np.zeros(n)    # at the current state
        self._stages = np.zeros((5, n_state))  # RK4's k1..k4 and zeros
        self._torques = np.zeros((3, n))
        self._k1: np.ndarray | None = None     # derivative at the current state (FSAL)
        self._y = np.zeros(n_state)
        self._inputs = (np.zeros(n), np.zeros(n))   # command, enabled (kernel types)

        pose = robot.home_pose if cfg.initial_pose is None else cfg.initial_pose
        self._set_mass_properties(self._base_mass, self._base_com, self._base_inertia,
                                  keep_state=False)
        self._init_equilibrium(np.asarray(pose, dtype=float))
        self._warm_up()
        self.encoders = AbsoluteEncoders(robot.metres_per_count, robot.length_at_zero,
                                         cfg.encoder, self.rng)
        self._refresh()
        self.sensors = TensionSensors(cfg.tension_sensor, self.physics_dt, self._tensions,
                                      self.rng)
        self.max_eigen_step = self._check_rk4_stability()

    # ------------------------------------------------------------------ set-up
    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) every kernel the plant calls, with the types
        of its calls, before any loop starts: no step taken, no state touched."""
        y, drives, n = self._y.copy(), self._drives.copy(), self.n_cables
        numba_cache.warm_up([
            (kernel.derivative, (y, self._stages[4], 0.0, 0.0, drives[kernel.TAU],
                                 drives[kernel.LOCKED], self._model, self._scratch,
                                 np.empty(y.shape[0]), np.empty(n))),
            (kernel.run_steps, (0, 0, False, y, drives, np.empty(n), np.empty(n), 1.0,
                                self._stages.copy(), self._torques.copy(), self._model,
                                self._scratch)),
            (kernel.apply_drive_inputs, (drives, *self._inputs, self._tau_max)),
            (kernel.truth_into, (y, self._com, self._anchors_arr, self._points_p,
                                 self._zero_arr, self._r, np.empty(n), drives[kernel.TAU],
                                 1.0, 0.0, *self._truth_scratch,
                                 np.empty(kernel.TRUTH_FIXED + 6 * n))),
            (kin.rotation_from_quaternion_into, (1.0, 0.0, 0.0, 0.0, np.empty((3, 3)))),
            (sensors.counts_of, (y[_LW:_LW + n], np.zeros(n), np.ones(n))),
            (sensors.cell_output, (np.zeros(n), np.zeros(n), True, np.zeros(n), 1.0)),
        ])

    def _set_mass_properties(self, mass: float, com: np.ndarray, inertia: np.ndarray,
                             keep_state: bool = True) -> None:
        """Install mass, centre of mass (frame P) and inertia about it (frame P). With
        ``keep_state`` the pose and twist of O_P are preserved (the state is re-based)."""
        if keep_state:
            pose_o, v_o = self._origin_state()
        self._mass = float(mass)
        self._com = np.array(com, dtype=float)
        self._inertia = np.array(inertia, dtype=float)
        self._contacts[:] = self._contacts_p - self._com
        self._points_c[:] = self._points_p - self._com
        self._rebuild_cables()
        self._pack_params()
        if keep_state:
            r = matrix_from_quaternion(self._y[_Q:_Q + 4])
            rc = r @ self._com
            w_b = self._y[_WB:_WB + 3]
            self._y[_PC:_PC + 3] = pose_o + rc
            self._y[_VC:_VC + 3] = v_o + np.cross(r @ w_b, rc)
            self._k1 = None

    def _pack_params(self) -> None:
        """The kernel's scalar constants (`plant_kernel.pack_params`) for the current mass."""
        cfg, r, inv_j, h = self.cfg, self._r, self._inv_j, self.physics_dt
        w = cfg.winch
        winch = (r * r * inv_j, r * inv_j, w.viscous_friction * inv_j,
                 r * w.coulomb_friction * inv_j, 1.0 / (r * w.friction_velocity_band))
        fl = cfg.floor
        reach = float(np.max(np.linalg.norm(self._contacts, axis=1))) + 1e-9
        floor = (float(fl.enabled), self.floor_z, fl.stiffness, fl.damping, fl.friction, reach)
        td = cfg.drive.torque_time_constant
        brake_t = cfg.drive.brake_torque
        drive = (h, math.exp(-0.5 * h / td) if td > 0.0 else 0.0,
                 math.exp(-h / td) if td > 0.0 else 0.0, float(cfg.drive.holding_brake),
                 brake_t, brake_t * h * inv_j * r, r)
        self._params[:] = kernel.pack_params(self._mass * self._g, 1.0 / self._mass,
                                             self._inertia, np.linalg.inv(self._inertia),
                                             winch, floor, drive)

    def _rebuild_cables(self) -> None:
        """Per-cable stiffness and damping (both 0 once broken)."""
        self._stiff[:] = np.where(self._alive, self._k, 0.0)
        self._damp[:] = np.where(self._alive, self._c, 0.0)

    def _origin_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity of O_P (frame B)."""
        pos, vel, _, _ = self._origin_kinematics()
        return pos, vel

    def _origin_kinematics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position of O_P, its velocity, ω, R), all frame B."""
        y = self._y
        r = matrix_from_quaternion(y[_Q:_Q + 4])
        rc = r @ self._com
        omega = r @ y[_WB:_WB + 3]
        # O_P = p_c − R c, v_O = v_c + ω × (−R c); the cross product written out (np.cross
        # costs ~50 µs for two 3-vectors; the same products and differences, the same bits)
        o0, o1, o2 = omega.tolist()
        c0, c1, c2 = rc.tolist()
        w_x_rc = np.array((o1 * c2 - o2 * c1, o2 * c0 - o0 * c2, o0 * c1 - o1 * c0))
        return y[_PC:_PC + 3] - rc, y[_VC:_VC + 3] - w_x_rc, omega, r

    def _init_equilibrium(self, pose: np.ndarray) -> None:
        """Rest at ``pose``: tensions from a distribution of the gravity wrench, cables
        pre-stretched by T/k, drives enabled and commanding the holding torques r·T."""
        tensions = self.static_tensions(pose)
        r = kin.rotation(pose[3], pose[4], pose[5])
        lengths = self.model.lengths(pose)
        paid = lengths - tensions / self._k
        y = self._y
        y[_PC:_PC + 3] = (pose[:3] + r @ self._com).tolist()
        y[_VC:_VC + 3] = [0.0, 0.0, 0.0]
        y[_Q:_Q + 4] = quaternion_from_matrix(r)
        y[_WB:_WB + 3] = [0.0, 0.0, 0.0]
        for i in range(self.n_cables):
            y[_LW + i] = float(paid[i])
            y[self._lwd + i] = 0.0
        self._drives[kernel.TAU] = self._r * tensions
        self._drives[kernel.CMD] = self._drives[kernel.TAU]
        self._k1 = None

    def _check_rk4_stability(self) -> float:
        """max |λ h| of the linearisation at the initial state; refuses an unstable step."""
        y0 = self._y.copy()
        tau = self._drives[kernel.TAU].copy()
        f0 = self._derivative(y0, 0.0, tau)
        n_state = y0.shape[0]
        jac = np.empty((n_state, n_state))
        for j in range(n_state):
            d = 1e-7 * max(1.0, abs(y0[j]))
            yp = y0.copy()
            yp[j] += d
            jac[:, j] = (self._derivative(yp, 0.0, tau) - f0) / d
        z = np.linalg.eigvals(jac) * self.physics_dt
        # RK4's growth per step against the mode's own (a slow physical drift of the open-loop
        # platform under constant torques, e^{Re z} > 1, is the plant's, not the integrator's)
        amp = (np.abs(1.0 + z + z * z / 2.0 + z ** 3 / 6.0 + z ** 4 / 24.0)
               / np.maximum(1.0, np.exp(z.real)))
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
    def _derivative(self, y: np.ndarray, t: float, tau_net: np.ndarray,
                    out: np.ndarray | None = None) -> np.ndarray:
        """dy/dt at state ``y`` and time ``t`` under net shaft torques ``tau_net`` (motor
        minus brake, N·m); records the tensions there."""
        out = np.empty(y.shape[0]) if out is None else out
        kernel.derivative(y, self._stages[4], 0.0, t, tau_net, self._drives[kernel.LOCKED],
                          self._model, self._scratch, out, self._tensions)
        return out

    def _refresh(self) -> None:
        """Derivative (and tensions) at the current state, kept for the next step's k1."""
        d = self._drives
        self._k1 = self._derivative(self._y, self.time, d[kernel.TAU] - d[kernel.BRAKE],
                                    self._stages[0])

    def _run(self, n: int) -> None:
        """``n`` physics steps in one kernel call (`plant_kernel.run_steps`)."""
        kernel.run_steps(n, self._steps, self._k1 is not None, self._y, self._drives,
                         self._tensions, self.sensors.state, self.sensors.alpha,
                         self._stages, self._torques, self._model, self._scratch)
        if n:
            self._k1 = self._stages[0]
            self._steps += n

    def _steps_before_payload(self, n: int) -> int:
        """Steps of the next ``n`` that come before the scheduled payload arrives."""
        if not self._payload_pending:
            return n
        due = self.cfg.payload.time - 1e-12
        for m in range(n):
            if (self._steps + m) * self.physics_dt >= due:
                return m
        return n

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps of ``physics_dt`` (classical RK4), in one compiled call
        unless the scheduled payload arrives in between."""
        while n > 0:
            m = self._steps_before_payload(n)
            if m == 0:
                self._payload_pending = False
                self.set_payload(self.cfg.payload.mass)
                continue
            self._run(m)
            n -= m

    # ------------------------------------------------------------------ inputs
    def set_drive_inputs(self, torque_command: np.ndarray, enabled: np.ndarray) -> None:
        """Torque command (N·m at the drum shaft; positive reels in) and enable flag per drive.

        The command saturates at ``emulator.winch.torque_limit``; a disabled drive produces no
        torque (its power stage is off) and re-enables from zero torque.
        """
        if np.shape(torque_command) != (self.n_cables,) or np.shape(enabled) != (self.n_cables,):
            raise ValueError(f"torque_command and enabled must have shape ({self.n_cables},), "
                             f"got {np.shape(torque_command)} and {np.shape(enabled)}")
        cmd, en = self._inputs
        cmd[:] = torque_command
        en[:] = enabled
        finite, stale = kernel.apply_drive_inputs(self._drives, cmd, en, self._tau_max)
        if not finite:
            raise ValueError(f"torque_command must be finite, got {cmd.tolist()}")
        if stale:
            self._k1 = None

    def break_cable(self, i: int) -> None:
        """Cable ``i`` (0-based) breaks: its tension is zero for ever."""
        if not 0 <= i < self.n_cables:
            raise ValueError(f"cable index must be in 0..{self.n_cables - 1}, got {i}")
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

    def encoder_counts(self) -> np.ndarray:
        """Absolute encoder readings (int64, (m,)) of the paid-out lengths."""
        return self.encoders.read(self._y[_LW:_LW + self.n_cables])

    def measured_tensions(self) -> np.ndarray:
        """Tension sensor readings (N, (m,)): filtered, offset, noisy, saturated."""
        return self.sensors.read()

    def motor_torques(self) -> np.ndarray:
        """Actual motor torques after the torque loop (N·m, (m,))."""
        return self._drives[kernel.TAU].copy()

    def truth_into(self, out: np.ndarray) -> None:
        """The true state into ``out`` (`kernel.truth_into`'s order, sim/truth.py's row from
        its ``time`` on): one compiled call."""
        if self._k1 is None:
            self._refresh()
        kernel.truth_into(self._y, self._com, self._anchors_arr, self._points_p,
                          self._zero_arr, self._r, self._tensions, self._drives[kernel.TAU],
                          self._mass, self.time, *self._truth_scratch, out)

    def truth(self) -> Truth:
        """A snapshot of the true state."""
        m = self.n_cables
        v = np.empty(kernel.TRUTH_FIXED + 6 * m)
        self.truth_into(v)
        per = [v[19 + j * m:19 + (j + 1) * m] for j in range(6)]
        return Truth(time=float(v[0]), pose=v[1:7], twist=v[7:13], pose_rate=v[13:19],
                     tensions=per[0], cable_lengths=per[1], paid_out=per[2],
                     winch_angles=per[3], winch_velocities=per[4], motor_torques=per[5],
                     mass=float(v[19 + 6 * m]))

    def mass_properties(self) -> tuple[float, np.ndarray, np.ndarray]:
        """The true (mass kg, centre of mass (3,) frame P, inertia about it (3, 3) frame P)."""
        return self._mass, self._com.copy(), self._inertia.copy()

    def state_vector(self) -> np.ndarray:
        """The integrator's state: [p_c (3), v_c (3), q (4: w, x, y, z), ω in frame P (3),
        paid-out lengths L_w (m), their rates (m)] — a copy."""
        return np.array(self._y)

    @property
    def cable_intact(self) -> np.ndarray:
        """(m,) bool: False for a broken cable."""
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
