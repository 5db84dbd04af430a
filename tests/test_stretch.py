"""Cable-stretch compensation (controller/stretch.py): L_geo = L_w + T/k against the plant's
own cable law, the stale-sensor fallback, the deviation bound, off by configuration."""

from __future__ import annotations

import numpy as np
import pytest
from cdrpr.config.robot import parse_robot_config
from cdrpr.controller.fk import ForwardKinematics
from cdrpr.controller.model import RobotModel
from cdrpr.controller.stretch import CableStretch
from cdrpr.sim.config import parse_emulator_config
from cdrpr.sim.plant import Plant

K = 2.0e5


def test_drum_length_plus_tension_over_stiffness() -> None:
    cs = CableStretch(np.full(8, K))
    drum = np.linspace(1.40, 1.47, 8)
    meas = np.linspace(20.0, 34.0, 8)
    cmd = meas + 1.0
    out = cs.geometric(drum, meas, np.ones(8, dtype=bool), cmd)
    np.testing.assert_allclose(out, drum + meas / K, rtol=0, atol=1e-15)
    assert out is cs.lengths      # preallocated, reused
    assert cs.geometric(drum, meas, np.ones(8, dtype=bool), cmd) is out


def test_a_stale_reading_falls_back_to_the_command() -> None:
    cs = CableStretch(np.full(8, K))
    drum, meas, cmd = np.full(8, 1.4), np.full(8, 25.0), np.full(8, 30.0)
    fresh = np.ones(8, dtype=bool)
    fresh[[2, 5]] = False
    out = cs.geometric(drum, meas, fresh, cmd).copy()
    np.testing.assert_allclose(out[fresh], 1.4 + 25.0 / K)
    np.testing.assert_allclose(out[~fresh], 1.4 + 30.0 / K)


def test_a_failed_sensor_moves_a_length_by_at_most_the_bound() -> None:
    cs = CableStretch(np.full(8, K), max_deviation_n=20.0)
    drum, cmd = np.full(8, 1.4), np.full(8, 30.0)
    meas = np.full(8, 30.0)
    meas[0] = 300.0    # a gain fault (10x, clipped at the frame's range)
    meas[1] = 0.0      # a dead cell
    meas[2] = -3.0     # an offset below zero
    cmd[2] = 1.0
    out = cs.geometric(drum, meas, np.ones(8, dtype=bool), cmd)
    assert out[0] == pytest.approx(1.4 + 50.0 / K)
    assert out[1] == pytest.approx(1.4 + 10.0 / K)
    assert out[2] == pytest.approx(1.4)     # no negative tension, no negative stretch
    np.testing.assert_allclose(out[3:], 1.4 + 30.0 / K)


def test_zero_stiffness_is_off_per_cable_and_in_all() -> None:
    drum, t = np.full(8, 1.4), np.full(8, 25.0)
    fresh = np.ones(8, dtype=bool)
    off = CableStretch(np.zeros(8))
    assert not off.enabled
    assert off.geometric(drum, t, fresh, t) is drum
    k = np.full(8, K)
    k[4] = 0.0
    out = CableStretch(k).geometric(drum, t, fresh, t)
    assert out[4] == 1.4
    np.testing.assert_allclose(np.delete(out, 4), 1.4 + 25.0 / K)


@pytest.mark.parametrize("bad", [np.full(8, -1.0), np.full(8, np.nan), np.zeros((2, 4)),
                                 np.zeros(0)])
def test_bad_stiffness_is_refused(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="stiffness"):
        CableStretch(bad)


def test_fk_on_compensated_lengths_finds_the_true_pose_of_the_elastic_plant(
        prototype_doc) -> None:
    """The emulator's plant at rest, tilted: its drums read L_geo − T/k. FK on the raw drum
    lengths is off by the stretch; on the compensated lengths it is the plant's pose."""
    robot = parse_robot_config(prototype_doc)
    emu = parse_emulator_config({"emulator": {"initial_pose": [0.05, -0.03, -1.1, 0.05, -0.04,
                                                               0.08]}})
    plant = Plant(robot, emu, seed=0)
    truth = plant.truth()
    drum = truth.paid_out
    fk = ForwardKinematics(RobotModel(robot))
    raw = fk.solve(drum, None).pose
    cs = CableStretch(np.full(8, emu.cable.stiffness))
    comp = fk.solve(cs.geometric(drum, truth.tensions, np.ones(8, dtype=bool),
                                 truth.tensions), None).pose
    raw_err = np.abs(raw - truth.pose).max()
    assert raw_err > 1e-5
    assert np.abs(comp - truth.pose).max() < 1e-3 * raw_err
