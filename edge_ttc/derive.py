"""A profile for the user's own camera: `edge-ttc profile derive --calibration FILE`.

The bundled models see the scene through the training camera (``sim.CameraConfig``: 533 px
focal length on 640x480) after the profile's downscale ``d0`` (4) and crop (112x112 cells): one
input cell spans ``d0 / 533`` rad, and randomised training (``--randomise``) widened that by
the focal-scale range ``RandomiseConfig.focal_scale_min..max`` (0.87-1.15). For another camera
with focal length ``f`` the derived profile keeps the crop's size in cells and picks the integer
downscale ``d`` whose cell, ``d / f`` rad, is nearest the trained one; the residual
``s = (f / d) / (533 / d0)`` must lie inside the trained focal range. The crop is centred on the
principal point (the model was trained with it near the crop's centre). The filterbank has no
undistortion stage, so the lens's distortion must lie inside the randomised ``k1``, ``k2``
ranges (and its tangential and ``k3`` terms be negligible at the crop's corner); a lens
outside any of these gets a message naming the range and the retraining recipe.

Calibrations read: the rig's ``calibration.json`` (``edge-ttc calibrate spatial``), an OpenCV
style JSON (``camera_matrix`` / ``K``, ``distortion_coefficients`` / ``dist``, and the image
size), or an OpenCV ``FileStorage`` YAML/XML (``cv2.FileStorage``; the [rig] extra).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from edge_ttc.errors import ConfigError
from edge_ttc.profiles import Profile

ASPECT_TOL = 0.02  # |fy / fx - 1| the model tolerates (training: within 0.5 %)
TANGENTIAL_MAX_PX = 0.5  # tangential / k3 displacement at the crop corner, in input cells


class CalibrationFileError(ConfigError):
    """A calibration file that cannot be read, or a camera the bundled model cannot serve."""


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float]  # OpenCV order k1, k2, p1, p2, k3
    source: str = ""


def _camera(path: Path, K, dist, width, height) -> Camera:
    try:
        k = [[float(v) for v in row] for row in K]
        d = [float(v) for v in (dist if dist is not None else [])]
        w, h = int(width), int(height)
    except (TypeError, ValueError) as exc:
        raise CalibrationFileError(f"{path}: camera matrix or size unreadable: {exc}") from None
    if len(k) != 3 or any(len(r) != 3 for r in k):
        raise CalibrationFileError(f"{path}: the camera matrix must be 3x3")
    d = (d + [0.0] * 5)[:5]
    if w <= 0 or h <= 0 or k[0][0] <= 0 or k[1][1] <= 0:
        raise CalibrationFileError(f"{path}: image size and focal lengths must be > 0")
    return Camera(w, h, k[0][0], k[1][1], k[0][2], k[1][2], tuple(d), str(path))


def _matrix(value):
    """A 3x3 from a nested list, a flat list of 9, or OpenCV JSON's {rows, cols, data}."""
    if isinstance(value, dict):
        value = value.get("data")
    if isinstance(value, list) and len(value) == 9 and not isinstance(value[0], list):
        return [value[0:3], value[3:6], value[6:9]]
    return value


def _flat(value):
    if isinstance(value, dict):
        value = value.get("data")
    if isinstance(value, list) and value and isinstance(value[0], list):
        value = [v for row in value for v in row]
    return value


def load_calibration(path: str | Path) -> Camera:
    path = Path(path)
    if not path.is_file():
        raise CalibrationFileError(f"{path}: no such calibration file")
    if path.suffix.lower() in (".yaml", ".yml", ".xml"):
        return _load_filestorage(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CalibrationFileError(f"{path}: not JSON: {exc}") from None
    if not isinstance(d, dict):
        raise CalibrationFileError(f"{path}: not a calibration (a JSON object is expected)")
    cam = d.get("camera") if isinstance(d.get("camera"), dict) else {}
    K = _matrix(d.get("K", d.get("camera_matrix")))
    dist = _flat(d.get("dist", d.get("distortion_coefficients", d.get("D"))))
    width = cam.get("width", d.get("image_width", d.get("width")))
    height = cam.get("height", d.get("image_height", d.get("height")))
    if K is None and cam.get("fx"):  # a recording.json-style camera entry
        K = [[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]]
        dd = cam.get("distortion", {})
        dist = [dd.get(k, 0.0) for k in ("k1", "k2", "p1", "p2", "k3")]
    if K is None or width is None or height is None:
        raise CalibrationFileError(f"{path}: needs a camera matrix (K or camera_matrix) and "
                                   "the image size (image_width/image_height or camera.width/"
                                   "height)")
    return _camera(path, K, dist, width, height)


def _load_filestorage(path: Path) -> Camera:
    try:
        import cv2
    except ImportError:
        raise CalibrationFileError(f"{path}: reading OpenCV YAML/XML needs opencv "
                                   "(pip install 'edge-ttc[rig]')") from None
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        K = fs.getNode("camera_matrix").mat()
        dist = fs.getNode("distortion_coefficients").mat()
        w, h = fs.getNode("image_width").real(), fs.getNode("image_height").real()
    finally:
        fs.release()
    if K is None or not w or not h:
        raise CalibrationFileError(f"{path}: needs camera_matrix, image_width, image_height")
    return _camera(path, K.tolist(), [] if dist is None else dist.ravel().tolist(), w, h)


@dataclass(frozen=True)
class Derived:
    downscale: int
    crop: tuple[int, int, int, int]
    focal_scale: float  # the residual s, 1 = the trained cell exactly
    fov_deg: tuple[float, float]  # the crop's view, horizontal and vertical


def retrain_recipe(cam: Camera, obj: str) -> str:
    k1, k2 = cam.dist[0], cam.dist[1]
    return (f"retrain for this lens: edge-ttc simulate --object {obj} --count 5000 --seed 1 "
            f"--randomise --set camera.width={cam.width} --set camera.height={cam.height} "
            f"--set camera.fx={cam.fx:.1f} --set camera.fy={cam.fy:.1f} "
            f"--set camera.cx={cam.cx:.1f} --set camera.cy={cam.cy:.1f} "
            f"--set camera.k1={k1:.4f} --set camera.k2={k2:.4f} --out sims/mycam, then "
            "edge-ttc dataset and edge-ttc train with the derived profile (docs/simulator.md)")


def derive_geometry(base: Profile, cam: Camera, obj: str, rnd=None, trained_fx=None) -> Derived:
    """The downscale and crop putting ``cam`` at the base profile's trained angular scale."""
    from edge_ttc.sim.config import CameraConfig, RandomiseConfig

    rnd = rnd or RandomiseConfig()
    f0 = trained_fx or CameraConfig().fx
    d0 = base.filterbank.downscale
    _, _, cw, ch = base.filterbank.crop
    lo, hi = rnd.focal_scale_min, rnd.focal_scale_max
    if abs(cam.fy / cam.fx - 1) > ASPECT_TOL:
        raise CalibrationFileError(f"{cam.source}: pixels are not square (fy/fx = "
                                   f"{cam.fy / cam.fx:.3f}; the model allows ±{ASPECT_TOL:.0%})"
                                   f"; {retrain_recipe(cam, obj)}")
    f = math.sqrt(cam.fx * cam.fy)
    d = max(1, round(d0 * f / f0))
    s = (f / d) / (f0 / d0)
    if not lo <= s <= hi:
        raise CalibrationFileError(
            f"{cam.source}: focal length {f:.0f} px gives input cells at {s:.2f}x the trained "
            f"angular scale at the nearest downscale ({d}); the bundled models were trained for "
            f"{lo:g}-{hi:g}x ({lo * f0 / d0:.0f}-{hi * f0 / d0:.0f} px per downscale step, "
            f"i.e. f in {lo * f0 / d0 * d:.0f}-{hi * f0 / d0 * d:.0f} px at downscale {d}); "
            f"{retrain_recipe(cam, obj)}")
    dw, dh = cam.width // d, cam.height // d
    x0 = round((cam.cx + 0.5) / d - cw / 2)
    y0 = round((cam.cy + 0.5) / d - ch / 2)
    slack = rnd.principal_offset_px / d0  # in cells: how far off centre training went
    xc, yc = min(max(x0, 0), dw - cw), min(max(y0, 0), dh - ch)
    if dw < cw or dh < ch or abs(xc - x0) > slack or abs(yc - y0) > slack:
        need = cw * d / f, ch * d / f
        raise CalibrationFileError(
            f"{cam.source}: the model's view ({math.degrees(2 * math.atan(need[0] / 2)):.0f}° x "
            f"{math.degrees(2 * math.atan(need[1] / 2)):.0f}°, {cw * d}x{ch * d} px at "
            f"downscale {d}) does not fit around the principal point of this "
            f"{cam.width}x{cam.height} image: a shorter lens (f <= "
            f"{min(cam.width, cam.height) / max(cw, ch) * f0 / d0 * hi:.0f} px) would; "
            f"{retrain_recipe(cam, obj)}")
    _check_distortion(cam, rnd, cw * d / f / 2, ch * d / f / 2, d / f, obj)
    fov = tuple(math.degrees(2 * math.atan(n * d / f / 2)) for n in (cw, ch))
    return Derived(d, (xc, yc, cw, ch), s, fov)


def _check_distortion(cam: Camera, rnd, hx: float, hy: float, cell_rad: float,
                      obj: str) -> None:
    k1, k2, p1, p2, k3 = cam.dist
    if not (rnd.k1_min <= k1 <= rnd.k1_max and rnd.k2_min <= k2 <= rnd.k2_max):
        raise CalibrationFileError(
            f"{cam.source}: radial distortion k1={k1:.3f}, k2={k2:.3f} is outside what the "
            f"models were trained with (k1 {rnd.k1_min:g}..{rnd.k1_max:g}, k2 "
            f"{rnd.k2_min:g}..{rnd.k2_max:g}) and the event path has no undistortion; "
            f"{retrain_recipe(cam, obj)}")
    r2 = hx * hx + hy * hy
    shift = abs(k3) * r2 ** 3 * math.sqrt(r2) + 2 * (abs(p1) + abs(p2)) * r2 \
        + (abs(p1) + abs(p2)) * 2 * hx * hy  # at the crop corner, normalised units
    if shift / cell_rad > TANGENTIAL_MAX_PX:
        raise CalibrationFileError(
            f"{cam.source}: tangential/k3 distortion moves the crop corner by "
            f"{shift / cell_rad:.1f} input cells (at most {TANGENTIAL_MAX_PX} without an "
            f"undistortion stage); {retrain_recipe(cam, obj)}")


def derived_toml(base_path: Path, base: Profile, cam: Camera, g: Derived, name: str) -> str:
    """The base profile's TOML with its name, [sensor], the filterbank geometry and the model
    path replaced, and a [derived] section saying what it was derived from."""
    out, section = [], ""
    for line in base_path.read_text().splitlines():
        stripped = line.strip()
        if stripped.startswith("[") and not stripped.startswith("[[") and "]" in stripped:
            section = stripped[1:stripped.index("]")].strip()
        key = stripped.split("=", 1)[0].strip() if "=" in stripped else ""
        if not section and key == "name":
            line = f"name = {json.dumps(name)}"
        elif section == "sensor" and key in ("width", "height"):
            line = f"{key} = {cam.width if key == 'width' else cam.height}"
        elif section == "filterbank" and key == "downscale":
            line = f"downscale = {g.downscale}"
        elif section == "filterbank" and key == "crop":
            line = f"crop = {list(g.crop)}"
        elif section == "model" and key == "file":
            line = f"file = {json.dumps(str((base_path.parent / base.model.file).resolve()))}"
        out.append(line)
    head = [f"# Derived by edge-ttc profile derive from profile {base.name!r} for the camera in "
            f"{cam.source}:",
            f"# {cam.width}x{cam.height}, f = {cam.fx:.1f}/{cam.fy:.1f} px, principal point "
            f"({cam.cx:.1f}, {cam.cy:.1f}); downscale {g.downscale} and crop {list(g.crop)} put "
            "the",
            f"# model's input at {g.focal_scale:.3f}x its trained angular scale, a "
            f"{g.fov_deg[0]:.1f}° x {g.fov_deg[1]:.1f}° view.", ""]
    tail = ["", "[derived]                         # what edge-ttc profile derive made this from",
            f"from_profile = {json.dumps(base.name)}",
            f"calibration = {json.dumps(cam.source)}",
            f"focal_scale = {g.focal_scale:.4f}"]
    return "\n".join(head + out + tail) + "\n"
