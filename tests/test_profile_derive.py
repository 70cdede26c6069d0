"""`edge-ttc profile derive`: a profile for another camera from its calibration.

Three plausible cameras: a DAVIS346 (346x260, 18.5 µm pixels) with a 4.5 mm lens, the paper's
640x480 sensor with its 8 mm lens (15 µm pixels), and a Prophesee EVK4 (1280x720, 4.86 µm)
with a 4 mm lens; each in another calibration format.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from runtime_util import REPO

from edge_ttc.derive import CalibrationFileError, derive_geometry, load_calibration
from edge_ttc.profiles import load_profile
from edge_ttc.sim.config import RandomiseConfig

BUNDLED = REPO / "profiles" / "models" / "dart.onnx"


def _rig_json(path: Path, w, h, f, cx, cy, k1=0.0, k2=0.0) -> Path:
    """The layout edge-ttc calibrate spatial writes (the parts derive reads)."""
    path.write_text(json.dumps({
        "format": "edge-ttc rig calibration 1",
        "camera": {"width": w, "height": h, "fx": f, "fy": f, "cx": cx, "cy": cy,
                   "distortion": {"model": "radial", "k1": k1, "k2": k2}},
        "model": "radial2", "K": [[f, 0, cx], [0, f, cy], [0, 0, 1]],
        "dist": [k1, k2, 0.0, 0.0, 0.0]}))
    return path


def _opencv_json(path: Path, w, h, f, cx, cy, dist) -> Path:
    path.write_text(json.dumps({"image_width": w, "image_height": h,
                                "camera_matrix": {"rows": 3, "cols": 3,
                                                  "data": [f, 0, cx, 0, f, cy, 0, 0, 1]},
                                "distortion_coefficients": {"rows": 1, "cols": 5,
                                                            "data": dist}}))
    return path


def _opencv_yaml(path: Path, w, h, f, cx, cy, dist) -> Path:
    cv2 = pytest.importorskip("cv2", reason="OpenCV YAML needs the [rig] extra")
    import numpy as np

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", w)
    fs.write("image_height", h)
    fs.write("camera_matrix", np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]], np.float64))
    fs.write("distortion_coefficients", np.array([dist], np.float64))
    fs.release()
    return path


@pytest.fixture
def cameras(tmp_path):
    davis = _rig_json(tmp_path / "davis346.json", 346, 260, 4.5 / 0.0185, 170.3, 131.8,
                      k1=-0.08, k2=0.01)
    paper = _opencv_json(tmp_path / "paper.json", 640, 480, 533.0, 319.5, 239.5,
                         [0.0, 0.0, 0.0, 0.0, 0.0])
    evk4 = _opencv_yaml(tmp_path / "evk4.yaml", 1280, 720, 4.0 / 0.00486, 641.2, 358.1,
                        [-0.05, 0.004, 1e-5, -2e-5, 0.0])
    return {"davis346": davis, "paper": paper, "evk4": evk4}


def _centre_px(g, axis: int) -> float:
    """The pixel the crop's centre falls on (pixel centres at integers)."""
    return (g.crop[axis] + g.crop[axis + 2] / 2) * g.downscale - 0.5


def test_three_cameras_get_the_trained_angular_scale(cameras):
    dart, rnd = load_profile("dart"), RandomiseConfig()
    cell0 = dart.filterbank.downscale / 533.0  # rad per input cell in training
    want = {"davis346": 2, "paper": 4, "evk4": 6}
    for name, path in cameras.items():
        cam = load_calibration(path)
        g = derive_geometry(dart, cam, "dart")
        assert g.downscale == want[name], name
        assert rnd.focal_scale_min <= g.focal_scale <= rnd.focal_scale_max
        assert g.focal_scale == pytest.approx(cell0 / (g.downscale / cam.fx), rel=1e-9)
        assert g.crop[2:] == dart.filterbank.crop[2:]
        assert g.crop[0] + g.crop[2] <= cam.width // g.downscale
        assert g.crop[1] + g.crop[3] <= cam.height // g.downscale
        assert abs(_centre_px(g, 0) - cam.cx) <= g.downscale / 2  # centred on the principal
        assert abs(_centre_px(g, 1) - cam.cy) <= g.downscale / 2  # point, to a cell
    paper = derive_geometry(dart, load_calibration(cameras["paper"]), "dart")
    assert paper.crop == dart.filterbank.crop and paper.focal_scale == 1.0  # the shipped one


@pytest.mark.parametrize(("w", "h", "f", "k1", "says"), [
    (346, 260, 100.0, 0.0, "0.87-1.15x"),  # too wide a lens: cells too coarse at downscale 1
    (1280, 720, 8.0 / 0.00486, 0.0, "does not fit"),  # 8 mm on an EVK4: a 25° tall view
    (640, 480, 533.0, -0.3, "k1 -0.12..0.05"),  # a fisheye's barrel distortion
])
def test_cameras_outside_the_trained_range_are_refused_with_the_recipe(tmp_path, w, h, f, k1,
                                                                         says):
    cam = load_calibration(_rig_json(tmp_path / "c.json", w, h, f, (w - 1) / 2, (h - 1) / 2,
                                     k1=k1))
    with pytest.raises(CalibrationFileError) as exc:
        derive_geometry(load_profile("dart"), cam, "dart")
    msg = str(exc.value)
    assert says in msg and "edge-ttc simulate --object dart" in msg
    assert f"--set camera.width={w}" in msg and "--randomise" in msg


def test_unreadable_calibrations_name_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"K": [[1, 0], [0, 1]], "image_width": 10, "image_height": 10}')
    with pytest.raises(CalibrationFileError, match=r"bad\.json: the camera matrix must be 3x3"):
        load_calibration(bad)
    with pytest.raises(CalibrationFileError, match="no such calibration file"):
        load_calibration(tmp_path / "none.json")


def test_derive_cli_writes_a_profile_the_bundled_model_accepts(cameras, tmp_path):
    if not BUNDLED.is_file():
        pytest.skip("no bundled dart model in this tree")
    from edge_ttc.runtime.contract import ModelContractError
    from edge_ttc.runtime.model import ModelRunner

    out = tmp_path / "mycam.toml"
    res = subprocess.run([sys.executable, "-m", "edge_ttc.cli", "profile", "derive",
                          "--calibration", str(cameras["evk4"]), "--object", "dart", "-o",
                          str(out)], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert res.returncode == 0, res.stderr
    assert "downscale 6, crop [51, 4, 112, 112]" in res.stdout
    prof = load_profile(out)
    assert (prof.sensor.width, prof.sensor.height) == (1280, 720)
    assert prof.derived.from_profile == "dart" and prof.name == "mycam"
    assert math.isclose(prof.derived.focal_scale, 1.029, abs_tol=2e-3)
    ModelRunner(BUNDLED, prof)  # the contract accepts the derived geometry
    # ... and still refuses the same geometry when the profile does not say it is derived
    plain = load_profile(out, {"derived.from_profile": ""})
    with pytest.raises(ModelContractError):
        ModelRunner(BUNDLED, plain)
    # ... or a derived profile whose crop size is not the model's
    with pytest.raises(ModelContractError, match="crop"):
        ModelRunner(BUNDLED, load_profile(out, {"filterbank.crop": [0, 0, 96, 96]}))


def test_derive_cli_refusal_is_one_line_exit_2(tmp_path):
    cal = _rig_json(tmp_path / "c.json", 346, 260, 100.0, 172.5, 129.5)
    res = subprocess.run([sys.executable, "-m", "edge_ttc.cli", "profile", "derive",
                          "--calibration", str(cal), "--object", "dart", "-o",
                          str(tmp_path / "x.toml")], capture_output=True, text=True,
                         timeout=300, cwd=REPO)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "retrain" in res.stderr
    assert not (tmp_path / "x.toml").exists()


def test_the_filterbank_runs_on_a_derived_1280x720_profile(cameras, tmp_path):
    """Events anywhere on the big sensor land in the 112x112 crop or are dropped."""
    import numpy as np

    from edge_ttc.derive import derive_geometry, derived_toml
    from edge_ttc.events import make_events
    from edge_ttc.filterbank import FilterBank

    dart = load_profile("dart")
    cam = load_calibration(cameras["evk4"])
    out = tmp_path / "evk4.toml"
    out.write_text(derived_toml(Path(dart.source), dart, cam, derive_geometry(dart, cam, "dart"),
                                "evk4"))
    prof = load_profile(out)
    rng = np.random.default_rng(0)
    n = 20000
    ev = make_events(np.sort(rng.integers(0, 900, n)), rng.integers(0, 1280, n),
                     rng.integers(0, 720, n), rng.integers(0, 2, n))
    fb = FilterBank(prof, layout="chw")
    fb.feed(ev)
    x = np.zeros(fb.shape, np.uint8)
    fb.readout_into(x)
    x0, y0, w, h = prof.filterbank.crop
    d = prof.filterbank.downscale
    inside = ((ev["x"] // d >= x0) & (ev["x"] // d < x0 + w) & (ev["y"] // d >= y0)
              & (ev["y"] // d < y0 + h))
    assert x.shape[-2:] == (112, 112) and x.any()
    assert fb.events_in_crop == int(inside.sum()) < n


def test_eval_accepts_a_derived_profile_for_a_checkpoint_of_the_base(cameras, tmp_path):
    """`edge-ttc eval --model dart.pt --profile mycam.toml`: the checkpoint's profile is the
    base one; the derived geometry is accepted, any other difference is not."""
    from edge_ttc.derive import derive_geometry, derived_toml
    from edge_ttc.train.evaluate import EvalError, _check_profile

    dart = load_profile("dart")
    cam = load_calibration(cameras["davis346"])
    out = tmp_path / "davis.toml"
    out.write_text(derived_toml(Path(dart.source), dart, cam, derive_geometry(dart, cam, "dart"),
                                "davis"))
    _check_profile(dart, load_profile(out), out)
    with pytest.raises(EvalError, match="filterbank"):
        _check_profile(dart, load_profile(out, {"filterbank.step_us": 100}), out)
