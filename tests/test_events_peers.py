"""Our reader against third-party readers on the real recordings, where they are right (see
the data README: faery holds EVT 3.0 time so that it never goes back; expelliarmus 1.1.12 counts
every EVT 3.0 TIME_LOW decrease as a wrap and stops at an EXT_TRIGGER word), and the benchmark's
tiled streams: the recordings' own words, repeated with time running on."""

from __future__ import annotations

import numpy as np
import pytest

from edge_ttc.events import read_events
from edge_ttc.events.bench import REAL_STREAMS, tile_raw

RAW = ["expelliarmus_evt3_gen41_219596ev.raw", "expelliarmus_evt3_gen41_5000ev.raw",
       "roscodecs_evt3_1280x720_triggers.raw", "expelliarmus_evt2_gen3_539481ev.raw",
       "expelliarmus_faery_evt2_gen3_521252ev.raw"]


def _cols(a, p="p"):
    return [a[k].astype(np.int64) for k in ("x", "y")] + [a[p].astype(np.int64)]


@pytest.mark.parametrize("name", RAW)
def test_equal_to_faery(real_data, name):
    faery = pytest.importorskip("faery")
    ours = read_events(real_data / name)
    theirs = np.concatenate(list(faery.events_stream_from_file(real_data / name)))
    assert theirs.size == ours.size
    for a, b in zip(_cols(theirs, "on"), _cols(ours), strict=True):
        assert np.array_equal(a, b)
    t, ft = ours["t"].astype(np.int64), theirs["t"].astype(np.int64)
    if "evt2" in name:
        assert np.array_equal(ft, t)
    else:  # EVT 3.0 time words step back a little; faery holds the latest it has seen
        assert np.all(np.diff(ft) >= 0) and np.all(ft >= t) and np.all(ft - t < 4096)


@pytest.mark.parametrize("name", [n for n in RAW if not n.startswith("roscodecs")])
def test_equal_to_expelliarmus(real_data, name):
    wizard = pytest.importorskip("expelliarmus").Wizard
    ours = read_events(real_data / name)
    theirs = wizard(encoding="evt3" if "evt3" in name else "evt2",
                    fpath=str(real_data / name)).read()
    assert theirs.size == ours.size
    for a, b in zip(_cols(theirs), _cols(ours), strict=True):
        assert np.array_equal(a, b)
    if "evt2" in name:  # its EVT 3.0 timestamps are wrong
        assert np.array_equal(theirs["t"].astype(np.int64), ours["t"].astype(np.int64))


@pytest.mark.parametrize("name", RAW)
def test_equal_to_evlib(real_data, name):
    evlib = pytest.importorskip("evlib")
    ours = read_events(real_data / name)
    df = evlib.load_events(str(real_data / name), sort=False).collect()
    assert len(df) == ours.size
    assert np.array_equal(df["t"].dt.total_microseconds().to_numpy(), ours["t"])
    assert np.array_equal(df["x"].to_numpy(), ours["x"])
    assert np.array_equal(df["y"].to_numpy(), ours["y"])
    assert np.array_equal(df["polarity"].to_numpy() > 0, ours["p"] == 1)


@pytest.mark.parametrize("stream", sorted(REAL_STREAMS))
def test_tiled_stream_is_the_recording_repeated_later(real_data, tmp_path, stream):
    name, fmt = REAL_STREAMS[stream]
    one = read_events(real_data / name)
    n = tile_raw(real_data / name, tmp_path / "tiled.raw", fmt, 2 * one.size + 1)
    assert n == 3 * one.size
    tiled = read_events(tmp_path / "tiled.raw")
    assert tiled.size == n
    unit = 4096 if fmt == "evt3" else 64  # one TIME_HIGH step
    shift = int(tiled["t"][one.size] - one["t"][0])
    assert shift % unit == 0 and shift > int(one["t"].max() - one["t"][0])
    for k in range(3):
        copy = tiled[k * one.size:(k + 1) * one.size]
        assert np.array_equal(copy["t"] - k * shift, one["t"])
        for a, b in zip(_cols(copy), _cols(one), strict=True):
            assert np.array_equal(a, b)
