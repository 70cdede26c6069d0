"""Decoding the real sensor recordings in ../shared/data/real gives the reference values of its
README exactly: count, t_min, t_max, sum_x, sum_y, n_on, sum_t, and the roscodecs triggers."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from edge_ttc.events import iter_events, open_recording, read_events, read_triggers
from edge_ttc.events.reader import EventReader

# N-CARS DAT files state no geometry; the ATIS sensor they come from is 304x240.
GEOMETRY = {
    "expelliarmus_ncars_obj_004397_td.dat": (304, 240),
    "tonic_sample_ncars.dat": (304, 240),
}
FORMAT = {".raw": None, ".dat": "dat", ".aedat4": "aedat4"}


def reference_table(readme: Path) -> dict[str, dict[str, int]]:
    """The '## Reference values' table of the data README, read as the README states it."""
    text = readme.read_text()
    section = text.split("## Reference values", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 9 and re.fullmatch(r"\d+", cells[1]):
            keys = ("n", "t_min", "t_max", "span", "sum_x", "sum_y", "n_on", "sum_t")
            rows[cells[0]] = dict(zip(keys, map(int, cells[1:]), strict=True))
    return rows


@pytest.fixture(scope="module")
def references(real_data):
    table = reference_table(real_data / "README.md")
    assert len(table) == 9, "the README reference table changed shape"
    return table


def _names():
    from conftest import REAL_DATA

    if not REAL_DATA.is_dir():
        return ["(absent)"]
    return sorted(p.name for p in REAL_DATA.iterdir() if p.suffix in (".raw", ".dat", ".aedat4"))


@pytest.mark.parametrize("name", _names())
def test_reference_values(real_data, references, name):
    ev = read_events(real_data / name, geometry=GEOMETRY.get(name))
    ref = references[name]
    t = ev["t"].astype(np.int64)
    fmt = open_recording(real_data / name, geometry=GEOMETRY.get(name)).format
    sum_t = int((t - t.min()).sum()) if fmt == "aedat4" else int(t.sum())
    got = {
        "n": ev.size,
        "t_min": int(t.min()),
        "t_max": int(t.max()),
        "sum_x": int(ev["x"].sum(dtype=np.int64)),
        "sum_y": int(ev["y"].sum(dtype=np.int64)),
        "n_on": int(ev["p"].sum(dtype=np.int64)),
        "sum_t": sum_t,
    }
    assert got == {k: ref[k] for k in got}


def test_formats_detected_by_content(real_data, tmp_path):
    expect = {".dat": "dat", ".aedat4": "aedat4"}
    for name in _names():
        info = open_recording(real_data / name, geometry=GEOMETRY.get(name))
        if name.endswith(".raw"):
            assert info.format == ("evt3" if "evt3" in name else "evt2")
        else:
            assert info.format == expect[Path(name).suffix]
        # A misleading extension changes nothing: the header decides.
        renamed = tmp_path / (Path(name).stem + ".txt")
        renamed.write_bytes((real_data / name).read_bytes())
        assert open_recording(renamed, geometry=GEOMETRY.get(name)).format == info.format


def test_geometry_from_plugin_name(real_data):
    # The expelliarmus files have only old-style headers: the plug-in name gives the size.
    assert open_recording(real_data / "expelliarmus_evt3_gen41_5000ev.raw").width == 1280
    info = open_recording(real_data / "expelliarmus_evt2_gen3_539481ev.raw")
    assert (info.width, info.height) == (640, 480)


def test_roscodecs_triggers_and_skipped_words(real_data):
    path = real_data / "roscodecs_evt3_1280x720_triggers.raw"
    tr = read_triggers(path)
    assert tr.tolist() == [(14547491, 0, 0), (14549491, 1, 0)]
    reader = EventReader(path)
    for _ in reader.blocks():
        pass
    # OTHERS 15688 + CONTINUED_4 12512 + CONTINUED_12 25024 (README word-type counts)
    assert reader.counters["skipped_words"] == 15688 + 12512 + 25024
    assert reader.counters["corrupt_words"] == 0


def test_dat_matches_reference_npy(real_data):
    ref = np.load(real_data / "expelliarmus_ncars_obj_004397_td.reference.npy")
    ev = read_events(real_data / "expelliarmus_ncars_obj_004397_td.dat", geometry=(304, 240))
    for k in "txyp":
        np.testing.assert_array_equal(ev[k].astype(np.int64), ref[k].astype(np.int64))


@pytest.mark.parametrize(
    "name", ["expelliarmus_evt3_gen41_219596ev.raw", "expelliarmus_evt2_gen3_539481ev.raw",
             "aestream_davis346.aedat4"]
)
def test_streaming_equals_whole_read(real_data, name):
    whole = read_events(real_data / name)
    for n in (1, 4999, 65536):
        parts = list(iter_events(real_data / name, chunk_events=n))
        assert all(p.size == n for p in parts[:-1])
        assert np.array_equal(np.concatenate(parts), whole)
    windows = list(iter_events(real_data / name, window_us=1000))
    assert np.array_equal(np.concatenate(windows), whole)
    span = int(whole["t"].max() // 1000 - whole["t"][0] // 1000) + 1
    assert len(windows) == span
