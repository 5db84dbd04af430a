"""The defects of the paper's printed FK (sections 2.3–2.4), each verified, and that the
corrected method does not have them."""

from __future__ import annotations

import numpy as np
import pytest
from cdrpr.controller.fk import ForwardKinematics
from cdrpr.controller.fk_paper import PrintedTetrahedron
from cdrpr.controller.fk_tetrahedron import Tetrahedron
from cdrpr.controller.kinematics import rotation

EDGES = ((0, 1), (1, 2), (2, 3), (3, 0))
SWAYING = np.array([1.317, 1.279, 1.274, 1.423, 1.423, 1.274, 1.279, 1.317])
GENERAL = np.array([0.1, -0.05, -1.0, 0.1, 0.2, -0.15])


def corners(model, pose: np.ndarray) -> np.ndarray:
    pts = np.asarray(model.config.platform_points)
    return pose[:3] + pts @ rotation(*pose[3:]).T


@pytest.fixture(scope="module")
def fk(model) -> ForwardKinematics:
    return ForwardKinematics(model, "ta")


def tetrahedron(model, fk, pairs=None) -> Tetrahedron:
    return Tetrahedron(model, fk._direct, tol=1e-12, max_iterations=60, pairs=pairs)


@pytest.mark.parametrize("pose", [np.array([0, 0, -1.19, 0, 0, 0]), GENERAL])
def test_eqs_5_and_7_as_printed_put_apexes_2_and_4_off_their_cables(model, pose) -> None:
    lengths = model.lengths(pose)
    true = corners(model, pose)
    lams = np.linalg.norm(true, axis=1)
    err = np.linalg.norm(PrintedTetrahedron(model).apexes(lams, lengths) - true, axis=1)
    assert err[0] < 1e-9 and err[2] < 1e-9           # eqs. (4), (6) are right
    assert err[1] > 0.1 and err[3] > 0.03             # eqs. (5), (7) are not
    fixed = PrintedTetrahedron(model, printed=False).apexes(lams, lengths)
    np.testing.assert_allclose(fixed, true, atol=1e-9)


def test_eq_9_has_no_such_form(model) -> None:
    """f(λ1, λ2) of eq. (8) is not G1λ1² + G2λ2² + G3λ1²λ2² + G4 for any constants."""
    paper = PrintedTetrahedron(model, printed=False)
    lengths = model.lengths(GENERAL)
    lam0 = np.linalg.norm(corners(model, GENERAL), axis=1)
    rows, values = [], []
    for d1 in np.linspace(-0.02, 0.02, 7):
        for d2 in np.linspace(-0.02, 0.02, 7):
            lam = lam0 + np.array([d1, d2, 0, 0])
            rows.append([lam[0] ** 2, lam[1] ** 2, lam[0] ** 2 * lam[1] ** 2, 1.0])
            values.append(paper.edge_residuals(lam, lengths)[0])
    a, v = np.array(rows), np.array(values)
    g = np.linalg.lstsq(a, v, rcond=None)[0]
    assert np.abs(a @ g - v).max() > 1e-4 * np.abs(v).max() + 1e-6


def test_eq_10_centroid_is_biased_by_r_times_mean_p(model) -> None:
    home = np.array([0, 0, -1.19, 0, 0, 0])
    pose, _ = PrintedTetrahedron(model).pose(corners(model, home))
    assert pose[2] == pytest.approx(-1.19 + 0.098, abs=1e-12)      # 98 mm of heave


def test_four_edges_leave_the_system_singular_for_single_axis_motions(model, fk) -> None:
    four, six = tetrahedron(model, fk, EDGES), tetrahedron(model, fk)
    for pose in ([0, 0, -1.19, 0, 0, 0], [0.1, 0, -1.19, 0, 0, 0], [0, 0, -1.0, 0.2, 0, 0]):
        lengths = model.lengths(np.array(pose)).tolist()
        lams = four.lambdas(pose)
        sv4 = np.linalg.svd(four.jacobian(lams, lengths), compute_uv=False)
        sv6 = np.linalg.svd(six.jacobian(lams, lengths), compute_uv=False)
        assert sv4[-1] < 1e-9 and sv6[-1] > 0.5


def test_four_edges_have_spurious_exact_roots(model, fk) -> None:
    """An exact root of the four edge equations whose diagonals are 8 cm off."""
    four, six = tetrahedron(model, fk, EDGES), tetrahedron(model, fk)
    lengths = model.lengths(GENERAL).tolist()
    truth = np.array(four.lambdas(GENERAL))
    lams, ok, _, _ = four.solve_lambdas(lengths, [0.96, 0.80, 0.98, 0.99])
    assert ok and np.abs(np.array(lams) - truth).max() > 0.05
    assert np.abs(four._residuals(lams, lengths)[0]).max() < 1e-9
    assert np.abs(six._residuals(lams, lengths)[0]).max() > 0.05


def test_eq_11_is_not_orthonormal_under_quantisation_kabsch_is(model, fk) -> None:
    lengths = np.round(model.lengths(GENERAL) / 1e-4) * 1e-4
    six = tetrahedron(model, fk)
    _, ok, _, apexes = six.solve_lambdas(lengths.tolist(), six.lambdas(GENERAL))
    assert ok
    _, r11 = PrintedTetrahedron(model).pose(np.array(apexes))
    assert np.abs(r11.T @ r11 - np.eye(3)).max() > 1e-6
    fitted = six.fit(apexes)
    r = rotation(*fitted[3:])
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-14)


def test_section_2_4_initial_estimate_is_off_by_decimetres(model) -> None:
    paper = PrintedTetrahedron(model)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(200):
        pose = np.concatenate([rng.uniform(-0.25, 0.25, 2), rng.uniform(-1.3, -0.7, 1),
                               rng.uniform(-0.35, 0.35, 3)])
        truth = np.linalg.norm(corners(model, pose), axis=1)
        worst = max(worst, np.abs(paper.initial_lambdas(model.lengths(pose)) - truth).max())
    assert worst > 0.3


def test_the_printed_method_misses_table_3_the_corrected_one_does_not(model, fk) -> None:
    printed = PrintedTetrahedron(model).solve(SWAYING)
    corrected = fk.solve(SWAYING)
    assert corrected.converged
    assert not printed.converged or np.abs(printed.pose - corrected.pose).max() > 0.01
    trace: list[dict] = []
    PrintedTetrahedron(model).solve(SWAYING, trace=trace)
    assert len(trace) >= 2 and all(len(t["lambdas"]) == 4 for t in trace)


def test_the_printed_method_needs_the_papers_pairing(doc) -> None:
    from cdrpr.config.robot import parse_robot_config
    from cdrpr.controller.model import RobotModel

    doc["robot"]["cable_corners"] = [1, 2, 2, 3, 3, 4, 4, 1]
    with pytest.raises(ValueError, match=r"robot\.cable_corners"):
        PrintedTetrahedron(RobotModel(parse_robot_config(doc)))
