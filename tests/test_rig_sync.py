"""Clock sync from blinking LEDs: onsets in events and in the mocap, pairing, offset and drift,
their uncertainty, and the errors when the blinks are not there."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from edge_ttc.rig.errors import RigWarning, SyncError
from edge_ttc.rig.mocap import AnalogChannel, MocapData
from edge_ttc.rig.simrig import Clock, RigSimConfig, camera, simulate_sync, sync_led_cam
from edge_ttc.rig.sync import (
    Onsets,
    analog_onsets,
    match_onsets,
    region_onsets,
    synchronise,
    visibility_onsets,
)

CLOCK = Clock(a_us=-237_512.3, b=1.0 + 31e-6)
RC = RigSimConfig(seed=5)


def _onsets(t, sigma, name) -> Onsets:
    t = np.asarray(t, np.float64)
    return Onsets(t, np.full(t.size, sigma), name)


def test_pairing_recovers_offset_and_fits_drift_only_over_long_spans():
    rng = np.random.default_rng(0)
    # a long irregular train (20 s): drift measurable
    m = np.cumsum(rng.uniform(0.5, 1.5, 20))
    d = CLOCK.dvs_us(m) + rng.normal(0, 5, m.size)
    extra = np.array([CLOCK.dvs_us(m[3]) + 40_000.0])  # a spurious burst on the DVS side
    with pytest.warns(RigWarning, match="1 event blink"):
        cs = match_onsets(_onsets(np.concatenate([d, extra]), 5, "dvs"),
                          _onsets(m, 1e-6, "mocap"))
    assert cs.drift_fitted and cs.n_matched == 20
    assert abs(cs.drift_ppm - 31.0) < 5 * cs.sigma_drift_ppm + 0.5
    err = cs.to_dvs_us(m) - CLOCK.dvs_us(m)
    assert np.max(np.abs(err)) < 5.0
    assert np.all(np.abs(err) < 4 * cs.sigma_us_at(m))
    # a short train (0.5 s): drift not fitted, its worst case enters the uncertainty away from it
    ms = 0.2 + np.cumsum([0.04, 0.06, 0.045, 0.07, 0.05, 0.065])
    cs = match_onsets(_onsets(CLOCK.dvs_us(ms), 5, "dvs"), _onsets(ms, 1e-6, "mocap"))
    assert not cs.drift_fitted and cs.drift_ppm == 0.0
    assert abs(cs.to_dvs_us(cs.t_ref_s) - CLOCK.dvs_us(cs.t_ref_s)) < 10
    assert cs.sigma_us_at(cs.t_ref_s + 10) > 10 * 50 * 0.99  # 10 s at 50 ppm


def test_regular_pattern_is_ambiguous_unless_hinted_and_few_matches_fail():
    m = 1.0 + 0.1 * np.arange(5)  # a regular 10 Hz train, one blink missed by the DVS
    d = CLOCK.dvs_us(m[1:])
    with pytest.raises(SyncError, match="ambiguous blink pairing"):
        match_onsets(_onsets(d, 5, "dvs"), _onsets(m, 1e-6, "mocap"))
    hint = float(CLOCK.dvs_us(0.0))
    with pytest.warns(RigWarning, match="1 mocap blink"):
        cs = match_onsets(_onsets(d, 5, "dvs"), _onsets(m, 1e-6, "mocap"), offset_hint_us=hint,
                          min_matches=3)
    assert abs(cs.to_dvs_us(m[2]) - CLOCK.dvs_us(m[2])) < 10
    with pytest.raises(SyncError, match="only 1 blink"):
        match_onsets(_onsets(d[:1], 5, "dvs"), _onsets(m, 1e-6, "mocap"))
    with pytest.raises(SyncError, match="no LED blink found in the events"):
        match_onsets(_onsets([], 5, "dvs"), _onsets(m, 1e-6, "mocap"))


def test_analog_edges_are_timed_between_samples():
    rate = 10_000.0
    t = np.arange(0, 1.0, 1 / rate)
    ons = np.array([0.1003, 0.2517, 0.4001, 0.55555, 0.7049])
    tau = 60e-6  # a slow edge: the 50 % crossing is interpolated between samples
    v = np.zeros_like(t)
    for on in ons:
        dt = t - on
        v += np.where(dt > 0, 1 - np.exp(-np.maximum(dt, 0) / tau), 0)
        dt = t - (on + 0.03)
        v -= np.where(dt > 0, 1 - np.exp(-np.maximum(dt, 0) / tau), 0)
    v = 5 * v + np.random.default_rng(2).normal(0, 0.005, t.size)
    got = analog_onsets(AnalogChannel("IR", t, v, "V"))
    # linear interpolation of an exponential edge: within a quarter of a sample of its 50 %
    np.testing.assert_allclose(got.t, ons + math.log(2) * tau, atol=0.25 / rate)
    with pytest.raises(SyncError, match="shows no blink"):
        analog_onsets(AnalogChannel("IR", t, np.random.default_rng(3).normal(0, 0.01, t.size),
                                    "V"))


def test_marker_visibility_onsets_are_coarse_and_say_so():
    rate = 200.0
    t = np.arange(0, 3, 1 / rate)
    ons = 0.1 + np.cumsum(np.random.default_rng(4).uniform(0.2, 0.3, 10))
    lit = np.zeros(t.size, bool)
    for on in ons:
        lit |= (t >= on) & (t < on + 0.05)
    pos = np.where(lit[:, None], 1.0, np.nan) * np.ones((t.size, 3))
    data = MocapData("m", "vicon", rate, np.arange(1, t.size + 1), t, {"Sync:IR": pos})
    got = visibility_onsets(data, "IR")
    assert got.t.size == ons.size
    assert np.all(np.abs(got.t - ons) <= 0.5 / rate + 1e-12)
    assert got.sigma[0] == pytest.approx(1 / rate / math.sqrt(12))


@pytest.fixture(scope="module")
def sync_recording():
    return simulate_sync(RC, CLOCK, 800_000.0)


def test_events_blink_onsets_are_the_switch_times(sync_recording):
    events, _ = sync_recording
    cam = camera(RC)
    u, v = cam.project(sync_led_cam(RC, cam)[None])
    roi = (int(u[0]) - 6, int(v[0]) - 6, int(u[0]) + 7, int(v[0]) + 7)
    on = region_onsets(events, roi)
    truth = np.array([a for a, _ in _schedule()])
    assert on.t.size == truth.size
    # the pixels fire in the first microseconds of the LED's 5 µs rise
    assert np.all(np.abs(on.t - truth) <= RC.led_rise_us + 2)


def _schedule():
    from edge_ttc.rig.simrig import sync_schedule

    return sync_schedule(RC)


def test_synchronise_finds_the_led_and_the_offset_within_50us(sync_recording):
    events, data = sync_recording
    cs = synchronise(events, 640, 480, data, channel="IR")
    assert cs.n_matched == len(_schedule()) and cs.roi is not None
    t = np.linspace(cs.t_ref_s - 0.5, cs.t_ref_s + 0.5, 11)
    err = cs.to_dvs_us(t) - CLOCK.dvs_us(t)
    assert np.max(np.abs(err)) <= 50.0
    assert np.max(np.abs(err)) <= 4 * cs.sigma_us_at(t).max()
    # the IR marker's visibility pairs too, honestly less certain (2 ms frames)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RigWarning)
        cv = synchronise(events, 640, 480, data, marker="Sync:IR", max_sigma_us=1000)
    assert cv.sigma_offset_us > 3 * cs.sigma_offset_us
    assert abs(cv.to_dvs_us(cv.t_ref_s) - CLOCK.dvs_us(cv.t_ref_s)) < 4 * cv.sigma_offset_us
    with pytest.raises(SyncError, match="exceeds 100 µs"):
        synchronise(events, 640, 480, data, marker="Sync:IR", max_sigma_us=100)


def test_no_blink_in_the_events_is_an_error_naming_what_is_missing(sync_recording):
    events, data = sync_recording
    cam = camera(RC)
    u, v = cam.project(sync_led_cam(RC, cam)[None])
    dx, dy = events["x"].astype(int) - u[0], events["y"].astype(int) - v[0]
    far = (np.abs(dx) > 12) | (np.abs(dy) > 12)
    with pytest.raises(SyncError, match=r"no LED blink found.*is the sync LED in view"):
        synchronise(events[far], 640, 480, data, channel="IR")
    flat = dataclasses.replace(data.analog["Sync Box/IR"],
                               values=np.zeros_like(data.analog["Sync Box/IR"].values))
    quiet = dataclasses.replace(data, analog={"Sync Box/IR": flat})
    with pytest.raises(SyncError, match="'Sync Box/IR' shows no blink"):
        synchronise(events, 640, 480, quiet, channel="IR")
    with pytest.raises(SyncError, match="name the sync source"):
        synchronise(events, 640, 480, dataclasses.replace(data, analog={}))
