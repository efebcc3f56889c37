"""Resampling kernels: exact count bounds, unbiasedness, stability."""

from __future__ import annotations

import numpy as np
import pytest

from multiscope.estimator.resampling import log_normalize, systematic_resample


def test_each_index_appears_floor_or_ceil_of_n_w_times():
    rng = np.random.default_rng(0)
    for trial in range(300):
        n = int(rng.integers(1, 200))
        w = rng.exponential(size=n) ** rng.uniform(0.5, 4)
        w[rng.random(n) < 0.2] = 0.0
        if w.sum() == 0:
            w[0] = 1.0
        w /= w.sum()
        idx = systematic_resample(w, rng)
        assert idx.shape == (n,) and idx.dtype == np.int64
        assert np.all(np.diff(idx) >= 0)
        counts = np.bincount(idx, minlength=n)
        expected = n * w
        assert np.all(counts >= np.floor(expected - 1e-9)), trial
        assert np.all(counts <= np.ceil(expected + 1e-9)), trial
        assert np.all(counts[w == 0] == 0)


def test_uniform_weights_keep_every_particle_once():
    rng = np.random.default_rng(1)
    for n in (1, 2, 7, 100, 1001):
        np.testing.assert_array_equal(systematic_resample(np.full(n, 3.0), rng), np.arange(n))


def test_counts_are_unbiased():
    rng = np.random.default_rng(2)
    w = np.array([0.05, 0.3, 0.0, 0.15, 0.5])
    total = np.zeros(5)
    draws = 4000
    for _ in range(draws):
        total += np.bincount(systematic_resample(w, rng), minlength=5)
    # Each count is floor or ceil of N w_i, so the mean's std is < 0.5 / sqrt(draws).
    np.testing.assert_allclose(total / draws, 5 * w, atol=4 * 0.5 / np.sqrt(draws))


def test_unnormalised_weights_and_last_weight_zero():
    rng = np.random.default_rng(3)
    w = np.array([1.0, 1.0, 2.0, 0.0])
    for _ in range(200):
        idx = systematic_resample(w, rng)
        assert idx.max() <= 2
        assert np.sum(idx == 2) == 2


@pytest.mark.parametrize(
    "w", [np.array([1.0, -0.1]), np.array([0.0, 0.0]), np.array([1.0, np.nan]), np.ones((2, 2))]
)
def test_resample_rejects_bad_weights(w):
    with pytest.raises(ValueError, match="weights"):
        systematic_resample(w, np.random.default_rng(0))


def test_resample_empty():
    assert systematic_resample(np.zeros(0), np.random.default_rng(0)).shape == (0,)


def test_log_normalize_is_stable_and_matches_softmax():
    rng = np.random.default_rng(4)
    log_w = rng.normal(size=50) * 3
    w = log_normalize(log_w)
    ref = np.exp(log_w) / np.exp(log_w).sum()
    np.testing.assert_allclose(w, ref, rtol=1e-13)
    # Shift invariance far outside exp's range (adding 1e5 rounds log_w to ~1e-11).
    np.testing.assert_allclose(log_normalize(log_w + 1e5), ref, rtol=1e-9)
    np.testing.assert_allclose(log_normalize(log_w - 1e5), ref, rtol=1e-9)
    big = log_normalize(np.array([-1e4, -1e4 - np.log(3.0), -np.inf]))
    np.testing.assert_allclose(big, [0.75, 0.25, 0.0], rtol=1e-12)


def test_log_normalize_along_an_axis():
    rng = np.random.default_rng(5)
    log_w = rng.normal(size=(4, 6)) * 100
    w = log_normalize(log_w, axis=0)
    np.testing.assert_allclose(w.sum(axis=0), 1.0, rtol=1e-14)
    np.testing.assert_allclose(w[:, 2], log_normalize(log_w[:, 2]), rtol=1e-14)


@pytest.mark.parametrize(
    "log_w", [np.array([0.0, np.nan]), np.array([0.0, np.inf]), np.array([-np.inf, -np.inf])]
)
def test_log_normalize_rejects_bad_input(log_w):
    with pytest.raises(ValueError, match="log_w"):
        log_normalize(log_w)
