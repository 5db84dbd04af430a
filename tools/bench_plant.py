"""Plant physics step: µs per RK4 step (median, p99) and the real-time factor at the physics rate.

The plant holds the home pose while every drive's torque command varies a little each control
cycle (as a controller's would), so tensions, winches and the rigid body all move. The plant is
timed as the emulator calls it, one control period (all its RK4 steps, one compiled call) at a
time; its per-step figures are a period's time over its steps. Baselines in
the same run: ``numpy-rk4`` — the same RK4 over a straightforward all-NumPy right-hand side
(`reference_derivative`, also the tests' independent check of the physics), and ``solve_ivp`` —
scipy's RK45 over one physics step of that right-hand side. Printed: median / p99 µs per step,
the real-time factor ``physics_dt / mean step time`` (wall clock: a loaded machine's preemptions
count) and, for the plant, on its own thread CPU time; each method's time ratio to the plant.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
from cdrpr.sim.disturbance import WaveDisturbance
from cdrpr.sim.plant import Plant, matrix_from_quaternion
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import COUNT, RATE_HZ
from scipy.integrate import solve_ivp


def reference_derivative(plant: Plant, y: np.ndarray, t: float, tau: np.ndarray,
                         disturbance: WaveDisturbance | None = None) -> np.ndarray:
    """dy/dt of the plant's state (see `Plant.state_vector`) written plainly with NumPy:
    eq. 2 for the cables, eqs. 23-24 for the body (Euler's equation in frame B), the winch
    and floor models. No holding brakes."""
    robot, cfg = plant.robot, plant.cfg
    mass, com, inertia_p = plant.mass_properties()
    pc, vc, q, wb = y[0:3], y[3:6], y[6:10], y[10:13]
    n = plant.n_cables
    paid, paid_rate = y[13:13 + n], y[13 + n:13 + 2 * n]
    r = matrix_from_quaternion(q)
    w = r @ wb
    arms = (np.asarray(robot.cable_points) - com) @ r.T
    d = np.asarray(robot.base_anchors) - pc - arms
    length = np.linalg.norm(d, axis=1)
    e = d / length[:, None]
    v_att = vc + np.cross(w, arms)
    ldot = -np.sum(e * v_att, axis=1)
    rd = robot.drum_radius
    thd = paid_rate / rd          # drum speed (rad/s), L_w = length_at_zero + r θ
    stretch = length - paid
    tension = cfg.cable.stiffness * stretch + cfg.cable.damping * (ldot - paid_rate)
    tension = np.where((stretch > 0) & (tension > 0) & plant.cable_intact, tension, 0.0)
    f_cables = e * tension[:, None]
    force = f_cables.sum(axis=0) + mass * np.asarray(robot.gravity)
    moment = np.cross(arms, f_cables).sum(axis=0)
    if disturbance is not None and disturbance.active:
        dw = disturbance.wrench(t)
        force = force + dw[:3]
        moment = moment + dw[3:]
    fl = cfg.floor
    if fl.enabled:
        pts = plant._contacts_p if fl.contact_points is None else np.asarray(fl.contact_points)
        c_arms = (pts - com) @ r.T
        z = pc[2] + c_arms[:, 2]
        v_pts = vc + np.cross(w, c_arms)
        for k in np.nonzero(z < plant.floor_z)[0]:
            fn = fl.stiffness * (plant.floor_z - z[k]) - fl.damping * v_pts[k, 2]
            if fn <= 0:
                continue
            vt = v_pts[k, :2]
            ft = -fl.friction * fn * vt / math.sqrt(vt @ vt + 0.01 ** 2)
            fk = np.array([ft[0], ft[1], fn])
            force = force + fk
            moment = moment + np.cross(c_arms[k], fk)
    inertia_b = r @ inertia_p @ r.T
    w_dot_b = np.linalg.solve(inertia_b, moment - np.cross(w, inertia_b @ w))
    wb_dot = r.T @ w_dot_b   # d/dt (Rᵀ ω) = Rᵀ ω̇ − ω_P × ω_P = Rᵀ ω̇
    qw, qv = q[0], q[1:]
    q_dot = 0.5 * np.concatenate([[-qv @ wb], qw * wb + np.cross(qv, wb)])
    wc = cfg.winch
    th_dd = (rd * tension - tau - wc.viscous_friction * thd
             - wc.coulomb_friction * np.tanh(thd / wc.friction_velocity_band)) / wc.rotor_inertia
    return np.concatenate([vc, force / mass, q_dot, wb_dot, paid_rate, rd * th_dd])


class ReferenceStepper:
    """The naive baseline: RK4 on `reference_derivative`, torque loop as in the plant."""

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.y = plant.state_vector()
        self.tau = plant.motor_torques()
        self.cmd = self.tau.copy()
        self.t = plant.time
        self.h = plant.physics_dt
        td = plant.cfg.drive.torque_time_constant
        self.dh = math.exp(-0.5 * self.h / td) if td > 0 else 0.0
        self.df = math.exp(-self.h / td) if td > 0 else 0.0
        self.dist = WaveDisturbance(plant.cfg.disturbance)

    def step(self) -> None:
        f, y, h, t = reference_derivative, self.y, self.h, self.t
        tau_h = self.cmd + (self.tau - self.cmd) * self.dh
        tau_f = self.cmd + (self.tau - self.cmd) * self.df
        k1 = f(self.plant, y, t, self.tau, self.dist)
        k2 = f(self.plant, y + 0.5 * h * k1, t + 0.5 * h, tau_h, self.dist)
        k3 = f(self.plant, y + 0.5 * h * k2, t + 0.5 * h, tau_h, self.dist)
        k4 = f(self.plant, y + h * k3, t + h, tau_f, self.dist)
        y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        y[6:10] /= np.linalg.norm(y[6:10])
        self.y, self.tau, self.t = y, tau_f, t + h

    def solve_ivp_step(self) -> None:
        """One physics step with scipy's adaptive RK45 (torques held at the step's start)."""
        tau = self.tau.copy()
        sol = solve_ivp(lambda t, y: reference_derivative(self.plant, y, t, tau, self.dist),
                        (self.t, self.t + self.h), self.y, method="RK45", rtol=1e-6, atol=1e-9)
        self.y = sol.y[:, -1].copy()
        self.y[6:10] /= np.linalg.norm(self.y[6:10])
        self.t += self.h


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="config file (default: the shipped prototype)")
    p.add_argument("--steps", type=COUNT, default=20_000,
                   help="physics steps of the plant (default 20000 = 10 s at 2 kHz)")
    p.add_argument("--baseline-steps", type=COUNT, default=1000,
                   help="steps of each baseline (default 1000)")
    p.add_argument("--control-rate", type=RATE_HZ, default=200.0,
                   help="rate of new torque commands (Hz, default 200)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _stats(times_ns: np.ndarray, dt: float) -> dict[str, float]:
    us = times_ns * 1e-3
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "rtf": float(dt / (us.mean() * 1e-6))}


def run(args: argparse.Namespace) -> int:
    if args.steps < 100 or args.baseline_steps < 10:
        raise UsageError("cdrpr bench plant: --steps must be >= 100 and --baseline-steps >= 10")
    cfg = load_config(args.config)
    plant = Plant(cfg.robot, cfg.emulator, seed=1)
    hold = plant.static_torques(cfg.robot.home_pose)
    enabled = np.ones(plant.n_cables, dtype=bool)
    per_cycle = cfg.emulator.steps_per_cycle(args.control_rate)
    rng = np.random.default_rng(1)
    wiggle = rng.normal(0.0, 0.01, size=(args.steps // per_cycle + 2, plant.n_cables))  # N·m

    periods = args.steps // per_cycle
    times = np.empty(periods, dtype=np.int64)
    clock = time.perf_counter_ns
    cpu0 = time.thread_time_ns()
    for k in range(periods):
        plant.set_drive_inputs(hold + wiggle[k], enabled)
        t0 = clock()
        plant.step(per_cycle)
        times[k] = clock() - t0
    cpu_s = (time.thread_time_ns() - cpu0) * 1e-9
    results = {"plant": _stats(times / per_cycle, plant.physics_dt)}
    results["plant"]["period"] = _stats(times, per_cycle * plant.physics_dt)
    cpu_rtf = periods * per_cycle * plant.physics_dt / cpu_s
    truth = plant.truth()
    drift_mm = float(np.linalg.norm(truth.pose[:3] - cfg.robot.home_pose[:3]) * 1e3)

    ref_plant = Plant(cfg.robot, cfg.emulator, seed=1)
    ref_plant.set_drive_inputs(hold, enabled)
    ref = ReferenceStepper(ref_plant)
    for name, fn in (("numpy-rk4", ref.step), ("solve_ivp-rk45", ref.solve_ivp_step)):
        n = args.baseline_steps if name == "numpy-rk4" else max(10, args.baseline_steps // 10)
        t_ns = np.empty(n, dtype=np.int64)
        for k in range(n):
            t0 = clock()
            fn()
            t_ns[k] = clock() - t0
        results[name] = _stats(t_ns, plant.physics_dt)
    base = results["plant"]["median_us"]
    for r in results.values():
        r["ratio_to_plant"] = r["median_us"] / base
    summary = {"physics_rate_hz": cfg.emulator.physics_rate_hz,
               "steps": periods * per_cycle, "steps_per_period": per_cycle,
               "max_eigen_step": plant.max_eigen_step, "drift_mm_after_run": drift_mm,
               "cpu_real_time_factor": cpu_rtf, "load_average_1min": os.getloadavg()[0],
               "results": results}
    if args.json:
        print(jsonout.dumps(summary))
        return 0
    print(f"plant physics at {cfg.emulator.physics_rate_hz:g} Hz ({periods * per_cycle} steps, "
          f"torque commands at {args.control_rate:g} Hz; max |λh| = {plant.max_eigen_step:.2f}, "
          f"RK4 limit 2.8)")
    print(f"{'method':<16} {'median µs':>10} {'p99 µs':>9} {'real-time ×':>12} {'×plant':>7}")
    for name, r in results.items():
        print(f"{name:<16} {r['median_us']:10.1f} {r['p99_us']:9.1f} {r['rtf']:12.2f} "
              f"{r['ratio_to_plant']:7.1f}")
    per = results["plant"]["period"]
    print(f"plant, one period of {per_cycle} steps per call: median {per['median_us']:.1f} µs, "
          f"p99 {per['p99_us']:.1f} µs")
    print(f"plant real-time factor on its own CPU time (commands included): {cpu_rtf:.2f}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"pose drift after the run: {drift_mm:.3f} mm")
    return 0
