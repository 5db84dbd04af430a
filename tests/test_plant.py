"""The emulated plant: rigid body, static hold, fall, cables, sensors, determinism, config."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from cdrpr.config.robot import RobotConfig, parse_robot_config
from cdrpr.config.schema import ConfigError
from cdrpr.controller.kinematics import euler_rate_into, rotation
from cdrpr.controller.model import RobotModel
from cdrpr.sim import plant_kernel as kernel
from cdrpr.sim.config import EmulatorConfig, parse_emulator_config, steps_per_cycle
from cdrpr.sim.disturbance import WaveDisturbance
from cdrpr.sim.plant import Plant, matrix_from_quaternion
from cdrpr.tools.bench_plant import reference_derivative
from statics import gravity_wrench

ON = np.ones(8, dtype=bool)
OFF = np.zeros(8, dtype=bool)


def replace(cfg: EmulatorConfig, **sections: dict[str, Any]) -> EmulatorConfig:
    """A copy of ``cfg`` with fields of its sub-sections replaced: replace(cfg, floor={...})."""
    out = cfg
    for name, fields in sections.items():
        if isinstance(fields, dict):
            out = dataclasses.replace(out, **{name: dataclasses.replace(getattr(out, name),
                                                                        **fields)})
        else:
            out = dataclasses.replace(out, **{name: fields})
    return out


@pytest.fixture(scope="module")
def emu(prototype_doc: dict[str, Any]) -> EmulatorConfig:
    return parse_emulator_config(prototype_doc)


@pytest.fixture(scope="module")
def no_floor(emu: EmulatorConfig) -> EmulatorConfig:
    return replace(emu, floor={"enabled": False})


def angular_momentum(plant: Plant) -> np.ndarray:
    """About the centre of mass, frame B."""
    y = plant.state_vector()
    _, _, inertia = plant.mass_properties()
    r = matrix_from_quaternion(y[6:10])
    return r @ inertia @ y[10:13]


def com_position(plant: Plant) -> np.ndarray:
    return plant.state_vector()[0:3]


# ------------------------------------------------------------------ rigid body
def test_free_body_falls_ballistically_and_keeps_its_angular_momentum(robot, no_floor) -> None:
    p = Plant(robot, no_floor)
    for i in range(8):
        p.break_cable(i)
    pose0 = p.truth().pose
    p.step(1000)   # 0.5 s
    t = p.truth()
    assert np.all(t.tensions == 0.0)
    g = robot.gravity
    np.testing.assert_allclose(t.pose[:3], pose0[:3] + 0.5 * g * 0.25, atol=1e-12)
    np.testing.assert_allclose(t.twist[:3], g * 0.5, atol=1e-12)
    # no spurious rotation
    np.testing.assert_allclose(t.pose[3:], 0.0, atol=1e-14)
    np.testing.assert_allclose(t.twist[3:], 0.0, atol=1e-14)


def test_tumbling_free_body_conserves_angular_momentum_and_energy(robot, no_floor) -> None:
    # An asymmetric inertia and an off-centre centre of mass: the hard case.
    r2 = dataclasses.replace(robot, inertia=np.array([[0.33, 0.01, 0.0], [0.01, 0.06, 0.0],
                                                      [0.0, 0.0, 0.36]]),
                             center_of_mass=np.array([0.01, -0.02, 0.03]))
    p = Plant(r2, no_floor)
    for i in range(8):
        p.break_cable(i)
    p._y[10:13] = [1.5, -0.7, 2.0]
    p._k1 = None
    _, _, inertia = p.mass_properties()
    h0 = angular_momentum(p)
    e0 = 0.5 * p.state_vector()[10:13] @ inertia @ p.state_vector()[10:13]
    c0 = com_position(p)
    p.step(2000)   # 1 s, many tumbling periods of the short axis
    y = p.state_vector()
    np.testing.assert_allclose(angular_momentum(p), h0, rtol=1e-9, atol=1e-12)
    assert 0.5 * y[10:13] @ inertia @ y[10:13] == pytest.approx(e0, rel=1e-9)
    assert abs(np.linalg.norm(y[6:10]) - 1.0) < 1e-12
    # the centre of mass (not O_P) follows the parabola
    np.testing.assert_allclose(com_position(p), c0 + 0.5 * robot.gravity, atol=1e-12)
    # and the pose of O_P is the centre of mass minus R c
    t = p.truth()
    r = matrix_from_quaternion(y[6:10])
    np.testing.assert_allclose(t.pose[:3], y[0:3] - r @ r2.center_of_mass, atol=1e-14)
    # twist and pose rates: v_O = v_c − ω × R c, ω = T(angles) · angle rates
    omega = r @ y[10:13]
    np.testing.assert_allclose(t.twist[3:], omega, atol=1e-14)
    np.testing.assert_allclose(t.twist[:3], y[3:6] - np.cross(omega, r @ r2.center_of_mass),
                               atol=1e-14)
    t_matrix = euler_rate_into(t.pose[4], t.pose[5], np.empty((3, 3)))
    np.testing.assert_allclose(t_matrix @ t.pose_rate[3:], omega, atol=1e-12)
    np.testing.assert_allclose(rotation(*t.pose[3:]), r, atol=1e-14)


def test_truth_kernel_has_the_bits_of_the_numpy_form(robot, no_floor) -> None:
    """`Plant.truth` (one compiled call) against the NumPy statements it replaced, bit for
    bit, on a tumbling body with an off-centre centre of mass (the truth log's rows, and so
    every lockstep report, depend on these bits)."""
    r2 = dataclasses.replace(robot, center_of_mass=np.array([0.01, -0.02, 0.03]))
    p = Plant(r2, no_floor)
    p._y[10:13] = [1.5, -0.7, 2.0]
    p._k1 = None
    for _ in range(5):
        p.step(37)
        t, y = p.truth(), p.state_vector()
        r = matrix_from_quaternion(y[6:10])
        rc, omega = r @ r2.center_of_mass, r @ y[10:13]
        w_x_rc = np.array((omega[1] * rc[2] - omega[2] * rc[1],
                           omega[2] * rc[0] - omega[0] * rc[2],
                           omega[0] * rc[1] - omega[1] * rc[0]))
        pos, vel = y[0:3] - rc, y[3:6] - w_x_rc
        angles = np.array([math.atan2(r[2, 1], r[2, 2]),
                           math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0])),
                           math.atan2(r[1, 0], r[0, 0])])
        rates = np.linalg.solve(euler_rate_into(angles[1], angles[2], np.empty((3, 3))), omega)
        points = np.asarray(r2.cable_points, dtype=float)
        lengths = np.linalg.norm(np.asarray(r2.base_anchors) - pos - points @ r.T, axis=1)
        m, radius = 8, r2.drum_radius
        assert np.array_equal(t.pose, np.concatenate([pos, angles]))
        assert np.array_equal(t.twist, np.concatenate([vel, omega]))
        assert np.array_equal(t.pose_rate, np.concatenate([vel, rates]))
        np.testing.assert_allclose(t.cable_lengths, lengths, rtol=0, atol=1e-15)
        assert np.array_equal(t.paid_out, y[13:13 + m])
        assert np.array_equal(t.winch_angles,
                              (y[13:13 + m] - np.asarray(r2.length_at_zero)) / radius)
        assert np.array_equal(t.winch_velocities, y[13 + m:13 + 2 * m] / radius)
        assert np.array_equal(t.motor_torques, p.motor_torques())
        assert t.time == p.time and t.mass == p.mass_properties()[0]


def _conservative(emu: EmulatorConfig, rate: float) -> EmulatorConfig:
    return replace(emu, physics_rate_hz=rate, cable={"damping": 0.0},
                   winch={"viscous_friction": 0.0, "coulomb_friction": 0.0},
                   drive={"torque_time_constant": 0.0}, floor={"enabled": False})


def _energy_drift(robot: RobotConfig, cfg: EmulatorConfig) -> tuple[float, float]:
    """Largest |E(t) − E(0)| over 1 s of small taut oscillations, and the largest kinetic
    energy. E = body and drum kinetic energy + gravity + cable strain + the motors' work."""
    p = Plant(robot, cfg)
    tau = p.motor_torques()
    p.set_drive_inputs(tau, ON)
    p._y[0] += 5e-5   # 0.05 mm and 2 mrad/s: every cable stays taut (stretch ~0.12 mm)
    p._y[2] += 3e-5
    p._y[10] += 2e-3
    p._k1 = None
    r, j, k = robot.drum_radius, cfg.winch.rotor_inertia, cfg.cable.stiffness

    def energy() -> tuple[float, float]:
        y = p.state_vector()
        m, _, inertia = p.mass_properties()
        t = p.truth()
        assert np.all(t.tensions > 0.0)
        ke = (0.5 * m * y[3:6] @ y[3:6] + 0.5 * y[10:13] @ inertia @ y[10:13]
              + 0.5 * j * np.sum((y[21:29] / r) ** 2))
        strain = 0.5 * k * np.sum((t.cable_lengths - y[13:21]) ** 2)
        return ke - m * robot.gravity @ y[0:3] + strain + np.sum(tau * y[13:21] / r), ke

    e0, _ = energy()
    drift = ke_max = 0.0
    per = round(cfg.physics_rate_hz / 20)
    for _ in range(20):
        p.step(per)
        e, ke = energy()
        drift = max(drift, abs(e - e0))
        ke_max = max(ke_max, ke)
    return drift, ke_max


def test_energy_is_conserved_without_dissipation(robot, emu) -> None:
    """Forces, moments and winch torques all derive from one potential: only RK4's own
    (4th-order) error remains, ~0.6 % of the oscillation energy per second at 2 kHz."""
    drift2, ke2 = _energy_drift(robot, _conservative(emu, 2000.0))
    drift4, _ = _energy_drift(robot, _conservative(emu, 4000.0))
    assert drift2 < 0.02 * ke2
    assert drift4 < drift2 / 16.0


def test_compiled_right_hand_side_matches_the_plain_numpy_one(robot, emu) -> None:
    cfg = replace(emu, disturbance={"enabled": True})
    p = Plant(robot, cfg)
    p.break_cable(5)
    rng = np.random.default_rng(3)
    dist = WaveDisturbance(cfg.disturbance)
    for z in (-1.2, -1.598):   # free, and in floor contact
        y = p.state_vector()
        y[0:3] += [0.01, -0.02, z + 1.19]
        y[3:6] = rng.normal(0, 0.3, 3)
        y[6:10] += rng.normal(0, 0.05, 4)
        y[10:13] = rng.normal(0, 0.5, 3)
        y[13:21] -= rng.uniform(0.0, 0.002, 8)
        y[21:29] = rng.normal(0, 0.06, 8)
        tau = rng.uniform(0.0, 1.0, 8)
        fast = p._derivative(y, 1.3, tau)
        ref = reference_derivative(p, y, 1.3, tau, dist)
        np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def _numpy_derivative(p: Plant, y: np.ndarray, t: float, tau: np.ndarray,
                      locked: np.ndarray) -> np.ndarray:
    """dy/dt written here with NumPy, independently of the plant's kernel and of
    `reference_derivative`: R by Rodrigues from the unit quaternion, Euler's equation in frame
    P, drums held by a brake do not accelerate."""
    robot, cfg = p.robot, p.cfg
    mass, com, inertia = p.mass_properties()
    pc, vc, q, wp = y[0:3], y[3:6], y[6:10], y[10:13]
    paid, rate = y[13:21], y[21:29]
    w, v = q[0] / np.linalg.norm(q), q[1:] / np.linalg.norm(q)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    r = (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) + 2.0 * w * vx
    omega = r @ wp
    arms = (np.asarray(robot.cable_points) - com) @ r.T
    d = np.asarray(robot.base_anchors) - pc - arms
    length = np.linalg.norm(d, axis=1)
    e = d / length[:, None]
    ldot = -np.einsum("ij,ij->i", e, vc + np.cross(omega, arms))
    stretch = length - paid
    tension = cfg.cable.stiffness * stretch + cfg.cable.damping * (ldot - rate)
    tension = np.where((stretch > 0) & (tension > 0) & p.cable_intact, tension, 0.0)
    f = e * tension[:, None]
    force = f.sum(axis=0) + mass * np.asarray(robot.gravity)
    moment = np.cross(arms, f).sum(axis=0)
    for c in cfg.disturbance.components if cfg.disturbance.enabled else ():
        (force if c.axis < 3 else moment)[c.axis % 3] += c.amplitude * math.sin(
            2 * math.pi * t / c.period + c.phase)
    fl = cfg.floor
    for point in (p._contacts_p - com) @ r.T:
        depth = fl.height - pc[2] - point[2]
        vp = vc + np.cross(omega, point)
        fn = fl.stiffness * depth - fl.damping * vp[2]
        if fl.enabled and depth > 0 and fn > 0:
            ft = -fl.friction * fn * vp[:2] / math.sqrt(vp[:2] @ vp[:2] + 0.01 ** 2)
            fc = np.array([ft[0], ft[1], fn])
            force += fc
            moment += np.cross(point, fc)
    wp_dot = np.linalg.solve(inertia, r.T @ moment - np.cross(wp, inertia @ wp))
    q_dot = 0.5 * np.concatenate([[-q[1:] @ wp], q[0] * wp + np.cross(q[1:], wp)])
    rd, wc = robot.drum_radius, cfg.winch
    acc = rd * (rd * tension - tau - wc.viscous_friction * rate / rd - wc.coulomb_friction
                * np.tanh(rate / rd / wc.friction_velocity_band)) / wc.rotor_inertia
    acc[locked] = 0.0
    return np.concatenate([vc, force / mass, q_dot, wp_dot, rate, acc])


def test_compiled_derivative_matches_an_independent_numpy_one(robot, emu) -> None:
    """Offset centre of mass, asymmetric inertia, a broken cable, slack cables, two drums held
    by their brakes, the wave disturbance and floor contact, at random states."""
    r2 = dataclasses.replace(robot, center_of_mass=np.array([0.02, -0.01, 0.03]),
                             inertia=np.array([[0.3, 0.02, 0.0], [0.02, 0.1, 0.01],
                                               [0.0, 0.01, 0.35]]))
    p = Plant(r2, replace(emu, disturbance={"enabled": True}))
    p.break_cable(3)
    locked = np.zeros(8, dtype=bool)
    locked[[1, 6]] = True
    p._drives[kernel.LOCKED] = locked
    rng = np.random.default_rng(8)
    for z in (-1.19, -1.25, -1.597):
        y = p.state_vector()
        y[0:3] += [rng.normal(0, 0.01), rng.normal(0, 0.01), z + 1.19]
        y[3:6] = rng.normal(0, 0.2, 3)
        y[6:10] += rng.normal(0, 0.05, 4)   # not unit: R is scale-free
        y[10:13] = rng.normal(0, 0.5, 3)
        y[13:21] += rng.choice([-5e-5, 1e-3], 8)   # near home: some cables slack, some taut
        y[21:29] = rng.normal(0, 0.05, 8)
        tau = rng.uniform(0.0, 1.5, 8)
        t = rng.uniform(0.0, 10.0)
        ref = _numpy_derivative(p, y, t, tau, locked)
        got = p._derivative(y, t, tau)
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
        if z == -1.19:
            assert 0 < np.count_nonzero(p._tensions) < 7


def test_kernels_are_compiled_at_construction_only(robot, emu) -> None:
    """Everything a run calls (steps, inputs, brakes, faults, payload, outputs) uses the
    kernels' one specialisation compiled or loaded when the plant was built."""
    cfg = replace(emu, drive={"holding_brake": True}, disturbance={"enabled": True},
                  payload={"mass": 1.0, "time": 0.01, "offset": None})
    p = Plant(robot, cfg)
    dispatchers = [kernel.derivative, kernel.run_steps, kernel.apply_drive_inputs]
    before = [len(d.signatures) for d in dispatchers]
    assert before == [1, 1, 1]
    p.set_drive_inputs(p.static_torques().tolist(), [True] * 7 + [False])
    p.step(30)
    p.break_cable(2)
    p.set_drive_inputs(np.zeros(8), OFF)
    p.step(10)
    p.truth()
    p.encoder_counts()
    p.measured_tensions()
    assert [len(d.signatures) for d in dispatchers] == before


# ------------------------------------------------------------------ equilibrium and hold
def test_starts_in_static_equilibrium_at_the_papers_pose(robot, emu, model) -> None:
    p = Plant(robot, emu)
    t = p.truth()
    np.testing.assert_allclose(t.pose, [0, 0, -1.19, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(t.twist, 0.0)
    assert np.all(t.tensions >= robot.tension_min - 1e-9)
    assert np.all(t.tensions <= robot.tension_max + 1e-9)
    at = RobotModel.structure_matrix(model.cable_state(t.pose))
    np.testing.assert_allclose(at @ t.tensions, gravity_wrench(model, t.pose), atol=1e-6)
    np.testing.assert_allclose(t.motor_torques, robot.drum_radius * t.tensions, rtol=1e-12)
    np.testing.assert_allclose(t.cable_lengths, model.lengths(t.pose))
    # pre-stretched: paid-out = geometric − T/k
    np.testing.assert_allclose(t.paid_out, t.cable_lengths - t.tensions / emu.cable.stiffness,
                               atol=1e-12)
    k1 = np.array(p._k1)
    assert np.abs(k1[3:6]).max() < 1e-9 and np.abs(k1[10:13]).max() < 1e-8
    assert np.abs(k1[21:29]).max() < 1e-8


def test_static_torques_hold_the_home_pose_for_10_s_with_friction(robot, emu, model) -> None:
    assert emu.winch.coulomb_friction > 0 and emu.winch.viscous_friction > 0
    p = Plant(robot, emu)
    # Not the plant's own start distribution: another one of the same gravity wrench (more
    # pretension along the null space of Aᵀ), so the winches must move to a new balance.
    at = RobotModel.structure_matrix(model.cable_state(robot.home_pose))
    null = np.linalg.svd(at)[2][6:].T
    tensions = p.static_tensions(robot.home_pose) + 15.0 * null[:, 0]
    assert np.all(tensions > robot.tension_min)
    np.testing.assert_allclose(at @ tensions, gravity_wrench(model, robot.home_pose), atol=1e-9)
    p.set_drive_inputs(robot.drum_radius * tensions, ON)
    worst = 0.0
    for _ in range(20):
        p.step(1000)
        t = p.truth()
        worst = max(worst, float(np.linalg.norm(t.pose[:3] - robot.home_pose[:3])))
        assert np.abs(t.pose[3:]).max() < 1e-3
    assert p.time == pytest.approx(10.0)
    assert worst < 1e-3
    np.testing.assert_allclose(p.truth().tensions, tensions, atol=1e-3)
    # the plant's own holding torques keep the start pose to the micrometre
    q = Plant(robot, emu)
    q.set_drive_inputs(q.static_torques(robot.home_pose), ON)
    q.step(2000)
    assert np.linalg.norm(q.truth().pose[:3] - robot.home_pose[:3]) < 1e-6


def test_static_torques_with_an_offset_centre_of_mass_and_another_pose(robot, emu) -> None:
    r2 = dataclasses.replace(robot, center_of_mass=np.array([0.02, -0.03, -0.05]))
    pose = np.array([0.05, -0.04, -1.05, 0.05, -0.04, 0.1])
    p = Plant(r2, replace(emu, initial_pose=pose))
    np.testing.assert_allclose(p.truth().pose, pose, atol=1e-12)
    p.set_drive_inputs(p.static_torques(pose), ON)
    p.step(2000)
    t = p.truth()
    assert np.linalg.norm(t.pose[:3] - pose[:3]) < 1e-3
    assert np.abs(t.pose[3:] - pose[3:]).max() < 1e-3


def test_disabled_drives_let_it_fall_and_the_cables_go_slack(robot, emu) -> None:
    p = Plant(robot, replace(emu, drive={"holding_brake": False}))
    p.set_drive_inputs(np.zeros(8), OFF)
    assert np.all(p.motor_torques() == 0.0)
    z0 = p.truth().pose[2]
    lowest = z0
    for _ in range(300):   # 3 s
        p.step(20)
        t = p.truth()
        assert np.all(t.tensions >= 0.0)
        lowest = min(lowest, t.pose[2])
    assert lowest < z0 - 0.35            # it fell to the floor (z = -1.6)
    assert np.all(t.tensions == 0.0)     # slack: the winches paid out more than the fall
    assert np.all(t.paid_out > t.cable_lengths)
    assert np.all(np.abs(t.winch_velocities) < 1e-3)   # friction stopped the drums


def test_holding_brake_clamps_disabled_winches(robot, emu) -> None:
    p = Plant(robot, replace(emu, drive={"holding_brake": True, "brake_torque": 5.0}))
    p.set_drive_inputs(np.zeros(8), OFF)
    p.step(2000)
    t = p.truth()
    assert np.linalg.norm(t.pose[:3] - robot.home_pose[:3]) < 1e-4
    assert np.all(t.winch_velocities == 0.0)
    # a brake weaker than the load slips: the platform sinks
    weak = Plant(robot, replace(emu, drive={"holding_brake": True, "brake_torque": 0.3}))
    weak.set_drive_inputs(np.zeros(8), OFF)
    weak.step(1000)
    assert weak.truth().pose[2] < robot.home_pose[2] - 0.05


def test_no_negative_tension_under_random_commands(robot, emu) -> None:
    p = Plant(robot, emu, seed=4)
    rng = np.random.default_rng(4)
    hold = p.static_torques(robot.home_pose)
    for _ in range(100):
        p.set_drive_inputs(hold + rng.normal(0, 0.6, 8), rng.random(8) > 0.1)
        p.step(10)
        assert np.all(p.truth().tensions >= 0.0)


# ------------------------------------------------------------------ cables, winches, drives
def test_a_broken_cable_carries_no_tension_for_ever(robot, emu) -> None:
    p = Plant(robot, emu)
    hold = p.static_torques(robot.home_pose)
    p.set_drive_inputs(hold, ON)
    p.break_cable(2)
    assert p.truth().tensions[2] == 0.0
    for _ in range(50):
        p.step(20)
        t = p.truth()
        assert t.tensions[2] == 0.0
        assert np.all(t.tensions >= 0.0)
    assert not p.cable_intact[2] and p.cable_intact.sum() == 7
    with pytest.raises(ValueError, match="cable index"):
        p.break_cable(8)


def test_positive_torque_reels_cable_in(robot, emu) -> None:
    p = Plant(robot, emu)
    hold = p.static_torques(robot.home_pose)
    more = hold.copy()
    more[0] += 0.5
    p.set_drive_inputs(more, ON)
    l0 = p.truth().paid_out[0]
    p.step(200)
    t = p.truth()
    assert t.paid_out[0] < l0 - 1e-4
    assert t.winch_velocities[0] < 0.0


def test_torque_loop_is_first_order_and_saturates(robot, emu) -> None:
    p = Plant(robot, emu)
    tau0 = p.motor_torques()
    cmd = tau0 + 0.2
    p.set_drive_inputs(cmd, ON)
    td = emu.drive.torque_time_constant
    n = round(td / p.physics_dt * 2)   # two time constants
    p.step(n)
    expected = cmd + (tau0 - cmd) * math.exp(-n * p.physics_dt / td)
    np.testing.assert_allclose(p.motor_torques(), expected, rtol=1e-12)
    p.set_drive_inputs(np.full(8, 100.0), ON)
    p.step(100)
    np.testing.assert_allclose(p.motor_torques(), emu.winch.torque_limit, rtol=1e-9)
    with pytest.raises(ValueError, match="shape"):
        p.set_drive_inputs(np.zeros(7), ON)
    with pytest.raises(ValueError, match="finite"):
        p.set_drive_inputs(np.full(8, np.nan), ON)


def test_payload_and_mass_mismatch(robot, emu) -> None:
    heavy = Plant(robot, replace(emu, mismatch={"mass_scale": 1.2}))
    base = Plant(robot, emu)
    assert heavy.truth().mass == pytest.approx(1.2 * robot.mass)
    np.testing.assert_allclose(heavy.static_tensions(robot.home_pose).sum(),
                               1.2 * base.static_tensions(robot.home_pose).sum(), rtol=1e-6)
    # a scheduled payload: the platform sinks when it arrives under the old torques
    cfg = replace(emu, payload={"mass": 4.0, "time": 0.1, "offset": None})
    p = Plant(robot, cfg)
    p.set_drive_inputs(p.static_torques(robot.home_pose), ON)
    p.step(199)
    assert p.truth().mass == pytest.approx(robot.mass)
    assert abs(p.truth().pose[2] - robot.home_pose[2]) < 1e-6
    p.step(400)
    assert p.truth().mass == pytest.approx(robot.mass + 4.0)
    assert p.truth().pose[2] < robot.home_pose[2] - 0.01
    # an off-centre payload shifts the centre of mass; the pose is kept at the change
    q = Plant(robot, replace(emu, payload={"mass": 2.0, "time": None,
                                           "offset": np.array([0.1, 0.0, 0.0])}))
    pose_before = q.truth().pose
    q.set_payload(2.0)
    mass, com, inertia = q.mass_properties()
    assert mass == pytest.approx(robot.mass + 2.0)
    np.testing.assert_allclose(com, [0.2 / mass, 0.0, 0.0])
    assert inertia[1, 1] > robot.inertia[1, 1]
    np.testing.assert_allclose(q.truth().pose, pose_before, atol=1e-15)
    with pytest.raises(ValueError, match="payload mass"):
        q.set_payload(-1.0)


# ------------------------------------------------------------------ sensors
def test_encoders_quantise_the_paid_out_length(robot, emu) -> None:
    p = Plant(robot, emu)
    t = p.truth()
    counts = p.encoder_counts()
    assert counts.dtype == np.int64 and counts.shape == (8,)
    expected = np.rint((t.paid_out - robot.length_at_zero) / robot.metres_per_count)
    np.testing.assert_array_equal(counts, expected.astype(np.int64))
    # the controller's conversion recovers the length to half a count
    back = robot.length_at_zero + robot.metres_per_count * counts
    assert np.abs(back - t.paid_out).max() <= 0.5 * robot.metres_per_count.max() + 1e-15
    # coarser encoder, an offset zero and a reversed direction
    r2 = dataclasses.replace(robot, metres_per_count=np.full(8, -1e-3),
                             length_at_zero=np.full(8, 0.5))
    q = Plant(r2, emu)
    lw = q.truth().paid_out
    np.testing.assert_array_equal(q.encoder_counts(), np.rint((lw - 0.5) / -1e-3))


def test_tension_sensor_noise_is_seeded_and_has_its_statistics(robot, emu) -> None:
    a, b, c = Plant(robot, emu, seed=7), Plant(robot, emu, seed=7), Plant(robot, emu, seed=8)
    ra = np.array([a.measured_tensions() for _ in range(2000)])
    rb = np.array([b.measured_tensions() for _ in range(2000)])
    rc = np.array([c.measured_tensions() for _ in range(2000)])
    np.testing.assert_array_equal(ra, rb)
    assert not np.array_equal(ra, rc)
    true = a.truth().tensions
    np.testing.assert_allclose(ra.mean(axis=0), true, atol=0.03)
    np.testing.assert_allclose(ra.std(axis=0), emu.tension_sensor.noise_std, rtol=0.1)
    # offset, no noise, low-pass lag, saturation
    off = np.arange(8, dtype=float) * 0.5
    q = Plant(robot, replace(emu, tension_sensor={"noise_std": 0.0, "offset": off,
                                                  "cutoff_hz": 20.0, "full_scale": 24.0}))
    np.testing.assert_allclose(q.measured_tensions(), np.minimum(q.truth().tensions + off, 24.0))
    q.break_cable(0)
    q.step(1)   # 0.5 ms after the break: the filtered reading has barely moved
    assert q.measured_tensions()[0] > 0.9 * min(24.0, true[0])
    q.step(400)  # 0.2 s = 25 time constants
    assert q.measured_tensions()[0] == pytest.approx(0.0, abs=1e-6)


# ------------------------------------------------------------------ disturbance
def test_disturbance_is_off_by_default_and_a_sum_of_sinusoids(robot, emu) -> None:
    assert not EmulatorConfig().disturbance.enabled
    assert not WaveDisturbance(emu.disturbance).active
    assert Plant(robot, emu)._dist_axis.size == 0   # no sinusoid reaches the kernel
    on = replace(emu, disturbance={"enabled": True})
    d = WaveDisturbance(on.disturbance)
    t = 1.7
    expected = np.zeros(6)
    for comp in on.disturbance.components:
        expected[comp.axis] += comp.amplitude * math.sin(2 * math.pi * t / comp.period
                                                         + comp.phase)
    np.testing.assert_allclose(d.wrench(t), expected)
    # it moves the held platform
    p = Plant(robot, on)
    p.set_drive_inputs(p.static_torques(robot.home_pose), ON)
    p.step(2000)
    assert np.linalg.norm(p.truth().pose[:3] - robot.home_pose[:3]) > 1e-3


# ------------------------------------------------------------------ determinism
def _run(robot: RobotConfig, emu: EmulatorConfig, seed: int) -> tuple[np.ndarray, ...]:
    p = Plant(robot, emu, seed=seed)
    rng = np.random.default_rng(11)
    hold = p.static_torques(robot.home_pose)
    enc, ten = [], []
    for k in range(60):
        p.set_drive_inputs(hold + rng.normal(0, 0.3, 8), rng.random(8) > 0.05 * (k % 3))
        p.step(10)
        enc.append(p.encoder_counts())
        ten.append(p.measured_tensions())
    t = p.truth()
    return p.state_vector(), np.array(enc), np.array(ten), t.pose, t.tensions


def test_reruns_are_bit_identical(robot, emu) -> None:
    cfg = replace(emu, disturbance={"enabled": True}, encoder={"noise_counts": 1},
                  drive={"holding_brake": True})
    a = _run(robot, cfg, seed=5)
    b = _run(robot, cfg, seed=5)
    for x, y in zip(a, b, strict=True):
        assert x.tobytes() == y.tobytes()
    c = _run(robot, cfg, seed=6)
    assert not np.array_equal(a[2], c[2])


def test_chunking_does_not_change_the_result(robot, emu) -> None:
    a, b = Plant(robot, emu), Plant(robot, emu)
    cmd = a.static_torques(robot.home_pose) + 0.2
    a.set_drive_inputs(cmd, ON)
    b.set_drive_inputs(cmd, ON)
    a.step(37)
    for n in (1, 5, 16, 15):
        b.step(n)
    assert a.state_vector().tobytes() == b.state_vector().tobytes()
    assert a.steps == b.steps == 37 and a.time == b.time


# ------------------------------------------------------------------ config
def test_defaults_without_a_section_and_the_shipped_values(prototype_doc) -> None:
    d = parse_emulator_config({})
    assert d.physics_rate_hz == 2000.0 and d.physics_dt == 5e-4
    shipped = parse_emulator_config(prototype_doc)
    assert shipped.cable == d.cable and shipped.winch == d.winch
    # the floor height follows the geometry by default; the prototype's file sets its own
    assert dataclasses.replace(shipped.floor, height=None) == d.floor
    assert shipped.floor.height == -1.6
    assert shipped.steps_per_cycle(200.0) == 10


def test_physics_rate_must_be_an_integer_multiple_of_the_control_rate() -> None:
    assert steps_per_cycle(2000.0, 200.0) == 10
    assert steps_per_cycle(1000.0, 1000.0) == 1
    with pytest.raises(ConfigError, match=r"emulator\.physics_rate_hz: .*integer multiple"):
        steps_per_cycle(2000.0, 300.0)
    with pytest.raises(ConfigError, match=r"emulator\.physics_rate_hz"):
        parse_emulator_config({"loop": {"rate_hz": 300}})
    with pytest.raises(ConfigError, match=r"emulator\.physics_rate_hz"):
        parse_emulator_config({"emulator": {"physics_rate_hz": 1500}}, control_rate_hz=200.0)
    assert parse_emulator_config({"emulator": {"physics_rate_hz": 3000},
                                  "loop": {"rate_hz": 300}}).steps_per_cycle(300) == 10


@pytest.mark.parametrize(
    ("section", "needle"),
    [
        ({"physics_rate": 2000}, "emulator.physics_rate: unknown key"),
        ({"physics_rate_hz": "fast"}, "emulator.physics_rate_hz: must be a number"),
        ({"cable": {"stiffness": -1.0}}, "emulator.cable.stiffness: must be >"),
        ({"cable": {"stifness": 1.0}}, "emulator.cable.stifness: unknown key"),
        ({"winch": {"rotor_inertia": 0.0}}, "emulator.winch.rotor_inertia: must be >"),
        ({"winch": {"coulomb_friction": math.nan}}, "emulator.winch.coulomb_friction: must be"),
        ({"drive": {"holding_brake": "yes"}}, "emulator.drive.holding_brake: must be true"),
        ({"robot": {"base_anchors": [[0, 0, 0]] * 8}, "tension_sensor": {"offset": [1, 2]}},
         "emulator.tension_sensor.offset: must have 8"),
        ({"disturbance": {"components": [{"axis": "w", "amplitude": 1, "period": 1}]}},
         r"emulator.disturbance.components\[0\].axis: must be one of"),
        ({"disturbance": {"components": [{"axis": "z", "amplitude": 1, "period": 0}]}},
         r"emulator.disturbance.components\[0\].period: must be >"),
        ({"disturbance": {"components": [{"axis": "z", "period": 2}]}},
         r"emulator.disturbance.components\[0\].amplitude: missing"),
        ({"mismatch": {"mass_scale": 0}}, "emulator.mismatch.mass_scale: must be >"),
        ({"payload": {"offset": [0, 0]}}, "emulator.payload.offset: must have 3"),
        ({"floor": {"contact_points": []}}, "emulator.floor.contact_points: must be a non-empty"),
        ({"initial_pose": [0, 0, -1]}, "emulator.initial_pose: must have 6"),
        ({"cable": []}, "emulator.cable: must be a mapping"),
    ],
)
def test_config_errors_name_the_key(section: dict[str, Any], needle: str) -> None:
    doc = {"emulator": section}
    if "robot" in section:   # the per-cable keys are counted against the robot's cables
        doc["robot"] = section.pop("robot")
    with pytest.raises(ConfigError, match=needle):
        parse_emulator_config(doc)


def test_an_unstable_step_is_refused(robot) -> None:
    cfg = parse_emulator_config({"emulator": {"cable": {"stiffness": 5.0e7}}})
    with pytest.raises(ConfigError, match=r"emulator\.physics_rate_hz: RK4 .* unstable"):
        Plant(robot, cfg)
    narrow = parse_emulator_config({"emulator": {"winch": {"friction_velocity_band": 1e-4}}})
    with pytest.raises(ConfigError, match="friction_velocity_band"):
        Plant(robot, narrow)


def test_an_unholdable_initial_pose_is_refused(robot) -> None:
    cfg = parse_emulator_config({"emulator": {"initial_pose": [0.0, 0.0, -0.05, 0, 0, 0]}})
    with pytest.raises(ValueError, match="cannot be held"):
        Plant(robot, cfg)


def test_full_loader_carries_the_emulator_section() -> None:
    from cdrpr.tools.config_loader import load_config
    cfg = load_config(None)
    assert cfg.emulator.physics_rate_hz == 2000.0
    assert parse_robot_config(cfg.raw).mass == cfg.robot.mass
