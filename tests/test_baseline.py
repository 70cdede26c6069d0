"""The classical looming baseline: hull geometry, the noise filter, and looming on synthetic data
whose answer is known in closed form."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edge_ttc.bins import r_bin, theta_bin, theta_deg
from edge_ttc.events import make_events
from edge_ttc.train import baseline as B

CAMERA = {"width": 640, "height": 480, "fx": 533.0, "fy": 533.0, "cx": 319.5, "cy": 239.5}


def _brute_hull_area(points: np.ndarray) -> float:
    """Area of the hull by brute force: the largest triangle fan is not it, so use the
    definition (all points on one side of each hull edge) to check monotone_chain's output."""
    hull = B.monotone_chain(points)
    for i in range(len(hull)):
        a, b = hull[i], hull[(i + 1) % len(hull)]
        cross = (b[0] - a[0]) * (points[:, 1] - a[1]) - (b[1] - a[1]) * (points[:, 0] - a[0])
        assert (cross >= 0).all(), "a point lies outside a hull edge"
    return B.polygon_area_centroid(hull)[0]


def test_hull_of_random_points_contains_them_all_and_is_convex():
    rng = np.random.default_rng(0)
    for _ in range(20):
        pts = rng.integers(0, 50, (rng.integers(3, 200), 2))
        hull = B.monotone_chain(pts)
        _brute_hull_area(pts)
        # strictly convex, counter-clockwise: every turn is a left turn
        for i in range(len(hull)):
            a, b, c = hull[i], hull[(i + 1) % len(hull)], hull[(i + 2) % len(hull)]
            assert (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) > 0


def test_area_and_centroid_of_known_shapes():
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [5, 5], [3, 7]])
    area, cx, cy = B.polygon_area_centroid(B.monotone_chain(square))
    assert area == pytest.approx(100.0) and (cx, cy) == pytest.approx((5.0, 5.0))
    tri = np.array([[0, 0], [6, 0], [0, 3]])
    area, cx, cy = B.polygon_area_centroid(B.monotone_chain(tri))
    assert area == pytest.approx(9.0) and (cx, cy) == pytest.approx((2.0, 1.0))
    assert B.polygon_area_centroid(B.monotone_chain(np.array([[1, 1], [2, 2], [3, 3]])))[0] == 0


def test_row_extremes_span_the_same_hull():
    rng = np.random.default_rng(1)
    x, y = rng.integers(0, 80, 500), rng.integers(0, 60, 500)
    full = B.polygon_area_centroid(B.monotone_chain(np.column_stack([x, y])))
    fast = B.polygon_area_centroid(B.monotone_chain(B.row_extremes(x, y)))
    assert fast == pytest.approx(full)


def test_isolated_events_are_not_object_events():
    blob_x, blob_y = np.meshgrid(np.arange(100, 106), np.arange(50, 56))
    x = np.r_[blob_x.ravel(), 10, 300, 300]  # two noise events, one hot pixel firing twice
    y = np.r_[blob_y.ravel(), 10, 200, 200]
    keep = B.supported(x, y, 640, 480, min_support=2)
    assert keep[:36].all() and not keep[36:].any()


def _looming_events(z0, vz, x0, vx, y0, vy, diameter, t_end_s, rate_per_ms, seed):
    """Events on the rim of a disc flying at constant velocity (plus isolated noise)."""
    rng = np.random.default_rng(seed)
    n = int(rate_per_ms * t_end_s * 1000)
    t = np.sort(rng.uniform(0, t_end_s, n))
    z = z0 - vz * t
    u = CAMERA["cx"] + CAMERA["fx"] * (x0 + vx * t) / z
    v = CAMERA["cy"] + CAMERA["fy"] * (y0 + vy * t) / z
    rad = 0.5 * CAMERA["fx"] * diameter / z
    phi = rng.uniform(0, 2 * np.pi, n)
    px = np.round(u + rad * np.cos(phi)).astype(int)
    py = np.round(v + rad * np.sin(phi)).astype(int)
    noise_t = np.sort(rng.uniform(0, t_end_s, n // 20))
    nx, ny = rng.integers(0, 640, noise_t.size), rng.integers(0, 480, noise_t.size)
    tt = np.r_[t, noise_t]
    order = np.argsort(tt, kind="stable")
    xs, ys = np.r_[px, nx][order], np.r_[py, ny][order]
    inside = (xs >= 0) & (xs < 640) & (ys >= 0) & (ys < 480)
    us = (tt[order] * 1e6).astype(np.int64)
    return make_events(us[inside], xs[inside], ys[inside], np.zeros(inside.sum(), np.uint8))


def test_looming_gives_tau_and_impact_point_of_a_constant_velocity_disc():
    z0, vz, x0, vx, y0, vy, dia = 0.6, 3.0, 0.01, 0.2, -0.015, -0.2, 0.025  # impact (50, -55) mm
    t_imp = z0 / vz  # 0.2 s
    ev = _looming_events(z0, vz, x0, vx, y0, vy, dia, t_imp - 0.02, 150, seed=3)
    t_us = np.arange(9000, int((t_imp - 0.025) * 1e6), 3000)
    tr = B.track(ev, t_us, CAMERA, dia, 3000)
    assert tr.valid.mean() > 0.9
    tau_true = t_imp - t_us * 1e-6
    ok = tr.valid
    rel = np.abs(tr.tau_s[ok] - tau_true[ok]) / tau_true[ok]
    assert np.median(rel) < 0.1
    xi, yi = x0 + vx * t_imp, y0 + vy * t_imp
    err_mm = 1000 * np.hypot(tr.x_m[ok] - xi, tr.y_m[ok] - yi)
    assert np.median(err_mm) < 10
    late = ok & (tau_true < 0.1)
    assert (tr.r_bin[late] == r_bin(np.hypot(xi, yi))).mean() > 0.8
    assert (tr.theta_bin[late] == theta_bin(theta_deg(xi, yi))).mean() > 0.8


def test_a_receding_disc_has_no_time_to_collision():
    ev = _looming_events(0.3, -2.0, 0.0, 0.0, 0.0, 0.0, 0.025, 0.05, 150, seed=4)
    tr = B.track(ev, np.arange(3000, 50000, 3000), CAMERA, 0.025, 3000)
    assert not tr.valid.any()
    tau, rb, tb = B.fill_missing(tr)
    assert (tau == 0).all() and (rb == 0).all() and (tb == 0).all()


def test_estimates_are_carried_forward_and_counted_down():
    t = np.array([0, 1000, 2000, 3000])
    tau, x, y = B._carry_forward(t, np.array([np.nan, 0.05, np.nan, np.nan]),
                                 np.array([np.nan, 0.1, np.nan, np.nan]),
                                 np.array([np.nan, 0.2, np.nan, np.nan]))
    assert np.isnan(tau[0]) and tau[1:] == pytest.approx([0.05, 0.049, 0.048])
    assert (x[1:] == 0.1).all() and (y[1:] == 0.2).all()


def test_on_a_simulated_ball_drop(tmp_path):
    """A real simulated recording: the baseline measures the ball most of the flight and its τ
    is in the right range (the paper found it unbiased but noisy)."""
    from edge_ttc.events import read_events
    from edge_ttc.sim import SimConfig, simulate, write_recording

    rec = write_recording(tmp_path / "ball", simulate(SimConfig(object="ball"), 3, 0))
    meta = json.loads((rec / "recording.json").read_text())
    ev = read_events(rec / "events.raw")
    t_imp = meta["impact"]["t_us"]
    t_us = np.arange(meta["flight"]["t_start_us"] + 30000, t_imp - 30000, 3000).astype(np.int64)
    tr = B.track(ev, t_us, meta["camera"], meta["object"]["diameter_m"], 3000)
    assert tr.valid.mean() > 0.5
    rel = np.abs(tr.tau_s[tr.valid] - (t_imp - t_us[tr.valid]) * 1e-6) / (
        (t_imp - t_us[tr.valid]) * 1e-6)
    assert np.median(rel) < 0.8  # noisy, but an estimate of the right order


def test_region_limits_what_the_baseline_sees():
    """Evaluation gives the baseline the network's crop: a disc inside is measured as on the
    whole sensor, one cut by the crop's edge is not measured, events outside do not count."""
    cfg = B.BaselineConfig()
    ang = np.linspace(0, 2 * np.pi, 400, endpoint=False)

    def disc(cu, cv, r=12):
        x = np.rint(cu + r * np.cos(ang)).astype(int)
        y = np.rint(cv + r * np.sin(ang)).astype(int)
        return make_events(np.arange(ang.size), x, y, np.zeros(ang.size, np.uint8))

    crop = (80, 0, 560, 480)
    full = B.measure(disc(300, 200), (0, 0, 640, 480), cfg)
    inside = B.measure(disc(300, 200), crop, cfg)
    assert inside == pytest.approx(full) and 22 < full[0] < 26
    assert np.isnan(B.measure(disc(85, 200), crop, cfg)[0])  # cut by the crop's left edge
    assert np.isnan(B.measure(disc(40, 200), crop, cfg)[0])  # wholly outside: no events
    assert not np.isnan(B.measure(disc(40, 200), (0, 0, 640, 480), cfg)[0])
