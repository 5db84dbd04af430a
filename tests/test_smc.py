"""Sliding-mode control on a rigid-body simulation of eq. (25) with the true model: the heave
step settles, the paper's gain trends (Figs. 9–10) hold, and the disturbance estimate removes
the sag of an unknown payload."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.control_config import PAPER_PRESETS, PRESETS, SmcGains
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.smc import SlidingModeController

DT = 0.005          # controller period (200 Hz)
SUBSTEPS = 5        # plant integration steps per control period
HOME = np.array([0.0, 0.0, -1.19, 0.0, 0.0, 0.0])
STEP = np.array([0.0, 0.0, -1.04, 0.0, 0.0, 0.0])


@dataclass
class Run:
    t: np.ndarray
    pose: np.ndarray     # (n, 6)
    sliding: np.ndarray  # (n, 6)


def simulate(robot: RobotConfig, gains: SmcGains, target: np.ndarray, duration: float, *,
             mass_scale: float = 1.0, estimate: bool = False,
             disturbance: np.ndarray | None = None, start: np.ndarray = HOME) -> Run:
    """Plant: M_true Ẍ + C_true Ẋ − G_true − D = w (semi-implicit Euler, 1 ms); controller at
    200 Hz with a zero-order hold, fed the true state; constant desired pose ``target``."""
    plant = TaskSpaceDynamics(robot, mass_scale=mass_scale)
    ctrl = SlidingModeController(robot, gains, DT, disturbance_estimate=estimate)
    ctrl.reset(start)
    x, v = start.copy(), np.zeros(6)
    d = np.zeros(6) if disturbance is None else disturbance
    zero = np.zeros(6)
    n = round(duration / DT)
    poses, slides = np.empty((n, 6)), np.empty((n, 6))
    h = DT / SUBSTEPS
    for k in range(n):
        w = ctrl.update(target, zero, zero, x, v)
        poses[k], slides[k] = x, ctrl.sliding
        for _ in range(SUBSTEPS):
            mm, c_term, g_term = plant.terms(x, v)
            acc = np.linalg.solve(mm, w - c_term + g_term + d)
            v = v + h * acc
            x = x + h * v
    return Run(np.arange(n) * DT, poses, slides)


def settling_time(run: Run, axis: int, start: float, target: float, band: float = 0.02
                  ) -> float:
    err = np.abs(run.pose[:, axis] - target)
    outside = np.nonzero(err > band * abs(target - start))[0]
    return float(run.t[outside[-1] + 1]) if outside.size else 0.0


def rise_time(run: Run, axis: int, start: float, target: float) -> float:
    """10 % → 90 % of the step."""
    frac = (run.pose[:, axis] - start) / (target - start)
    return float(run.t[np.argmax(frac >= 0.9)] - run.t[np.argmax(frac >= 0.1)])


def test_heave_step_settles_in_2_percent_band(robot: RobotConfig) -> None:
    run = simulate(robot, PAPER_PRESETS["paper-heave-step"], STEP, 2.0)
    ts = settling_time(run, 2, HOME[2], STEP[2])
    assert 0.0 < ts < 1.5
    assert abs(run.pose[-1, 2] - STEP[2]) < 1e-4
    assert np.abs(run.pose[:, [0, 1, 3, 4, 5]]).max() < 1e-9   # a pure heave stays pure
    overshoot = (run.pose[:, 2] - STEP[2]).max()
    assert overshoot < 0.02 * 0.15


def test_higher_c3_rises_faster(robot: RobotConfig) -> None:
    """Fig. 9: Q = 8, c3 = 15 … 40."""
    base = PAPER_PRESETS["paper-heave-step"]
    rises = []
    for c3 in (15.0, 25.0, 40.0):
        gains = base.replace(c_e=np.array([15, 15, c3, 15, 15, 15], dtype=float))
        rises.append(rise_time(simulate(robot, gains, STEP, 1.2), 2, HOME[2], STEP[2]))
    assert rises[0] > rises[1] > rises[2]


def test_higher_q3_reaches_faster(robot: RobotConfig) -> None:
    """Fig. 10: c3 = 25, q3 = 8 … 28: |S| falls to 5 % of its start sooner, and the step rises
    sooner."""
    base = PAPER_PRESETS["paper-heave-step"]
    reach, rises = [], []
    for q3 in (8.0, 16.0, 28.0):
        gains = base.replace(q=np.array([8, 8, q3, 8, 8, 8], dtype=float))
        run = simulate(robot, gains, STEP, 1.2)
        s = np.abs(run.sliding[:, 2])
        reach.append(float(run.t[np.argmax(s < 0.05 * s[0])]))
        rises.append(rise_time(run, 2, HOME[2], STEP[2]))
    assert reach[0] > reach[1] > reach[2]
    assert rises[0] > rises[1] > rises[2]


def test_heavier_payload_sags_without_estimate(robot: RobotConfig) -> None:
    gains = PAPER_PRESETS["paper-heave-step"]
    run = simulate(robot, gains, HOME, 3.0, mass_scale=1.2, estimate=False)
    sag = HOME[2] - run.pose[-1, 2]
    # Steady state: m (Q + K/Δ) S + D1/Δ S = 0.2 m g, e = S / c3.
    slope = robot.mass * (gains.q[2] + gains.k[2] / gains.delta[2]) + gains.d1[2] / gains.delta[2]
    predicted = 0.2 * robot.mass * 9.81 / slope / gains.c_e[2]
    assert 5e-3 < sag < 12e-3
    assert sag == pytest.approx(predicted, rel=0.02)


@pytest.mark.parametrize("preset", ["paper-heave-step", "default"])
def test_heavier_payload_no_sag_with_estimate(robot: RobotConfig, preset: str) -> None:
    run = simulate(robot, PRESETS[preset], HOME, 6.0, mass_scale=1.2, estimate=True)
    assert abs(HOME[2] - run.pose[-1, 2]) <= 0.5e-3
    assert np.abs(run.pose[-1] - HOME).max() <= 0.5e-3


def test_estimate_rejects_constant_wrench_within_bounds(robot: RobotConfig) -> None:
    d = np.array([12.0, -8.0, -25.0, 1.5, -1.0, 0.8])
    run = simulate(robot, PRESETS["default"], HOME, 5.0, estimate=True, disturbance=d)
    err = np.abs(run.pose[-1] - HOME)
    assert err[:3].max() < 0.2e-3 and err[3:].max() < np.radians(0.01)


def test_frozen_integrator_holds_estimate(robot: RobotConfig) -> None:
    ctrl = SlidingModeController(robot, PRESETS["default"], DT)
    ctrl.reset(HOME)
    zero = np.zeros(6)
    low = HOME - np.array([0, 0, 0.003, 0, 0, 0])   # inside the surface's linear zone
    ctrl.update(HOME, zero, zero, low, zero)
    d1 = ctrl.disturbance.copy()
    assert d1[2] < 0.0
    ctrl.freeze_integrator(True)
    for _ in range(10):
        ctrl.update(HOME, zero, zero, low, zero)
    np.testing.assert_array_equal(ctrl.disturbance, d1)
    ctrl.freeze_integrator(False)
    for _ in range(10000):   # a persistent error winds up to the bound, never past it
        ctrl.update(HOME, zero, zero, low, zero)
    assert ctrl.disturbance[2] == PRESETS["default"].d_lower[2]


def test_estimate_off_is_the_paper_law(robot: RobotConfig) -> None:
    """w = M(Ẍd + Ce ė + K sat + Q S) + CẊ − G − (D2 − D1 sat), term by term."""
    gains = PRESETS["paper-roll"].replace(d_lower=np.full(6, -4.0), d_upper=np.full(6, 10.0))
    ctrl = SlidingModeController(robot, gains, DT, disturbance_estimate=False)
    ctrl.reset(HOME)
    x = np.array([0.01, -0.02, -1.15, 0.05, -0.04, 0.03])
    v = np.array([0.02, 0.01, -0.03, 0.1, -0.05, 0.02])
    xd = np.array([0.0, 0.01, -1.14, 0.06, 0.0, -0.02])
    vd = np.array([0.01, 0.0, 0.0, -0.1, 0.02, 0.0])
    ad = np.array([0.1, 0.0, -0.2, 0.0, 0.3, 0.0])
    w = ctrl.update(xd, vd, ad, x, v)
    s = (vd - v) + gains.c_e * (xd - x)
    sat = np.clip(s / gains.delta, -1, 1)
    mm, c_term, g_term = TaskSpaceDynamics(robot).terms(x, v)
    dc = 3.0 - 7.0 * sat
    expected = mm @ (ad + gains.c_e * (vd - v) + gains.k * sat + gains.q * s) + c_term \
        - g_term - dc
    np.testing.assert_allclose(w, expected, rtol=1e-12)
    np.testing.assert_allclose(ctrl.sliding, s)


def test_saturation_stops_the_estimate_winding_up(robot: RobotConfig) -> None:
    """Conditional integration: a step of D̂ that would grow the wrench shortfall is skipped,
    one that shrinks it runs, an unsaturated cycle integrates as before, and an error beyond
    the surface's linear zone (a step being approached) is not integrated."""
    ctrl = SlidingModeController(robot, PRESETS["default"], DT)
    ctrl.reset(HOME)
    zero = np.zeros(6)
    low = HOME - np.array([0, 0, 0.003, 0, 0, 0])       # S_z > 0: D̂_z steps down, w_z up
    ctrl.note_saturation(np.array([0.0, 0.0, 40.0, 0.0, 0.0, 0.0]))   # w_z short by 40 N
    for _ in range(10):
        ctrl.update(HOME, zero, zero, low, zero)
    assert ctrl.disturbance[2] == 0.0
    ctrl.note_saturation(np.array([0.0, 0.0, -40.0, 0.0, 0.0, 0.0]))  # w_z too high: unwind
    ctrl.update(HOME, zero, zero, low, zero)
    after_unwind = ctrl.disturbance[2]
    assert after_unwind < 0.0
    ctrl.note_saturation(None)
    ctrl.update(HOME, zero, zero, low, zero)
    assert ctrl.disturbance[2] == pytest.approx(2.0 * after_unwind)
    # approaching an error beyond the knee a/Ce² (4.4 mm) on the braking curve: D̂ holds
    far = HOME - np.array([0, 0, 0.01, 0, 0, 0])
    held = ctrl.disturbance.copy()
    for _ in range(10):
        ctrl.update(HOME, zero, zero, far, zero)
    np.testing.assert_array_equal(ctrl.disturbance, held)


def test_large_errors_are_approached_on_the_braking_curve(robot: RobotConfig) -> None:
    """S = ė + φ(e): Ce·e inside a/Ce², then √(2a(|e| − a/(2Ce²))), capped at v; w carries
    φ′·ė in place of Ce·ė (the whole law written out independently). Inside the knee it is
    the paper's surface exactly."""
    gains = PRESETS["default"]
    ce, a, vmax = gains.c_e[2], gains.approach_acc[2], gains.approach_speed[2]
    knee = a / ce ** 2
    assert knee == pytest.approx(4.0 / 900.0)
    zero = np.zeros(6)
    v = np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0])
    mid = np.sqrt(2 * a * (0.02 - 0.5 * knee))
    for err, psi, slope in ((0.5 * knee, ce * 0.5 * knee, ce), (0.02, mid, a / mid),
                            (0.15, vmax, 0.0)):
        x = HOME - np.array([0, 0, err, 0, 0, 0])
        ctrl = SlidingModeController(robot, gains, DT, disturbance_estimate=False)
        w = ctrl.update(HOME, zero, zero, x, v)
        s_exp = np.zeros(6)
        s_exp[2] = -0.05 + psi
        np.testing.assert_allclose(ctrl.sliding, s_exp, rtol=1e-12, atol=1e-15)
        edot = -v
        sat = np.clip(s_exp / gains.delta, -1, 1)
        mm, c_term, g_term = TaskSpaceDynamics(robot).terms(x, v)
        gain = gains.c_e.copy()
        gain[2] = slope
        expected = mm @ (gain * edot + gains.k * sat + gains.q * s_exp) + c_term - g_term \
            - (gains.d2 - gains.d1 * sat)
        np.testing.assert_allclose(w, expected, rtol=1e-12, atol=1e-9)
    # the knee joins C¹: value and slope agree on both sides
    outside = np.sqrt(2 * a * (knee * (1 + 1e-9) - 0.5 * knee))
    assert outside == pytest.approx(ce * knee, rel=1e-6)
    assert a / outside == pytest.approx(ce, rel=1e-6)


def test_angle_error_wraps(robot: RobotConfig) -> None:
    ctrl = SlidingModeController(robot, PRESETS["default"], DT, disturbance_estimate=False)
    zero = np.zeros(6)
    a = HOME.copy()
    a[5] = np.pi - 0.01
    b = HOME.copy()
    b[5] = -np.pi + 0.01
    ctrl.update(b, zero, zero, a, zero)
    assert ctrl.error[5] == pytest.approx(0.02)


def test_bad_inputs_named(robot: RobotConfig) -> None:
    with pytest.raises(ValueError, match="dt"):
        SlidingModeController(robot, PRESETS["default"], 0.0)
    with pytest.raises(ValueError, match=r"SmcGains\.c_e"):
        PRESETS["default"].replace(c_e=np.zeros(6))
    with pytest.raises(ValueError, match=r"SmcGains\.q"):
        PRESETS["default"].replace(q=[1, 2, 3])
    with pytest.raises(ValueError, match="d_upper"):
        PRESETS["default"].replace(d_lower=np.full(6, 5.0), d_upper=np.zeros(6))
