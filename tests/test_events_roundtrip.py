"""Writer/reader round trips (EVT 3.0 and EVT 2.0; EVT 2.1 in the triggers, chunked and split
tests) on random streams, including streams that cross the EVT 3.0 24-bit and the EVT 2.0 34-bit
time wraps, and chunked reads at every size."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge_ttc.events import (
    EVENT_DTYPE,
    TRIGGER_DTYPE,
    StreamDecoder,
    iter_events,
    read_events,
    read_triggers,
    write_events,
)
from edge_ttc.events.reader import EventReader

W, H = 640, 480
EVT3_WRAP = 1 << 24
EVT2_WRAP = 1 << 34


@st.composite
def event_streams(draw, max_gap_us: int, t0_max: int):
    """Sorted streams with repeated timestamps, row runs (vector words) and big time gaps."""
    n_groups = draw(st.integers(0, 40))
    t = draw(st.integers(0, t0_max))
    rows = []
    for _ in range(n_groups):
        t += draw(st.one_of(st.just(0), st.integers(1, 5000), st.integers(0, max_gap_us)))
        y = draw(st.integers(0, H - 1))
        p = draw(st.integers(0, 1))
        if draw(st.booleans()):  # a run along one row, as a moving edge makes
            x0 = draw(st.integers(0, W - 40))
            xs = sorted(set(draw(st.lists(st.integers(x0, x0 + 39), min_size=1, max_size=30))))
        else:
            xs = draw(st.lists(st.integers(0, W - 1), min_size=1, max_size=5))
        rows += [(t, x, y, p) for x in xs]
    return np.array(rows, dtype=EVENT_DTYPE) if rows else np.empty(0, EVENT_DTYPE)


def _roundtrip(tmp_path, ev, fmt, triggers=None):
    path = write_events(tmp_path / f"rt.{fmt}.raw", ev, W, H, format=fmt, triggers=triggers)
    return path, read_events(path)


SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


@SETTINGS
@given(event_streams(max_gap_us=3_000_000, t0_max=EVT3_WRAP + 10_000_000))
def test_evt3_roundtrip(tmp_path, ev):
    _, back = _roundtrip(tmp_path, ev, "evt3")
    assert np.array_equal(back, ev)


@SETTINGS
@given(event_streams(max_gap_us=3_000_000, t0_max=EVT3_WRAP + 10_000_000))
def test_evt2_roundtrip(tmp_path, ev):
    _, back = _roundtrip(tmp_path, ev, "evt2")
    assert np.array_equal(back, ev)


@SETTINGS
@given(event_streams(max_gap_us=20_000_000, t0_max=EVT3_WRAP - 1))
def test_evt3_crosses_24bit_wrap(tmp_path, ev):
    # Shift the stream so that it starts just before the wrap and ends after it.
    if ev.size:
        ev = ev.copy()
        ev["t"] += EVT3_WRAP - 1000 - ev["t"][0]
        ev = np.concatenate([ev, ev[-1:]])
        ev["t"][-1] += 2 * EVT3_WRAP + 17
    _, back = _roundtrip(tmp_path, ev, "evt3")
    assert np.array_equal(back, ev)


@SETTINGS
@given(event_streams(max_gap_us=5_000_000, t0_max=1000))
def test_evt2_crosses_34bit_wrap(tmp_path, ev):
    # The stream, then the same stream again one wrap (4.77 h) later.
    first = np.array([(0, 1, 2, 1)], dtype=EVENT_DTYPE)
    later = ev.copy()
    later["t"] += EVT2_WRAP
    ev = np.concatenate([first, ev, later])
    _, back = _roundtrip(tmp_path, ev, "evt2")
    assert np.array_equal(back, ev)


def test_triggers_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    ev = np.zeros(500, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(0, 30_000_000, 500))
    ev["x"], ev["y"], ev["p"] = rng.integers(0, W, 500), rng.integers(0, H, 500), 1
    tr = np.zeros(7, TRIGGER_DTYPE)
    tr["t"] = np.sort(rng.integers(0, 30_000_000, 7))
    tr["value"], tr["id"] = [0, 1, 0, 1, 0, 1, 0], [0, 0, 1, 1, 2, 3, 0]
    for fmt in ("evt3", "evt2", "evt21"):
        path, back = _roundtrip(tmp_path, ev, fmt, triggers=tr)
        assert np.array_equal(back, ev)
        assert np.array_equal(read_triggers(path), tr)


def test_evt3_writer_uses_vector_words(tmp_path):
    # 100 rows, each with a 60-pixel edge at one timestamp: vectors beat one word per event.
    rows = [(1000 + r, x, r, 1) for r in range(100) for x in range(100, 160)]
    ev = np.array(rows, dtype=EVENT_DTYPE)
    path, back = _roundtrip(tmp_path, ev, "evt3")
    assert np.array_equal(back, ev)
    words = np.fromfile(path, dtype="<u2", offset=_body_offset(path))
    kinds = np.bincount(words >> 12, minlength=16)
    assert kinds[0x4] > 0 and kinds[0x3] == 100
    assert words.size < ev.size / 4


def _body_offset(path) -> int:
    data = path.read_bytes()
    return data.index(b"% end\n") + len(b"% end\n")


def test_chunked_reading_every_chunk_size(tmp_path):
    rng = np.random.default_rng(2)
    rows = []
    for t in np.sort(rng.integers(0, 50_000, 60)):
        y, p, width = int(rng.integers(0, H)), int(rng.integers(0, 2)), int(rng.integers(1, 15))
        rows += [(t, x, y, p) for x in range(200, 200 + width)]  # row runs: vector words
    ev = np.array(rows, dtype=EVENT_DTYPE)
    for fmt in ("evt3", "evt2", "evt21"):
        path = write_events(tmp_path / f"c.{fmt}.raw", ev, W, H, format=fmt)
        whole = read_events(path)
        assert np.array_equal(whole, ev)
        for n in range(1, ev.size + 2):
            assert np.array_equal(np.concatenate(list(iter_events(path, chunk_events=n))), whole)
        for block in (1, 2, 3, 5, 7, 64, 1000):  # file read sizes that cut words anywhere
            reader = EventReader(path, block_bytes=block)
            assert np.array_equal(np.concatenate(list(reader.blocks())), whole)
            reused = [b.copy() for b in EventReader(path, block_bytes=block).blocks(reuse=True)]
            assert np.array_equal(np.concatenate(reused), whole)


def test_stream_decoder_split_at_every_byte(tmp_path):
    ev = np.array([(5000 + i // 7, 100 + i % 7 * 2, 50 + i // 7, i % 2) for i in range(70)],
                  dtype=EVENT_DTYPE)
    for fmt in ("evt3", "evt2", "evt21"):
        path = write_events(tmp_path / f"s.{fmt}.raw", ev, W, H, format=fmt)
        body = path.read_bytes()[_body_offset(path):]
        for cut in range(len(body) + 1):
            dec = StreamDecoder(fmt, W, H)
            got = np.concatenate([dec.feed(body[:cut]), dec.feed(body[cut:])])
            dec.close()
            assert np.array_equal(got, ev), (fmt, cut)


def test_streaming_across_map_windows_and_without_mmap(tmp_path, monkeypatch):
    """Blocks come from successive memory maps of the file (windows far smaller than the file
    here, cutting words and blocks anywhere), and from plain reads where mapping fails or the
    file grew after it was opened; every way gives the whole read's events."""
    from edge_ttc.events import reader as R

    rng = np.random.default_rng(4)
    n = 30_000
    ev = np.zeros(n, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(0, 2_000_000, n))
    ev["x"], ev["y"], ev["p"] = rng.integers(0, W, n), rng.integers(0, H, n), rng.integers(0, 2, n)
    for fmt in ("evt3", "evt2", "evt21"):
        path = write_events(tmp_path / f"m.{fmt}.raw", ev, W, H, format=fmt)
        whole = read_events(path)
        assert np.array_equal(whole, ev)
        monkeypatch.setattr(R, "MAP_WINDOW", 3 * 4096 + 5)  # ends off word boundaries
        for block in (1000, 4096, 9999):
            got = [b.copy() for b in EventReader(path, block_bytes=block).blocks(reuse=True)]
            assert np.array_equal(np.concatenate(got), whole), (fmt, block)
        monkeypatch.undo()

        def no_mmap(*args, **kwargs):
            raise OSError("cannot map")

        monkeypatch.setattr(R.mmap, "mmap", no_mmap)
        assert np.array_equal(np.concatenate(list(EventReader(path).blocks())), whole)
        monkeypatch.undo()
        plain = EventReader(path, block_bytes=4095, mapped=False)  # the runtime's way
        assert np.array_equal(np.concatenate(list(plain.blocks())), whole)

        half = _body_offset(path) + (path.stat().st_size - _body_offset(path)) // 2
        data = path.read_bytes()
        path.write_bytes(data[:half])
        reader = EventReader(path)  # opened on the first half; the rest arrives before reading
        path.write_bytes(data)
        assert np.array_equal(np.concatenate(list(reader.blocks())), whole)
