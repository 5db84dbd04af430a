"""Compare SMC gain presets on the paper's single-axis trajectories (an experiment script).

    python -m cdrpr.tools.compare_presets [--presets default,paper] [--trajectories roll,...]
        [--mass-scale 1.2] [--no-estimate] [--friction 0.1] [--duration S] [--plot FILE.png]

A self-contained closed loop, independent of the emulator and the bus: a rigid end-effector
(eq. 25 with the true mass, ``--mass-scale`` × the model's) hung on rigid cables driven by
winches with rotor inertia, viscous and Coulomb friction (tanh-smoothed) and a first-order
torque lag (the values of the emulator section of the config); absolute encoders quantise
the cable lengths; the controller sees only those: FK (controller/fk.py), the filtered pose
rate (controller/velocity.py), SMC, tension distribution, at the loop rate with a one-period
zero-order hold. Prints the true-pose RMS and max errors per preset and trajectory after a
settling window. `paper` means each trajectory's own paper preset.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass

import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.control_config import resolve_preset_name
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.fk import ForwardKinematics
from cdrpr.controller.model import RobotModel
from cdrpr.controller.smc import SlidingModeController
from cdrpr.controller.tension import TensionDistributor
from cdrpr.controller.trajectory import make_trajectory
from cdrpr.controller.velocity import VelocityEstimator
from cdrpr.tools.config_loader import Config, load_config

AXES = ("sway", "surge", "heave", "pitch", "roll", "yaw")


@dataclass(frozen=True)
class Winch:
    rotor_inertia: float = 1.0e-3      # kg m² at the drum
    viscous: float = 5.0e-3            # N m s/rad
    coulomb: float = 0.1               # N m
    band: float = 0.05                 # rad/s (tanh smoothing)
    lag: float = 1.5e-3                # s, torque loop


@dataclass
class Result:
    rms_mm: float
    max_mm: float
    rms_deg: float
    max_deg: float
    u_min: float
    u_max: float


SETTLE_S = 3.0   # the start-up window not judged (s)


def simulate(cfg: Config, preset: str, trajectory: str, *, mass_scale: float = 1.0,
             estimate: bool = True, winch: Winch = Winch(), duration: float | None = None,
             settle_s: float = SETTLE_S, physics_substeps: int = 10, trace: bool = False
             ) -> tuple[Result, dict[str, np.ndarray] | None]:
    robot: RobotConfig = cfg.robot
    rate = cfg.loop.rate_hz
    dt = 1.0 / rate
    h = dt / physics_substeps
    model = RobotModel(robot)
    plant = TaskSpaceDynamics(robot, mass_scale=mass_scale)
    gains = cfg.control.gains_for(preset, trajectory)
    ctrl = SlidingModeController(robot, gains, dt, disturbance_estimate=estimate)
    dist = TensionDistributor(robot, **cfg.control.distribution.distributor_kwargs())
    fk = ForwardKinematics(model)
    vel = VelocityEstimator(model, dt)
    start = np.array(robot.home_pose, dtype=float)
    traj = make_trajectory(trajectory, start, robot)
    t_end = duration if duration is not None else traj.duration
    r = robot.drum_radius
    m_w = winch.rotor_inertia / r**2
    c_v = winch.viscous / r**2
    f_c = winch.coulomb / r
    band = winch.band * r              # m/s of cable
    lag = math.exp(-h / winch.lag)
    q = np.array(robot.metres_per_count)

    x, v = start.copy(), np.zeros(6)
    u_applied = dist.solve(model.structure_matrix(model.cable_state(x)),
                           plant.static_wrench(x)).tensions
    ctrl.reset(x)
    vel.reset(x)
    guess = x.copy()
    n = round(t_end / dt)
    err_p, err_a, u_lo, u_hi = [], [], np.inf, -np.inf
    log: dict[str, list[np.ndarray]] = {"t": [], "x": [], "xd": [], "u": []}
    xd, vd, ad = np.empty(6), np.empty(6), np.empty(6)
    for k in range(n):
        t = k * dt
        lengths = model.lengths(x)
        counts = np.round((lengths - robot.length_at_zero) / q)
        measured = robot.length_at_zero + counts * q
        res = fk.solve(measured, guess)
        pose = res.pose if res.converged else guess
        guess = pose
        rate_est = vel.update(pose, measured)
        traj.sample_into(t, xd, vd, ad)
        w = ctrl.update(xd, vd, ad, pose, rate_est)
        u_cmd = dist.solve(model.structure_matrix(model.cable_state(pose)), w).tensions
        u_lo, u_hi = min(u_lo, float(u_cmd.min())), max(u_hi, float(u_cmd.max()))
        if t >= settle_s:
            err_p.append(np.linalg.norm(x[:3] - xd[:3]))
            err_a.append(np.abs(x[3:] - xd[3:]).max())
        if trace:
            log["t"].append(np.array([t]))
            log["x"].append(x.copy())
            log["xd"].append(xd.copy())
            log["u"].append(u_cmd.copy())
        for _ in range(physics_substeps):
            u_applied = lag * u_applied + (1.0 - lag) * u_cmd
            state = model.cable_state(x)
            at = model.structure_matrix(state)
            jx = model.pose_jacobian(x, state)
            ldot = jx @ v
            # Cable tension at the platform, from the drum's r·t = τ + τ_friction − J·θ̈ with
            # θ̇ = −L̇/r: friction resists the cable's motion (a cable paid out pulls harder) and
            # the rotor's inertia adds to the platform's (L̈ ≈ J_X Ẍ):
            # t = u + f_c·tanh(L̇/band) + c_v·L̇ + m_w·J_X·Ẍ.
            t_free = u_applied + f_c * np.tanh(ldot / band) + c_v * ldot
            mm, c_term, g_term = plant.terms(x, v)
            lhs = mm - m_w * at @ jx
            acc = np.linalg.solve(lhs, at @ t_free - c_term + g_term)
            v = v + h * acc
            x = x + h * v
    ep, ea = np.array(err_p), np.degrees(np.array(err_a))
    result = Result(float(np.sqrt(np.mean(ep**2)) * 1e3), float(ep.max() * 1e3),
                    float(np.sqrt(np.mean(ea**2))), float(ea.max()), u_lo, u_hi)
    return result, ({k: np.concatenate(val) if k == "t" else np.array(val)
                     for k, val in log.items()} if trace else None)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cdrpr.tools.compare_presets",
                                description=__doc__.splitlines()[0])
    p.add_argument("--config")
    p.add_argument("--presets", default="default,paper")
    p.add_argument("--trajectories", default=",".join(AXES))
    p.add_argument("--mass-scale", type=float, default=1.0)
    p.add_argument("--no-estimate", action="store_true")
    p.add_argument("--friction", type=float, default=Winch.coulomb, help="Coulomb N m")
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--plot", help="save a figure of the last preset/trajectory pair's errors")
    args = p.parse_args(argv)
    if args.duration is not None and not args.duration > SETTLE_S:
        p.error(f"--duration: must be longer than the {SETTLE_S:g} s settling window that is "
                f"not judged, got {args.duration:g}")
    cfg = load_config(args.config)
    winch = Winch(coulomb=args.friction)
    print(f"mass x{args.mass_scale}, estimate {'off' if args.no_estimate else 'on'}, "
          f"Coulomb {args.friction} N m")
    print(f"{'preset':<18} {'trajectory':<8} {'rms mm':>7} {'max mm':>7} {'rms deg':>8} "
          f"{'max deg':>8} {'u min':>6} {'u max':>6}")
    traces = {}
    for preset in args.presets.split(","):
        for name in args.trajectories.split(","):
            res, tr = simulate(cfg, preset, name, mass_scale=args.mass_scale,
                               estimate=not args.no_estimate, winch=winch,
                               duration=args.duration, trace=bool(args.plot))
            label = resolve_preset_name(preset, name)
            print(f"{label:<18} {name:<8} {res.rms_mm:7.3f} {res.max_mm:7.3f} "
                  f"{res.rms_deg:8.4f} {res.max_deg:8.4f} {res.u_min:6.1f} {res.u_max:6.1f}")
            sys.stdout.flush()
            traces[(preset, name)] = tr
    if args.plot:
        _plot(traces, args.plot)
    return 0


def _plot(traces: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({n for _, n in traces})
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.2 * len(names)), squeeze=False)
    for ax, name in zip(axes[:, 0], names, strict=True):
        for (preset, n), tr in traces.items():
            if n != name or tr is None:
                continue
            axis = AXES.index(name)
            scale, unit = (1e3, "mm") if axis < 3 else (180 / math.pi, "deg")
            ax.plot(tr["t"], (tr["x"][:, axis] - tr["xd"][:, axis]) * scale,
                    label=resolve_preset_name(preset, name), lw=0.8)
            ax.set_ylabel(f"{name} error ({unit})")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
