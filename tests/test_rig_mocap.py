"""Motion-capture exports as VICON Nexus, OptiTrack Motive and plain CSV write them; gaps,
units, marker names; the smoother the trajectories go through."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from edge_ttc.rig.errors import MocapError, RigWarning
from edge_ttc.rig.mocap import (
    AnalogChannel,
    MocapData,
    loess,
    marker_track,
    read_mocap,
    write_generic,
    write_optitrack,
    write_vicon,
)

# What Nexus writes (shape of a real export): a Devices section with sub-frames, a blank row,
# Trajectories with subject:marker names over X, units row, empty cells for lost samples.
VICON = """Devices\r
1000\r
,,Sync Box - Voltage,\r
Frame,Sub Frame,IR,Spare\r
,,V,V\r
1,0,0.01,0\r
1,1,0.02,0\r
1,2,4.99,0\r
1,3,5.00,0\r
1,4,5.01,0\r
1,5,4.98,0\r
1,6,0.03,0\r
1,7,0.00,0\r
1,8,0.01,0\r
1,9,0.02,0\r
2,0,0.01,0\r
\r
Trajectories\r
100\r
,,Ball:Ball,,,Board:B1,,\r
Frame,Sub Frame,X,Y,Z,X,Y,Z\r
,,mm,mm,mm,mm,mm,mm\r
1,0,100.5,200.25,1000,10,20,30\r
2,0,,,,10,20,30\r
3,0,100.5,200.25,980.4,10,20,30\r
"""

OPTITRACK = (
    "Format Version,1.23,Take Name,Take 2024-01-01 10.00.00 AM,Capture Frame Rate,240.000000,"
    "Export Frame Rate,240.000000,Capture Start Time,2024-01-01 10.00.00.000 AM,"
    "Total Frames in Take,3,Total Exported Frames,3,Rotation Type,Quaternion,"
    "Length Units,Meters,Coordinate Space,Global\n"
    "\n"
    ",Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,"
    "Marker,Marker,Marker\n"
    ",Name,Dart,Dart,Dart,Dart,Dart,Dart,Dart,Dart:Tip,Dart:Tip,Dart:Tip\n"
    ",ID,1,1,1,1,1,1,1,2,2,2\n"
    ",,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Position,Position,"
    "Position\n"
    "Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,X,Y,Z\n"
    "0,0.000000,0,0,0,1,0.1,1.2,0.5,0.1,1.2,0.46\n"
    "1,0.004167,0,0,0,1,0.1,1.2,0.45,,,\n"
    "2,0.008333,0,0,0,1,0.1,1.2,0.40,0.1,1.2,0.36\n"
)


def test_vicon_sections_units_subframes_and_missing_cells(tmp_path):
    p = tmp_path / "trial.csv"
    p.write_bytes(VICON.encode())
    d = read_mocap(p, "vicon")
    assert d.rate_hz == 100 and d.frames.tolist() == [1, 2, 3]
    assert set(d.markers) == {"Ball:Ball", "Board:B1"}
    ball = d.marker("Ball")  # the part after the subject resolves
    np.testing.assert_allclose(ball[0], [0.1005, 0.20025, 1.0])
    assert np.isnan(ball[1]).all() and d.stated_units["Ball:Ball"] == "mm"
    ir = d.channel("IR")
    assert ir.name == "Sync Box - Voltage/IR" and ir.unit == "V"
    # sub-frame k of frame f is at (f - 1)/100 + k/1000 s
    np.testing.assert_allclose(ir.t_s[:3], [0.0, 0.001, 0.002])
    np.testing.assert_allclose(ir.t_s[-1], 0.01)
    assert d.channel("Spare").name == "Sync Box - Voltage/Spare"


def test_optitrack_header_rows_and_length_unit(tmp_path):
    p = tmp_path / "take.csv"
    p.write_text(OPTITRACK)
    d = read_mocap(p, "optitrack")
    assert d.rate_hz == 240 and set(d.markers) == {"Dart", "Dart:Tip"}
    np.testing.assert_allclose(d.markers["Dart"][:, 2], [0.5, 0.45, 0.40])
    assert np.isnan(d.marker("Dart:Tip")[1]).all()
    np.testing.assert_allclose(d.t_s, [0, 0.004167, 0.008333])
    mm = p.with_name("take_mm.csv")
    mm.write_text(OPTITRACK.replace("Length Units,Meters", "Length Units,Millimeters"))
    assert read_mocap(mm, "optitrack").markers["Dart"][0, 2] == pytest.approx(0.0005)


def test_generic_csv_time_and_length_units_from_the_header(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text("t_ms,ball_x_mm,ball_y_mm,ball_z_mm,ir\n0,1,2,3,0\n2,1,2,,5\n4,1,2,2.5,0\n")
    d = read_mocap(p, "generic")
    np.testing.assert_allclose(d.t_s, [0, 0.002, 0.004])
    np.testing.assert_allclose(d.markers["ball"][0], [0.001, 0.002, 0.003])
    assert np.isnan(d.markers["ball"][1]).any() and d.rate_hz == pytest.approx(500)
    assert d.channel("ir").values.tolist() == [0, 5, 0]
    bare = tmp_path / "bare.csv"
    bare.write_text("time,ball_x,ball_y,ball_z\n0,1,2,3\n1,1,2,3\n")
    with pytest.raises(MocapError, match="--time-unit"):
        read_mocap(bare, "generic")
    with pytest.raises(MocapError, match="states no length unit; pass --units"):
        read_mocap(bare, "generic", time_unit="s")
    assert read_mocap(bare, "generic", units="m", time_unit="s").markers["ball"][0, 0] == 1.0


def _data(n=200, rate=500.0, seed=0) -> MocapData:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    ball = np.column_stack([0.1 + 0.2 * t, -0.3 + 0.0 * t, 1.0 - 4.0 * t - 4.9 * t * t])
    ball += rng.normal(0, 2e-4, ball.shape)
    ball[50:53] = np.nan
    ta = np.arange(n * 20) / (rate * 20)
    ch = AnalogChannel("Sync Box/IR", ta, np.where((ta % 0.1) < 0.03, 5.0, 0.0), "V")
    return MocapData("mem", "vicon", rate, np.arange(1, n + 1), t, {"Ball:Ball": ball},
                     {}, {ch.name: ch})


@pytest.mark.parametrize("writer,fmt", [(write_vicon, "vicon"), (write_optitrack, "optitrack"),
                                        (write_generic, "generic")])
def test_writers_round_trip_through_the_readers(tmp_path, writer, fmt):
    d = _data()
    p = writer(tmp_path / f"x.{fmt}.csv", d)
    back = read_mocap(p, fmt)
    name = back.resolve_marker("Ball")
    np.testing.assert_allclose(back.markers[name], d.markers["Ball:Ball"], atol=2e-8)
    np.testing.assert_allclose(back.t_s, d.t_s, atol=1e-6)
    if fmt == "vicon":  # the analog channel survives with its sub-frames
        ch = back.channel("IR")
        np.testing.assert_allclose(ch.t_s, d.analog["Sync Box/IR"].t_s, atol=1e-9)
        np.testing.assert_allclose(ch.values, d.analog["Sync Box/IR"].values)


def test_missing_marker_names_what_the_file_has(tmp_path):
    p = write_vicon(tmp_path / "x.csv", _data())
    d = read_mocap(p, "vicon")
    with pytest.raises(MocapError, match=r"no marker 'Dart'; the file has: Ball:Ball"):
        marker_track(d, ["Dart"])
    with pytest.raises(MocapError, match="never seen"):
        marker_track(MocapData("m", "vicon", 100, np.arange(3), np.arange(3) / 100,
                               {"A": np.full((3, 3), np.nan)}), ["A"])


def test_wrong_units_are_errors_not_rescaled_labels(tmp_path):
    good = tmp_path / "trial.csv"
    good.write_bytes(VICON.encode())
    metres = tmp_path / "says_m.csv"  # the values are millimetres, the units row says m
    metres.write_bytes(VICON.replace(",,mm,mm,mm,mm,mm,mm", ",,m,m,m,m,m,m").encode())
    with pytest.raises(MocapError, match=r"reaches 1000 m .* wrong units"):
        read_mocap(metres, "vicon")
    with pytest.raises(MocapError, match="by the file but --units says 'm'"):
        read_mocap(good, "vicon", units="m")
    feet = tmp_path / "feet.csv"
    feet.write_bytes(VICON.replace(",,mm,mm,mm,mm,mm,mm", ",,ft,ft,ft,ft,ft,ft").encode())
    with pytest.raises(MocapError, match="not a length unit"):
        read_mocap(feet, "vicon")
    # two markers' labels swapping every frame: 1 m jumps at 500 Hz
    d = _data()
    jumpy = d.markers["Ball:Ball"].copy()
    jumpy[::2, 0] += 1.0
    fast = MocapData("m", "generic", d.rate_hz, d.frames, d.t_s, {"Ball": jumpy}, {"Ball": "m"})
    p = write_generic(tmp_path / "fast.csv", fast, unit="m")
    with pytest.raises(MocapError, match=r"moves at 50\d m/s when read as m: wrong units or a "
                                         "swapped marker label"):
        read_mocap(p, "generic")


def test_gaps_are_filled_within_the_limit_and_reported():
    d = _data()
    truth = _data().markers["Ball:Ball"].copy()
    t = d.t_s[50:53]
    exact = np.column_stack([0.1 + 0.2 * t, -0.3 + 0 * t, 1.0 - 4.0 * t - 4.9 * t * t])
    with pytest.warns(RigWarning, match=r"6\.0 ms gap, frames 51-53 .* filled"):
        tr = marker_track(d, ["Ball"], max_gap_s=0.010)
    assert tr.gaps[0].filled and tr.valid().all()
    np.testing.assert_allclose(tr.pos[50:53], exact, atol=1e-3)
    np.testing.assert_array_equal(tr.pos[:50], truth[:50])
    with pytest.warns(RigWarning, match="NOT filled"):
        short = marker_track(d, ["Ball"], max_gap_s=0.004)
    assert not short.gaps[0].filled and np.isnan(short.pos[50:53]).all()


def test_rigid_body_centroid_survives_a_missing_marker():
    d = _data()
    b = d.markers["Ball:Ball"]
    other = b + np.array([0.05, 0.0, 0.0])
    other[100:110] = np.nan  # longer than the gap limit: only the other marker carries it
    dd = MocapData("m", "vicon", d.rate_hz, d.frames, d.t_s, {"A": b, "B": other})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RigWarning)
        tr = marker_track(dd, ["A", "B"], max_gap_s=0.01)
    centre = b + np.array([0.025, 0.0, 0.0])
    ok = ~np.isnan(centre).any(axis=1)
    np.testing.assert_allclose(tr.pos[ok][95:115], centre[ok][95:115], atol=2e-4)


def test_loess_is_exact_on_a_ballistic_arc_and_smooths_noise():
    t = np.arange(0, 0.2, 0.002)
    arc = np.column_stack([0.3 * t, 1.0 - 2.0 * t - 4.905 * t * t])
    tq = np.linspace(0.01, 0.19, 777)
    exact = np.column_stack([0.3 * tq, 1.0 - 2.0 * tq - 4.905 * tq * tq])
    np.testing.assert_allclose(loess(t, arc, tq, 0.008), exact, atol=1e-12)
    noisy = arc + np.random.default_rng(1).normal(0, 3e-4, arc.shape)
    err = loess(t, noisy, tq, 0.008) - exact
    assert np.sqrt(np.mean(err ** 2)) < 0.75 * 3e-4
    assert np.isnan(loess(t, arc, np.array([0.5]), 0.008)).all()  # never extrapolates


def test_mocap_info_lists_markers_channels_and_gaps(tmp_path, capsys):
    import json

    from edge_ttc.cli import main

    p = tmp_path / "trial.csv"
    p.write_bytes(VICON.encode())
    assert main(["mocap", "info", "--csv", str(p), "--format", "vicon"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["rate_hz"] == 100 and info["frames"] == 3
    assert info["markers"]["Ball:Ball"] == {"unit_in_file": "mm", "seen_fraction": 2 / 3,
                                            "frames_seen": 2}
    assert set(info["analog"]) == {"Sync Box - Voltage/IR", "Sync Box - Voltage/Spare"}
