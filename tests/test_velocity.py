"""Pose-rate estimation: exact on ramps once settled, the first-order filter's gain and lag,
quantisation noise attenuated, both sources agree, reset, wrap-around, bad arguments."""

from __future__ import annotations

import math

import numpy as np
import pytest
from cdrpr.controller.velocity import VelocityEstimator

DT = 0.005
HOME = np.array([0.0, 0.0, -1.19, 0.0, 0.0, 0.0])


def run(est: VelocityEstimator, model, poses: np.ndarray) -> np.ndarray:
    return np.array([est.update(p, model.lengths(p)) for p in poses])


def test_ramp_rate_is_exact_once_settled(model) -> None:
    v = np.array([0.05, -0.03, 0.02, 0.1, -0.05, 0.08])
    poses = HOME + np.arange(400)[:, None] * DT * v
    est = VelocityEstimator(model, DT, 20.0)
    est.reset(poses[0])
    rates = run(est, model, poses[1:])
    np.testing.assert_allclose(rates[-1], v, rtol=1e-9, atol=1e-12)
    # a first-order response: 1 − e^(−t/τ) of the step in rate
    tau = 1.0 / (2 * math.pi * 20.0)
    k = 4                                   # the 5th update, t = 5 dt
    assert rates[k, 0] == pytest.approx(v[0] * (1 - math.exp(-(k + 1) * DT / tau)), rel=1e-9)


def test_sinusoid_well_below_cutoff_passes_with_small_lag(model) -> None:
    f = 1.0
    t = np.arange(2000) * DT
    poses = np.tile(HOME, (len(t), 1))
    poses[:, 2] += 0.05 * np.sin(2 * np.pi * f * t)
    rates = run(VelocityEstimator(model, DT, 20.0), model, poses)
    truth = 0.05 * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    late = slice(1000, None)
    amp = np.abs(rates[late, 2]).max()
    assert amp == pytest.approx(0.05 * 2 * np.pi * f, rel=0.02)
    assert np.abs(rates[late, 2] - truth[late]).max() < 0.1 * amp


def test_quantisation_noise_is_attenuated(model) -> None:
    """A platform at rest read through 0.1 mm encoders with ±1 count of dither: the raw
    difference is cm/s of noise, the filtered rate an order of magnitude less."""
    rng = np.random.default_rng(1)
    est = VelocityEstimator(model, DT, 5.0)
    poses = HOME + rng.integers(-1, 2, (2000, 6)) * np.array([1e-4] * 3 + [2e-4] * 3)
    rates = run(est, model, poses)
    raw = np.diff(poses, axis=0) / DT
    assert np.std(rates[100:, :3]) < 0.2 * np.std(raw[:, :3])


def test_jacobian_source_agrees_with_pose_source(model) -> None:
    t = np.arange(600) * DT
    poses = np.column_stack([0.1 * np.sin(t), 0.05 * t, -1.0 + 0.1 * np.sin(0.5 * t),
                             0.1 * np.sin(t), 0.05 * np.cos(t), 0.02 * t])
    a = run(VelocityEstimator(model, DT, 10.0), model, poses)
    b = run(VelocityEstimator(model, DT, 10.0, source="jacobian"), model, poses)
    assert np.abs(a[200:] - b[200:]).max() < 0.01 * np.abs(a[200:]).max()


def test_reset_starts_at_rest_and_the_first_update_does_too(model) -> None:
    est = VelocityEstimator(model, DT)
    np.testing.assert_array_equal(est.update(HOME, model.lengths(HOME)), np.zeros(6))
    moved = HOME + 0.01
    assert np.abs(est.update(moved, model.lengths(moved))).max() > 0
    est.reset(moved)
    np.testing.assert_array_equal(est.update(moved, model.lengths(moved)), np.zeros(6))


def test_angle_wrap_is_not_a_spin(model) -> None:
    est = VelocityEstimator(model, DT)
    a = HOME.copy()
    a[5] = math.pi - 1e-4
    b = a.copy()
    b[5] = -math.pi + 1e-4
    est.reset(a)
    rate = est.update(b, model.lengths(b))
    assert 0 < rate[5] < 2e-4 / DT


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"dt": 0.0}, "dt"), ({"dt": DT, "cutoff_hz": 150.0}, "cutoff_hz"),
    ({"dt": DT, "cutoff_hz": -1.0}, "cutoff_hz"), ({"dt": DT, "source": "magic"}, "source"),
])
def test_bad_arguments(model, kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        VelocityEstimator(model, **kwargs)
    with pytest.raises(ValueError, match="pose"):
        VelocityEstimator(model, DT).reset(np.array([0.0, math.nan, -1, 0, 0, 0]))


def test_a_failed_fk_pose_is_refused_and_does_not_poison_the_filter(model) -> None:
    est = VelocityEstimator(model, DT)
    est.reset(HOME)
    moved = HOME + 0.001
    before = est.update(moved, model.lengths(moved))
    with pytest.raises(ValueError, match="pose: not finite"):
        est.update(np.full(6, np.nan), model.lengths(HOME))
    after = est.update(moved, model.lengths(moved))
    assert np.all(np.isfinite(after)) and np.all(np.abs(after) < np.abs(before) + 1e-12)


def test_a_sample_after_skipped_cycles_keeps_the_rate(model) -> None:
    # A stall skips cycles: the sample 4 periods after the last must not read as 4× the rate.
    v = np.array([0.05, -0.03, 0.02, 0.1, -0.05, 0.08])
    est = VelocityEstimator(model, DT, 20.0)
    est.reset(HOME)
    for k in range(1, 401):
        rate = est.update(HOME + k * DT * v, model.lengths(HOME))
    after = est.update(HOME + 404 * DT * v, model.lengths(HOME), 4)
    np.testing.assert_allclose(after, rate, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(after, v, rtol=1e-9, atol=1e-12)


def test_the_filter_over_n_periods_is_n_single_steps_of_a_constant_rate(model) -> None:
    # one update over 3 periods = three updates with the pose advancing evenly
    v = np.array([0.02, 0.0, -0.01, 0.0, 0.03, 0.0])
    a, b = VelocityEstimator(model, DT, 20.0), VelocityEstimator(model, DT, 20.0)
    a.reset(HOME)
    b.reset(HOME)
    for k in (1, 2, 3):
        one = a.update(HOME + k * DT * v, model.lengths(HOME))
    three = b.update(HOME + 3 * DT * v, model.lengths(HOME), 3)
    np.testing.assert_allclose(three, one, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="steps"):
        b.update(HOME, model.lengths(HOME), 0)
