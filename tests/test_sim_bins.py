"""The polar grid (docs/design.md §1): θ 12 bins of 30° from +X counter-clockwise,
R {0,60,91,121,∞} mm."""

import numpy as np
import pytest

from edge_ttc import bins
from edge_ttc.errors import ConfigError


def test_r_bins_follow_the_design_edges():
    r = np.array([0.0, 0.0599, 0.060, 0.0909, 0.091, 0.1209, 0.121, 0.5, 10.0])
    assert bins.r_bin(r).tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 3]
    assert (0.0, 0.060, 0.091, 0.121, float("inf")) == bins.R_EDGES_M
    assert int(bins.r_bin(0.07)) == 1  # scalars work too


def test_theta_is_atan2_y_x_in_0_360():
    assert float(bins.theta_deg(1, 0)) == 0.0
    assert float(bins.theta_deg(0, 1)) == pytest.approx(90.0)
    assert float(bins.theta_deg(-1, 0)) == pytest.approx(180.0)
    assert float(bins.theta_deg(0, -1)) == pytest.approx(270.0)
    a = np.radians(np.arange(0, 360))
    th = bins.theta_deg(np.cos(a), np.sin(a))
    assert np.all((th >= 0) & (th < 360))
    assert float(bins.theta_deg(1.0, -1e-18)) < 360.0  # never 360 by rounding


def test_theta_bins_are_30_degrees_from_zero():
    th = np.array([0.0, 29.999, 30.0, 89.0, 90.0, 359.999, 360.0, -0.001, 725.0])
    assert bins.theta_bin(th).tolist() == [0, 0, 1, 2, 3, 11, 0, 11, 0]
    centres = bins.bin_centres_theta()
    assert bins.theta_bin(centres).tolist() == list(range(12))


def test_edges_are_parameters():
    assert bins.r_bin([0.05, 0.15], edges_m=(0.0, 0.1, np.inf)).tolist() == [0, 1]
    edges = tuple(range(-45, 316, 90))  # 4 quadrant bins starting at -45°
    assert bins.theta_bin([0.0, 90.0, 180.0, 270.0, 314.0], edges_deg=edges).tolist() == [0, 1, 2,
                                                                                          3, 3]


def test_bad_values_and_edges_are_refused():
    with pytest.raises(ConfigError):
        bins.r_bin(-0.01)
    with pytest.raises(ConfigError):
        bins.r_bin(np.nan)
    with pytest.raises(ConfigError):
        bins.r_bin(0.1, edges_m=(0.0, 0.2, 0.1))
    with pytest.raises(ConfigError):
        bins.theta_bin(10.0, edges_deg=(0, 90, 180))
    with pytest.raises(ConfigError):
        bins.theta_bin(np.inf)


def test_inputs_are_not_mutated():
    r = np.array([0.01, 0.2])
    before = r.copy()
    bins.r_bin(r)
    bins.theta_bin(r)
    assert np.array_equal(r, before)
