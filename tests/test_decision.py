"""The decision rule that reads bins from distributions (edge_ttc.decision): its costs are the
report's metrics, it minimises their expectation, and the runtime kernel agrees with evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from edge_ttc.decision import decide, decide_one, r_cost, theta_cost
from edge_ttc.errors import ConfigError
from edge_ttc.train.metrics import core_metrics


def test_the_costs_are_the_metrics_per_readout():
    n_th, n_r = theta_cost().shape[0], r_cost().shape[0]
    for k in range(n_th):
        for j in range(n_th):
            m = core_metrics(np.ones(1), None, [0], [0], [j], [k])
            assert theta_cost()[k, j] == pytest.approx(m["theta_err_deg"])
    for k in range(n_r):
        for j in range(n_r):
            m = core_metrics(np.ones(1), None, [j], [k], [0], [0])
            assert r_cost()[k, j] == pytest.approx(m["r_err_mm"])


def test_min_risk_is_the_bin_of_least_expected_cost():
    rng = np.random.default_rng(5)
    for cost in (theta_cost(), r_cost()):
        p = rng.dirichlet(np.full(cost.shape[0], 0.4), size=500)
        risk = np.array([[np.dot(q, cost[:, k]) for k in range(cost.shape[0])] for q in p])
        got = decide(p, cost)
        assert np.allclose(risk[np.arange(p.shape[0]), got], risk.min(1))
        arg = decide(p, cost, "argmax")
        assert np.array_equal(arg, p.argmax(1))
        # Over these broad distributions the two decisions part, and least risk costs less.
        assert (got != arg).mean() > 0.1
        assert risk[np.arange(p.shape[0]), got].mean() < risk[np.arange(p.shape[0]), arg].mean()


def test_a_split_theta_takes_the_middle_and_a_peak_is_left_alone():
    p = np.zeros(12)
    p[[0, 5, 6, 7]] = [0.3, 0.25, 0.25, 0.2]  # most probable 0, but most mass across the way
    assert decide(p, theta_cost(), "argmax") == 0
    # expected cost in bins: 5 -> 2.15, 6 -> 2.25, 0 -> 3.75
    assert decide(p, theta_cost()) == 5
    q = np.full(12, 0.01)
    q[9] = 1 - 0.11
    assert decide(q, theta_cost()) == decide(q, theta_cost(), "argmax") == 9
    r = np.array([0.4, 0.0, 0.3, 0.3])  # R: the weighted median of the lower edges is bin 2
    assert decide(r, r_cost()) == 2 and decide(r, r_cost(), "argmax") == 0


def test_the_runtime_kernel_agrees_with_evaluation():
    rng = np.random.default_rng(9)
    for cost in (theta_cost(), r_cost()):
        for q in rng.dirichlet(np.full(cost.shape[0], 0.5), size=200):
            for mode in ("min_risk", "argmax"):
                k, conf = decide_one(q, cost, mode == "min_risk")
                assert k == decide(q, cost, mode) and conf == q[k]


def test_an_unknown_decision_is_a_clear_error():
    with pytest.raises(ConfigError, match="decision must be one of"):
        decide(np.ones((1, 12)) / 12, theta_cost(), "mode")
