"""The filterbank against its definition: a float64 dense per-step reference (fb_reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fb_reference import dense_reference, random_events, small_profile

from edge_ttc.events import EVENT_DTYPE, make_events
from edge_ttc.filterbank import (
    FilterBank,
    chw_to_patch4,
    patch4_to_chw,
    quantise,
    readout_times,
    render,
)
from edge_ttc.profiles import load_profile


def filter_values(events, profile):
    """(t_us, uint8 tensors, float values) of every readout, streamed in one chunk."""
    fb = FilterBank(profile, keep_values=True)
    got = []
    fb.ingest(events, lambda t, x: got.append((t, x.copy(), fb.values().copy())))
    fb.flush(lambda t, x: got.append((t, x.copy(), fb.values().copy())))
    t, q, y = zip(*got, strict=True)
    return np.array(t), np.array(q), np.array(y)


def assert_exact(y, q, y_ref, scale):
    """The issue's bounds: |Δy| <= 1e-4·max(1, |y|); uint8 equal except <= 1 LSB on <= 1e-4."""
    assert y.shape == y_ref.shape
    err = np.abs(y - y_ref) / np.maximum(1.0, np.abs(y_ref))
    assert err.max() <= 1e-4, f"float error {err.max():.3g}"
    q_ref = quantise(y_ref, scale, axis=1)
    diff = np.abs(q.astype(int) - q_ref.astype(int))
    assert diff.max() <= 1
    assert np.count_nonzero(diff) <= 1e-4 * diff.size, f"{np.count_nonzero(diff)} LSB flips"


@pytest.mark.parametrize("period", [1000, 3000])
def test_matches_float64_dense_reference(period):
    profile = small_profile(readout_period_us=period)
    events = random_events(30_000, 7_654_321, 80_000, 32, 24, seed=period)
    t, q, y = filter_values(events, profile)
    t_ref, y_ref = dense_reference(events, profile)
    np.testing.assert_array_equal(t, t_ref)
    assert_exact(y, q, y_ref, profile.filterbank.scale)
    # The test must be able to fail: the readouts are not trivially empty or saturated.
    assert 0.05 < np.mean(q > 0) < 0.99 and np.mean(q == 255) < 0.5


def test_long_stream_with_gaps_and_folds():
    """1.4 s with a 0.4 s hole and a quiet tail: the fast channels fold many times (every 6th
    readout), the state decays through the hole, and nothing drifts."""
    profile = small_profile()
    a = random_events(6_000, 2_000_000, 500_000, 32, 24, seed=1)
    b = random_events(4_000, 2_900_000, 300_000, 32, 24, seed=2)
    c = random_events(40, 3_200_000, 200_000, 32, 24, seed=3, rate_bursts=False)
    events = np.concatenate([a, b, c])
    t, q, y = filter_values(events, profile)
    t_ref, y_ref = dense_reference(events, profile)
    np.testing.assert_array_equal(t, t_ref)
    assert t.size == (events["t"].max() // 1000 - 2_000) + 1 > 1_300
    assert_exact(y, q, y_ref, profile.filterbank.scale)


def test_minutes_long_gap_and_slow_channel_folds():
    """Sparse events over 70 s (the 0.5 s channels fold every ~15 s) and a 40 s silence, checked
    against the closed form y_c = Σ (1-α)·α^(n-j) at a few readouts."""
    profile = small_profile()
    rng = np.random.default_rng(5)
    t = np.sort(np.concatenate([rng.integers(1_000_000, 25_000_000, 300),
                                rng.integers(65_000_000, 71_000_000, 100)]))
    n = t.size
    events = make_events(t, rng.integers(4, 28, n), rng.integers(2, 18, n), rng.integers(0, 2, n))
    fb = profile.filterbank
    for check in (24_000_000, 64_000_000, int(readout_times(events, profile)[-1])):
        t_us, x = render(events, profile, start_us=check, end_us=check)
        y_ref = _closed_form(events, profile, check)
        assert t_us.tolist() == [check]
        q_ref = quantise(y_ref, fb.scale)
        diff = np.abs(x[0].astype(int) - q_ref.astype(int))
        assert diff.max() <= 1 and np.count_nonzero(diff) <= 2
        assert q_ref.any() == (check != 64_000_000)  # 39 s of silence forget everything


def _closed_form(events, profile, boundary_us):
    fb = profile.filterbank
    x0, y0, w, h = fb.crop
    u, v = events["x"] // 2 - x0, events["y"] // 2 - y0
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (events["t"] < boundary_us)
    n = boundary_us // fb.step_us - 1
    j = events["t"][ok] // fb.step_us
    y = np.zeros((2, len(fb.taus_us), h, w))
    for i, tau in enumerate(fb.taus_us):
        a = math.exp(-fb.step_us / tau)
        np.add.at(y[:, i], ((events["p"][ok] != 0).astype(int), v[ok], u[ok]),
                  (1 - a) * a ** (n - j).astype(np.float64))
    return y.reshape(-1, h, w)


def test_downscale_before_filter_equals_full_resolution_definition():
    """Filtering each sensor pixel and summing 2x2 blocks afterwards gives the same tensors
    as mapping events to (x//2, y//2) first (the filter is linear)."""
    profile = small_profile()
    events = random_events(20_000, 123_456, 40_000, 32, 24, seed=9)
    t, q, y = filter_values(events, profile)
    t_full, y_full = dense_reference(events, profile, full_resolution=True)
    np.testing.assert_array_equal(t, t_full)
    assert_exact(y, q, y_full, profile.filterbank.scale)
    # An odd downscale too (a 1280x720 sensor would use 3).
    p3 = load_profile("dart", {"sensor.width": 48, "sensor.height": 30,
                               "filterbank.downscale": 3, "filterbank.crop": [2, 1, 12, 8]})
    events = random_events(20_000, 0, 30_000, 48, 30, seed=10)
    t, q, y = filter_values(events, p3)
    t_full, y_full = dense_reference(events, p3, full_resolution=True)
    assert_exact(y, q, y_full, p3.filterbank.scale)


def test_quantisation_rule_on_single_events():
    """One event at step j: y = (1-α)·α^(n-j) at the readout after step n, q = floor(y·s + 0.5)
    (an exact tie rounds up), saturating at 255."""
    profile = small_profile()
    fb = profile.filterbank
    # pixel (x=10, y=6) -> (u, v) = (3, 2) in the crop; ON; step 12345 of 200 µs
    t_ev = 12345 * 200 + 17
    events = make_events([t_ev] * 3 + [t_ev + 1000], [10] * 4, [6] * 4, [1, 1, 1, 0])
    t, q, y = filter_values(events, profile)
    assert t[0] == 2_470_000  # the boundary after the event's step, on the 1 ms grid
    n = t[0] // 200 - 1
    for i, tau in enumerate(fb.taus_us):
        a = math.exp(-200 / tau)
        expect = 3 * (1 - a) * a ** (n - 12345)
        assert y[0, 10 + i, 2, 3] == pytest.approx(expect, rel=1e-6)
        assert q[0, 10 + i, 2, 3] == min(255, math.floor(expect * fb.scale[10 + i] + 0.5))
    assert q[0, :10].sum() == 0  # OFF event is in the next window
    a0 = math.exp(-1)
    assert q[1, 0, 2, 3] == math.floor((1 - a0) * a0 ** (t[1] // 200 - 1 - 12350) * fb.scale[0]
                                       + 0.5)
    # Saturation: a hot pixel.
    hot = make_events(np.full(5000, 1000), np.full(5000, 10), np.full(5000, 6), np.ones(5000))
    _, qh, _ = filter_values(hot, profile)
    assert qh[0, 10, 2, 3] == 255


def test_tie_rounds_up():
    """floor(y·s + 0.5) with y·s exactly k + 0.5 gives k + 1 (not banker's rounding)."""
    profile = small_profile(representation="bins477", scale=[2.5, 0.5])
    events = make_events([900, 900], [10, 12], [6, 6], [0, 1])
    _, q, _ = filter_values(events, profile)
    assert q[0, 0, 2, 3] == 3  # 2.5 + 0.5 = 3.0 (round-half-even would give 2)
    assert q[0, 1, 2, 4] == 1  # 0.5 + 0.5 = 1.0 (round-half-even would give 0)


def test_bins477_is_the_memoryless_ablation():
    profile = small_profile(representation="bins477", scale=[16.0, 32.0])
    events = random_events(20_000, 5_000_000, 30_000, 32, 24, seed=4)
    t, q = render(events, profile)
    t_ref, y_ref = dense_reference(events, profile)
    np.testing.assert_array_equal(t, t_ref)
    np.testing.assert_array_equal(q, quantise(y_ref, profile.filterbank.scale, axis=1))
    assert q.shape[1] == 2 and q.any()
    # No memory: an event 478 µs before a boundary is in no readout at all.
    early = make_events([1000 - 478, 1000 - 477], [10, 12], [6, 6], [0, 0])
    _, q1 = render(early, profile)
    assert q1[0, 0, 2, 3] == 0 and q1[0, 0, 2, 4] == 16


def test_patch_layout_agrees_with_chw():
    profile = small_profile()
    events = random_events(10_000, 0, 20_000, 32, 24, seed=6)
    t, chw = render(events, profile)
    t2, patch = render(events, profile, layout="patch4")
    np.testing.assert_array_equal(t, t2)
    assert patch.shape == (t.size, 2, 3, 4, 20, 4)
    np.testing.assert_array_equal(chw_to_patch4(chw), patch)
    np.testing.assert_array_equal(patch4_to_chw(patch), chw)
    full = load_profile("dart")
    events = random_events(50_000, 0, 5_000, 640, 480, seed=7, rate_bursts=False)
    np.testing.assert_array_equal(chw_to_patch4(render(events, full)[1]),
                                  render(events, full, layout="patch4")[1])


def test_readout_boundaries_and_crop():
    profile = small_profile()
    # (x, y) = (4, 2) is the crop's first pixel; x=3 or y=1 lies just outside; 40 is off-sensor.
    events = make_events([999, 1000, 1500, 1600, 1700], [4, 4, 3, 40, 4], [2, 2, 2, 2, 40],
                         [0, 0, 0, 0, 0])
    fb = FilterBank(profile)
    fb.ingest(events)
    fb.flush()
    (t0, x0), (t1, x1) = fb.readouts()
    assert (t0, t1) == (1000, 2000)
    assert x0[0, 0, 0] > 0 and x0.sum() == x0[:, 0, 0].sum()  # event at 999 only
    assert x1[9, 0, 0] >= 2 * x0[9, 0, 0] - 1  # the 0.5 s channel holds both events at 2000
    assert fb.counters == {"events": 2, "outside": 3, "late": 0, "readouts": 2}
    assert readout_times(events, profile).tolist() == [1000, 2000]


def test_late_events_are_exact_for_later_readouts():
    """An event that arrives after its readout went out (EVT 3.0 stamps a few µs back) misses
    that readout only: every later readout equals the definition with the event in place."""
    profile = small_profile()
    events = random_events(6_000, 1_000_000, 20_000, 32, 24, seed=8)
    late = make_events([1_004_990], [10], [6], [1])
    cut = np.searchsorted(events["t"], 1_005_000) + 1  # just after the next window's first
    arrived = np.concatenate([events[:cut], late, events[cut:]])
    in_time = np.sort(np.concatenate([events, late]), order="t", kind="stable")
    fb = FilterBank(profile, keep_values=True)
    got = []
    fb.ingest(arrived, lambda t, x: got.append((t, fb.values().copy())))
    fb.flush(lambda t, x: got.append((t, fb.values().copy())))
    assert fb.counters["late"] == 1
    t_ref, y_with = dense_reference(in_time, profile)
    _, y_without = dense_reference(events, profile)
    t = [g[0] for g in got]
    assert t == t_ref.tolist()
    k = t.index(1_005_000)
    for i, (_, y) in enumerate(got):
        ref = y_without if i <= k else y_with
        assert np.abs(y - ref[i]).max() <= 1e-4 * max(1.0, np.abs(ref[i]).max())
    assert np.abs(y_with[k + 1] - y_without[k + 1]).max() > 1e-3  # the event matters


def test_input_untouched_and_other_dtypes_accepted():
    profile = small_profile()
    events = random_events(5_000, 0, 10_000, 32, 24, seed=11)
    before = events.copy()
    t, x = render(events, profile)
    assert t.size == 10
    np.testing.assert_array_equal(events, before)
    aligned = np.zeros(events.size, [("p", "i4"), ("x", "i4"), ("y", "i4"), ("t", "f8")])
    for name in ("t", "x", "y", "p"):
        aligned[name] = events[name]
    t2, x2 = render(aligned, profile)
    np.testing.assert_array_equal(t, t2)
    np.testing.assert_array_equal(x, x2)
    assert render(np.empty(0, EVENT_DTYPE), profile)[1].shape == (0, 20, 8, 12)
