"""Reference trajectories: start blend, single-axis motions, heave step, wave, CSV files, and the
workspace / wrench-feasibility check."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from cdrpr.config import config_path
from cdrpr.config.robot import RobotConfig
from cdrpr.controller import feasibility as feas
from cdrpr.controller import trajectory as tj
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.model import RobotModel
from cdrpr.controller.trajectory import (
    NAMES,
    MultiSineTrajectory,
    StepTrajectory,
    TrajectoryError,
    check_trajectory,
    load_csv_trajectory,
    make_trajectory,
)
from scipy.optimize import linprog

OFF_HOME = np.array([0.02, -0.015, 0.03, 0.01, -0.02, 0.03])
EXAMPLE_CSV = config_path("trajectories/figure-eight.csv")


@pytest.fixture(scope="module")
def dyn(robot: RobotConfig) -> TaskSpaceDynamics:
    return TaskSpaceDynamics(robot)


def _horizon(traj: tj.Trajectory) -> float:
    return traj.duration if math.isfinite(traj.duration) else traj.check_horizon


def _grid(traj: tj.Trajectory, step: float = 1e-3) -> np.ndarray:
    return np.arange(0.0, _horizon(traj) + 0.5, step)


# -- start and smoothness -------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("offset", [np.zeros(6), OFF_HOME])
def test_starts_at_the_start_pose_at_rest(name: str, offset: np.ndarray,
                                          robot: RobotConfig) -> None:
    start = np.asarray(robot.home_pose) + offset
    traj = make_trajectory(name, start, robot)
    for t in (-1.0, 0.0):
        pos, vel, acc = traj.sample(t)
        np.testing.assert_allclose(pos, start, atol=1e-15)
        np.testing.assert_array_equal(vel, 0.0)
        np.testing.assert_array_equal(acc, 0.0)
    if name != "hold" and offset.any():
        assert traj.blend_duration >= tj.BLEND_S


@pytest.mark.parametrize("name", NAMES)
def test_rates_and_accelerations_match_finite_differences(name: str, robot: RobotConfig
                                                          ) -> None:
    """Ẋ_d and Ẍ_d are the derivatives of X_d everywhere (C² through the blend and the
    envelopes); the heave step's single jump is the only exception."""
    traj = make_trajectory(name, np.asarray(robot.home_pose) + OFF_HOME, robot)
    h = 1e-4
    t = _grid(traj, 2e-3)
    if isinstance(traj, StepTrajectory):
        t = t[np.abs(t - traj.step_time) > 2 * h]
    pm, vm, _ = traj.sample_many(t - h)
    p0, v0, a0 = traj.sample_many(t)
    pp, vp, ap = traj.sample_many(t + h)
    scale_v = max(1e-3, float(np.abs(v0).max()))
    scale_a = max(1e-3, float(np.abs(a0).max()))
    np.testing.assert_allclose((pp - pm) / (2 * h), v0, atol=2e-5 * scale_v + 1e-9)
    np.testing.assert_allclose((vp - vm) / (2 * h), a0, atol=2e-4 * scale_a + 1e-7)
    # continuity: no jump anywhere in X_d, Ẋ_d, Ẍ_d between neighbouring samples (C²)
    jerk_bound = 100.0 * scale_a  # generous bound on |d³X/dt³| for these smooth profiles
    assert np.abs(pp - p0).max() <= 1.01 * scale_v * h + 1e-12
    assert np.abs(vp - v0).max() <= 1.01 * scale_a * h + 1e-12
    assert np.abs(ap - a0).max() <= jerk_bound * h + 1e-12


@pytest.mark.parametrize("name", NAMES)
def test_blend_join_is_c2(name: str, robot: RobotConfig) -> None:
    traj = make_trajectory(name, np.asarray(robot.home_pose) + OFF_HOME, robot)
    tb = traj.blend_duration
    if tb == 0.0:
        pytest.skip("no blend")
    before = traj.sample(tb - 1e-7)
    after = traj.sample(tb + 1e-7)
    for b, a, tol in zip(before, after, (1e-12, 1e-9, 1e-6), strict=True):
        np.testing.assert_allclose(a, b, atol=tol)   # differences O(2e-7 s · next derivative)
    np.testing.assert_allclose(after[0], traj.entry_pose, atol=1e-9)
    np.testing.assert_allclose(after[1], 0.0, atol=1e-9)
    np.testing.assert_allclose(after[2], 0.0, atol=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_sample_into_writes_the_callers_arrays_like_sample_many(name: str,
                                                                robot: RobotConfig) -> None:
    traj = make_trajectory(name, np.asarray(robot.home_pose) + OFF_HOME, robot)
    pos, vel, acc = np.full(6, np.nan), np.full(6, np.nan), np.full(6, np.nan)
    ids = (id(pos), id(vel), id(acc))
    times = np.linspace(-0.5, _horizon(traj) + 1.0, 301)
    pm, vm, am = traj.sample_many(times)
    for k, t in enumerate(times):
        traj.sample_into(float(t), pos, vel, acc)
        np.testing.assert_allclose(pos, pm[k], atol=1e-14)
        np.testing.assert_allclose(vel, vm[k], atol=1e-14)
        np.testing.assert_allclose(acc, am[k], atol=1e-14)
    assert (id(pos), id(vel), id(acc)) == ids


def test_far_start_pose_lengthens_the_blend(robot: RobotConfig) -> None:
    start = np.array([0.25, -0.25, -1.30, 0.3, -0.3, 0.3])
    traj = make_trajectory("hold", start, robot)
    assert traj.blend_duration == 0.0
    traj = make_trajectory("sway", start, robot, blend_s=0.0)
    tb = traj.blend_duration
    assert tb > tj.BLEND_S
    _, vel, acc = traj.sample_many(np.linspace(0.0, tb, 2001))
    assert np.linalg.norm(vel[:, :3], axis=1).max() <= tj.BLEND_MAX_SPEED * (1 + 1e-6)
    assert np.linalg.norm(acc[:, :3], axis=1).max() <= tj.BLEND_MAX_ACC * (1 + 1e-3)
    assert np.linalg.norm(vel[:, 3:], axis=1).max() <= tj.BLEND_MAX_RATE * (1 + 1e-6)
    assert np.linalg.norm(acc[:, 3:], axis=1).max() <= tj.BLEND_MAX_ANG_ACC * (1 + 1e-3)


# -- the named motions ----------------------------------------------------------------------

@pytest.mark.parametrize("name", ["sway", "surge", "heave", "pitch", "roll", "yaw"])
def test_single_axis_motion_moves_its_axis_about_the_raised_home(name: str,
                                                                 robot: RobotConfig) -> None:
    home = np.asarray(robot.home_pose, dtype=float)
    traj = make_trajectory(name, home, robot)
    motion = tj.AXIS_MOTIONS[name]
    centre = home.copy()
    centre[2] += tj.HEAVE_OFFSET_M
    t = np.arange(0.0, traj.duration + 1.0, 1e-3)
    pos, vel, _ = traj.sample_many(t)
    others = [k for k in range(6) if k not in (motion.axis, 2)]
    np.testing.assert_array_equal(pos[:, others], np.tile(home[others], (t.size, 1)))
    after = t >= traj.blend_duration
    if motion.axis != 2:
        np.testing.assert_allclose(pos[after, 2], centre[2], atol=1e-15)
    # the raise is monotonic (a minimum-jerk blend)
    assert np.all(np.diff(pos[~after, 2]) >= -1e-15)
    excursion = pos[after, motion.axis] - centre[motion.axis]
    assert excursion.max() == pytest.approx(motion.amplitude, rel=1e-4)
    assert excursion.min() == pytest.approx(-motion.amplitude, rel=1e-4)
    # the full-amplitude part has the figure's period: compare one period apart
    full = (t > traj.blend_duration + tj.AXIS_RAMP_S) & (
        t < traj.duration - tj.AXIS_RAMP_S - motion.period)
    k = round(motion.period / 1e-3)
    idx = np.flatnonzero(full)
    np.testing.assert_allclose(pos[idx + k, motion.axis], pos[idx, motion.axis], atol=1e-12)
    # it ends at rest at the centre and holds there
    end_pos, end_vel, end_acc = traj.sample(traj.duration + 5.0)
    np.testing.assert_allclose(end_pos, centre, atol=1e-15)
    assert not end_vel.any() and not end_acc.any()
    assert np.abs(vel[-1]).max() == 0.0


def test_heave_step_is_the_papers_true_step(robot: RobotConfig) -> None:
    home = np.asarray(robot.home_pose, dtype=float)
    traj = make_trajectory("heave-step", home, robot)
    assert traj.blend_duration == 0.0 and traj.step_time == pytest.approx(tj.PRE_STEP_HOLD_S)
    for t in (0.0, traj.step_time - 1e-9):
        pos, vel, acc = traj.sample(t)
        np.testing.assert_allclose(pos, [0.0, 0.0, -1.19, 0.0, 0.0, 0.0], atol=1e-12)
        assert not vel.any() and not acc.any()
    for t in (traj.step_time, traj.step_time + 1e-9, 5.0, traj.duration, traj.duration + 3.0):
        pos, vel, acc = traj.sample(t)
        np.testing.assert_allclose(pos, [0.0, 0.0, -1.04, 0.0, 0.0, 0.0], atol=1e-12)
        assert not vel.any() and not acc.any()
    assert traj.duration == pytest.approx(tj.PRE_STEP_HOLD_S + tj.STEP_AFTER_S)


def test_heave_step_from_elsewhere_blends_settles_then_steps(robot: RobotConfig) -> None:
    home = np.asarray(robot.home_pose, dtype=float)
    traj = make_trajectory("heave-step", home + OFF_HOME, robot)
    assert traj.step_time == pytest.approx(traj.blend_duration + tj.PRE_STEP_HOLD_S)
    np.testing.assert_allclose(traj.sample(traj.step_time - 1e-6)[0], home, atol=1e-12)
    assert traj.sample(traj.step_time)[0][2] == pytest.approx(-1.04)


def test_heave_step_with_a_rise_time_is_smooth(robot: RobotConfig) -> None:
    home = np.asarray(robot.home_pose, dtype=float)
    traj = make_trajectory("heave-step", home, robot, step_s=0.5)
    t = np.linspace(0.0, 2.0, 20001)
    pos, vel, _ = traj.sample_many(t)
    assert pos[0, 2] == pytest.approx(-1.19) and pos[-1, 2] == pytest.approx(-1.04)
    assert vel[:, 2].max() == pytest.approx(1.875 * 0.15 / 0.5, rel=1e-4)
    assert np.abs(np.diff(pos[:, 2])).max() < 1e-4


def test_wave_is_endless_heave_within_its_amplitudes(robot: RobotConfig) -> None:
    home = np.asarray(robot.home_pose, dtype=float)
    traj = make_trajectory("wave", home, robot)
    assert traj.duration == math.inf
    t = np.arange(traj.blend_duration, traj.blend_duration + 120.0, 5e-3)
    pos, _, acc = traj.sample_many(t)
    np.testing.assert_array_equal(pos[:, [0, 1, 3, 4, 5]], 0.0)
    total = sum(a for a, _, _ in tj.WAVE_COMPONENTS)
    dz = pos[:, 2] - (home[2] + tj.HEAVE_OFFSET_M)
    assert np.abs(dz).max() <= total + 1e-12
    assert np.abs(dz).max() > 0.7 * total          # the components do add up at times
    peak_acc = sum(a * (2 * math.pi / p) ** 2 for a, p, _ in tj.WAVE_COMPONENTS)
    assert np.abs(acc[:, 2]).max() <= peak_acc * 1.5
    # not periodic with the longest component's period
    late = t > traj.blend_duration + tj.WAVE_RAMP_S
    k = round(tj.WAVE_COMPONENTS[0][1] / 5e-3)
    idx = np.flatnonzero(late)[:-k]
    assert np.abs(pos[idx + k, 2] - pos[idx, 2]).max() > 0.01


def test_unknown_name_and_bad_start_pose_are_refused(robot: RobotConfig) -> None:
    with pytest.raises(TrajectoryError, match=r"'swing'.*unknown name.*sway"):
        make_trajectory("swing", robot.home_pose, robot)
    with pytest.raises(TrajectoryError, match=r"start_pose.*6 numbers"):
        make_trajectory("hold", np.zeros(5), robot)
    with pytest.raises(TrajectoryError, match=r"start_pose.*finite"):
        make_trajectory("hold", np.array([0, 0, np.nan, 0, 0, 0]), robot)
    with pytest.raises(TrajectoryError, match=r"blend_s"):
        make_trajectory("sway", robot.home_pose, robot, blend_s=-1.0)
    with pytest.raises(TrajectoryError, match=r"cannot read"):
        make_trajectory("missing.csv", robot.home_pose, robot)


# -- CSV files --------------------------------------------------------------------------------

def _write(tmp_path: Path, text: str, name: str = "traj.csv") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


GOOD = """t,x,y,z,rx,ry,rz
0,0,0,-1.10,0,0,0
0.5,0.02,0.01,-1.08,0.01,0,0.02
1.2,0.05,-0.01,-1.05,0.02,-0.01,0.03
2.0,0.03,-0.02,-1.06,0,-0.02,0.01

3.0,0,0,-1.10,0,0,0
"""


def test_csv_interpolates_exactly_through_its_rows(tmp_path: Path) -> None:
    traj = load_csv_trajectory(_write(tmp_path, GOOD))
    rows = np.array([[float(v) for v in line.split(",")]
                     for line in GOOD.splitlines()[1:] if line])
    assert traj.blend_duration == 0.0 and traj.duration == pytest.approx(3.0)
    for row in rows:
        np.testing.assert_allclose(traj.sample(row[0])[0], row[1:], atol=1e-14)
    pos = np.empty(6)
    for row in rows:
        traj.sample_into(float(row[0]), pos, np.empty(6), np.empty(6))
        np.testing.assert_allclose(pos, row[1:], atol=1e-14)
    # clamped ends: at rest at the first and the last row, holds the last row after it
    np.testing.assert_allclose(traj.sample(0.0)[1], 0.0, atol=1e-14)
    np.testing.assert_allclose(traj.sample(3.0 - 1e-9)[1], 0.0, atol=1e-6)
    np.testing.assert_allclose(traj.sample(7.0)[0], rows[-1, 1:], atol=1e-15)
    # rates and accelerations are the spline's derivatives
    t = np.linspace(0.01, 2.99, 500)
    h = 1e-5
    p_m, v_m, _ = traj.sample_many(t - h)
    p_p, v_p, _ = traj.sample_many(t + h)
    _, v0, a0 = traj.sample_many(t)
    np.testing.assert_allclose((p_p - p_m) / (2 * h), v0, atol=1e-8)
    np.testing.assert_allclose((v_p - v_m) / (2 * h), a0, atol=1e-6)


def test_csv_by_name_blends_from_the_start_pose(tmp_path: Path, robot: RobotConfig) -> None:
    path = _write(tmp_path, GOOD)
    start = np.asarray(robot.home_pose, dtype=float)
    traj = make_trajectory(str(path), start, robot)
    np.testing.assert_allclose(traj.sample(0.0)[0], start)
    tb = traj.blend_duration
    assert tb >= tj.BLEND_S
    np.testing.assert_allclose(traj.sample(tb)[0], [0, 0, -1.10, 0, 0, 0], atol=1e-14)
    np.testing.assert_allclose(traj.sample(tb + 1.2)[0], [0.05, -0.01, -1.05, 0.02, -0.01, 0.03],
                               atol=1e-14)
    assert traj.duration == pytest.approx(tb + 3.0)
    # C¹ through the join into the file (a clamped spline starts at rest)
    np.testing.assert_allclose(traj.sample(tb - 1e-7)[1], traj.sample(tb + 1e-7)[1], atol=1e-6)


@pytest.mark.parametrize(("text", "where", "what"), [
    ("t,x,y,z,rx,ry\n0,0,0,-1,0,0\n1,0,0,-1,0,0\n", "line 1, column 7", "header"),
    ("t,x,y,Z,rx,ry,rz\n0,0,0,-1,0,0,0\n1,0,0,-1,0,0,0\n", "line 1, column 4", "header"),
    ("t,x,y,z,rx,ry,rz,w\n0,0,0,-1,0,0,0,0\n", "line 1, column 8", "extra column"),
    ("", "line 1", "missing header"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,-1,0,0,0\n1,0,0,-1,0,0,0\n1,0,0,-1,0,0,0\n1,0,0,-1,0,0,0\n",
     "line 5, column 1", "again after two rows' time"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,-1,0,0,0\n0,0,0,-1,0,0,0\n1,0,0,-1,0,0,0\n", "line 3, column 1",
     "again after the first row's time"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,-1,0,0,0\n2,0,0,-1,0,0,0\n1,0,0,-1,0,0,0\n", "line 4, column 1",
     "increase strictly"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,-1,0,0,0\n1,0,0,nan,0,0,0\n", "line 3, column 4 (z)", "finite"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,-1,0,0,0\n1,0,0,-1,inf,0,0\n", "line 3, column 5 (rx)", "finite"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,-1,0,0,0\n1,0,0,-1,abc,0,0\n", "line 3, column 5 (rx)",
     "not a number: 'abc'"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,-1,0,0,0\n1,0,,-1,0,0,0\n", "line 3, column 3 (y)",
     "not a number: ''"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,-1,0,0,0\n", "line 2, column 1", "at least 2 data rows"),
    ("t,x,y,z,rx,ry,rz\n", "line 1, column 1", "at least 2 data rows"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,-1,0,0,0\n1,0,0,-1,0,0\n", "line 3, column 7", "expected 7"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,-1,0,0,0\n1,0,0,-1,0,0,0,9\n", "line 3, column 8", "expected 7"),
    ("t,x,y,z,rx,ry,rz\n0.5,0,0,-1,0,0,0\n1,0,0,-1,0,0,0\n", "line 2, column 1", "t = 0"),
])
def test_bad_csv_names_file_line_and_column(tmp_path: Path, text: str, where: str,
                                            what: str) -> None:
    path = _write(tmp_path, text, "bad-file.csv")
    with pytest.raises(TrajectoryError) as info:
        load_csv_trajectory(path)
    msg = str(info.value)
    assert "bad-file.csv" in msg
    assert where in msg, msg
    assert what in msg, msg


def test_csv_tolerates_bom_spaces_and_crlf(tmp_path: Path) -> None:
    p = tmp_path / "crlf.csv"
    p.write_bytes("\ufefft, x, y, z, rx, ry, rz\r\n0, 0, 0, -1.1, 0, 0, 0\r\n"
                  "1, 0.01, 0, -1.1, 0, 0, 0\r\n".encode())
    traj = load_csv_trajectory(p)
    assert traj.sample(1.0)[0][0] == pytest.approx(0.01)


# -- the check before start ------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_shipped_named_trajectories_pass_the_check(name: str, robot: RobotConfig,
                                                   dyn: TaskSpaceDynamics) -> None:
    check_trajectory(make_trajectory(name, robot.home_pose, robot), robot, dyn)


def test_shipped_example_csv_passes_the_check(robot: RobotConfig,
                                              dyn: TaskSpaceDynamics) -> None:
    assert EXAMPLE_CSV.is_file()
    check_trajectory(make_trajectory(str(EXAMPLE_CSV), robot.home_pose, robot), robot, dyn)


def test_leaving_the_workspace_is_refused_at_the_first_offending_time(
        robot: RobotConfig, dyn: TaskSpaceDynamics) -> None:
    home = np.asarray(robot.home_pose, dtype=float)
    high = home.copy()
    high[2] = robot.position_max[2] + 0.01
    step = StepTrajectory("too-high", home, home, high, pre_s=2.0, after_s=1.0)
    with pytest.raises(TrajectoryError, match=r"'too-high' refused at t = 2\.000 s: leaves the "
                                              r"workspace: z = .* above workspace\.position_max"):
        check_trajectory(step, robot, dyn)
    # a smooth sway too wide: the reported time is the first 10 ms sample past the box. With
    # the prototype's 10-120 N the wrench-feasible set ends inside the box (x ~ 0.14 m at this
    # height), so the box is probed with a floor of 0.5 N.
    wide = MultiSineTrajectory("wide", home, home, [(0, 0.4, 2 * math.pi / 5.0, 0.0)],
                               ramp_s=2.0, motion_s=10.0)
    times = feas.sample_times(wide.duration, 0.01)
    first = times[np.argmax(wide.sample_many(times)[0][:, 0] > robot.position_max[0])]
    strong = dataclasses.replace(robot, tension_min=np.full(8, 0.5))
    with pytest.raises(TrajectoryError, match=rf"t = {first:.3f} s: .*x = .*position_max\[0\]"):
        check_trajectory(wide, strong, TaskSpaceDynamics(strong))
    # on the prototype the wrench fails first in time, but the workspace is checked first
    with pytest.raises(TrajectoryError, match=rf"'wide' refused at t = {first:.3f} s: leaves "
                                              r"the workspace: x = "):
        check_trajectory(wide, robot, dyn)
    tilt = MultiSineTrajectory("tilt", home, home, [(3, 0.6, 2 * math.pi / 5.0, 0.0)],
                               ramp_s=2.0, motion_s=10.0)
    with pytest.raises(TrajectoryError, match=r"\|rx\| = .*angle_max\[0\]"):
        check_trajectory(tilt, robot, dyn)
    # a start pose outside the box is refused at t = 0
    outside = home.copy()
    outside[0] = -0.35
    with pytest.raises(TrajectoryError, match=r"t = 0\.000 s: .*x = -0\.3500 m is below"):
        check_trajectory(make_trajectory("hold", outside, robot), robot, dyn)


def test_violent_acceleration_is_refused_as_wrench_infeasible(
        robot: RobotConfig, dyn: TaskSpaceDynamics) -> None:
    """A 2.5 Hz, ±5 cm heave shake needs more than 1 g downwards: slack cables."""
    home = np.asarray(robot.home_pose, dtype=float)
    shake = MultiSineTrajectory("shake", home, home, [(2, 0.05, 2 * math.pi / 0.4, 0.0)],
                                ramp_s=0.2, motion_s=2.0)
    with pytest.raises(TrajectoryError, match=r"'shake' refused at t = (\d+\.\d+) s: wrench "
                                              r"infeasible") as info:
        check_trajectory(shake, robot, dyn)
    t_bad = float(str(info.value).split("t = ")[1].split(" s")[0])
    # independent check, sample by sample: every earlier sample is feasible, this one is not
    lo, hi = feas.tension_window(robot, feas.DEFAULT_MARGIN)
    model = RobotModel(robot)
    times = feas.sample_times(shake.duration, 0.01)
    times = times[times <= t_bad + 1e-9]
    pos, vel, acc = shake.sample_many(times)

    def feasible(k: int) -> bool:
        at = model.structure_matrix(model.cable_state(pos[k]))
        w = dyn.required_wrench(pos[k], vel[k], acc[k])
        res = linprog(np.zeros(8), A_eq=at, b_eq=w, bounds=list(zip(lo, hi, strict=True)),
                      method="highs")
        return res.status == 0

    assert not feasible(len(times) - 1)
    assert all(feasible(k) for k in range(len(times) - 1))
    # the same motion, slow enough, passes
    calm = MultiSineTrajectory("calm", home, home, [(2, 0.05, 2 * math.pi / 4.0, 0.0)],
                               ramp_s=2.0, motion_s=8.0)
    check_trajectory(calm, robot, dyn)


def test_margin_tightens_the_check(robot: RobotConfig, dyn: TaskSpaceDynamics) -> None:
    traj = make_trajectory("roll", robot.home_pose, robot)
    check_trajectory(traj, robot, dyn, margin=0.0)
    with pytest.raises(TrajectoryError, match="wrench infeasible"):
        check_trajectory(traj, robot, dyn, margin=0.45)
    with pytest.raises(ValueError, match="margin"):
        check_trajectory(traj, robot, dyn, margin=0.5)


def test_check_arguments(robot: RobotConfig, dyn: TaskSpaceDynamics) -> None:
    traj = make_trajectory("wave", robot.home_pose, robot)
    check_trajectory(traj, robot, dyn, duration=5.0, step_s=0.05)
    with pytest.raises(TrajectoryError, match="check step"):
        check_trajectory(traj, robot, dyn, step_s=0.0)
    with pytest.raises(TrajectoryError, match="check duration"):
        check_trajectory(traj, robot, dyn, duration=math.inf)


def test_batched_structure_matrices_match_the_model(robot: RobotConfig,
                                                    model: RobotModel) -> None:
    rng = np.random.default_rng(4)
    poses = np.column_stack([rng.uniform(-0.2, 0.2, (20, 2)), rng.uniform(-1.3, -0.8, 20),
                             rng.uniform(-0.4, 0.4, (20, 3))])
    at = feas.structure_matrices(robot, poses)
    for k in range(20):
        np.testing.assert_allclose(at[k], model.structure_matrix(model.cable_state(poses[k])),
                                   atol=1e-14)


def test_first_infeasible_agrees_with_per_sample_lp(robot: RobotConfig) -> None:
    rng = np.random.default_rng(7)
    lo, hi = feas.tension_window(robot, 0.05)
    poses = np.tile(np.asarray(robot.home_pose, dtype=float), (60, 1))
    poses[:, :3] += rng.uniform(-0.1, 0.1, (60, 3))
    at = feas.structure_matrices(robot, poses)
    w = np.zeros((60, 6))
    w[:, 2] = rng.uniform(40.0, 400.0, 60)
    w[:, :2] = rng.normal(0.0, 10.0, (60, 2))
    w[:, 3:] = rng.normal(0.0, 2.0, (60, 3))
    exact = [linprog(np.zeros(8), A_eq=at[k], b_eq=w[k], bounds=list(zip(lo, hi, strict=True)),
                     method="highs").status == 0 for k in range(60)]
    assert not all(exact) and any(exact)
    expected = exact.index(False)
    assert feas.first_infeasible(at, w, lo, hi) == expected
    ok = [k for k in range(60) if exact[k]]
    assert feas.first_infeasible(at[ok], w[ok], lo, hi) is None


def test_a_repeated_time_in_a_csv_is_a_step_like_heave_step(robot: RobotConfig,
                                                             tmp_path: Path) -> None:
    """Two rows at one time: the reference jumps there, at rest on both sides, exactly as
    the named heave-step, and the tracking limits allow for the jump."""
    step = make_trajectory("heave-step", robot.home_pose, robot)
    rows = ["t,x,y,z,rx,ry,rz", "0,0,0,-1.19,0,0,0", "0.5,0,0,-1.19,0,0,0",
            "1,0,0,-1.19,0,0,0", "1,0,0,-1.04,0,0,0", "6,0,0,-1.04,0,0,0", "11,0,0,-1.04,0,0,0"]
    path = tmp_path / "step.csv"
    path.write_text("\n".join(rows) + "\n")
    traj = load_csv_trajectory(path)
    assert traj.jump_m == pytest.approx(0.15) and traj.jump_rad == 0.0
    assert traj.jump_times() == (1.0,) == step.jump_times()
    times = np.array([0.0, 0.5, 0.999, 1.0 - 1e-12, 1.0, 1.001, 4.0, 10.999, 11.0, 12.0])
    for got, want in zip(traj.sample_many(times), step.sample_many(times), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-12)
    for t in times:   # the hot-path form agrees
        for got, want in zip(traj.sample(t), step.sample(t), strict=True):
            np.testing.assert_allclose(got, want, atol=1e-12)
    check_trajectory(traj, robot, TaskSpaceDynamics(robot))


def test_a_csv_that_ends_while_moving_names_the_speed_and_what_to_add(
        robot: RobotConfig, dyn: TaskSpaceDynamics, tmp_path: Path) -> None:
    t = np.arange(0.0, 13.0 + 1e-9, 0.02)            # 3¼ periods: ends at full speed
    z = -1.19 + 0.05 * (1.0 - np.cos(2.0 * np.pi * t / 4.0))
    path = tmp_path / "moving.csv"
    path.write_text("t,x,y,z,rx,ry,rz\n" + "".join(f"{a:.2f},0,0,{b:.6f},0,0,0\n"
                                                   for a, b in zip(t, z, strict=True)))
    traj = make_trajectory(path, robot.home_pose, robot)
    speed = 0.05 * 2.0 * np.pi / 4.0 * np.sin(2.0 * np.pi * 12.99 / 4.0)  # row 12.98 → 13
    with pytest.raises(TrajectoryError) as info:
        check_trajectory(traj, robot, dyn)
    msg = str(info.value)
    assert "wrench infeasible" in msg and "the file ends while moving" in msg
    assert f"({speed:.3f} m/s between its rows at t = 12.98 → 13 s)" in msg
    assert "add rows after the last one that slow the motion to rest over at least" in msg
    # the same motion brought to rest at its end passes
    rest = tmp_path / "rest.csv"
    t2 = np.arange(0.0, 12.0 + 1e-9, 0.02)
    z2 = -1.19 + 0.05 * (1.0 - np.cos(2.0 * np.pi * t2 / 4.0))
    rest.write_text("t,x,y,z,rx,ry,rz\n" + "".join(f"{a:.2f},0,0,{b:.6f},0,0,0\n"
                                                   for a, b in zip(t2, z2, strict=True)))
    check_trajectory(make_trajectory(rest, robot.home_pose, robot), robot, dyn)


def test_a_csv_in_degrees_is_refused_by_the_workspace_naming_axis_value_and_limit(
        robot: RobotConfig, dyn: TaskSpaceDynamics, tmp_path: Path) -> None:
    path = tmp_path / "degrees.csv"
    path.write_text("t,x,y,z,rx,ry,rz\n0,0,0,-1.19,0,0,0\n1,0,0,-1.19,0,0,20\n"
                    "2,0,0,-1.19,0,0,20\n")
    with pytest.raises(TrajectoryError) as info:
        check_trajectory(make_trajectory(path, robot.home_pose, robot), robot, dyn)
    msg = str(info.value)
    assert "wrench" not in msg
    assert ("its row at t = 1 s leaves the workspace: |rz| = 20 rad (1145.92°) exceeds "
            "workspace.angle_max[2] = 0.45 rad (25.78°)") in msg
    assert "degrees" in msg


# -- the CLI --------------------------------------------------------------------------------

def test_cli_checks_and_exports(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                robot: RobotConfig) -> None:
    import json

    from cdrpr.tools.cli import main

    out_csv = tmp_path / "wave.csv"
    assert main(["trajectory", "wave", "--duration", "12", "--export", str(out_csv)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["check"] == "ok" and summary["duration_s"] is None
    assert summary["range"]["x"] == [0.0, 0.0]
    # the export is a valid trajectory file holding the reference's poses
    exported = load_csv_trajectory(out_csv)
    assert exported.duration == pytest.approx(12.0)
    wave = make_trajectory("wave", robot.home_pose, robot)
    for t in (0.0, 2.5, 7.05, 12.0):
        np.testing.assert_allclose(exported.sample(t)[0], wave.sample(t)[0], atol=1e-8)
    # twelve seconds of the endless wave end mid-motion: the file's clamped end stops it within
    # one row, a deceleration the tensions cannot give, and the check names the last row's time
    assert main(["trajectory", str(out_csv)]) == 2
    err = capsys.readouterr().err
    assert "refused at t = 11.990 s: wrench infeasible" in err
    assert "the file ends while moving" in err
    # the true heave step survives the round trip: its jump is two rows at one time
    step_csv = tmp_path / "hs.csv"
    assert main(["trajectory", "heave-step", "--export", str(step_csv)]) == 0
    capsys.readouterr()
    assert "1,0,0,-1.19,0,0,0\n1,0,0,-1.04,0,0,0\n" in step_csv.read_text()
    assert main(["trajectory", str(step_csv)]) == 0
    assert json.loads(capsys.readouterr().out)["check"] == "ok"
    # a finite motion (ramped in and out) survives the round trip
    heave_csv = tmp_path / "heave.csv"
    assert main(["trajectory", "heave", "--export", str(heave_csv)]) == 0
    capsys.readouterr()
    assert main(["trajectory", str(heave_csv)]) == 0
    capsys.readouterr()
    assert main(["trajectory", "roll", "--start", "0.28", "0", "-1.19", "0", "0", "0"]) == 2
    assert "refused at t = 0.000 s: wrench infeasible" in capsys.readouterr().err
    assert main(["trajectory", "swing"]) == 2
    assert "unknown name" in capsys.readouterr().err
