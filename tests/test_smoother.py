"""The Bayesian smoother: correct posterior algebra, convergence on noisy evidence, resets."""

from __future__ import annotations

import numpy as np
import pytest

from edge_ttc.errors import ConfigError
from edge_ttc.runtime.smoother import BayesSmoother, SmootherConfig, smooth_sequence


def test_no_forgetting_is_the_product_of_likelihoods():
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(12), size=5)
    s = BayesSmoother(4, 12, SmootherConfig(forgetting=0.0, floor=0.0))
    for k in range(5):
        _, post = s.update(np.full(4, 0.25), p[k])
    expect = p.prod(axis=0) / p.prod(axis=0).sum()
    np.testing.assert_allclose(post, expect, rtol=1e-12)


def test_noisy_evidence_converges_to_the_true_bin():
    rng = np.random.default_rng(1)
    true_bin, n = 7, 40
    noisy = rng.dirichlet(np.ones(12) * 0.7, size=n)
    noisy[:, true_bin] += 0.15  # each output is only weakly right, often wrong on its own
    noisy /= noisy.sum(axis=1, keepdims=True)
    _, post = smooth_sequence(np.full((n, 4), 0.25), noisy)
    raw_right = (noisy.argmax(axis=1) == true_bin).mean()
    smooth_right = (post[n // 2 :].argmax(axis=1) == true_bin).mean()
    assert raw_right < 0.8 and smooth_right > raw_right and smooth_right > 0.9


def test_forgetting_bounds_confidence_and_lets_it_move():
    s = BayesSmoother(4, 12, SmootherConfig(forgetting=0.2))
    sure = np.full(12, 0.01)
    sure[3] = 0.89
    for _ in range(50):
        _, post = s.update(np.full(4, 0.25), sure)
    assert post[3] < 1.0
    moved = np.roll(sure, 4)
    for _ in range(10):
        _, post = s.update(np.full(4, 0.25), moved)
    assert post.argmax() == 7


def test_reset_and_bad_input():
    s = BayesSmoother()
    s.update(np.array([1.0, 0, 0, 0]), np.eye(12)[2])
    s.reset()
    np.testing.assert_allclose(s.post_theta, 1 / 12)
    assert s.resets == 1
    _, post = s.update(np.full(4, np.nan), np.full(12, np.nan))
    np.testing.assert_allclose(post, 1 / 12)  # garbage in: start over, never NaN out


def test_streaming_equals_offline():
    rng = np.random.default_rng(2)
    pr, pt = rng.dirichlet(np.ones(4), 30), rng.dirichlet(np.ones(12), 30)
    resets = np.zeros(30, bool)
    resets[15] = True
    off_r, off_t = smooth_sequence(pr, pt, resets=resets)
    s = BayesSmoother()
    for k in range(30):
        if resets[k]:
            s.reset()
        r, t = s.update(pr[k], pt[k])
        assert np.array_equal(r, off_r[k]) and np.array_equal(t, off_t[k])


@pytest.mark.parametrize("kw", [{"forgetting": 1.5}, {"likelihood_power": 0}, {"floor": 1.0}])
def test_config_validation(kw):
    with pytest.raises(ConfigError):
        SmootherConfig(**kw)
