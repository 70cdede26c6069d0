"""The bootstrap over recordings (edge_ttc.train.uncertainty): paired differences, intervals
around the point figures, one recording as the resampling unit, reproducible."""

from __future__ import annotations

import numpy as np

from edge_ttc.train.uncertainty import bootstrap


def _set(seed: int = 1, n_rec: int = 40):
    rng = np.random.default_rng(seed)
    lengths = list(rng.integers(20, 60, n_rec))
    # one level per recording (a hard shot is hard at every readout) plus readout noise
    level = np.repeat(rng.gamma(2.0, 5.0, n_rec), lengths)
    a = level + rng.normal(0, 1, level.size)
    return lengths, a


def test_a_better_estimator_on_every_recording_is_lower_in_every_resample():
    lengths, a = _set()
    out = bootstrap({"a.theta_err_deg": a, "b.theta_err_deg": a + 2.0,
                     "c.theta_err_deg": a.copy()}, lengths,
                    {"a-b": ("a.theta_err_deg", "b.theta_err_deg"),
                     "a-c": ("a.theta_err_deg", "c.theta_err_deg")}, n_resamples=200)
    assert out["differences"]["a-b"]["share_lower"] == 1.0
    assert out["differences"]["a-b"]["ci95"] == [-2.0, -2.0]
    assert out["differences"]["a-c"] == {"ci95": [0.0, 0.0], "share_lower": 0.0}
    lo, hi = out["ci95"]["a.theta_err_deg"]
    assert lo < a.mean() < hi


def test_medians_for_tau_and_recordings_as_the_unit():
    lengths, a = _set(2)
    med = bootstrap({"x.ttc_median_pct": a}, lengths, {}, n_resamples=300)["ci95"]
    assert med["x.ttc_median_pct"][0] < np.median(a) < med["x.ttc_median_pct"][1]
    # Resampling whole recordings gives a wider interval than pretending readouts independent.
    per_rec = bootstrap({"x.theta_err_deg": a}, lengths, {}, n_resamples=300)["ci95"]
    per_readout = bootstrap({"x.theta_err_deg": a}, [1] * a.size, {}, n_resamples=300)["ci95"]
    width = lambda c: c["x.theta_err_deg"][1] - c["x.theta_err_deg"][0]  # noqa: E731
    assert width(per_rec) > 3 * width(per_readout)


def test_the_same_seed_gives_the_same_intervals():
    lengths, a = _set(3)
    one = bootstrap({"x.r_err_mm": a}, lengths, {}, n_resamples=100)
    assert one == bootstrap({"x.r_err_mm": a}, lengths, {}, n_resamples=100)
    assert one != bootstrap({"x.r_err_mm": a}, lengths, {}, n_resamples=100, seed=1)
