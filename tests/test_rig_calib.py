"""The LED board calibration on simulated board recordings with known ground truth: intrinsics
within 1 % of the focal length, extrinsics within 2 mm / 0.5°, the clock within 50 µs, and the
reprojection error reported; and the board geometry it rests on."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from rig_util import session, truth

from edge_ttc.cli import main
from edge_ttc.rig.calib import Board, Calibration, order_grid
from edge_ttc.rig.errors import CalibrationError
from edge_ttc.rig.geometry import Rigid, rotation_angle_deg
from edge_ttc.rig.simrig import Clock, RigSimConfig, camera

pytest.importorskip("cv2")


def test_grid_order_is_found_from_shuffled_centroids_up_to_the_half_turn():
    board = Board()
    cam = camera(RigSimConfig())
    pose = Rigid.from_rvec([0.35, -0.3, 0.2], [-0.1, -0.05, 0.55])
    u, v = cam.project(pose.apply(board.led_points()))
    pts = np.column_stack([u, v])
    shuffled = pts[np.random.default_rng(0).permutation(len(pts))]
    got = order_grid(shuffled, board.cols, board.rows)
    assert np.allclose(got, pts) or np.allclose(got, pts[::-1])
    with pytest.raises(CalibrationError, match="expected 35 LEDs, found 34"):
        order_grid(shuffled[:-1], board.cols, board.rows)
    with pytest.raises(CalibrationError, match="not square"):
        Board(cols=5, rows=5)


def test_board_file_round_trip(tmp_path):
    b = Board(cols=7, rows=5, pitch_m=0.035)
    assert Board.load(b.save(tmp_path / "b.json")) == b
    (tmp_path / "bad.json").write_text('{"cols": 7}')
    with pytest.raises(CalibrationError, match="bad board description"):
        Board.load(tmp_path / "bad.json")


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    sess = session()
    out = tmp_path_factory.mktemp("calib")
    c = truth(sess)["calibration"]
    args = ["--events", str(sess / c["events"]), "--mocap", str(sess / c["mocap"]),
            "--format", "vicon"]
    assert main(["calibrate", "temporal", *args, "--sync-channel", "IR",
                 "-o", str(out / "sync.json")]) == 0
    assert main(["calibrate", "spatial", *args, "--board", str(sess / "board.json"),
                 "--sync", str(out / "sync.json"), "-o", str(out / "calibration.json")]) == 0
    return sess, out


def test_clock_offset_within_50us(calibrated):
    sess, out = calibrated
    sync = json.loads((out / "sync.json").read_text())
    clock = Clock(**{k: truth(sess)["truth"]["calibration"]["clock"][k] for k in ("a_us", "b")})
    t = sync["t_ref_s"]
    err = sync["offset_us"] - float(clock.dvs_us(t))
    print(f"clock offset error {err:.1f} µs (1-sigma {sync['sigma_offset_us']:.1f} µs)")
    assert abs(err) <= 50.0
    # two blink trains, at the start and the end: the drift is fitted over the recording
    assert sync["n_matched"] == 2 * (len(RigSimConfig().sync_intervals_ms) + 1)
    true_drift = truth(sess)["truth"]["calibration"]["clock"]["drift_ppm"]
    print(f"drift {sync['drift_ppm']:.2f} ppm (1-sigma {sync['sigma_drift_ppm']:.2f}), "
          f"true {true_drift:.2f} ppm")
    assert sync["drift_fitted"] and abs(sync["drift_ppm"] - true_drift) <= 4 * sync[
        "sigma_drift_ppm"] + 0.5
    for t_s in (sync["t_ref_s"] - 4, sync["t_ref_s"] + 4):  # across the whole recording
        assert abs(sync["offset_us"] + (1 + sync["drift_ppm"] * 1e-6) * (t_s - sync["t_ref_s"])
                   * 1e6 - float(clock.dvs_us(t_s))) <= 50.0


def test_intrinsics_extrinsics_and_reprojection_error(calibrated):
    sess, out = calibrated
    cal = Calibration.load(out / "calibration.json")
    cam = truth(sess)["truth"]["camera"]
    c = cal.camera_dict()
    f_err = max(abs(c["fx"] / cam["fx"] - 1), abs(c["fy"] / cam["fy"] - 1))
    centre_px = math.hypot(c["cx"] - cam["cx"], c["cy"] - cam["cy"])
    mocap_from_cam = Rigid.from_dict(truth(sess)["truth"]["mocap_from_cam"])
    pos_mm = 1e3 * float(np.linalg.norm(cal.mocap_from_cam.t - mocap_from_cam.t))
    rot_deg = rotation_angle_deg(cal.mocap_from_cam.R, mocap_from_cam.R)
    rep = cal.report["reprojection"]
    print(f"focal error {100 * f_err:.3f} %, principal point {centre_px:.2f} px, "
          f"k1 {c['distortion']['k1']:.4f} (true {cam['distortion']['k1']}), "
          f"camera position {pos_mm:.2f} mm, rotation {rot_deg:.3f} deg, "
          f"reprojection {rep['intrinsic_rms_px']:.3f} px (mocap chain "
          f"{rep['mocap_chain_rms_px']:.3f} px)")
    assert f_err <= 0.01
    assert centre_px <= 3.0
    assert abs(c["distortion"]["k1"] - cam["distortion"]["k1"]) < 0.03
    assert pos_mm <= 2.0 and rot_deg <= 0.5
    assert 0 < rep["intrinsic_rms_px"] < 0.5 and 0 < rep["mocap_chain_rms_px"] < 0.5
    assert len(rep["per_view_rms_px"]) == len(cal.report["views"]) >= 4
    sig = cal.report["extrinsics_sigma"]
    assert pos_mm <= 4 * sig["camera_position_mm"] + 0.1  # the uncertainty is honest
    assert rot_deg <= 4 * sig["rotation_deg"] + 0.01


def test_a_wrong_board_file_is_refused_not_used(calibrated, tmp_path):
    sess, out = calibrated
    board = Board.load(sess / "board.json")
    wrong = Board(board.cols, board.rows, board.pitch_m, board.blink_hz, board.margin_m,
                  tuple((n, x * 1.3, y, z) for n, x, y, z in board.markers))
    c = truth(sess)["calibration"]
    code = main(["calibrate", "spatial", "--events", str(sess / c["events"]), "--mocap",
                 str(sess / c["mocap"]), "--format", "vicon", "--board",
                 str(wrong.save(tmp_path / "wrong.json")), "--sync", str(out / "sync.json"),
                 "-o", str(tmp_path / "cal.json")])
    assert code == 2 and not (tmp_path / "cal.json").exists()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::edge_ttc.rig.errors.RigWarning")
def test_calibration_holds_over_seeds_and_both_rigs(tmp_path):
    """More simulated board recordings (other cameras poses, clocks, sensors; the dart rig's
    horizontal camera): every one within the bounds. EDGE_TTC_SLOW_SCALE sets how many."""
    import os

    from edge_ttc.events import read_events
    from edge_ttc.rig.calib import calibrate
    from edge_ttc.rig.mocap import read_mocap
    from edge_ttc.rig.simrig import simulate_calibration
    from edge_ttc.rig.sync import synchronise

    n = max(1, round(2 * float(os.environ.get("EDGE_TTC_SLOW_SCALE", "1"))))
    for k in range(n):
        rc = RigSimConfig(object=("ball", "dart")[k % 2], seed=100 + k, poses=6, hold_s=1.0,
                          move_s=0.3, fx=520.0 + 15 * k, fy=521.0 + 15 * k, k1=-0.05 - 0.05 * k)
        out = tmp_path / f"cal{k}"
        t = simulate_calibration(rc, out, Board())
        ev = read_events(out / "events.raw")
        data = read_mocap(out / "mocap.csv", "vicon")
        sync = synchronise(ev, 640, 480, data, channel="IR")
        cal = calibrate(ev, 640, 480, data, Board(), sync, exclude=tuple(sync.roi))
        clock = Clock(t["clock"]["a_us"], t["clock"]["b"])
        truth_pose = Rigid.from_dict(t["mocap_from_cam"])
        f_err = max(abs(cal.K[0, 0] / rc.fx - 1), abs(cal.K[1, 1] / rc.fy - 1))
        pos_mm = 1e3 * float(np.linalg.norm(cal.mocap_from_cam.t - truth_pose.t))
        rot = rotation_angle_deg(cal.mocap_from_cam.R, truth_pose.R)
        dt = float(sync.to_dvs_us(sync.t_ref_s) - clock.dvs_us(sync.t_ref_s))
        print(f"seed {rc.seed} ({rc.object}): clock {dt:.1f} µs, focal {100 * f_err:.3f} %, "
              f"position {pos_mm:.2f} mm, rotation {rot:.3f}°, reprojection "
              f"{cal.report['reprojection']['mocap_chain_rms_px']:.3f} px")
        assert abs(dt) <= 50 and f_err <= 0.01 and pos_mm <= 2 and rot <= 0.5
