"""Labels: τ, impact point, (R, θ) bins and visibility from a recording's trajectory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge_ttc.labels import GroundTruth, LabelError, labels_at, load_truth, readout_times
from edge_ttc.profiles import load_profile
from edge_ttc.sim import SimConfig, simulate, with_noise, write_recording

CAMERA = {"width": 640, "height": 480, "fx": 533.0, "fy": 533.0, "cx": 319.5, "cy": 239.5,
          "distortion": {"model": "radial", "k1": 0.0, "k2": 0.0}}
BALL = {"kind": "ball", "diameter_m": 0.025, "length_m": 0.0, "tip_length_m": 0.0}


def line_truth(x_m: float, y_m: float, t_impact_us: float = 50_000.0, speed: float = 10.0,
               start: tuple[float, float] = (0.0, 0.0), **meta) -> GroundTruth:
    """A straight flight from (start, Z = 0.5 m) to (x, y, 0) at ``t_impact_us``, sampled at
    10 kHz up to one sample past the impact (as motion capture would give it)."""
    z0 = 0.5
    t0 = t_impact_us - z0 / speed * 1e6
    t = np.arange(math.ceil(t0 / 100) * 100, t_impact_us + 200, 100.0)
    a = (t - t0) / (t_impact_us - t0)
    pos = np.column_stack([start[0] + a * (x_m - start[0]), start[1] + a * (y_m - start[1]),
                           z0 * (1 - a)])
    m = {"camera": CAMERA, "object": BALL, "t_first_event_us": int(t0) + 3,
         "t_appear_us": t0, **meta}
    return GroundTruth("line", m, t, pos)


PROFILE = load_profile("dart")


def test_tau_is_time_to_the_plane_crossing():
    truth = line_truth(0.03, -0.02, t_impact_us=51_234.5)
    t = np.array([10_000, 30_000, 51_000, 52_000])
    lab = labels_at(truth, t, PROFILE)
    assert np.allclose(lab["tau_s"], (51_234.5 - t) * 1e-6, atol=1e-9)
    assert lab["tau_s"][-1] < 0  # after the impact
    assert np.allclose(lab["impact_x_m"], 0.03) and np.allclose(lab["impact_y_m"], -0.02)
    assert lab["t_us"].dtype == np.int64 and lab["r_bin"].dtype == np.int64


@pytest.mark.parametrize(("x", "y", "theta", "r_bin", "theta_bin"), [
    (0.05, 0.0, 0.0, 0, 0),           # +X is 0°
    (0.0, 0.07, 90.0, 1, 3),          # +Y is 90°: counter-clockwise from +X towards +Y
    (-0.1, 0.0, 180.0, 2, 6),
    (0.0, -0.15, 270.0, 3, 9),
    (0.05, -0.0001, 359.885, 0, 11),  # just below +X wraps to the last bin
    (0.0599, 0.0599 * math.tan(math.radians(31)), 31.0, 1, 1),
])
def test_bins_follow_the_paper_edges(x, y, theta, r_bin, theta_bin):
    lab = labels_at(line_truth(x, y), [20_000], PROFILE)
    assert lab["theta_deg"][0] == pytest.approx(theta, abs=1e-3)
    assert lab["r_m"][0] == pytest.approx(math.hypot(x, y))
    assert (lab["r_bin"][0], lab["theta_bin"][0]) == (r_bin, theta_bin)


def test_r_bin_edges_are_60_91_121_mm():
    for r, b in ((0.0599, 0), (0.0601, 1), (0.0909, 1), (0.0911, 2), (0.1209, 2), (0.1211, 3)):
        assert labels_at(line_truth(r, 0.0), [20_000], PROFILE)["r_bin"][0] == b


def test_in_view_needs_the_object_in_the_crop_and_in_the_scene():
    # Straight down the optical axis: in view from its appearance on.
    truth = line_truth(0.0, 0.0, t_near_us=49_000.0)
    t0 = truth.t_appear_us
    lab = labels_at(truth, [t0 - 1000, t0 + 1000, 30_000, 49_500], PROFILE)
    assert lab["in_view"].tolist() == [False, True, True, False]  # before / ... / after it is gone
    # Far off to the side (X = 1 m at Z = 0.5 m is 1000 px off-centre): never in view.
    side = line_truth(1.0, 0.0, start=(1.0, 0.0))
    assert not labels_at(side, [20_000, 40_000], PROFILE)["in_view"].any()
    # The crop is what the network sees: the dart profile's spans sensor x 80..560 only. At
    # 30 ms these balls are at Z = 0.2 m, 33 px in radius.
    def at_u(u):
        x = (u - 319.5) / 533 * 0.2
        return labels_at(line_truth(x, 0.0, start=(x, 0.0)), [30_000], PROFILE)["in_view"][0]

    assert at_u(500) and at_u(580) and not at_u(600)  # on the sensor, but beyond the crop


def test_readout_times_run_from_the_first_events_to_the_impact():
    truth = line_truth(0.0, 0.0, t_impact_us=50_500.0)
    t = readout_times(truth, PROFILE)
    first = truth.t_first_event_us
    assert t[0] == (first // 1000 + 1) * 1000 and t[-1] == 50_000
    assert np.all(np.diff(t) == 1000)
    assert np.all(labels_at(truth, t, PROFILE)["tau_s"] > 0)
    assert np.array_equal(readout_times(truth, PROFILE, stride=3), t[::3])
    on_boundary = line_truth(0.0, 0.0, t_impact_us=50_000.0)
    assert readout_times(on_boundary, PROFILE)[-1] == 49_000  # τ = 0 is not an example


def test_simulated_recording_labels_match_its_own_impact(tmp_path):
    res = simulate(with_noise(SimConfig(object="dart"), "none"), 5, 0)
    folder = write_recording(tmp_path / "dart_00000", res)
    truth = load_truth(folder)
    imp = res.meta["impact"]
    # From the trajectory file alone (10 kHz samples, linear interpolation) the simulator's
    # exact impact comes back to well under a millimetre and a microsecond.
    assert truth.impact.t_us == pytest.approx(imp["t_us"], abs=0.5)
    assert truth.impact.x_m == pytest.approx(imp["x_m"], abs=1e-5)
    assert truth.impact.y_m == pytest.approx(imp["y_m"], abs=1e-5)
    t = readout_times(truth, PROFILE)
    lab = labels_at(folder, t, PROFILE)  # a folder works as well as the object
    assert lab["r_bin"][0] == imp["r_bin"] and lab["theta_bin"][0] == imp["theta_bin"]
    assert truth.t_first_event_us == res.meta["t_first_event_us"]
    assert lab["in_view"][:5].all()  # the dart is in view when it leaves the muzzle
    mem = labels_at(GroundTruth.from_sim(res), t, PROFILE)
    for k in lab:
        assert np.allclose(lab[k], mem[k], atol=1e-6), k


def test_transformed_truth_rotates_and_shifts_the_impact():
    truth = line_truth(0.04, 0.03)
    moved = truth.transformed(90.0, (0.01, -0.02))
    # R_z(90°)·(0.04, 0.03) = (-0.03, 0.04); then + (0.01, -0.02)
    assert moved.impact.x_m == pytest.approx(-0.02) and moved.impact.y_m == pytest.approx(0.02)
    assert moved.impact.t_us == pytest.approx(truth.impact.t_us)
    rot = truth.transformed(50.0)
    assert rot.impact.theta_deg == pytest.approx((truth.impact.theta_deg + 50.0) % 360)
    assert rot.impact.r_m == pytest.approx(truth.impact.r_m)
    assert truth.impact.x_m == pytest.approx(0.04)  # the original is untouched
    assert moved.meta["augmentation"][-1] == {"rotation_deg": 90.0, "shift_m": [0.01, -0.02]}
    assert "augmentation" not in truth.meta


def test_bad_recordings_raise_label_errors(tmp_path):
    with pytest.raises(LabelError, match="not a recording folder"):
        load_truth(tmp_path)
    never = line_truth(0.0, 0.0)
    flying_away = GroundTruth("away", never.meta, never.t_us, never.pos[::-1].copy())
    with pytest.raises(LabelError, match="never crosses"):
        labels_at(flying_away, [20_000], PROFILE)
    no_events = GroundTruth("x", {**never.meta, "t_first_event_us": None}, never.t_us, never.pos)
    with pytest.raises(LabelError, match="t_first_event_us"):
        readout_times(no_events, PROFILE)
