"""Physics and geometry of the simulated rig, over batches of sampled trajectories (no render)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from edge_ttc import bins
from edge_ttc.errors import ConfigError
from edge_ttc.sim import SimConfig, apply_overrides, recording_seed, sample_scene, streams
from edge_ttc.sim.trajectory import impact_crossing

N = 200
G = 9.81


@lru_cache(maxsize=4)
def batch(obj: str, seed: int = 2024):
    cfg = SimConfig(object=obj)
    return cfg, [sample_scene(cfg, streams(recording_seed(seed, i))["scene"]) for i in range(N)]


@pytest.mark.parametrize("obj", ["ball", "dart"])
def test_impact_state_is_exact(obj):
    _, scenes = batch(obj)
    for s in scenes:
        imp = s.impact()
        pos, _ = s.trajectory.state(imp["t_us"])
        assert abs(pos[2]) < 1e-12
        assert (pos[0], pos[1]) == (imp["x_m"], imp["y_m"])
        assert imp["r_m"] == pytest.approx(math.hypot(imp["x_m"], imp["y_m"]), abs=1e-15)
        assert imp["r_bin"] == int(bins.r_bin(imp["r_m"]))
        assert imp["theta_bin"] == int(bins.theta_bin(imp["theta_deg"]))
        assert imp["theta_deg"] == pytest.approx(float(bins.theta_deg(imp["x_m"], imp["y_m"])))


@pytest.mark.parametrize("obj", ["ball", "dart"])
def test_sampled_trajectory_crosses_zero_at_impact(obj):
    """Motion-capture style samples (10 kHz) cross Z = 0 at impact.t_us ± 1 µs, at (X, Y)."""
    cfg, scenes = batch(obj)
    worst_t = worst_xy = 0.0
    for s in scenes:
        imp = s.impact()
        t, p = s.trajectory.samples(cfg.scene.trajectory_rate_hz)
        assert np.all(np.diff(t) == 100)  # 10 kHz
        assert t[-1] > imp["t_us"] > t[0]
        tc = impact_crossing(t, p[:, 2])
        x = np.interp(tc, t, p[:, 0])
        y = np.interp(tc, t, p[:, 1])
        worst_t = max(worst_t, abs(tc - imp["t_us"]))
        worst_xy = max(worst_xy, math.hypot(x - imp["x_m"], y - imp["y_m"]))
    assert worst_t <= 1.0
    assert worst_xy <= 1e-4  # 0.1 mm


def test_ball_ranges():
    cfg, scenes = batch("ball")
    b = cfg.ball
    flight = np.array([(s.trajectory.t_impact_us - s.trajectory.t_start_us) * 1e-6 for s in scenes])
    speed = np.array([s.impact()["speed_mps"] for s in scenes])
    height = np.array([s.trajectory.state(s.trajectory.t_start_us)[0][2] for s in scenes])
    assert flight.min() >= b.flight_min_s and flight.max() <= b.flight_max_s
    assert speed.min() >= b.speed_min_mps and speed.max() <= b.speed_max_mps
    assert height.min() >= b.height_min_m and height.max() <= b.height_max_m
    # Spread over the ranges, as far as gravity allows: from h >= 0.4 m the impact speed is at
    # least sqrt(2 g h) = 2.8 m/s, and v <= 4.8 m/s caps the flight near 340 ms.
    assert flight.min() < 0.19 and flight.max() > 0.32
    assert speed.min() >= math.sqrt(2 * G * b.height_min_m) - 1e-3
    assert speed.min() < 3.1 and speed.max() > 4.6
    assert height.min() < 0.45 and height.max() > 1.0


def test_dart_ranges():
    cfg, scenes = batch("dart")
    d = cfg.dart
    flight = np.array([(s.trajectory.t_impact_us - s.trajectory.t_start_us) * 1e-6 for s in scenes])
    lo = np.array([s.trajectory.speed_range()[0] for s in scenes])
    hi = np.array([s.trajectory.speed_range()[1] for s in scenes])
    dist = np.array([s.trajectory.state(s.trajectory.t_start_us)[0][2] for s in scenes])
    assert flight.min() >= d.flight_min_s and flight.max() <= d.flight_max_s
    assert lo.min() >= d.speed_min_mps and hi.max() <= d.speed_max_mps
    assert dist.min() >= d.distance_min_m and dist.max() <= d.distance_max_m
    assert flight.min() < 0.029 and flight.max() > 0.043
    assert lo.min() < 16.5 and hi.max() > 23.0
    assert dist.min() < 0.62 and dist.max() > 0.97


@pytest.mark.parametrize("obj", ["ball", "dart"])
def test_impacts_cover_every_bin(obj):
    _, scenes = batch(obj)
    rb = np.bincount([s.impact()["r_bin"] for s in scenes], minlength=4)
    tb = np.bincount([s.impact()["theta_bin"] for s in scenes], minlength=12)
    assert rb.size == 4 and tb.size == 12
    assert rb.min() >= 0.12 * N  # R bins are drawn uniformly: about 50 each
    assert tb.min() >= 5


def test_ball_falls_under_gravity_with_tiny_drag():
    _, scenes = batch("ball")
    for s in scenes[:20]:
        tr = s.trajectory
        t = np.linspace(tr.t_start_us, tr.t_impact_us, 50)
        _, v = tr.state(t)
        a = np.diff(v, axis=0) / (np.diff(t)[:, None] * 1e-6)
        assert np.allclose(a[:, 2], -G, atol=0.6)  # drag at < 5 m/s is a few % of g
        assert np.all(a[:, 2] > -G)  # drag opposes the fall
        assert np.allclose(a[:, :2], 0.0, atol=0.2)


def test_ball_is_released_at_rest_before_the_tracked_flight():
    _, scenes = batch("ball")
    for s in scenes[:30]:
        tr = s.trajectory
        p0, v0 = tr.state(0.0)
        p1, _ = tr.state(tr.t_start_us)
        assert p0[2] >= p1[2]  # higher before the tracked start
        if tr.t_us[0] > 0:  # the apex came inside the pre-roll: the ball was at rest
            assert np.linalg.norm(v0) == 0.0


def test_dart_flies_with_drag_and_gravity_along_image_down():
    _, scenes = batch("dart")
    for s in scenes[:20]:
        tr = s.trajectory
        t = np.linspace(tr.t_start_us, tr.t_impact_us, 40)
        _, v = tr.state(t)
        speed = np.linalg.norm(v, axis=1)
        assert np.all(np.diff(speed) < 0)  # drag slows it all the way
        a = np.diff(v, axis=0) / (np.diff(t)[:, None] * 1e-6)
        drag = -a + np.array([0.0, G, 0.0])  # what is left once gravity (+Y) is taken out
        vel_mid = 0.5 * (v[1:] + v[:-1])
        cos = np.sum(drag * vel_mid, axis=1) / np.linalg.norm(drag, axis=1) / np.linalg.norm(
            vel_mid, axis=1)
        assert np.all(cos > 0.999)  # drag acts along the velocity
        assert s.trajectory.t_appear_us == tr.t_start_us  # leaves the muzzle at the start


def test_trajectories_are_deterministic_per_seed_and_index():
    cfg = SimConfig(object="dart")
    a = sample_scene(cfg, streams(recording_seed(5, 3))["scene"])
    b = sample_scene(cfg, streams(recording_seed(5, 3))["scene"])
    c = sample_scene(cfg, streams(recording_seed(5, 4))["scene"])
    assert np.array_equal(a.trajectory.pos, b.trajectory.pos)
    assert not np.array_equal(a.trajectory.pos[-1], c.trajectory.pos[-1])
    assert len({recording_seed(5, i) for i in range(1000)}) == 1000


def test_noise_settings_do_not_move_the_object():
    base = SimConfig(object="ball")
    other = apply_overrides(base, ["dvs.threshold_on=0.4", "dvs.ba_rate_hz=3"])
    a = sample_scene(base, streams(recording_seed(1, 0))["scene"])
    b = sample_scene(other, streams(recording_seed(1, 0))["scene"])
    assert np.array_equal(a.trajectory.pos, b.trajectory.pos)


def test_impossible_ranges_are_a_clear_error():
    cfg = apply_overrides(SimConfig(object="ball"), ["ball.speed_max_mps=2.0",
                                                     "ball.speed_min_mps=1.5"])
    with pytest.raises(ConfigError, match="ball"):
        sample_scene(cfg, streams(1)["scene"])
