"""Bad input: clear one-line errors (exit 2) and typed exceptions; truncated and corrupt files
keep every good event."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

from edge_ttc.errors import EventFormatError, EventFormatWarning
from edge_ttc.events import EVENT_DTYPE, read_events, write_events
from edge_ttc.events.example import looming_disc_events
from edge_ttc.events.reader import EventReader


def info(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "edge_ttc.cli", "info", *args],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def _bad_files(tmp_path):
    rng = np.random.default_rng(7)
    noise = rng.integers(0, 256, 4096, dtype=np.uint8)
    noise[0] = 0x11  # neither '%' nor '#': random bytes, not a header
    files = {
        "empty": tmp_path / "empty.raw",
        "random": tmp_path / "random.raw",
        "no_geometry": tmp_path / "nogeo.raw",
        "text": tmp_path / "notes.txt",
        "directory": tmp_path / "adir",
        "missing": tmp_path / "missing.raw",
    }
    files["empty"].write_bytes(b"")
    files["random"].write_bytes(noise.tobytes())
    files["no_geometry"].write_bytes(b"% evt 3.0\n% date 2026-01-01\n" + b"\x00\x80\x01\x60" * 8)
    files["text"].write_text("this is a text file\nwith two lines\n")
    files["directory"].mkdir()
    return files


@pytest.mark.parametrize("kind", ["empty", "random", "no_geometry", "text", "directory", "missing"])
def test_bad_input_cli_one_line_exit_2(tmp_path, kind):
    path = _bad_files(tmp_path)[kind]
    res = info(str(path))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr
    assert str(path) in lines[0]
    with pytest.raises(EventFormatError, match=str(path.name)):
        read_events(path)


def test_missing_geometry_can_be_given(tmp_path):
    path = _bad_files(tmp_path)["no_geometry"]
    res = info(str(path), "--geometry", "640x480", "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["width"] == 640
    assert info(str(path), "--geometry", "640y480").returncode == 2


def _recording(tmp_path, fmt):
    ev = looming_disc_events(duration_us=8000)
    return write_events(tmp_path / f"good.{fmt}.raw", ev, 640, 480, format=fmt), ev


def _split(path):
    data = path.read_bytes()
    end = data.index(b"% end\n") + 6
    return data[:end], data[end:]


@pytest.mark.parametrize("fmt,cut", [("evt3", 1), ("evt2", 1), ("evt2", 2), ("evt2", 3)])
def test_truncated_mid_word_is_a_warning(tmp_path, fmt, cut):
    path, ev = _recording(tmp_path, fmt)
    head, body = _split(path)
    word = 2 if fmt == "evt3" else 4
    cut_path = tmp_path / "cut.raw"
    cut_path.write_bytes(head + body + b"\x00" * cut)  # a partial word appended at the end
    with pytest.warns(EventFormatWarning, match="truncated"):
        back = read_events(cut_path)
    assert np.array_equal(back, ev)
    # Cut in the middle of the body: every complete event before the cut survives.
    cut_path.write_bytes(head + body[: (len(body) // word // 2) * word + cut])
    with pytest.warns(EventFormatWarning, match="truncated"):
        back = read_events(cut_path)
    assert back.size > 0 and np.array_equal(back, ev[: back.size])
    res = info(str(cut_path))
    assert res.returncode == 0 and "truncated" in res.stderr


def test_truncated_mid_vector(tmp_path):
    rows = [(1000, x, 10, 1) for x in range(100, 124)] + [(1001, x, 11, 0) for x in range(50, 70)]
    ev = np.array(rows, dtype=EVENT_DTYPE)
    path = write_events(tmp_path / "v.raw", ev, 640, 480)
    head, body = _split(path)
    words = np.frombuffer(body, dtype="<u2")
    second_base = np.flatnonzero(words >> 12 == 0x3)[1]
    # The camera was unplugged right after the second run's VECT_BASE_X and one VECT_12 word.
    cut = tmp_path / "cutv.raw"
    cut.write_bytes(head + words[: second_base + 2].tobytes())
    back = read_events(cut)
    assert np.array_equal(back, ev[: 24 + np.count_nonzero(np.arange(50, 62) < 70)])


@pytest.mark.parametrize("fmt", ["evt3", "evt2"])
def test_corrupt_words_are_skipped_and_counted(tmp_path, fmt):
    path, ev = _recording(tmp_path, fmt)
    head, body = _split(path)
    word = np.dtype("<u2" if fmt == "evt3" else "<u4")
    words = np.frombuffer(body, dtype=word)
    rng = np.random.default_rng(3)
    bad_types = [0x1, 0x9, 0xB, 0xC, 0xD] if fmt == "evt3" else [0x2, 0x3, 0x5, 0x7, 0x9, 0xC]
    shift = 12 if fmt == "evt3" else 28
    where = np.sort(rng.choice(np.arange(1, words.size), 40, replace=False))
    junk = (rng.choice(bad_types, 40) << shift) | rng.integers(0, 1 << 11, 40)
    corrupted = np.insert(words, where, junk.astype(word))
    bad = tmp_path / "corrupt.raw"
    bad.write_bytes(head + corrupted.tobytes())
    reader = EventReader(bad)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        back = np.concatenate(list(reader.blocks()))
    assert np.array_equal(back, ev)
    assert reader.counters["corrupt_words"] == 40
    assert any("corrupt" in str(w.message) for w in caught)


@pytest.mark.parametrize("fmt", ["evt3", "evt2"])
def test_events_outside_geometry_dropped_and_counted(tmp_path, fmt):
    # EVT 2.0 decodes a run optimistically and redoes it when it held such an event: the
    # events before and after the bad ones in the same run must come out once, in order.
    ev = np.array([(10, 5, 5, 1), (11, 700, 5, 1), (12, 5, 500, 0), (13, 6, 6, 0)], EVENT_DTYPE)
    path = write_events(tmp_path / "big.raw", ev, 1280, 720, format=fmt)
    data = path.read_bytes().replace(b"height=720;width=1280", b"height=480;width=640")
    data = data.replace(b"% geometry 1280x720", b"% geometry 640x480")
    (tmp_path / "small.raw").write_bytes(data)
    reader = EventReader(tmp_path / "small.raw")
    with pytest.warns(EventFormatWarning, match="outside"):
        back = np.concatenate(list(reader.blocks()))
    assert back.tolist() == [(10, 5, 5, 1), (13, 6, 6, 0)]
    assert reader.counters["out_of_geometry"] == 2


def test_info_json_keys(tmp_path):
    path, ev = _recording(tmp_path, "evt3")
    res = info(str(path), "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    for key in ("path", "format", "width", "height", "events", "t_min_us", "t_max_us",
                "duration_s", "rate_mev_s", "triggers"):
        assert key in s
    assert s["events"] == ev.size and s["format"] == "evt3"
    assert s["t_min_us"] == int(ev["t"].min()) and s["t_max_us"] == int(ev["t"].max())


def test_info_example_needs_no_file():
    res = info("--example", "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["events"] > 1000
