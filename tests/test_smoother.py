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


# -- the τ track -------------------------------------------------------------------------------
def _noisy_flight(rng, n=60, period_us=1000, t_impact_s=0.07, rel=0.2):
    t_us = np.arange(n) * period_us + 10_000
    tau = t_impact_s - t_us * 1e-6
    return t_us, tau, tau * (1.0 + rel * rng.standard_normal(n))


def test_the_tau_track_beats_each_readout_on_a_noisy_flight():
    from edge_ttc.runtime.smoother import fuse_tau

    rng = np.random.default_rng(3)
    cfg = SmootherConfig(tau_filter="kalman", tau_rel_std=0.2, tau_process=0.0)
    raw_err, fused_err = [], []
    for _ in range(50):
        t_us, tau, z = _noisy_flight(rng)
        fused = fuse_tau(z, t_us, cfg)
        raw_err.append(np.abs(z - tau)[20:] / tau[20:])
        fused_err.append(np.abs(fused - tau)[20:] / tau[20:])
    assert np.median(np.concatenate(fused_err)) < 0.5 * np.median(np.concatenate(raw_err))


def test_a_noise_free_track_follows_the_exact_dynamic():
    from edge_ttc.runtime.smoother import fuse_tau

    t_us = np.arange(0, 30_000, 1000)
    tau = 0.04 - t_us * 1e-6
    fused = fuse_tau(tau, t_us, SmootherConfig(tau_filter="kalman"))
    np.testing.assert_allclose(fused, tau, atol=1e-12)


def test_the_tau_track_skips_outliers_and_restarts_after_a_run_of_them():
    from edge_ttc.runtime.smoother import MAX_REJECTS, fuse_tau

    t_us = np.arange(0, 40_000, 1000)
    tau = 0.05 - t_us * 1e-6
    z = tau.copy()
    z[10] = 1.0  # one wild readout: ignored
    fused = fuse_tau(z, t_us, SmootherConfig(tau_filter="kalman", tau_rel_std=0.05))
    assert abs(fused[10] - tau[10]) < 1e-9
    jump = tau.copy()
    jump[20:] += 0.02  # the track is wrong from here on (another throw): restart
    fused = fuse_tau(jump, t_us, SmootherConfig(tau_filter="kalman", tau_rel_std=0.05))
    assert abs(fused[20 + MAX_REJECTS - 1] - jump[20 + MAX_REJECTS - 1]) < 1e-9
    assert np.all(fused >= 0)


def test_streaming_tau_equals_offline_and_resets_with_the_smoother():
    from edge_ttc.runtime.smoother import fuse_tau

    rng = np.random.default_rng(5)
    t_us, _, z = _noisy_flight(rng, n=30)
    cfg = SmootherConfig(tau_filter="kalman", tau_rel_std=0.2, tau_process=0.05)
    s = BayesSmoother(4, 12, cfg)
    resets = np.zeros(30, bool)
    resets[[0, 17]] = True
    streamed = []
    for k in range(30):
        if resets[k]:
            s.reset()
        streamed.append(s.update_tau(float(z[k]), int(t_us[k])))
    np.testing.assert_array_equal(streamed, fuse_tau(z, t_us, cfg, resets))
    off = BayesSmoother(4, 12, SmootherConfig(tau_filter="none"))
    assert off.update_tau(0.123, 5) == 0.123  # off: each readout's own τ
    with pytest.raises(ConfigError, match="tau_filter"):
        SmootherConfig(tau_filter="ewma")
