"""GPS receivers: noise and bias statistics, dropouts, determinism, parameter checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lpac_physics.physics.gps import GpsParams, GpsReceivers


def test_white_noise_has_the_configured_sigma():
    params = GpsParams(noise_sigma_m=3.0, bias_sigma_m=0.0)
    gps = GpsReceivers(params, 20_000, np.random.default_rng(0))
    truth = np.zeros((20_000, 2))
    errors = np.concatenate([gps.fix(truth) for _ in range(3)])
    print(f"noise std {errors.std(axis=0)} (want 3.0)")
    np.testing.assert_allclose(errors.std(axis=0), 3.0, rtol=0.02)
    assert abs(errors.mean()) < 0.05


def test_zero_noise_reports_the_truth():
    gps = GpsReceivers(GpsParams(noise_sigma_m=0.0, bias_sigma_m=0.0), 5, np.random.default_rng(1))
    truth = np.arange(10.0).reshape(5, 2)
    np.testing.assert_array_equal(gps.fix(truth), truth)


def test_bias_is_a_slow_gauss_markov_walk():
    params = GpsParams(rate_hz=10.0, noise_sigma_m=0.0, bias_sigma_m=2.0, bias_time_constant_s=30.0)
    gps = GpsReceivers(params, 5000, np.random.default_rng(2))
    truth = np.zeros((5000, 2))
    first = gps.fix(truth)
    for _ in range(299):  # 30 s later
        last = gps.fix(truth)
    corr = np.corrcoef(first.ravel(), last.ravel())[0, 1]
    print(f"bias std {first.std():.3f}, {last.std():.3f} (want 2.0); "
          f"correlation over tau {corr:.3f} (want {math.exp(-1):.3f})")  # fmt: skip
    assert first.std() == pytest.approx(2.0, rel=0.03)
    assert last.std() == pytest.approx(2.0, rel=0.03)
    assert corr == pytest.approx(math.exp(-1), abs=0.03)
    # successive fixes hardly differ: a slow walk, not white noise
    step = gps.fix(truth) - last
    assert step.std() < 0.2


def test_dropouts_hold_the_last_fix():
    params = GpsParams(noise_sigma_m=1.0, dropout_probability=0.3)
    gps = GpsReceivers(params, 4000, np.random.default_rng(3))
    truth = np.zeros((4000, 2))
    previous = gps.fix(truth)
    held = []
    for k in range(1, 11):
        current = gps.fix(truth + k)
        same = (current == previous).all(axis=1)
        held.append(same.mean())
        previous = current
    print(f"held fraction {np.mean(held):.3f} (want 0.3)")
    assert np.mean(held) == pytest.approx(0.3, abs=0.02)
    assert gps.dropped.sum() == pytest.approx(0.3 * 4000 * 10, rel=0.05)
    assert gps.age_s.max() >= params.period_s


def test_same_seed_same_fixes_and_dropout_does_not_change_the_noise():
    truth = np.random.default_rng(9).uniform(0, 100, (50, 2))
    runs = []
    for seed, p_drop in [(7, 0.0), (7, 0.0), (8, 0.0), (7, 0.5)]:
        gps = GpsReceivers(GpsParams(dropout_probability=p_drop), 50, np.random.default_rng(seed))
        runs.append(np.stack([gps.fix(truth) for _ in range(20)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], runs[2])
    np.testing.assert_array_equal(runs[0][0], runs[3][0])  # the first fix is never lost


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"noise_sigma_m": -1.0}, "noise_sigma_m"),
        ({"bias_sigma_m": float("nan")}, "bias_sigma_m"),
        ({"bias_time_constant_s": 0.0}, "bias_time_constant_s"),
        ({"dropout_probability": 1.0}, "dropout_probability"),
    ],
)
def test_bad_parameters_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GpsParams(**kwargs)
