"""Streaming FilterBank == render(), byte for byte: the one rule of docs/design.md §3."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from fb_reference import random_events, small_profile

from edge_ttc.events import StreamDecoder, read_events, write_events
from edge_ttc.filterbank import FilterBank, render
from edge_ttc.filterbank import kernel as K
from edge_ttc.profiles import load_profile


def stream(events, profile, rng, layout="chw", max_chunk=5000, use_queue=False):
    """Feed ``events`` in random chunks (empty ones too); collect (t_us, tensor) readouts."""
    fb = FilterBank(profile, layout=layout)
    got = []

    def keep(t, x):
        got.append((t, x.copy()))
    sink = None if use_queue else keep
    i = 0
    while i < events.size:
        n = int(rng.integers(0, max_chunk))
        fb.ingest(events[i:i + n], sink)
        i += n
    fb.flush(sink)
    if use_queue:
        got = fb.readouts()
    return np.array([t for t, _ in got]), np.array([x for _, x in got]), fb


def assert_identical(a, b):
    (ta, xa), (tb, xb) = a, b
    np.testing.assert_array_equal(ta, tb)
    assert xa.dtype == xb.dtype == np.uint8 and xa.shape == xb.shape
    assert xa.tobytes() == xb.tobytes()


def jittered(events, rng, back_us=6):
    """EVT 3.0-like: a few timestamps stepped back by a few µs (stream order kept)."""
    ev = events.copy()
    k = rng.choice(ev.size, ev.size // 50, replace=False)
    ev["t"][k] -= rng.integers(1, back_us + 1, k.size)
    return ev


@pytest.mark.parametrize("name", ["dart", "ball"])
def test_random_chunks_equal_render(name):
    rng = np.random.default_rng(len(name))
    profile = load_profile(name)
    events = jittered(random_events(200_000, 3_000_000, 40_000, 640, 480, seed=1), rng)
    ref = render(events, profile)
    assert ref[1].shape[1:] == (20, 112, 112) and ref[1].any()
    t, x, fb = stream(events, profile, rng)
    assert_identical((t, x), ref)
    assert fb.counters["late"] > 0  # the jitter did cross readout boundaries
    for max_chunk in (2, 50_000):
        assert_identical(stream(events[:60_000], profile, rng, max_chunk=max_chunk)[:2],
                         render(events[:60_000], profile))


def test_queue_patch_layout_and_reset():
    rng = np.random.default_rng(3)
    profile = load_profile("dart")
    events = random_events(80_000, 0, 12_000, 640, 480, seed=2)
    ref = render(events, profile)
    t, x, fb = stream(events, profile, rng, use_queue=True)
    assert_identical((t, x), ref)
    assert fb.n_timed == t.size and (fb.timings_ns()[: t.size] > 0).all()
    assert_identical(stream(events, profile, rng, layout="patch4")[:2],
                     render(events, profile, layout="patch4"))
    fb.reset()
    fb.ingest(events)
    fb.flush()
    again = fb.readouts()
    assert_identical((np.array([a for a, _ in again]), np.array([b for _, b in again])), ref)


def test_skipped_readouts_leave_the_state_exact():
    """A runtime that falls behind passes boundaries without tensors; the ones it does make are
    the same bytes as the full render (and render's start_us/end_us rely on it)."""
    rng = np.random.default_rng(4)
    profile = load_profile("ball")
    events = random_events(100_000, 1_000_000, 90_000, 640, 480, seed=3)
    t_all, x_all = render(events, profile)
    t_mid, x_mid = render(events, profile, start_us=1_040_000, end_us=1_070_000)
    sel = (t_all >= 1_040_000) & (t_all <= 1_070_000)
    assert_identical((t_mid, x_mid), (t_all[sel], x_all[sel]))
    fb = FilterBank(profile)
    got = []
    i = 0
    while i < events.size:  # skip everything but the newest boundary of each chunk
        n = int(rng.integers(1, 20_000))
        chunk = events[i:i + n]
        fb.ingest(chunk, lambda t, x: got.append((t, x.copy())),
                  skip_before_us=int(chunk["t"].max()) // 3000 * 3000)
        i += n
    assert 0 < len(got) < t_all.size
    for t, x in got:
        assert x.tobytes() == x_all[np.searchsorted(t_all, t)].tobytes()


def test_the_loop_api_feed_readout_into_skip_readout():
    """What the real-time loop calls: chunks cut at the boundaries (``feed``), each boundary
    made into a buffer of its own (``readout_into``) or passed (``skip_readout``). The tensors
    made are render()'s; the skipped ones leave the later ones exact."""
    rng = np.random.default_rng(7)
    profile = load_profile("dart")
    events = jittered(random_events(60_000, 2_000_000, 30_000, 640, 480, seed=8), rng)
    t_ref, x_ref = render(events, profile, layout="patch4")
    fb = FilterBank(profile, layout="patch4")
    dest = np.zeros(fb.shape, np.uint8)
    tt, i, made, in_crop = events["t"], 0, 0, 0
    assert not fb.window_has_events and fb.events_in_crop == 0
    while i < events.size:
        b = fb.next_boundary_us if fb.started else int(tt[0]) // 1000 * 1000 + 1000
        j = i + int(np.argmax(tt[i:] >= b)) if (tt[i:] >= b).any() else events.size
        assert fb.feed(events[i:j]) == 0  # nothing in a chunk cut at b passes b
        assert fb.window_has_events == (j > i)
        in_crop = fb.events_in_crop
        i = j
        if i == events.size:
            break
        if rng.random() < 0.3:
            assert fb.skip_readout() == b
        else:
            assert fb.readout_into(dest) == b
            assert dest.tobytes() == x_ref[np.searchsorted(t_ref, b)].tobytes()
            made += 1
        assert not fb.window_has_events
    assert made > 5 and in_crop == fb.counters["events"] > 0
    ahead = events[:1].copy()
    ahead["t"] = fb.next_boundary_us + 5_000  # a chunk past boundaries passes them bare
    n_before = fb.counters["readouts"]
    assert fb.feed(ahead) == 6 and fb.counters["readouts"] == n_before + 6


def test_advance_and_flush():
    profile = small_profile()
    events = random_events(2_000, 10_000_000, 4_500, 32, 24, seed=5)
    fb = FilterBank(profile)
    assert fb.flush() == 0 and fb.advance(10**9) == 0  # nothing before the first event
    fb.ingest(events)
    assert len(fb.readouts()) == 4  # 10_001_000 .. 10_004_000: an event has passed them
    assert fb.advance(10_006_000) == 2  # 10_005_000 (the last event's) and 10_006_000
    assert fb.flush() == 0  # the open window holds no event
    t = [r[0] for r in fb.readouts()]
    assert t[-1] == 10_006_000 and np.all(np.diff(t) == 1000)


def test_recording_file_streamed_from_bytes(tmp_path):
    """The whole edge path: EVT 3.0 bytes in arbitrary pieces -> decoder -> FilterBank, equal to
    render() of the file read at once."""
    rng = np.random.default_rng(6)
    profile = load_profile("dart")
    events = random_events(120_000, 2_000_000, 25_000, 640, 480, seed=6)
    path = write_events(tmp_path / "rec.raw", events, 640, 480, format="evt3")
    ref = render(read_events(path), profile)
    body = path.read_bytes()
    start = body.index(b"% end\n") + len(b"% end\n")
    dec = StreamDecoder("evt3", 640, 480, str(path))
    fb = FilterBank(profile)
    got = []
    i = start
    while i < len(body):
        n = int(rng.integers(1, 40_000))
        fb.ingest(dec.feed(body[i:i + n]), lambda t, x: got.append((t, x.copy())))
        i += n
    dec.close()
    fb.flush(lambda t, x: got.append((t, x.copy())))
    assert_identical((np.array([t for t, _ in got]), np.array([x for _, x in got])), ref)


@pytest.mark.parametrize("name, overrides", [
    ("roscodecs_evt3_1280x720_triggers.raw",
     {"sensor.width": 1280, "sensor.height": 720, "filterbank.downscale": 2,
      "filterbank.crop": [200, 60, 240, 240]}),
    ("expelliarmus_evt3_gen41_219596ev.raw",
     {"sensor.width": 1280, "sensor.height": 720, "filterbank.downscale": 3,
      "filterbank.crop": [93, 0, 240, 240]}),
])
def test_real_recording_streamed_equals_render(real_data, name, overrides):
    """A real sensor recording (EVT 3.0, with its timestamp regressions); its first 0.3 s."""
    rng = np.random.default_rng(7)
    profile = load_profile("dart", overrides)
    events = read_events(real_data / name)
    events = events[: np.searchsorted(events["t"], events["t"][0] + 300_000)]
    ref = render(events, profile)
    assert ref[1].any()
    t, x, fb = stream(events, profile, rng, max_chunk=3000)
    assert_identical((t, x), ref)
    assert fb.counters["events"] + fb.counters["outside"] == events.size


def test_kernels_are_cached_and_a_second_process_does_not_compile(tmp_path):
    """cache=True: the second process loads every kernel from the cache (NUMBA_DEBUG_CACHE
    reports each save and load)."""
    from numba.core.caching import FunctionCache

    for fn in (K.ingest, K.readout, K._fold, K._step_weights, K._run, K._run10, K._one,
               K._offset):
        assert isinstance(fn._cache, FunctionCache), fn
    code = ("import numpy as np\nfrom edge_ttc.events import make_events\n"
            "from edge_ttc.filterbank import FilterBank\n"
            "fb = FilterBank('dart')\n"
            "fb.ingest(make_events([0, 5000], [300, 300], [200, 200], [0, 1]))\nfb.flush()\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "NUMBA_DEBUG_CACHE": "1"}
    runs = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, check=True).stdout for _ in range(2)]
    assert "data saved" in runs[0]
    assert "data saved" not in runs[1] and "data loaded" in runs[1]
