"""EVT 2.1: written and read back exactly (random streams, the 34-bit wrap, triggers), equal to
a third-party reader (evlib), the older word order, detection by the header alone, and `info`
on it like any other format."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from test_events_roundtrip import EVT2_WRAP, EVT3_WRAP, H, W, event_streams

from edge_ttc.errors import EventFormatError, EventFormatWarning
from edge_ttc.events import (
    EVENT_DTYPE,
    TRIGGER_DTYPE,
    open_recording,
    read_events,
    read_triggers,
    write_events,
)
from edge_ttc.events.reader import EventReader

SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def _split(path):
    data = path.read_bytes()
    end = data.index(b"% end\n") + 6
    return data[:end], data[end:]


def _random(n, seed=0, t_max=30_000_000):
    rng = np.random.default_rng(seed)
    ev = np.zeros(n, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(0, t_max, n))
    ev["x"], ev["y"], ev["p"] = rng.integers(0, W, n), rng.integers(0, H, n), rng.integers(0, 2, n)
    return ev


@SETTINGS
@given(event_streams(max_gap_us=3_000_000, t0_max=EVT3_WRAP + 10_000_000))
def test_evt21_roundtrip(tmp_path, ev):
    path = write_events(tmp_path / "rt.raw", ev, W, H, format="evt21")
    assert open_recording(path).format == "evt21"
    assert np.array_equal(read_events(path), ev)


@SETTINGS
@given(event_streams(max_gap_us=5_000_000, t0_max=1000))
def test_evt21_crosses_34bit_wrap(tmp_path, ev):
    later = ev.copy()
    later["t"] += EVT2_WRAP
    ev = np.concatenate([np.array([(0, 1, 2, 1)], dtype=EVENT_DTYPE), ev, later])
    path = write_events(tmp_path / "wrap.raw", ev, W, H, format="evt21")
    assert np.array_equal(read_events(path), ev)


def test_evt21_triggers_and_vector_words(tmp_path):
    rows = [(1000 + r, x, r, r % 2) for r in range(100) for x in range(96, 160)]
    ev = np.sort(np.concatenate([_random(3000), np.array(rows, EVENT_DTYPE)]), order="t",
                 kind="stable")
    tr = np.zeros(5, TRIGGER_DTYPE)
    tr["t"] = [0, 1000, 1001, 5_000_000, 29_000_000]
    tr["value"], tr["id"] = [1, 0, 1, 0, 1], [0, 31, 2, 2, 17]
    path = write_events(tmp_path / "tr.raw", ev, W, H, format="evt21", triggers=tr)
    assert np.array_equal(read_events(path), ev)
    assert np.array_equal(read_triggers(path), tr)
    words = np.frombuffer(_split(path)[1], dtype="<u8")
    cd = words[(words >> np.uint64(60)) <= 1]
    assert cd.size <= 3000 + 100 * 2  # each 64-column row run fits two 32-column words


def test_evt21_matches_evlib(tmp_path):
    evlib = pytest.importorskip("evlib")
    rows = [(7000 + r, x, 3 * r, 1) for r in range(80) for x in range(30, 75)]
    ev = np.sort(np.concatenate([_random(20_000, 3), np.array(rows, EVENT_DTYPE)]),
                 order="t", kind="stable")
    path = write_events(tmp_path / "peer.raw", ev, W, H, format="evt21")
    df = evlib.load_events(str(path), sort=False).collect()
    theirs = np.zeros(len(df), EVENT_DTYPE)
    theirs["t"] = df["t"].dt.total_microseconds().to_numpy()
    theirs["x"], theirs["y"] = df["x"].to_numpy(), df["y"].to_numpy()
    theirs["p"] = df["polarity"].to_numpy() > 0
    assert np.array_equal(theirs, read_events(path))
    assert np.array_equal(theirs, ev)


@pytest.mark.parametrize("how", ["format option", "header line"])
def test_evt21_legacy_word_order(tmp_path, how):
    ev = _random(5000, 5)
    path = write_events(tmp_path / "little.raw", ev, W, H, format="evt21")
    head, body = _split(path)
    words = np.frombuffer(body, dtype="<u8")
    swapped = (words << np.uint64(32)) | (words >> np.uint64(32))
    if how == "format option":
        head = head.replace(b"width=640", b"width=640;endianness=legacy")
    else:
        head = head.replace(b"% endianness little", b"% endianness legacy")
    legacy = tmp_path / "legacy.raw"
    legacy.write_bytes(head + swapped.tobytes())
    assert open_recording(legacy).endianness == "legacy"
    assert np.array_equal(read_events(legacy), ev)
    assert np.array_equal(np.concatenate(list(EventReader(legacy, block_bytes=1000).blocks())),
                          ev)
    legacy.write_bytes(head.replace(b"legacy", b"big") + swapped.tobytes())
    with pytest.raises(EventFormatError, match="endianness 'big'"):
        open_recording(legacy)


@pytest.mark.parametrize("lines", [
    b"% evt 2.1\n% geometry 640x480\n% end\n",                   # faery's and evlib's key
    b"% format EVT21;height=480;width=640\n% end\n",              # OpenEB's
])
def test_evt21_detected_by_its_header(tmp_path, lines):
    ev = _random(500, 6)
    _, body = _split(write_events(tmp_path / "a.raw", ev, W, H, format="evt21"))
    path = tmp_path / "b.dat"  # the extension says nothing
    path.write_bytes(lines + body)
    info = open_recording(path)
    assert (info.format, info.width, info.height) == ("evt21", W, H)
    assert np.array_equal(read_events(path), ev)


def test_evt21_truncated_and_corrupt_keep_good_events(tmp_path):
    ev = _random(3000, 7)
    path = write_events(tmp_path / "good.raw", ev, W, H, format="evt21")
    head, body = _split(path)
    for cut in range(1, 8):
        path.write_bytes(head + body + b"\x00" * cut)
        with pytest.warns(EventFormatWarning, match="truncated"):
            assert np.array_equal(read_events(path), ev)
    words = np.frombuffer(body, dtype="<u8")
    where = np.sort(np.random.default_rng(8).choice(np.arange(1, words.size), 25, replace=False))
    junk = (np.uint64(0x9) << np.uint64(60)) | np.uint64(12345)
    path.write_bytes(head + np.insert(words, where, junk).tobytes())
    reader = EventReader(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        back = np.concatenate(list(reader.blocks()))
    assert np.array_equal(back, ev) and reader.counters["corrupt_words"] == 25
    assert any("corrupt" in str(w.message) for w in caught)


def test_info_takes_evt21(tmp_path):
    ev = _random(4000, 9)
    path = write_events(tmp_path / "i.raw", ev, W, H, format="evt21")
    res = subprocess.run([sys.executable, "-m", "edge_ttc.cli", "info", str(path), "--json"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert (s["format"], s["events"], s["t_min_us"]) == ("evt21", ev.size, int(ev["t"][0]))
