"""The paper's metrics on hand-worked examples (no torch needed)."""

from __future__ import annotations

import numpy as np
import pytest

from edge_ttc.train import metrics as M


def test_theta_error_is_circular_in_bins_of_30_degrees():
    assert M.circular_bin_distance(np.array([0, 11, 3, 6]), np.array([11, 0, 9, 0]), 12).tolist(
    ) == [1, 1, 6, 6]
    m = M.core_metrics(np.ones(4), np.ones(4), np.zeros(4, int), np.zeros(4, int),
                       np.array([0, 11, 3, 6]), np.array([11, 0, 9, 0]))
    assert m["theta_err_deg"] == pytest.approx(30 * (1 + 1 + 6 + 6) / 4)
    # the paper's printed form: 30·|Δ bin index|², not circular
    assert m["theta_err_paper"] == pytest.approx(30 * (11**2 + 11**2 + 6**2 + 6**2) / 4)


def test_r_error_uses_the_lower_edge_of_each_bin_in_mm():
    assert M.r_lower_edges_mm().tolist() == [0.0, 60.0, 91.0, 121.0]
    m = M.core_metrics(np.ones(3), np.ones(3), np.array([0, 1, 3]), np.array([3, 1, 2]),
                       np.zeros(3, int), np.zeros(3, int))
    assert m["r_err_mm"] == pytest.approx((121 + 0 + 30) / 3)
    assert m["r_err_paper"] == pytest.approx((121**2 + 0 + 30**2) / 3)
    assert m["theta_err_deg"] == 0 and m["n"] == 3


def test_ttc_error_is_the_median_of_relative_errors_in_percent():
    tau = np.array([0.01, 0.02, 0.04, 0.1, 0.2])
    hat = np.array([0.02, 0.02, 0.03, 0.1, 0.1])  # 100 %, 0, 25 %, 0, 50 %
    m = M.core_metrics(tau, hat, np.zeros(5, int), np.zeros(5, int), np.zeros(5, int),
                       np.zeros(5, int))
    assert m["ttc_median_pct"] == pytest.approx(25.0)
    assert "ttc_median_pct" not in M.core_metrics(tau, None, *(np.zeros(5, int),) * 4)


def test_intervals_follow_the_paper_and_are_half_open():
    assert M.intervals_for("dart") == ((40, 30), (30, 20), (20, 10), (10, 0))
    assert M.intervals_for("ball") == ((300, 200), (200, 100), (100, 0))
    assert M.windows_for("dart", M.intervals_for("dart")) == (30, 20, 10)
    tau = np.array([0.030, 0.0301, 0.010, 0.0005, 0.045])
    rows = M.by_interval(tau, M.intervals_for("dart"), lambda m: {"n": int(m.sum())})
    # (lo, hi]: 30.1 ms -> 40-30, 30 ms -> 30-20, 10 ms and 0.5 ms -> 10-0, 45 ms -> none
    assert [r["n"] for r in rows] == [1, 1, 0, 2]
    assert rows[0]["interval"] == "40-30ms"
    custom = M.intervals_for("other", 0.08)
    assert custom[0] == (80.0, 60.0) and custom[-1] == (20.0, 0.0)


def test_empty_selections_give_nan_not_an_error():
    m = M.core_metrics(np.zeros(0), np.zeros(0), *(np.zeros(0, int),) * 4)
    assert m["n"] == 0 and np.isnan(m["ttc_median_pct"]) and np.isnan(m["r_err_mm"])
