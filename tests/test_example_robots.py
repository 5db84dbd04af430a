"""The shipped example robots (m = 6, 12 and an 8-cable crane with distinct anchors), and the
configuration of any m: IK/FK round trip, the distribution along each robot's tour, the plant
at rest, the wrong counts named, the two platform forms."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from cdrpr.config import config_path, schema
from cdrpr.config.robot import parse_robot_config
from cdrpr.config.schema import ConfigError
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.fk import ForwardKinematics
from cdrpr.controller.kinematics import rotation
from cdrpr.controller.model import RobotModel
from cdrpr.controller.smc import SlidingModeController
from cdrpr.controller.stretch import CableStretch, _geometric_into
from cdrpr.controller.tension import TensionDistributor, redundancy_note
from cdrpr.controller.trajectory import check_trajectory, make_trajectory
from cdrpr.controller.velocity import VelocityEstimator
from cdrpr.controller.winch import WinchTorques
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.sim.plant import Plant
from cdrpr.tools.config_loader import load_config
from statics import gravity_wrench

# (file, cable count, its tour)
ROBOTS = [("six_cable.yaml", 6, "six-cable-tour.csv"),
          ("twelve_cable.yaml", 12, "twelve-cable-tour.csv"),
          ("crane_8.yaml", 8, "crane-8-tour.csv")]
FILES = [r[0] for r in ROBOTS]


@pytest.fixture(scope="module", params=ROBOTS, ids=FILES)
def example(request):
    name, m, tour = request.param
    return load_config(config_path(name)), m, tour


def test_each_example_loads_with_m_cables_and_devices_that_fit(example) -> None:
    cfg, m, _ = example
    robot = cfg.robot
    assert robot.n_cables == m and robot.cable_points.shape == (m, 3)
    for per_cable in (robot.tension_min, robot.tension_max, robot.metres_per_count,
                      robot.length_at_zero, robot.cable_stiffness):
        assert per_cable.shape == (m,)
    network = canopen_config_of(cfg.raw, cfg.path.parent)
    assert all(len(role.nodes) == m for role in network.roles.values())
    # the emulated drives and load cells cover the cables' range
    assert cfg.emulator.winch.torque_limit >= robot.drum_radius * robot.tension_max.max()
    assert cfg.emulator.tension_sensor.full_scale >= robot.tension_max.max()


def test_ik_fk_round_trip_cold(example) -> None:
    """Cold FK (no guess) of the IK lengths at random poses of the workspace: ≤ 1e-8 m."""
    robot = example[0].robot
    model = RobotModel(robot)
    fk = ForwardKinematics(model)
    rng = np.random.default_rng(11)
    lo = np.concatenate([robot.position_min, -robot.angle_max])
    hi = np.concatenate([robot.position_max, robot.angle_max])
    for _ in range(40):
        pose = rng.uniform(lo, hi)
        result = fk.solve(model.lengths(pose))
        assert result.converged
        assert np.max(np.abs(result.pose[:3] - pose[:3])) <= 1e-8
        r = rotation(*result.pose[3:]) @ rotation(*pose[3:]).T
        assert np.max(np.abs(r - np.eye(3))) <= 1e-8


def test_distribution_feasible_along_the_tour(example) -> None:
    """The robot's tour (sway, surge, heave and yaw together, at rest at both ends) passes the
    start check, and the controller's distribution meets the wrench within the limits."""
    cfg, _, tour = example
    robot = cfg.robot
    traj = make_trajectory(config_path(f"trajectories/{tour}"), robot.home_pose, robot)
    dynamics = TaskSpaceDynamics(robot)
    check_trajectory(traj, robot, dynamics)
    model = RobotModel(robot)
    dist = TensionDistributor(robot)
    times = np.arange(0.0, traj.duration, 0.05)
    pos, vel, acc = traj.sample_many(times)
    for k in range(times.size):
        at = RobotModel.structure_matrix(model.cable_state(pos[k]))
        w = dynamics.required_wrench(pos[k], vel[k], acc[k])
        out = dist.solve(at, w)
        assert out.feasible, f"t = {times[k]:.2f} s"
        assert np.all(out.tensions >= robot.tension_min - 1e-9)
        assert np.all(out.tensions <= robot.tension_max + 1e-9)
        np.testing.assert_allclose(at @ out.tensions, w, atol=1e-6 * max(1.0, np.abs(w).max()))


def test_plant_at_rest_holds(example) -> None:
    """At home under the static torques the emulated robot stays put (1 s of physics)."""
    cfg, m, _ = example
    plant = Plant(cfg.robot, cfg.emulator)
    start = plant.truth()
    hold = plant.static_torques(cfg.robot.home_pose)
    plant.set_drive_inputs(hold, np.ones(m, dtype=bool))
    plant.step(2000)
    now = plant.truth()
    assert np.max(np.abs(now.pose[:3] - start.pose[:3])) < 1e-6
    assert np.max(np.abs(now.pose[3:] - start.pose[3:])) < 1e-6
    np.testing.assert_allclose(now.tensions, start.tensions, rtol=1e-5)
    assert np.all(now.tensions >= cfg.robot.tension_min - 1e-6)
    assert plant.max_eigen_step < 2.0


def test_six_cables_have_no_redundancy_and_still_distribute() -> None:
    robot = load_config(config_path("six_cable.yaml")).robot
    assert robot.redundancy == 0 and "no redundancy" in redundancy_note(6)
    assert redundancy_note(8) is None
    model = RobotModel(robot)
    at = RobotModel.structure_matrix(model.cable_state(robot.home_pose))
    w = gravity_wrench(model, np.asarray(robot.home_pose, dtype=float))
    out = TensionDistributor(robot).solve(at, w)
    assert out.feasible
    np.testing.assert_allclose(out.tensions, np.linalg.solve(at, w), rtol=1e-9)


def test_ta_only_where_cables_pair_at_corners() -> None:
    for name in ("twelve_cable.yaml", "crane_8.yaml"):
        model = RobotModel(load_config(config_path(name)).robot)
        with pytest.raises(ConfigError, match=r"fk method 'ta'.*use 'direct'"):
            ForwardKinematics(model, "ta")
    six = RobotModel(load_config(config_path("six_cable.yaml")).robot)   # 3 corners, 2 each
    pose = np.array([0.05, -0.03, -0.95, 0.02, -0.03, 0.04])
    result = ForwardKinematics(six, "ta").solve(six.lengths(pose))
    assert result.converged and np.max(np.abs(result.pose - pose)) < 1e-8


# ---------------------------------------------------------------- any m by configuration

def _prototype() -> dict:
    return copy.deepcopy(schema.load_yaml(config_path("prototype.yaml")))


def test_the_two_platform_forms_describe_the_same_robot() -> None:
    paper = parse_robot_config(_prototype())
    doc = _prototype()
    robot = doc["robot"]
    robot["platform_points"] = [robot["platform_points"][c - 1] for c in robot.pop("cable_corners")]
    per_cable = parse_robot_config(doc)
    assert per_cable.cable_corners == paper.cable_corners
    np.testing.assert_array_equal(per_cable.platform_points, paper.platform_points)
    np.testing.assert_array_equal(per_cable.cable_points, paper.cable_points)
    assert per_cable.pairs_at_corners


@pytest.mark.parametrize(("mutate", "needle"), [
    (lambda r, d: r["platform_points"].pop(),
     "robot.platform_points: must have 8 entries (one per cable of robot.base_anchors), got 7"),
    (lambda r, d: d["encoder"].__setitem__("metres_per_count", [1e-5] * 9),
     "encoder.metres_per_count: must have 8 entries (one per cable of robot.base_anchors; "
     "or one value for all), got 9"),
    (lambda r, d: d["cables"].__setitem__("tension_max", [4000.0] * 7),
     "cables.tension_max: must have 8 entries"),
    (lambda r, d: r.__setitem__("base_anchors", r["base_anchors"][:5]),
     "robot.base_anchors: 5 cables cannot hold a 6-DOF platform"),
    (lambda r, d: r.__setitem__("base_anchors",
                                [[float(i), 0.0, 5.0] for i in range(17)]),
     "robot.base_anchors: at most 16 cables, got 17"),
    (lambda r, d: r.__setitem__("inertia", [[1.0, 0.2, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
     "robot.inertia: must be symmetric"),
])
def test_a_wrong_count_names_the_key_and_both_counts(mutate, needle) -> None:
    doc = schema.load_yaml(config_path("crane_8.yaml"))
    mutate(doc["robot"], doc)
    with pytest.raises(ConfigError) as err:
        parse_robot_config(doc)
    assert needle in str(err.value)


def test_wrong_counts_elsewhere_are_named_on_load(tmp_path: Path) -> None:
    """The emulator's and the CANopen network's per-cable lists count against m too."""
    doc = schema.load_yaml(config_path("twelve_cable.yaml"))
    doc["emulator"]["tension_sensor"]["offset"] = [0.0] * 8
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=r"emulator.tension_sensor.offset: must have 12 "
                                          r"entries .*got 8"):
        load_config(path)
    doc = schema.load_yaml(config_path("twelve_cable.yaml"))
    doc["canopen"]["devices"]["encoder"]["nodes"] = doc["canopen"]["devices"]["encoder"][
        "nodes"][:11]
    with pytest.raises(ConfigError, match=r"canopen.devices.encoder.nodes: must have 12 "
                                          r"entries .*got 11"):
        canopen_config_of(doc, config_path("twelve_cable.yaml").parent)


def test_cli_exit_2_with_one_line_naming_the_key(tmp_path: Path) -> None:
    doc = schema.load_yaml(config_path("crane_8.yaml"))
    doc["robot"]["platform_points"].pop()
    path = tmp_path / "seven_points.yaml"
    path.write_text(yaml.safe_dump(doc))
    proc = subprocess.run([sys.executable, "-m", "cdrpr.tools.cli", "ik", "--config", str(path),
                           "--pose", "0", "0", "2", "0", "0", "0"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "robot.platform_points: must have 8 entries" in lines[0]
    assert "got 7" in lines[0]


def test_controller_tracks_the_tour_on_the_emulated_plant(example) -> None:
    """The controller's numerics on the emulated physics, without the bus (the run over the
    bus is the test below): encoder counts and load-cell readings of the plant →
    stretch compensation → warm FK → rate → SMC → distribution → winch torques → the plant,
    once a period. True-pose RMS within the issue's 5 mm and 0.2°, tensions within limits."""
    cfg, m, tour = example
    robot = cfg.robot
    dt = cfg.loop.period_s
    model = RobotModel(robot)
    plant = Plant(robot, cfg.emulator)
    steps = cfg.emulator.steps_per_cycle(cfg.loop.rate_hz)
    fk, vel = ForwardKinematics(model), VelocityEstimator(model, dt)
    smc = SlidingModeController(robot, cfg.control.gains_for(cfg.control.preset, tour), dt,
                                disturbance_estimate=cfg.control.disturbance_estimate)
    dist = TensionDistributor(robot, **cfg.control.distribution.distributor_kwargs())
    stretch = CableStretch(robot.cable_stiffness, max_deviation_n=robot.stretch_max_deviation_n)
    winch = WinchTorques(robot, dt)
    home = np.array(robot.home_pose, dtype=float)
    traj = make_trajectory(config_path(f"trajectories/{tour}"), home, robot)
    smc.reset(home)
    vel.reset(home)
    on, fresh = np.ones(m, dtype=bool), np.ones(m, dtype=bool)
    tensions, lengths = np.empty(m), np.empty(m)
    u = plant.static_tensions(home)
    xd, vd, ad = np.empty(6), np.empty(6), np.empty(6)
    pose = home.copy()
    pos_err, ang_err, commanded = [], [], []
    for k in range(round(traj.duration / dt)):
        drum = robot.length_at_zero + plant.encoder_counts() * robot.metres_per_count
        _geometric_into(drum, plant.measured_tensions(), fresh, u, stretch.compliance,
                        stretch.max_deviation_n, tensions, lengths)
        found = fk.solve(lengths, pose)
        assert found.converged
        pose = found.pose.copy()
        rate = vel.update(pose, lengths)
        traj.sample_into(k * dt, xd, vd, ad)
        at = RobotModel.structure_matrix(model.cable_state(pose))
        u = dist.solve(at, smc.update(xd, vd, ad, pose, rate)).tensions.copy()
        commanded.append(u)
        winch.update_reference(at, xd, vd)
        plant.set_drive_inputs(u * robot.drum_radius + winch.feedforward, on)
        plant.step(steps)
        if (k + 1) * dt >= 1.0:   # the first second is not judged (as the run report)
            true = plant.truth().pose
            traj.sample_into((k + 1) * dt, xd, vd, ad)
            pos_err.append(np.linalg.norm(true[:3] - xd[:3]))
            r = rotation(*true[3:]) @ rotation(*xd[3:]).T
            ang_err.append(np.arccos(min(1.0, 0.5 * (np.trace(r) - 1.0))))
    assert np.sqrt(np.mean(np.square(pos_err))) <= 5e-3
    assert np.degrees(np.sqrt(np.mean(np.square(ang_err)))) <= 0.2
    commanded = np.array(commanded)
    assert np.all(commanded >= robot.tension_min - 1e-9)
    assert np.all(commanded <= robot.tension_max + 1e-9)


@pytest.mark.parametrize(("name", "tour"), [(n, t) for n, _, t in ROBOTS if n != "crane_8.yaml"])
def test_the_emulated_run_over_the_bus_tracks_the_tour(name: str, tour: str, tmp_path: Path
                                                       ) -> None:
    """`cdrpr run --emulate --lockstep` of the m = 6 and 12 robots: the emulated prototype's
    3m CANopen nodes from the robot's own `canopen:` section, commissioned, on the PDOs; the
    tour completes with true-pose RMS within 5 mm and 0.2°, every commanded tension within
    the limits."""
    from cdrpr.tools import cli

    report = tmp_path / "report.json"
    code = cli.main(["run", "--emulate", "--lockstep", "--no-rerun", "--config",
                     str(config_path(name)), "--trajectory",
                     str(config_path(f"trajectories/{tour}")), "--report", str(report)])
    doc = json.loads(report.read_text())
    assert code == 0 and doc["exit"] == "completed", doc["events"]
    assert doc["tracking"]["rms_position_mm"] <= 5.0
    assert doc["tracking"]["rms_angle_deg"] <= 0.2
    t = doc["tension"]
    assert t["limit_min_n"] - 1e-9 <= t["min_n"] <= t["max_n"] <= t["limit_max_n"] + 1e-9
    assert doc["frames"]["errors"] == dict.fromkeys(doc["frames"]["errors"], 0)


def test_the_run_report_says_when_there_is_no_redundancy() -> None:
    from cdrpr.controller.loop import RunRecord
    from cdrpr.tools.report import build_report

    def warnings(m: int) -> list[str]:
        return build_report(record=RunRecord.allocate(0, m), truth=None, trajectory="hold",
                            duration_s=0.0, rate_hz=200.0, settling_s=1.0,
                            tension_min=np.full(m, 5.0), tension_max=np.full(m, 300.0),
                            timing={}, events=[], exit="completed")["warnings"]

    assert any("no redundancy" in w for w in warnings(6))
    assert not any("no redundancy" in w for w in warnings(8))
