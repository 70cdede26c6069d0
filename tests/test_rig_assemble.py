"""A simulated "real" session (board, shots with sync blinks, VICON CSVs with a clock offset,
drift, noise and occlusions) assembled into recording folders: the labels match the
simulator's own ground truth within the calibration error; and bad input is refused by name."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest
from rig_util import assembled, session, truth

from edge_ttc.cli import main
from edge_ttc.labels import labels_at, load_truth, readout_times
from edge_ttc.rig.errors import MocapError, RigError, RigWarning, SyncError
from edge_ttc.sim.recording import load_recording

pytest.importorskip("cv2")


def _compare(sess, rec_dir, shot):
    """Labels of the assembled recording against the simulator's truth at its readouts."""
    kind = truth(sess)["config"]["object"]
    sim, asm = load_truth(sess / shot["truth"]), load_truth(rec_dir / shot["name"])
    t = readout_times(sim, kind)
    a, b = labels_at(sim, t, kind), labels_at(asm, t, kind)
    return sim, asm, a, b


def test_assembled_labels_match_the_simulator_within_the_calibration_error():
    sess = session()
    rec_dir, report = assembled()
    assert [s["name"] for s in report["shots"]] == [s["name"] for s in truth(sess)["shots"]]
    index = json.loads((rec_dir / "index.json").read_text())
    assert index["count"] == 2 and index["object"] == "ball"
    for shot in truth(sess)["shots"]:
        sim, asm, a, b = _compare(sess, rec_dir, shot)
        unc = asm.meta["label_uncertainty"]
        d_tau_us = 1e6 * np.abs(a["tau_s"] - b["tau_s"])
        d_xy_mm = 1e3 * np.hypot(asm.impact.x_m - sim.impact.x_m, asm.impact.y_m - sim.impact.y_m)
        print(f"{shot['name']}: {t_n(a)} readouts, |dtau| max {d_tau_us.max():.1f} us "
              f"(1-sigma {unc['tau_us']:.1f}), impact point {d_xy_mm:.2f} mm "
              f"(1-sigma {unc['impact_xy_mm']:.2f}), first events "
              f"{asm.t_first_event_us - sim.t_first_event_us} us after the simulator's")
        assert d_tau_us.max() <= max(3 * unc["tau_us"], 50.0)
        assert d_xy_mm <= max(3 * unc["impact_xy_mm"], 2.0)
        np.testing.assert_array_equal(a["r_bin"], b["r_bin"])
        np.testing.assert_array_equal(a["theta_bin"], b["theta_bin"])
        assert np.mean(a["in_view"] == b["in_view"]) >= 0.98
        assert abs(asm.t_first_event_us - sim.t_first_event_us) <= 10_000
        # the recording folder is the simulator's format: events readable, same geometry
        meta, t_us, pos = load_recording(rec_dir / shot["name"])
        assert meta["camera"]["width"] == 640 and pos.shape[1] == 3
        assert np.all(np.diff(t_us) == 100)  # 10 kHz like the simulator's trajectories


def t_n(a) -> int:
    return int(a["tau_s"].size)


def test_sync_led_events_are_blanked_and_object_events_kept():
    from edge_ttc.events import read_events

    sess = session()
    rec_dir, _ = assembled()
    shot = truth(sess)["shots"][0]
    meta = json.loads((rec_dir / shot["name"] / "recording.json").read_text())
    raw = read_events(sess / shot["events"])
    sim_ev = read_events(sess / shot["truth"] / "events.raw")
    ev = read_events(rec_dir / shot["name"] / "events.raw")
    assert meta["events"]["sync_led_events_removed"] > 0
    x0, y0, x1, y1 = meta["rig"]["sync"]["roi"]
    onsets = [p[0] for p in meta["rig"]["sync"]["pairs"]]
    t0, t1 = min(onsets) - 5000, max(onsets) + 150_000

    def led(e):  # the LED's region while it blinks (later the ball itself may pass there)
        return ((e["x"] >= x0) & (e["x"] < x1) & (e["y"] >= y0) & (e["y"] < y1)
                & (e["t"] >= t0) & (e["t"] <= t1))

    assert led(raw).sum() > 100 and led(ev).sum() == 0
    # away from the LED, up to the impact, the events are the simulator's
    t_end = meta["impact"]["t_us"] + 1000
    far = lambda e: e[((e["x"] > x1 + 4) | (e["y"] > y1 + 4)) & (e["t"] <= t_end)]  # noqa: E731
    assert far(ev).size == far(sim_ev).size


def test_cli_assemble_and_mocap_import_agree_with_the_session(tmp_path):
    sess = session()
    rec_dir, _ = assembled()
    shot = truth(sess)["shots"][1]
    args = ["--events", str(sess / shot["events"]), "--mocap", str(sess / shot["mocap"]),
            "--format", "vicon"]
    assert main(["calibrate", "temporal", *args, "--sync-channel", "Sync Box/IR",
                 "-o", str(tmp_path / "sync.json")]) == 0
    assert main(["recording", "assemble", *args, "--marker", "Ball", "--calibration",
                 str(rec_dir / "calibration.json"), "--sync", str(tmp_path / "sync.json"),
                 "--object", "ball", "--diameter-m", "0.025", "--out", str(tmp_path / "set"),
                 "--name", shot["name"]]) == 0
    a = load_truth(rec_dir / shot["name"])
    b = load_truth(tmp_path / "set" / shot["name"])
    assert a.impact == b.impact
    assert json.loads((tmp_path / "set" / "index.json").read_text())["count"] == 1
    assert main(["mocap", "import", "--csv", str(sess / shot["mocap"]), "--format", "vicon",
                 "--marker", "Ball", "--calibration", str(rec_dir / "calibration.json"),
                 "--sync", str(tmp_path / "sync.json"), "-o", str(tmp_path / "traj.csv")]) == 0
    rows = np.loadtxt(tmp_path / "traj.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(rows[-200:, 1:], b.pos[-200:], atol=1e-9)
    assert main(["mocap", "import", "--csv", str(sess / shot["mocap"]), "--format", "vicon",
                 "--marker", "Ball", "-o", str(tmp_path / "raw.csv")]) == 0
    assert (tmp_path / "raw.csv").read_text().startswith("t_mocap_s,x_mocap_m")


def _lines(path) -> list[str]:
    return path.read_bytes().decode().split("\r\n")


def _edit_vicon(src, dst, fn):
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes("\r\n".join(fn(_lines(src))).encode())
    return dst


def _assemble_api(sess, rec_dir, shot, mocap_path, events=None):
    from edge_ttc.events import read_events
    from edge_ttc.rig.assemble import ObjectSpec, assemble
    from edge_ttc.rig.calib import Calibration
    from edge_ttc.rig.mocap import read_mocap
    from edge_ttc.rig.sync import synchronise

    ev = read_events(sess / shot["events"]) if events is None else events
    data = read_mocap(mocap_path, "vicon")
    cal = Calibration.load(rec_dir / "calibration.json")
    sync = synchronise(ev, 640, 480, data, channel="IR")
    return assemble(ev, 640, 480, data, ["Ball"], cal, sync, ObjectSpec("ball", 0.025),
                    mocap_path.parent / "out")


@pytest.mark.filterwarnings("ignore::edge_ttc.rig.errors.RigWarning")
def test_bad_input_is_refused_with_what_is_missing(tmp_path):
    sess = session()
    rec_dir, _ = assembled()
    shot = truth(sess)["shots"][0]
    src = sess / shot["mocap"]
    traj_start = _lines(src).index("Trajectories")

    # the object's marker is not in the export
    renamed = _edit_vicon(src, tmp_path / "renamed.csv",
                          lambda t: [s.replace("Ball:Ball", "Tennis:T1") for s in t])
    with pytest.raises(MocapError, match=r"no marker 'Ball'; the file has: Tennis:T1, Sync:IR"):
        _assemble_api(sess, rec_dir, shot, renamed)

    # a 40 ms hole in the middle of the flight (VICON writes empty cells)
    def hole(t):
        rows = t[traj_start + 5:]
        n = [i for i, r in enumerate(rows) if r.count(",") > 3 and r.split(",")[2]]
        mid = n[len(n) // 2 + len(n) // 4]
        for i in range(mid, mid + 20):
            cells = rows[i].split(",")
            cells[2:5] = ["", "", ""]
            rows[i] = ",".join(cells)
        return t[:traj_start + 5] + rows
    holed = _edit_vicon(src, tmp_path / "hole" / "m.csv", hole)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RigWarning)
        with pytest.raises(MocapError, match=r"40\.0 ms gap.*during the flight.*--max-gap-ms"):
            _assemble_api(sess, rec_dir, shot, holed)

    # the units row says metres: the values would put the ball a kilometre away
    def metres(t):
        t[traj_start + 4] = t[traj_start + 4].replace("mm", "m")
        return t
    with pytest.raises(MocapError, match="wrong units"):
        _assemble_api(sess, rec_dir, shot, _edit_vicon(src, tmp_path / "m.csv", metres))

    # centimetres written as millimetres: the ball never moves fast enough to be thrown
    def small(t):
        out = t[:traj_start + 5]
        for r in t[traj_start + 5:]:
            c = r.split(",")
            if len(c) > 4 and c[2]:
                c[2:5] = [f"{float(v) / 10:.5f}" for v in c[2:5]]
            out.append(",".join(c))
        return out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RigWarning)
        with pytest.raises(RigError, match=r"never moves faster|never reaches|does not approach"):
            _assemble_api(sess, rec_dir, shot, _edit_vicon(src, tmp_path / "small" / "m.csv",
                                                           small))

    # the DVS recording of a shot whose sync LED was covered
    from edge_ttc.events import read_events
    ev = read_events(sess / shot["events"])
    roi = json.loads((rec_dir / shot["name"] / "recording.json").read_text())["rig"]["sync"]["roi"]
    covered = ev[~((ev["x"] < roi[2] + 4) & (ev["y"] < roi[3] + 4))]
    with pytest.raises(SyncError, match="no LED blink"):
        _assemble_api(sess, rec_dir, shot, src, events=covered)

    # another shot's mocap with this shot's events: the object is nowhere in the events
    other = sess / truth(sess)["shots"][1]["mocap"]
    (tmp_path / "mix").mkdir()
    shutil.copy(other, tmp_path / "mix" / "m.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RigWarning)
        with pytest.raises(RigError, match="not of the same shot"):
            _assemble_api(sess, rec_dir, shot, tmp_path / "mix" / "m.csv")


def test_cli_errors_are_one_line(tmp_path, capsys):
    sess = session()
    shot = truth(sess)["shots"][0]
    code = main(["mocap", "import", "--csv", str(sess / shot["mocap"]), "--format", "vicon",
                 "--marker", "Dart", "-o", str(tmp_path / "x.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "no marker 'Dart'; the file has: Ball:Ball, Sync:IR" in err
    assert "Traceback" not in err


@pytest.mark.filterwarnings("ignore::edge_ttc.rig.errors.RigWarning")
def test_optitrack_export_synced_by_marker_visibility(tmp_path):
    """The same shot exported the OptiTrack way (markers only, metres): the IR LED's marker
    visibility syncs it, less precisely, and the uncertainty says so."""
    from edge_ttc.rig.mocap import read_mocap, write_optitrack

    sess = session()
    rec_dir, _ = assembled()
    shot = truth(sess)["shots"][0]
    vicon = read_mocap(sess / shot["mocap"], "vicon")
    opti = write_optitrack(tmp_path / "take.csv", vicon, unit="Meters")
    assert main(["recording", "assemble", "--events", str(sess / shot["events"]), "--mocap",
                 str(opti), "--format", "optitrack", "--marker", "Ball:Ball",
                 "--sync-marker", "Sync:IR", "--calibration", str(rec_dir / "calibration.json"),
                 "--object", "ball", "--diameter-m", "0.025", "--out", str(tmp_path / "set"),
                 "--name", shot["name"]]) == 0
    sim, asm = load_truth(sess / shot["truth"]), load_truth(tmp_path / "set" / shot["name"])
    analog = load_truth(rec_dir / shot["name"])
    unc, unc_analog = asm.meta["label_uncertainty"], analog.meta["label_uncertainty"]
    assert unc["tau_sync_us"] > unc_analog["tau_sync_us"]
    assert abs(asm.impact.t_us - sim.impact.t_us) <= 3 * unc["tau_us"]


@pytest.mark.slow
def test_dart_session_labels_match_the_simulator():
    """Darts: 16-23 m/s, 13-23 mocap frames per flight at 500 Hz."""
    sess = session("dart", 2, 5)
    rec_dir, report = assembled("dart", 2, 5)
    assert not report["failed"]
    for shot in truth(sess)["shots"]:
        _, asm, a, b = _compare(sess, rec_dir, shot)
        unc = asm.meta["label_uncertainty"]
        assert 1e6 * np.abs(a["tau_s"] - b["tau_s"]).max() <= max(3 * unc["tau_us"], 50.0)
        np.testing.assert_array_equal(a["r_bin"], b["r_bin"])
        np.testing.assert_array_equal(a["theta_bin"], b["theta_bin"])
        # the simulator stops drawing a dart 5 cm from the lens and the mocap sees it from its
        # first frame after the muzzle: a readout or two differ in visibility at the ends
        assert np.mean(a["in_view"] == b["in_view"]) >= 0.85
