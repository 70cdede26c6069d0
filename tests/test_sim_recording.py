"""Recording folders and sets: files, recording.json keys, trajectory.csv, third-party decode,
determinism across worker counts, the simulate / show commands and --set checking."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from sim_util import SMALL, run, slow_scale, small_cfg

from edge_ttc.cli import main
from edge_ttc.errors import ConfigError
from edge_ttc.events import read_events
from edge_ttc.sim import SimConfig, apply_overrides, known_keys, simulate_set, write_recording
from edge_ttc.sim.config import DVSConfig, from_dict
from edge_ttc.sim.recording import load_recording
from edge_ttc.sim.trajectory import impact_crossing

SMALL_ARGS = [a for kv in SMALL for a in ("--set", kv)]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    res = run("dart", noise="default", index=1)
    return write_recording(tmp_path_factory.mktemp("rec") / "dart_00001", res), res


def test_recording_folder_has_the_three_files(folder):
    path, _ = folder
    assert sorted(p.name for p in path.iterdir()) == ["events.raw", "recording.json",
                                                       "trajectory.csv"]


def test_recording_json_has_the_keys_the_issue_lists(folder):
    path, _res = folder
    meta = json.loads((path / "recording.json").read_text())
    assert {"kind", "diameter_m", "length_m"} <= set(meta["object"])
    assert meta["object"]["kind"] == "dart"
    cam = meta["camera"]
    assert {"width", "height", "fx", "fy", "cx", "cy", "distortion"} <= set(cam)
    assert (cam["width"], cam["height"], cam["fx"]) == (320, 240, 266.5)
    assert (cam["cx"], cam["cy"]) == (159.5, 119.5)  # the image centre
    assert {"t_us", "x_m", "y_m", "r_m", "theta_deg", "r_bin", "theta_bin"} <= set(meta["impact"])
    first = meta["t_first_event_us"]
    assert isinstance(first, int) and first >= meta["t_appear_us"] - 2
    # every pixel-model knob, by name, with the value used
    dvs_fields = {f.name for f in dataclasses.fields(DVSConfig)}
    assert dvs_fields <= set(meta["dvs"])
    assert meta["dvs"]["threshold_on"] == small_cfg("dart").dvs.threshold_on
    assert isinstance(meta["seed"], int) and meta["simulator_version"].startswith("edge_ttc.sim")
    # the whole config rebuilds the same simulator
    assert from_dict(meta["config"]) == small_cfg("dart", noise="default")
    json.dumps(meta, allow_nan=False)  # strict JSON: no NaN or Infinity


def test_trajectory_csv_is_motion_capture_style_and_crosses_at_impact(folder):
    path, _ = folder
    assert (path / "trajectory.csv").read_text().splitlines()[0] == "t_us,x_m,y_m,z_m"
    meta, t, p = load_recording(path)
    assert np.all(np.diff(t) <= 100)  # >= 10 kHz
    imp = meta["impact"]
    tc = impact_crossing(t, p[:, 2])
    assert abs(tc - imp["t_us"]) <= 1.0
    x, y = np.interp(tc, t, p[:, 0]), np.interp(tc, t, p[:, 1])
    assert math.hypot(x - imp["x_m"], y - imp["y_m"]) < 1e-4


def test_events_raw_decodes_identically_with_our_reader_and_faery(folder):
    faery = pytest.importorskip("faery", reason="faery (dev extra) is the third-party decoder")
    path, res = folder
    ours = read_events(path / "events.raw")
    stream = faery.events_stream_from_file(path / "events.raw")
    theirs = stream.to_array()
    assert tuple(stream.dimensions()) == (320, 240)
    assert ours.size == theirs.size == res.events.size > 1000
    assert np.array_equal(ours["t"], theirs["t"].astype(np.int64))
    assert np.array_equal(ours["x"], theirs["x"]) and np.array_equal(ours["y"], theirs["y"])
    assert np.array_equal(ours["p"], theirs["on"].astype(np.uint8))
    assert np.array_equal(ours, res.events)  # and both are what the simulator made


def test_overrides_are_typed_and_unknown_keys_refused():
    cfg = apply_overrides(SimConfig(), ["dvs.threshold_on=0.3", "dvs.random_initial_ref=false",
                                        "camera.width=320"])
    assert cfg.dvs.threshold_on == 0.3 and cfg.dvs.random_initial_ref is False
    assert cfg.camera.width == 320
    with pytest.raises(ConfigError, match=r"dvs\.treshold_on: unknown key \(did you mean dvs\.thr"):
        apply_overrides(SimConfig(), ["dvs.treshold_on=0.3"])
    with pytest.raises(ConfigError, match="threshold_on=abc: expected a finite number"):
        apply_overrides(SimConfig(), ["dvs.threshold_on=abc"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        apply_overrides(SimConfig(), ["dvs.threshold_on"])
    with pytest.raises(ConfigError, match="expected true or false"):  # never read as False
        apply_overrides(SimConfig(), ["dvs.random_initial_ref=no"])
    with pytest.raises(ConfigError, match="must be > 0"):
        apply_overrides(SimConfig(), ["dvs.threshold_on=-1"])
    assert "scene.z_near_m" in known_keys() and "dart.speed_max_mps" in known_keys()


def test_simulate_command_writes_a_set(tmp_path, capsys):
    out = tmp_path / "set"
    rc = main(["simulate", "--object", "ball", "--count", "2", "--seed", "4", "--out", str(out),
               "--noise", "none", *SMALL_ARGS])
    assert rc == 0
    err = capsys.readouterr().err
    assert "2/2 recordings" in err
    index = json.loads((out / "index.json").read_text())
    assert index["count"] == 2 and index["seed"] == 4 and index["object"] == "ball"
    names = [r["name"] for r in index["recordings"]]
    assert names == ["ball_00000", "ball_00001"]
    for name in names:
        meta, _, _ = load_recording(out / name)
        assert meta["events"]["noise_events"] == 0
        assert meta["config"]["camera"]["width"] == 320
        assert read_events(out / name / "events.raw").size == meta["events"]["count"]


@pytest.mark.parametrize("bad, message", [
    (["--set", "dvs.bogus=1"], "--set dvs.bogus: unknown key"),
    (["--set", "camera.width=wide"], "--set camera.width=wide: expected an integer"),
    (["--count", "0"], "--count must be >= 1"),
])
def test_simulate_command_refuses_bad_options_in_one_line(tmp_path, capsys, bad, message):
    args = ["simulate", "--object", "dart", "--count", "1", "--seed", "1",
            "--out", str(tmp_path / "x"), *bad]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "Traceback" not in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_sets_are_identical_whatever_the_worker_count(tmp_path):
    count = max(2, round(8 * slow_scale()))
    cfg = small_cfg("dart", noise="default")
    one = simulate_set(cfg, count, 99, tmp_path / "one", workers=1)
    two = simulate_set(cfg, count, 99, tmp_path / "two", workers=2)
    assert one == two
    for rec in one["recordings"]:
        a, b = tmp_path / "one" / rec["name"], tmp_path / "two" / rec["name"]
        assert np.array_equal(read_events(a / "events.raw"), read_events(b / "events.raw"))
        for name in ("trajectory.csv", "recording.json"):
            assert (a / name).read_bytes() == (b / name).read_bytes()


def test_a_set_grows_without_simulating_its_recordings_again(tmp_path, monkeypatch):
    import edge_ttc.sim.recording as R

    cfg = small_cfg("dart")
    simulate_set(cfg, 2, 5, tmp_path / "set")
    made, real = [], R._one
    monkeypatch.setattr(R, "_one", lambda job: made.append(job[2]) or real(job))
    grown = simulate_set(cfg, 3, 5, tmp_path / "set")
    assert made == [2]  # only the new recording
    assert grown == simulate_set(cfg, 3, 5, tmp_path / "fresh")
    for rec in grown["recordings"]:
        a, b = tmp_path / "set" / rec["name"], tmp_path / "fresh" / rec["name"]
        assert np.array_equal(read_events(a / "events.raw"), read_events(b / "events.raw"))
    made.clear()
    (tmp_path / "set" / "dart_00001" / "events.raw").unlink()  # an incomplete folder
    simulate_set(cfg, 3, 5, tmp_path / "set")
    assert made == [1]
    made.clear()
    simulate_set(cfg, 3, 6, tmp_path / "set")  # another seed: nothing is reused
    assert made == [0, 1, 2]


@pytest.mark.slow
def test_show_draws_a_png(tmp_path, folder):
    pytest.importorskip("matplotlib")
    path, _ = folder
    out = tmp_path / "fig.png"
    assert main(["show", str(path), "--out", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20000


def test_show_refuses_a_folder_that_is_not_a_recording(tmp_path, capsys):
    assert main(["show", str(tmp_path), "--out", str(tmp_path / "f.png")]) == 2
    assert "not a recording folder" in capsys.readouterr().err


def test_set_help_lists_every_key_with_its_default(tmp_path, capsys):
    assert main(["simulate", "--object", "dart", "--count", "1", "--seed", "1",
                 "--out", str(tmp_path), "--set", "help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split("=")[0] for ln in lines] == known_keys()
    assert "dvs.threshold_on=0.25" in lines and "sim.object=dart" in lines
    assert not any(tmp_path.iterdir())  # nothing simulated
