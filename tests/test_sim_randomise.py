"""Randomised sensors and scenes: every draw recorded and reproducible, inside its documented
range; the physics each new knob adds (leak, jitter, readout limit, flicker, clutter,
distractor, tilt); and nominal recordings unchanged by all of it."""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
import pytest
from sim_util import run, small_cfg

from edge_ttc.events import EVENT_DTYPE
from edge_ttc.sim import pixel, randomise, render, simulate
from edge_ttc.sim.camera import Camera
from edge_ttc.sim.config import RandomiseConfig, SimConfig, apply_overrides, from_dict
from edge_ttc.sim.scene import streams

# sha256 of the events of nominal reduced-size recordings (set seed 11, index 0), as the
# simulator wrote them before randomisation existed: the held-out sets are regenerated from
# their seeds, so a nominal recording must never change.
NOMINAL = {
    ("dart", "none"): "75be3c97c4e806b42faba471bbc061547a9bd4986867cc7d269f6585bd93fc3b",
    ("dart", "default"): "62a607875fa20371418c60906cb3f7cf4d5fd28f441f2a4e12891b41c923a5e3",
    ("ball", "none"): "0a1bcd1b52263eb1fdb8eb342072d3445791729a8ffbba8a8202467de5fe065d",
    ("ball", "default"): "a80fc3c0342565cd21b0e07c630ecfab20ea876df97d712bc946fb4ecf043f6d",
}


@pytest.mark.parametrize("obj,noise", sorted(NOMINAL))
def test_nominal_recordings_are_what_they_were(obj, noise):
    ev = run(obj, noise=noise).events
    assert hashlib.sha256(ev.tobytes()).hexdigest() == NOMINAL[obj, noise]


def _randomised(obj: str, *extra: str):
    return small_cfg(obj, "randomise.enabled=true", *extra, noise="default")


@pytest.mark.parametrize("obj", ["dart", "ball"])
def test_a_randomised_recording_records_its_draw_and_its_config_reproduces_it(obj):
    cfg = _randomised(obj)
    res = simulate(cfg, 5, 1)
    drawn = res.meta["randomised"]
    assert {"dvs.threshold_on", "dvs.threshold_off", "dvs.refractory_us", "dvs.cutoff_hz",
            "dvs.leak_rate_hz", "dvs.ba_rate_hz", "dvs.timestamp_jitter_us",
            "dvs.readout_rate_mev_s", "scene.lux_min", "scene.flicker_depth",
            "distractor.enabled", "camera.fx", "camera.k1", "scene.tilt_deg"} <= set(drawn)
    concrete = from_dict(res.meta["config"])
    assert not concrete.randomise.enabled
    assert concrete.dvs.threshold_on == drawn["dvs.threshold_on"]
    assert res.meta["camera"]["fx"] == drawn["camera.fx"]
    again = simulate(concrete, 5, 1)
    assert np.array_equal(again.events, res.events)
    assert again.meta["impact"] == res.meta["impact"]
    other = simulate(cfg, 5, 2).meta["randomised"]
    assert other["dvs.threshold_on"] != drawn["dvs.threshold_on"]


def test_draws_stay_in_their_ranges_and_factors_are_independent():
    cfg = dataclasses.replace(SimConfig(object="dart"), randomise=RandomiseConfig(enabled=True))
    r = cfg.randomise
    draws = [randomise.draw(cfg, streams(s)["randomise"])[1] for s in range(400)]
    col = {k: np.array([d[k] for d in draws], float) for k in draws[0]}
    for key, lo, hi in (("dvs.threshold_on", r.threshold_min, r.threshold_max),
                        ("dvs.threshold_off", r.threshold_min, r.threshold_max),
                        ("dvs.refractory_us", r.refractory_us_min, r.refractory_us_max),
                        ("dvs.ba_rate_hz", r.ba_rate_hz_min, r.ba_rate_hz_max),
                        ("scene.lux_min", r.lux_min, r.lux_max),
                        ("scene.tilt_deg", 0.0, r.tilt_deg_max),
                        ("camera.k1", r.k1_min, r.k1_max)):
        assert lo <= col[key].min() and col[key].max() <= hi, key
        assert col[key].max() - col[key].min() > 0.5 * (hi - lo) * (0.5 if "lux" in key
                                                                    or "rate" in key else 1)
    # the background activity spans its two decades (log-uniform: the median near the middle)
    assert 0.1 < np.median(col["dvs.ba_rate_hz"]) < 0.4
    assert abs(np.corrcoef(col["dvs.threshold_on"], col["dvs.threshold_off"])[0, 1]) < 0.15
    assert 0.2 < np.mean(col["scene.flicker_depth"] > 0) < 0.4
    assert 0.2 < np.mean(col["distractor.enabled"]) < 0.4
    contrast = np.abs(np.log(col["scene.object_reflectance_min"] / col["scene.background_min"]))
    assert contrast.min() >= r.contrast_min
    darker = col["scene.object_reflectance_min"] < col["scene.background_min"]
    assert 0.3 < darker.mean() < 0.7  # dark-on-bright and bright-on-dark alike
    assert np.all(np.abs(col["camera.cx"] - (639 / 2)) <= r.principal_offset_px)


def test_randomise_ranges_are_checked():
    with pytest.raises(Exception, match="threshold_min"):
        apply_overrides(SimConfig(), ["randomise.threshold_min=0.6"])
    with pytest.raises(Exception, match="probability"):
        apply_overrides(SimConfig(), ["randomise.flicker_probability=1.5"])


# -- the sensor effects ----------------------------------------------------------------------
def test_leak_events_are_on_events_at_the_mean_rate():
    rng = np.random.default_rng(0)
    ev = pixel.leak_events(rng, 200, 100, 2e6, 0.5)
    assert np.all(ev["p"] == 1)
    # each pixel's rate is 0.5 Hz x 2^U(-1, 1), whose mean factor is 1.5 / (2 ln 2)
    expected = 0.5 * 1.5 / (2 * math.log(2)) * 2.0 * 200 * 100
    assert ev.size == pytest.approx(expected, rel=0.03)
    assert ev["t"].min() >= 0 and ev["t"].max() < 2e6


def _burst(n: int, t: int = 1000) -> np.ndarray:
    ev = np.zeros(n, EVENT_DTYPE)
    ev["t"], ev["x"], ev["y"] = t, np.arange(n) % 640, np.arange(n) // 640
    return ev


def test_jitter_spreads_times_by_its_std_and_keeps_the_events():
    ev = _burst(20000, t=5000)
    out = pixel.jitter_times(np.random.default_rng(1), ev, 40.0)
    assert out.size == ev.size and np.all(np.diff(out["t"]) >= 0)
    assert np.std(out["t"]) == pytest.approx(40.0, rel=0.05)
    assert sorted(zip(out["x"], out["y"], strict=True)) == sorted(zip(ev["x"], ev["y"],
                                                                       strict=True))


def test_a_rate_limited_readout_delays_a_burst_then_drops_what_overflows():
    ev = _burst(5000, t=1000)
    out, dropped = pixel.readout_limit(ev, 1.0, 1000.0)  # one event per µs, 1 ms of queue
    assert out.size == 1001 and dropped == 3999
    assert np.array_equal(out["t"], 1000 + np.arange(1001))
    assert np.array_equal(out["x"], ev["x"][:1001])  # first come, first served
    same, none = pixel.readout_limit(ev[:10], 0.0, 1000.0)
    assert none == 0 and np.array_equal(same, ev[:10])


# -- scene effects ---------------------------------------------------------------------------
FLAT = ("scene.texture_contrast=0", "scene.tile_px=0", "scene.vignetting=0")


def test_flicker_makes_events_in_its_patch_at_the_lamp_frequency():
    res = simulate(small_cfg("ball", "scene.flicker_depth=0.5", "scene.flicker_hz=100",
                             "scene.flicker_area=0.15"), 11, 0)
    x0, y0, x1, y1 = res.meta["extras"]["flicker"]["box_px"]
    ev = res.events
    inside = (ev["x"] >= x0) & (ev["x"] < x1) & (ev["y"] >= y0) & (ev["y"] < y1)
    still = run("ball").events  # the same drop without the lamp
    assert inside.sum() > 20 * still.size / 100
    t = ev["t"][inside]
    hist = np.bincount((t // 500).astype(int))  # 2 kHz sampling
    spec = np.abs(np.fft.rfft(hist - hist.mean()))
    freq = np.fft.rfftfreq(hist.size, 500e-6)
    peak = freq[np.argmax(spec[1:]) + 1]
    assert peak == pytest.approx(100.0, abs=freq[1] * 1.5) or peak == pytest.approx(
        200.0, abs=freq[1] * 1.5)  # ON and OFF halves: 100 Hz and its harmonic


def test_clutter_paints_shapes_on_the_same_texture():
    cfg = small_cfg("dart")
    cam = Camera.from_config(cfg.camera)
    plain = render.background("dart", cam, 0.4, cfg.scene, np.random.default_rng(3))
    sc = dataclasses.replace(cfg.scene, clutter_count=6)
    busy = render.background("dart", cam, 0.4, sc, np.random.default_rng(3))
    changed = np.abs(busy - plain) > 1e-9
    assert 0.005 < changed.mean() < 0.5  # shapes, not a new texture


def test_a_distractor_makes_events_behind_the_flight_and_leaves_the_labels():
    base = small_cfg("dart", *FLAT)
    with_d = apply_overrides(base, ["distractor.enabled=true", "distractor.depth_m=2.0",
                                    "distractor.diameter_m=0.15", "distractor.length_m=0.3",
                                    "distractor.speed_mps=1.5", "distractor.reflectance=0.05"])
    a, b = simulate(base, 11, 3), simulate(with_d, 11, 3)
    assert b.meta["impact"] == a.meta["impact"]
    d = b.meta["extras"]["distractor"]
    assert d["depth_m"] >= 2.0
    assert b.events.size > a.events.size + 100
    # every extra event lies near the distractor's projected path, far from the object's
    cam = Camera.from_config(with_d.camera)
    extra = np.setdiff1d(b.events[["x", "y"]], a.events[["x", "y"]])
    c = np.array(d["centre_m"])
    u0, v0 = cam.project(c)
    du, dv = np.array(d["velocity_mps"][:2]) * cam.fx / c[2]
    # distance of each extra pixel to the line of the distractor's centre in the image
    px = np.stack([extra["x"] - u0, extra["y"] - v0], 1).astype(float)
    direction = np.array([du, dv]) / math.hypot(du, dv)
    off = np.abs(px[:, 0] * direction[1] - px[:, 1] * direction[0])
    reach = 0.5 * d["length_m"] * cam.fx / c[2] + 3
    assert np.mean(off <= reach) > 0.9


def test_tilt_turns_gravity_and_the_impact_stays_exact():
    tilted = small_cfg("ball", "scene.tilt_deg=5", "scene.tilt_axis_deg=30")
    res = simulate(tilted, 11, 0)
    g = np.array(res.meta["flight"]["gravity_mps2"])
    assert np.linalg.norm(g) == pytest.approx(9.81)
    assert math.degrees(math.acos(-g[2] / 9.81)) == pytest.approx(5.0)
    # the lateral part points 90 degrees from the tilt axis
    assert math.degrees(math.atan2(g[1], g[0])) % 360 == pytest.approx(120.0, abs=1e-6)
    tr = res.scene.trajectory
    assert tr.state(tr.t_impact_us)[0][2] == pytest.approx(0.0, abs=1e-12)
    plain = run("ball").meta["impact"]
    assert res.meta["impact"]["x_m"] == pytest.approx(plain["x_m"])  # drawn at the plane
