"""Tension distribution: equality, bounds, infeasible wrenches, broken cables, warm start, rate
limit; the benchmark's qpsolvers methods against the runtime's."""

from __future__ import annotations

import ctypes

import daqp
import numpy as np
import pytest
from cdrpr.config.robot import RobotConfig
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.feasibility import is_wrench_feasible
from cdrpr.controller.model import RobotModel
from cdrpr.controller.tension import METHODS, TensionDistributor
from cdrpr.tools.tension_qpsolvers import QPSOLVERS_METHODS, QpsolversDistributor
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear
from statics import gravity_wrench

HOME = np.array([0.0, 0.0, -1.19, 0.0, 0.0, 0.0])
# The per-cycle methods a loop may use (qpsolvers' are slow: tools/, benchmark only, one test).
FAST = ("auto", "osqp", "daqp-direct", "closed-form")


def _structure(model: RobotModel, pose: np.ndarray) -> np.ndarray:
    return model.structure_matrix(model.cable_state(pose))


def _exact_optimum(at: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   ref: np.ndarray) -> np.ndarray | None:
    """min ‖u − ref‖ s.t. Aᵀu = w (hard), lo ≤ u ≤ hi by daqp's active set; None if
    infeasible."""
    n = at.shape[1]
    sense = np.concatenate([np.zeros(n), np.full(6, 5)]).astype(ctypes.c_int)
    x, _, flag, _ = daqp.solve(2.0 * np.eye(n), -2.0 * ref, np.array(at),
                               np.concatenate([hi, w]), np.concatenate([lo, w]), sense)
    return np.array(x) if flag == 1 else None


pose_st = st.tuples(
    st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-1.3, -0.75),
    st.floats(-0.35, 0.35), st.floats(-0.35, 0.35), st.floats(-0.35, 0.35),
).map(np.array)
# The static wrench plus an excursion up to about twice the weight: some feasible, some not.
wrench_st = st.tuples(*[st.floats(-1.0, 1.0)] * 6).map(np.array)


@pytest.fixture(scope="module")
def distributors(robot: RobotConfig) -> dict[str, TensionDistributor]:
    return {m: TensionDistributor(robot, method=m) for m in FAST}


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pose=pose_st, excursion=wrench_st, scale=st.sampled_from([0.05, 0.5, 2.0]))
def test_property_equality_bounds_and_flag(robot: RobotConfig, model: RobotModel,
                                           distributors: dict[str, TensionDistributor],
                                           pose: np.ndarray, excursion: np.ndarray,
                                           scale: float) -> None:
    at = _structure(model, pose)
    w = gravity_wrench(model, pose) + scale * excursion * np.array([160, 160, 160, 25, 25, 25])
    feasible = is_wrench_feasible(at, w, robot.tension_min, robot.tension_max)
    lo, hi = robot.tension_min, robot.tension_max
    exact = _exact_optimum(at, w, np.array(lo), np.array(hi), 0.5 * (lo + hi))
    for name, dist in distributors.items():
        dist.reset()
        d = dist.solve(at, w)
        assert np.all(d.tensions >= lo) and np.all(d.tensions <= hi), name   # never outside
        rel = np.linalg.norm(at @ d.tensions - w) / np.linalg.norm(w)
        assert d.wrench_error == pytest.approx(np.linalg.norm(at @ d.tensions - w), abs=1e-9)
        if feasible and name != "closed-form":
            assert d.feasible, (name, d.status, rel)
            assert rel <= 1e-6, name
            if exact is not None:   # the QP's optimum: closest to the reference
                # as close as the reference solver's, squared, within 1e-6 N² — with Hessian 2I
                # that bounds |u − u*| by 1e-3 N when the oracle is exact; compared by value,
                # since daqp's own active set now and then stops a hair short of the optimum
                # (pose (0.16, 0.16, −0.785, 0.16, 0, 0): ours 1.9e-4 N² closer, 0.013 N away)
                ref = 0.5 * (lo + hi)
                gap = np.sum((d.tensions - ref) ** 2) - np.sum((exact - ref) ** 2)
                assert gap <= 1e-6, (name, gap)
        if d.feasible:
            assert rel <= 1e-6, name
        if not feasible:
            assert not d.feasible, name


def test_infeasible_gets_minimum_error_tensions(robot: RobotConfig, model: RobotModel,
                                                distributors: dict[str, TensionDistributor]
                                                ) -> None:
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(60):
        pose = np.array([*rng.uniform(-0.2, 0.2, 2), rng.uniform(-1.3, -0.8),
                         *rng.uniform(-0.3, 0.3, 3)])
        at = _structure(model, pose)
        w = gravity_wrench(model, pose) + rng.normal(0, 1, 6) * [300, 300, 300, 40, 40, 40]
        if is_wrench_feasible(at, w, robot.tension_min, robot.tension_max):
            continue
        best = lsq_linear(at, w, bounds=(robot.tension_min, robot.tension_max),
                          method="bvls", tol=1e-12)
        best_err = float(np.linalg.norm(at @ best.x - w))
        for name in ("auto", "osqp", "daqp-direct"):
            d = distributors[name].solve(at, w)
            assert not d.feasible, name
            assert d.wrench_error >= best_err - 1e-6
            assert d.wrench_error <= best_err * (1 + 1e-3) + 1e-3, (name, d.wrench_error,
                                                                     best_err)
            assert np.all(d.tensions >= robot.tension_min)
            assert np.all(d.tensions <= robot.tension_max)
        checked += 1
    assert checked >= 20


def test_qpsolvers_methods_agree(robot: RobotConfig, model: RobotModel) -> None:
    pose = np.array([0.1, -0.05, -1.0, 0.1, -0.1, 0.2])
    at = _structure(model, pose)
    w = TaskSpaceDynamics(robot).required_wrench(pose, np.full(6, 0.1), np.full(6, 0.5))
    ref = TensionDistributor(robot, method="osqp").solve(at, w)
    for m in QPSOLVERS_METHODS:
        d = QpsolversDistributor(robot, method=m).solve(at, w)
        assert d.feasible
        np.testing.assert_allclose(d.tensions, ref.tensions, atol=1e-5, err_msg=m)
        with pytest.raises(ValueError, match=f"method: must be one of .*got '{m}'"):
            TensionDistributor(robot, method=m)     # the runtime has no qpsolvers path


@pytest.mark.parametrize("method", FAST)
def test_broken_cable_excluded(robot: RobotConfig, model: RobotModel, method: str) -> None:
    pose = np.array([0.05, -0.03, -1.1, 0.05, -0.02, 0.1])
    at = _structure(model, pose)
    dist = TensionDistributor(robot, method=method)
    active = np.ones(8, dtype=bool)
    active[2] = False
    dist.set_active(active)
    lo = np.where(active, robot.tension_min, 0.0)
    hi = np.where(active, robot.tension_max, 0.0)
    # Feasible by construction with cable 3 slack: the equality holds without it.
    w = at @ np.where(active, np.array([30, 25, 0, 40, 35, 20, 45, 30.0]), 0.0)
    d = dist.solve(at, w)
    assert d.tensions[2] == 0.0
    assert d.feasible, d.status
    assert np.linalg.norm(at @ d.tensions - w) <= 1e-6 * np.linalg.norm(w)
    assert np.all(d.tensions >= lo) and np.all(d.tensions <= hi)
    # Holding still with one cable lost is infeasible on this rig (the remaining seven
    # cannot balance the weight within [5, 120] N): flagged, minimum error, cable 3 at 0.
    w = gravity_wrench(model, pose)
    assert not is_wrench_feasible(at, w, lo, hi)
    d = dist.solve(at, w)
    best = lsq_linear(at[:, active], w, bounds=(lo[active], hi[active]), method="bvls")
    best_err = float(np.linalg.norm(at[:, active] @ best.x - w))
    assert d.tensions[2] == 0.0 and not d.feasible
    assert np.all(d.tensions >= lo) and np.all(d.tensions <= hi)
    if method != "closed-form":
        assert d.wrench_error <= best_err * (1 + 1e-3) + 1e-3
    with pytest.raises(ValueError, match="at least 6"):
        dist.set_active(np.array([True] * 5 + [False] * 3))
    with pytest.raises(ValueError, match="bool array"):
        dist.set_active(np.ones(8))


def test_warm_start_fewer_iterations_than_cold(robot: RobotConfig, model: RobotModel) -> None:
    dyn = TaskSpaceDynamics(robot)
    t = np.arange(0.0, 2.0, 0.005)
    cases = []
    for tk in t:
        pose = np.array([0.1 * np.sin(1.2 * tk), 0.0, -1.1 + 0.05 * np.sin(2 * tk),
                         0.15 * np.sin(1.5 * tk), 0.0, 0.1 * np.cos(tk)])
        rate = np.array([0.12 * np.cos(1.2 * tk), 0, 0.1 * np.cos(2 * tk),
                         0.225 * np.cos(1.5 * tk), 0, -0.1 * np.sin(tk)])
        acc = np.array([-0.144 * np.sin(1.2 * tk), 0, -0.2 * np.sin(2 * tk),
                        -0.3375 * np.sin(1.5 * tk), 0, -0.1 * np.cos(tk)])
        cases.append((_structure(model, pose), dyn.required_wrench(pose, rate, acc)))
    totals = {}
    for warm in (True, False):
        dist = TensionDistributor(robot, method="osqp")   # OSQP set up warm-started
        dist._osqp.update_settings(warm_starting=warm)
        results = [dist.solve(at, w) for at, w in cases]
        assert all(r.feasible for r in results)
        totals[warm] = sum(r.iterations for r in results)
    assert totals[True] < 0.8 * totals[False]


def test_rate_limit(robot: RobotConfig, model: RobotModel) -> None:
    at = _structure(model, HOME)
    w = gravity_wrench(model, HOME)
    dist = TensionDistributor(robot, method="auto", rate_limit_n=2.0)
    start = np.full(8, 30.0)
    dist.reset(start)
    prev = start
    flagged = 0
    for _ in range(40):
        d = dist.solve(at, w)
        assert np.abs(d.tensions - prev).max() <= 2.0 + 1e-9
        prev = d.tensions
        flagged += not d.feasible
    assert d.feasible                       # it gets there
    np.testing.assert_allclose(at @ d.tensions, w, atol=1e-6 * np.linalg.norm(w))
    # A jump in the wrench the limit cannot follow: bounded, flagged, minimum error.
    d = dist.solve(at, w + np.array([0, 0, 150.0, 0, 0, 0]))
    assert not d.feasible and d.wrench_error > 1.0
    assert np.abs(d.tensions - prev).max() <= 2.0 + 1e-9


def test_previous_reference_is_stationary(robot: RobotConfig, model: RobotModel) -> None:
    pose = np.array([0.05, 0.02, -1.1, 0.05, 0.0, -0.1])
    at = _structure(model, pose)
    w = gravity_wrench(model, pose)
    dist = TensionDistributor(robot, method="auto", reference="previous")
    first = dist.solve(at, w).tensions
    second = dist.solve(at, w).tensions
    np.testing.assert_allclose(second, first, atol=1e-9)
    mid = TensionDistributor(robot, method="auto").solve(at, w).tensions
    np.testing.assert_allclose(first, mid, atol=1e-9)   # the first cycle starts from mid-range


def test_is_wrench_feasible(robot: RobotConfig, model: RobotModel) -> None:
    at = _structure(model, HOME)
    assert is_wrench_feasible(at, gravity_wrench(model, HOME), robot.tension_min,
                              robot.tension_max)
    assert not is_wrench_feasible(at, np.array([0, 0, -50.0, 0, 0, 0]), robot.tension_min,
                                  robot.tension_max)   # cables cannot push down
    assert not is_wrench_feasible(at, np.array([0, 0, 5000.0, 0, 0, 0]), robot.tension_min,
                                  robot.tension_max)


def test_bad_inputs_named(robot: RobotConfig) -> None:
    with pytest.raises(ValueError, match="method"):
        TensionDistributor(robot, method="simplex")
    with pytest.raises(ValueError, match="reference"):
        TensionDistributor(robot, reference="max")
    with pytest.raises(ValueError, match="rate_limit_n"):
        TensionDistributor(robot, rate_limit_n=-1.0)
    dist = TensionDistributor(robot)
    with pytest.raises(ValueError, match="structure_matrix"):
        dist.solve(np.zeros((6, 7)), np.zeros(6))
    with pytest.raises(ValueError, match="wrench"):
        dist.solve(np.zeros((6, 8)), np.zeros(5))
    bad = np.zeros(6)
    bad[2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        dist.solve(np.ones((6, 8)), bad)
    assert set(FAST) <= set(METHODS)


def test_solve_inside_is_solves_common_cycle(robot: RobotConfig, model: RobotModel) -> None:
    """The loop's fast path gives `solve`'s tensions to the bit where the unconstrained optimum
    lies within the bounds, and None (leaving `solve` to answer) where it does not."""
    pose = HOME + np.array([0.05, -0.03, 0.04, 0.05, -0.04, 0.1])
    at = _structure(model, pose)
    w = gravity_wrench(model, pose)
    fast, full = TensionDistributor(robot), TensionDistributor(robot)
    u = fast.solve_inside(at, w)
    d = full.solve(at, w)
    assert u is not None and d.feasible
    assert u.tobytes() == d.tensions.tobytes()
    assert fast.previous is not None and fast.previous.tobytes() == full.previous.tobytes()
    big = w + np.array([0.0, 0.0, -900.0, 0.0, 0.0, 0.0])     # far beyond u_max: saturated
    assert fast.solve_inside(at, big) is None
    assert not full.solve(at, big).feasible
    assert TensionDistributor(robot, method="osqp").solve_inside(at, w) is None
