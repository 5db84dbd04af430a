"""Forward kinematics: IK→FK round trips (warm, cold, every method), the paper's Table 3,
quantisation against the Jacobian's bound, failures (inconsistent, NaN, no convergence), the
mirror branch, another rig."""

from __future__ import annotations

import math

import numpy as np
import pytest
from cdrpr.config.robot import parse_robot_config
from cdrpr.controller.fk import METHODS, ForwardKinematics
from cdrpr.controller.fk_direct import DirectLM
from cdrpr.controller.fk_tetrahedron import Tetrahedron
from cdrpr.controller.kinematics import rotation
from cdrpr.controller.model import RobotModel

ANGLE = math.radians(20.0)

# Table 3 of the paper (m), one row per direction, cables 1..8.
TABLE3 = {
    "swaying": [1.317, 1.279, 1.274, 1.423, 1.423, 1.274, 1.279, 1.317],
    "surging": [1.379, 1.240, 1.240, 1.379, 1.360, 1.309, 1.309, 1.360],
    "heaving": [1.177, 1.066, 1.066, 1.177, 1.177, 1.066, 1.066, 1.177],
    "pitching": [1.336, 1.251, 1.251, 1.336, 1.401, 1.301, 1.301, 1.401],
    "rolling": [1.371, 1.283, 1.264, 1.367, 1.367, 1.264, 1.283, 1.371],
    "yawing": [1.374, 1.271, 1.275, 1.362, 1.374, 1.271, 1.275, 1.362],
}
# The coordinate each row moves (index into the pose) and its recovered value (docs table).
TABLE3_POSES = {
    "swaying": (0, 0.0910), "surging": (1, 0.0681), "heaving": (2, -0.9432),
    "pitching": (3, 0.1592), "rolling": (4, 0.1190), "yawing": (5, 0.0392),
}


def random_poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.25, 0.25, (n, 2)), rng.uniform(-1.3, -0.7, n),
                            rng.uniform(-ANGLE, ANGLE, (n, 3))])


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    d = np.abs(np.asarray(a) - np.asarray(b))
    return float(d[:3].max()), float(d[3:].max())


@pytest.fixture(scope="module", params=METHODS)
def fk(request, model) -> ForwardKinematics:
    return ForwardKinematics(model, request.param)


# ---------------------------------------------------------------- round trips

def test_round_trip_cold_and_warm_1000_poses(fk, model) -> None:
    rng = np.random.default_rng(11)
    poses = random_poses(1000, seed=5)
    worst = [0.0, 0.0, 0.0, 0.0]
    for pose in poses:
        lengths = model.lengths(pose)
        cold = fk.solve(lengths)
        assert cold.converged, cold.failure
        guess = pose + np.concatenate([rng.uniform(-0.01, 0.01, 3),
                                       rng.uniform(-0.02, 0.02, 3)])
        warm = fk.solve(lengths, guess)
        assert warm.converged, warm.failure
        for k, result in enumerate((cold, warm)):
            dp, da = pose_error(result.pose, pose)
            worst[2 * k] = max(worst[2 * k], dp)
            worst[2 * k + 1] = max(worst[2 * k + 1], da)
            assert result.residual_m < 1e-9
    assert max(worst[0], worst[2]) <= 1e-8, worst
    assert max(worst[1], worst[3]) <= 1e-8, worst


def test_round_trip_along_a_trajectory_warm_from_the_previous_pose(fk, model) -> None:
    t = np.arange(1000) * 0.005
    path = np.column_stack([0.2 * np.sin(0.7 * t), 0.2 * np.sin(0.5 * t + 1),
                            -1.0 + 0.25 * np.sin(0.3 * t), 0.3 * np.sin(0.9 * t),
                            0.3 * np.sin(0.8 * t + 0.5), 0.3 * np.sin(0.6 * t + 2)])
    guess = path[0]
    for pose in path:
        result = fk.solve(model.lengths(pose), guess)
        assert result.converged, result.failure
        assert result.iterations <= 3
        dp, da = pose_error(result.pose, pose)
        assert dp <= 1e-8 and da <= 1e-8
        guess = result.pose


def test_solver_lengths_match_the_model(model) -> None:
    fk = ForwardKinematics(model)
    for pose in random_poses(20, seed=2):
        np.testing.assert_allclose(fk.lengths(pose), model.lengths(pose), atol=1e-14)


# ---------------------------------------------------------------- Table 3

@pytest.mark.parametrize("direction", list(TABLE3))
def test_table3_rows_give_poses_whose_ik_reproduces_them(fk, model, direction) -> None:
    lengths = np.array(TABLE3[direction])
    result = fk.solve(lengths)
    assert result.converged, result.failure
    assert np.abs(model.lengths(result.pose) - lengths).max() <= 1e-3
    axis, value = TABLE3_POSES[direction]
    assert abs(result.pose[axis] - value) < 1e-4
    # the other coordinates stay at the home pose (within the 1 mm rounding's effect)
    others = [k for k in range(6) if k != axis and k != 2]
    assert np.abs(result.pose[others]).max() < 2e-3


# ---------------------------------------------------------------- quantisation

def test_quantised_lengths_stay_within_the_jacobian_bound(fk, model) -> None:
    """‖δX‖ ≤ ‖J⁺‖₂·‖δL‖₂ (first order: δX = J⁺δL, the least-squares pose of the
    perturbed lengths), per block for position and angles; δL ≤ q/2 per cable."""
    q = float(np.max(model.config.metres_per_count))
    for pose in random_poses(200, seed=9):
        exact = model.lengths(pose)
        lengths = np.round(exact / q) * q
        d_len = lengths - exact
        assert np.abs(d_len).max() <= q / 2 + 1e-15
        result = fk.solve(lengths, pose)
        assert result.converged, result.failure
        d_pose = result.pose - pose
        pinv = np.linalg.pinv(model.pose_jacobian(pose))
        for rows in (slice(0, 3), slice(3, 6)):
            bound = np.linalg.norm(pinv[rows], 2) * np.linalg.norm(d_len)
            assert np.linalg.norm(d_pose[rows]) <= bound * (1 + 1e-3) + 1e-12
        # and it is the least-squares answer, not merely inside the bound
        assert np.linalg.norm(d_pose - pinv @ d_len) <= 1e-3 * np.linalg.norm(d_pose) + 1e-10


def test_noise_within_the_tolerance_is_accepted(fk, model) -> None:
    rng = np.random.default_rng(4)
    for pose in random_poses(50, seed=13):
        lengths = np.round(model.lengths(pose) / 1e-4) * 1e-4 + rng.normal(0, 3e-4, 8)
        result = fk.solve(lengths, pose)
        assert result.converged, result.failure
        assert result.residual_m < fk.residual_limit_m


# ---------------------------------------------------------------- failures

def test_one_cable_5cm_long_is_reported_inconsistent(fk, model) -> None:
    for pose in random_poses(6, seed=21):
        for cable in range(8):
            lengths = model.lengths(pose)
            lengths[cable] += 0.05
            for guess in (pose, None):
                result = fk.solve(lengths, guess)
                assert not result.converged
                assert result.failure.startswith("inconsistent lengths"), result.failure
                assert np.all(np.isnan(result.pose))
                assert result.residual_m > fk.residual_limit_m


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_lengths_fail_with_a_reason(fk, model, robot, bad) -> None:
    lengths = model.lengths(robot.home_pose)
    lengths[3] = bad
    for guess in (robot.home_pose, None):
        result = fk.solve(lengths, guess)
        assert not result.converged
        assert result.failure == "nan input: non-finite length of cable(s) [4]"
        assert np.all(np.isnan(result.pose))


def test_non_positive_length_fails(fk, model, robot) -> None:
    lengths = model.lengths(robot.home_pose)
    lengths[0] = 0.0
    result = fk.solve(lengths, robot.home_pose)
    assert not result.converged and "non-positive length of cable(s) [1]" == result.failure


def test_non_convergence_is_reported(model, robot) -> None:
    fk = ForwardKinematics(model, max_iterations=1)
    pose = np.array([0.2, -0.2, -0.8, 0.3, -0.3, 0.3])
    result = fk.solve(model.lengths(pose), robot.home_pose)
    assert not result.converged
    assert result.failure.startswith("no convergence"), result.failure
    assert np.all(np.isnan(result.pose))


def test_a_nan_guess_falls_back_to_the_cold_start(fk, model) -> None:
    pose = random_poses(1, seed=3)[0]
    result = fk.solve(model.lengths(pose), np.full(6, np.nan))
    assert result.converged and max(pose_error(result.pose, pose)) < 1e-8


def test_bad_arguments_raise(model) -> None:
    with pytest.raises(ValueError, match="method: unknown 'newton'"):
        ForwardKinematics(model, "newton")
    with pytest.raises(ValueError, match="tol"):
        ForwardKinematics(model, tol=0.0)
    with pytest.raises(ValueError, match="max_iterations"):
        ForwardKinematics(model, max_iterations=0)
    with pytest.raises(ValueError, match="residual_limit_m"):
        ForwardKinematics(model, residual_limit_m=-1.0)
    with pytest.raises(ValueError, match=r"lengths: expected shape \(8,\)"):
        ForwardKinematics(model).solve(np.ones(7))


# ---------------------------------------------------------------- the mirror branch

def mirror_pose(model: RobotModel, pose: np.ndarray) -> np.ndarray:
    """The pose whose corners are ``pose``'s reflected through the base plane z = 0 (a proper
    motion, the corners being coplanar): identical cable lengths."""
    pts = np.asarray(model.config.platform_points)
    corners = pose[:3] + pts @ rotation(*pose[3:]).T
    corners[:, 2] *= -1.0
    ta = Tetrahedron(model, DirectLM(model.anchors, model.cable_points, tol=1e-10,
                                     max_iterations=10), tol=1e-10, max_iterations=10)
    return np.array(ta.fit(corners))


def test_the_mirror_branch_is_never_returned(fk, model) -> None:
    for pose in random_poses(20, seed=17):
        mirror = mirror_pose(model, pose)
        assert mirror[2] > 0.0
        np.testing.assert_allclose(model.lengths(mirror), model.lengths(pose), atol=1e-12)
        result = fk.solve(model.lengths(pose), mirror)   # a warm start on the wrong branch
        assert result.converged and result.pose[2] < 0.0
        assert max(pose_error(result.pose, pose)) < 1e-8


def test_the_plain_iteration_would_reach_the_mirror(model) -> None:
    """Why the branch check exists: from the mirror, LM alone converges to it."""
    pose = random_poses(1, seed=19)[0]
    mirror = mirror_pose(model, pose)
    lm = DirectLM(model.anchors, model.cable_points, tol=1e-10, max_iterations=20)
    out = lm.run(model.lengths(pose), (mirror + 1e-3).tolist())
    assert out.converged and out.pose[2] > 0.0


# ---------------------------------------------------------------- traces, other rigs

def test_trace_records_every_iteration(fk, model, robot) -> None:
    pose = random_poses(1, seed=23)[0]
    trace: list[dict] = []
    result = fk.solve(model.lengths(pose), robot.home_pose, trace=trace)
    assert result.converged
    stages = {t["stage"] for t in trace}
    assert stages == ({"direct"} if fk.method == "direct" else {"ta", "refine"})
    assert trace[-1]["rms_m"] < 1e-9 < trace[0]["rms_m"]


def test_another_rig_from_its_own_config(doc) -> None:
    """Nothing about the prototype is built in: an irregular rig with other pairings."""
    rng = np.random.default_rng(8)
    angles = np.sort(rng.uniform(0, 2 * np.pi, 8))
    radius = rng.uniform(1.0, 1.4, 8)
    doc["robot"]["base_anchors"] = [[float(r * np.cos(a)), float(r * np.sin(a)),
                                     float(rng.uniform(-0.05, 0.05))]
                                    for r, a in zip(radius, angles, strict=True)]
    doc["robot"]["platform_points"] = [[0.15, 0.2, 0.05], [-0.12, 0.22, 0.08],
                                       [-0.14, -0.2, 0.06], [0.13, -0.18, 0.07]]
    doc["robot"]["cable_corners"] = [1, 2, 2, 3, 3, 4, 4, 1]
    del doc["robot"]["dimensions"]
    model = RobotModel(parse_robot_config(doc))
    for method in METHODS:
        fk = ForwardKinematics(model, method)
        for pose in random_poses(40, seed=29):
            pose[:2] *= 0.5
            lengths = model.lengths(pose)
            for guess in (None, pose + 0.005):
                result = fk.solve(lengths, guess)
                assert result.converged, (method, result.failure)
                assert max(pose_error(result.pose, pose)) < 1e-8
