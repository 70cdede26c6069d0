"""Spatial calibration with a blinking LED board tracked by the motion capture.

The paper's board: a 7×5 array of LEDs blinking at 2 Hz, with mocap markers on it. The board is
held still in several poses in front of the DVS. For each pose (a *hold*, found in the mocap:
every marker still) the DVS events of the blinks give each LED's image as a blob; its
count-weighted centroid is the LED's sub-pixel position. OpenCV's ``calibrateCamera`` solves the
intrinsics and distortion from the holds; the board poses the mocap measured, put through the
LED layout, give every LED in mocap coordinates, and one ``solvePnP`` over all holds gives the
DVS ↔ mocap transform. The board's 180° symmetry (a 7×5 grid looks the same turned around) is
broken by the mocap: the ordering that makes a hold agree with the others is the right one.

The board file (JSON) gives the LED grid and the markers' positions in the board frame (origin
at LED (0, 0), X along a row of ``cols`` LEDs, Y down the ``rows``, Z into the board).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from edge_ttc.rig.errors import CalibrationError, RigWarning
from edge_ttc.rig.geometry import Rigid, kabsch, mean_rigid, rotation_angle_deg
from edge_ttc.rig.mocap import MocapData
from edge_ttc.rig.sync import ClockSync

MODELS = ("radial2", "radial3", "full")


def _cv2():
    try:
        import cv2
    except ImportError:  # pragma: no cover - depends on the install
        raise CalibrationError("spatial calibration needs OpenCV: pip install "
                               "'edge-ttc[rig]' (opencv-python-headless)") from None
    return cv2


# -- the board ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Board:
    cols: int = 7
    rows: int = 5
    pitch_m: float = 0.040
    blink_hz: float = 2.0
    margin_m: float = 0.030  # board edge beyond the outer LEDs
    markers: tuple[tuple[str, float, float, float], ...] = (
        ("Board:B1", -0.020, -0.020, -0.010),
        ("Board:B2", 0.260, -0.020, -0.010),
        ("Board:B3", 0.260, 0.180, -0.010),
        ("Board:B4", -0.020, 0.120, -0.010),  # off the corner: no symmetric marker layout
    )

    def __post_init__(self):
        if self.cols < 3 or self.rows < 3 or self.cols == self.rows:
            raise CalibrationError(f"board must be at least 3x3 and not square (the 90° "
                                   f"symmetry is unresolvable), got {self.cols}x{self.rows}")
        if not self.pitch_m > 0 or len(self.markers) < 3:
            raise CalibrationError("board needs pitch_m > 0 and at least 3 markers")

    @property
    def n_leds(self) -> int:
        return self.cols * self.rows

    def led_points(self) -> np.ndarray:
        """(rows·cols, 3) LED centres in the board frame, row-major."""
        r, c = np.mgrid[0:self.rows, 0:self.cols]
        return np.column_stack([c.ravel() * self.pitch_m, r.ravel() * self.pitch_m,
                                np.zeros(self.n_leds)])

    def marker_points(self) -> dict[str, np.ndarray]:
        return {m[0]: np.array(m[1:], np.float64) for m in self.markers}

    def to_dict(self) -> dict:
        d = asdict(self)
        d["markers"] = [{"name": m[0], "xyz_m": list(m[1:])} for m in self.markers]
        d["frame"] = "origin at LED (0,0); X along a row (cols), Y down the rows, Z into the board"
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Board:
        try:
            markers = tuple((str(m["name"]), *map(float, m["xyz_m"])) for m in d["markers"])
            return cls(int(d["cols"]), int(d["rows"]), float(d["pitch_m"]),
                       float(d.get("blink_hz", 2.0)), float(d.get("margin_m", 0.03)), markers)
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"bad board description: {exc!r}") from None

    @classmethod
    def load(cls, path: str | os.PathLike) -> Board:
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except (OSError, ValueError) as exc:
            raise CalibrationError(f"{path}: unreadable board file: {exc}") from None

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path


# -- holds: the board still, seen by the mocap --------------------------------------------------
@dataclass(frozen=True)
class Hold:
    t0_s: float
    t1_s: float
    mocap_from_board: Rigid
    marker_rms_m: float
    markers_used: int


def find_holds(data: MocapData, board: Board, min_hold_s: float = 0.6, margin_s: float = 0.1,
               max_motion_m: float = 0.001, window_s: float = 0.05) -> list[Hold]:
    """Intervals where every seen board marker stays within ``max_motion_m`` over ``window_s``
    (markers averaged over 10 frames first, so the noise does not count as motion)."""
    names = [data.resolve_marker(n) for n in board.marker_points()]
    pos = np.stack([data.markers[n] for n in names])  # (m, n, 3)
    k = max(round(0.02 * data.rate_hz), 1)
    kernel = np.ones(k) / k
    smooth = np.stack([[np.convolve(p[:, a], kernel, mode="same") for a in range(3)]
                       for p in pos]).transpose(0, 2, 1)
    w = max(round(window_s * data.rate_hz), 1)
    move = np.full(pos.shape[1], np.inf)
    disp = np.linalg.norm(smooth[:, w:] - smooth[:, :-w], axis=2)  # (m, n - w)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        worst = np.nanmax(disp, axis=0)
    seen = (~np.isnan(disp)).sum(axis=0) >= 3
    move[w // 2: w // 2 + worst.size] = np.where(seen, worst, np.inf)
    still = move < max_motion_m
    holds = []
    for a, b in _runs(still):
        t0, t1 = data.t_s[a] + margin_s, data.t_s[b - 1] - margin_s
        if t1 - t0 < min_hold_s - 2 * margin_s:
            continue
        sel = (data.t_s >= t0) & (data.t_s <= t1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(pos[:, sel], axis=1)
        ok = ~np.isnan(mean).any(axis=1)
        if ok.sum() < 3:
            continue
        model = np.stack([board.marker_points()[n_] for n_, o in
                          zip(board.marker_points(), ok, strict=True) if o])
        tr, rms = kabsch(model, mean[ok])
        holds.append(Hold(float(t0), float(t1), tr, rms, int(ok.sum())))
    return holds


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist(), strict=True))


# -- LEDs in the events -------------------------------------------------------------------------
def led_centroids(events: np.ndarray, width: int, height: int, n_expected: int,
                  min_area: int = 4, exclude: tuple[int, int, int, int] | None = None,
                  bin_us: int = 1000) -> tuple[np.ndarray, dict]:
    """Sub-pixel LED positions (n, 2) from the events of one hold.

    Only events inside blink bursts count (1 ms bins far above the background rate, and their
    neighbours), so background activity and hot pixels hardly enter. Per pixel the event count
    is the weight: an LED's image is brightest at its centre, where the log-intensity step
    crosses the most thresholds. Blobs (8-connected) smaller than ``min_area`` are dropped; of
    the rest the ``n_expected`` heaviest are kept.
    """
    cv2 = _cv2()
    if events.size == 0:
        return np.zeros((0, 2)), {"bursts": 0}
    t0 = int(events["t"].min())
    b = (events["t"] - t0) // bin_us
    hist = np.bincount(b)
    med = float(np.median(hist))
    thr = max(med + 10 * math.sqrt(med + 1), 0.5 * n_expected * min_area)
    hot = np.nonzero(hist > thr)[0]
    burst = np.zeros(hist.size + 2, bool)
    for s in (-1, 0, 1):
        burst[np.clip(hot + s, 0, hist.size - 1)] = True
    ev = events[burst[b]]
    counts = np.bincount(ev["y"].astype(np.int64) * width + ev["x"],
                         minlength=width * height).reshape(height, width).astype(np.float64)
    if exclude is not None:
        x0, y0, x1, y1 = exclude
        counts[y0:y1, x0:x1] = 0
    n_lab, lab, stats, _ = cv2.connectedComponentsWithStats((counts > 0).astype(np.uint8), 8)
    yy, xx = np.mgrid[0:height, 0:width]
    flat = lab.ravel()
    w = counts.ravel()
    tot = np.bincount(flat, weights=w, minlength=n_lab)
    sx = np.bincount(flat, weights=w * xx.ravel(), minlength=n_lab)
    sy = np.bincount(flat, weights=w * yy.ravel(), minlength=n_lab)
    area = stats[:, cv2.CC_STAT_AREA]
    cand = [i for i in range(1, n_lab) if area[i] >= min_area]
    cand.sort(key=lambda i: -tot[i])
    keep = cand[:n_expected]
    pts = np.array([[sx[i] / tot[i], sy[i] / tot[i]] for i in keep]).reshape(-1, 2)
    return pts, {"bursts": int(hot.size), "blobs": len(cand),
                 "mean_area_px": float(np.mean(area[keep])) if keep else 0.0}


def order_grid(points: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """The LED centroids in the board's row-major order (up to the 180° turn, which is the
    reversed array): corners from the largest quadrilateral on the convex hull, a homography
    from the grid's corners, nearest-point matching, once refined with all points."""
    cv2 = _cv2()
    n = cols * rows
    if points.shape[0] != n:
        raise CalibrationError(f"expected {n} LEDs, found {points.shape[0]}")
    hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    if hull.shape[0] < 4:
        raise CalibrationError("LED centroids are degenerate (fewer than 4 hull corners)")
    best, best_area = None, -1.0
    for combo in itertools.combinations(range(hull.shape[0]), 4):
        q = hull[list(combo)]
        area = 0.5 * abs(np.dot(q[:, 0], np.roll(q[:, 1], -1))
                         - np.dot(q[:, 1], np.roll(q[:, 0], -1)))
        if area > best_area:
            best, best_area = q, area
    q = best
    # orient so that (q1 - q0) x (q3 - q0) > 0: board X then Y as the camera sees the LED side
    if _cross(q[1] - q[0], q[3] - q[0]) < 0:
        q = q[::-1]
    grid = np.array([[0, 0], [cols - 1, 0], [cols - 1, rows - 1], [0, rows - 1]], np.float32)
    r, c = np.mgrid[0:rows, 0:cols]
    gpts = np.column_stack([c.ravel(), r.ravel()]).astype(np.float64)
    spacing = _min_spacing(points)
    for s in range(4):
        corners = np.roll(q, -s, axis=0).astype(np.float32)
        H = cv2.getPerspectiveTransform(grid, corners)
        for _ in range(2):
            pred = cv2.perspectiveTransform(gpts.reshape(-1, 1, 2), H).reshape(-1, 2)
            d = np.linalg.norm(pred[:, None, :] - points[None, :, :], axis=2)
            j = np.argmin(d, axis=1)
            ok = np.unique(j).size == n and float(d[np.arange(n), j].max()) < 0.35 * spacing
            if not ok:
                break
            H, _ = cv2.findHomography(gpts, points[j])
        if ok:
            return points[j]
    raise CalibrationError(f"could not order the LED centroids as a {cols}x{rows} grid")


def _cross(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _min_spacing(points: np.ndarray) -> float:
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    d[d == 0] = np.inf
    return float(np.median(d.min(axis=1)))


# -- the solve ----------------------------------------------------------------------------------
@dataclass
class View:
    hold: Hold
    dvs_us: tuple[float, float]
    image_points: np.ndarray  # (n, 2), board order
    info: dict = field(default_factory=dict)
    cam_from_board: Rigid | None = None
    rms_px: float = math.nan
    flipped: bool = False


@dataclass(frozen=True)
class Calibration:
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray  # OpenCV order k1, k2, p1, p2, k3
    model: str
    cam_from_mocap: Rigid
    report: dict

    @property
    def mocap_from_cam(self) -> Rigid:
        return self.cam_from_mocap.inverse()

    def camera_dict(self) -> dict:
        """The recording.json ``camera`` entry, in the simulator's layout."""
        k1, k2, p1, p2, k3 = (float(v) for v in self.dist)
        dist = {"model": "radial", "k1": k1, "k2": k2}
        if self.model != "radial2":
            dist = {"model": "opencv (k1, k2, p1, p2, k3)", "k1": k1, "k2": k2, "p1": p1,
                    "p2": p2, "k3": k3}
        return {"width": self.width, "height": self.height,
                "fx": float(self.K[0, 0]), "fy": float(self.K[1, 1]),
                "cx": float(self.K[0, 2]), "cy": float(self.K[1, 2]), "distortion": dist,
                "axes": "X right, Y down, Z forward (out of the sensor); pixel centres at integers",
                "source": "edge-ttc calibrate spatial (LED board)"}

    def to_dict(self) -> dict:
        return {"format": "edge-ttc rig calibration 1", "camera": self.camera_dict(),
                "model": self.model, "K": self.K.tolist(), "dist": self.dist.tolist(),
                "cam_from_mocap": self.cam_from_mocap.to_dict(),
                "mocap_from_cam": self.mocap_from_cam.to_dict(), **self.report}

    @classmethod
    def from_dict(cls, d: dict) -> Calibration:
        try:
            c = d["camera"]
            report = {k: v for k, v in d.items() if k not in
                      ("format", "camera", "model", "K", "dist", "cam_from_mocap",
                       "mocap_from_cam")}
            return cls(int(c["width"]), int(c["height"]), np.array(d["K"], np.float64),
                       np.array(d["dist"], np.float64), str(d["model"]),
                       Rigid.from_dict(d["cam_from_mocap"]), report)
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"not a calibration: {exc!r}") from None

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Calibration:
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except (OSError, ValueError) as exc:
            raise CalibrationError(f"{path}: unreadable calibration: {exc}") from None


def _flags(model: str) -> int:
    cv2 = _cv2()
    if model not in MODELS:
        raise CalibrationError(f"unknown distortion model {model!r}; one of {', '.join(MODELS)}")
    return {"radial2": cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
            "radial3": cv2.CALIB_ZERO_TANGENT_DIST, "full": 0}[model]


def collect_views(events: np.ndarray, width: int, height: int, data: MocapData, board: Board,
                  sync: ClockSync, exclude: tuple[int, int, int, int] | None = None,
                  min_hold_s: float = 0.6) -> tuple[list[View], list[str]]:
    """One view per mocap hold whose events show every LED; reasons for the holds dropped."""
    holds = find_holds(data, board, min_hold_s=min_hold_s)
    views, dropped = [], []
    t = events["t"]
    for h in holds:
        a, b = (float(v) for v in sync.to_dvs_us([h.t0_s, h.t1_s]))
        where = f"hold at mocap {h.t0_s:.2f}-{h.t1_s:.2f} s"
        if h.marker_rms_m > 0.005:
            dropped.append(f"{where}: board markers fit the board file badly "
                           f"({h.marker_rms_m * 1e3:.1f} mm RMS)")
            continue
        lo, hi = np.searchsorted(t, [a, b])
        pts, info = led_centroids(events[lo:hi], width, height, board.n_leds, exclude=exclude)
        if pts.shape[0] < board.n_leds:
            dropped.append(f"{where}: {pts.shape[0]} of {board.n_leds} LEDs found in the events "
                           f"({info.get('bursts', 0)} blink bursts)")
            continue
        try:
            ordered = order_grid(pts, board.cols, board.rows)
        except CalibrationError as exc:
            dropped.append(f"{where}: {exc}")
            continue
        views.append(View(h, (a, b), ordered, info))
    return views, dropped


def calibrate(events: np.ndarray, width: int, height: int, data: MocapData, board: Board,
              sync: ClockSync, model: str = "radial2", min_views: int = 4,
              exclude: tuple[int, int, int, int] | None = None,
              sources: dict | None = None) -> Calibration:
    """Intrinsics, distortion and the DVS ↔ mocap transform from one board recording."""
    cv2 = _cv2()
    views, dropped = collect_views(events, width, height, data, board, sync, exclude)
    for d in dropped:
        warnings.warn(f"calibration: dropped {d}", RigWarning, stacklevel=2)
    if len(views) < min_views:
        raise CalibrationError(f"only {len(views)} usable board holds (need {min_views}); "
                               + ("; ".join(dropped) if dropped else "no holds in the mocap "
                                  "(is the board held still for a second at a time?)"))
    obj = board.led_points().astype(np.float32)
    objs = [obj.reshape(-1, 1, 3)] * len(views)
    imgs = [v.image_points.astype(np.float32).reshape(-1, 1, 2) for v in views]
    rms, K, dist, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
        objs, imgs, (width, height), None, None, flags=_flags(model))
    dist = np.asarray(dist, np.float64).ravel()[:5]
    dist = np.concatenate([dist, np.zeros(5 - dist.size)])
    for v, r, t, e in zip(views, rvecs, tvecs, np.ravel(per_view), strict=True):
        v.cam_from_board = Rigid.from_rvec(r, t)
        v.rms_px = float(e)
    _resolve_flips(views, board, K, dist)
    first, per_view = _solve_extrinsics(views, board, K, dist)
    K2, dist2, cam_from_mocap, joint = _joint_refine(views, board, K, dist, first, model)
    chain = _chain(views, board, K2, dist2, cam_from_mocap)
    std = np.ravel(std_in)
    report = {
        "reprojection": {"intrinsic_rms_px": float(rms), "mocap_chain_rms_px": chain["rms_px"],
                         "per_view_rms_px": [v.rms_px for v in views],
                         "mocap_chain_per_view_rms_px": chain["per_view_rms_px"]},
        "intrinsics_sigma": joint["intrinsics_sigma"],
        "extrinsics_sigma": _extrinsics_sigma(views, board, K2, dist2, cam_from_mocap,
                                              per_view, model),
        "board_only": {"K": np.asarray(K).tolist(), "dist": dist.tolist(),
                       "intrinsics_sigma": {"fx": float(std[0]), "fy": float(std[1]),
                                            "cx": float(std[2]), "cy": float(std[3]),
                                            "k1": float(std[4]), "k2": float(std[5])},
                       "cam_from_mocap": first.to_dict(),
                       "note": "the board-frame calibration (board poses free) that seeds the "
                               "joint solve with the mocap's board poses"},
        "views": [{"mocap_s": [v.hold.t0_s, v.hold.t1_s], "dvs_us": list(v.dvs_us),
                   "leds": int(v.image_points.shape[0]), "rms_px": v.rms_px,
                   "board_markers_fit_mm": v.hold.marker_rms_m * 1e3,
                   "flipped_by_mocap": v.flipped, **v.info} for v in views],
        "dropped_views": dropped,
        "board": board.to_dict(),
        "sync": sync.to_dict(),
        "sources": sources or {},
    }
    return Calibration(width, height, K2, dist2, model, cam_from_mocap, report)


def _pose(cv2, obj, img, K, dist) -> Rigid:
    ok, r, t = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("solvePnP failed on a board view")
    return Rigid.from_rvec(r, t)


def _resolve_flips(views: list[View], board: Board, K, dist) -> None:
    """Choose, per view, the ordering (as found or turned 180°) whose camera-from-mocap agrees
    with the other views; the turned ordering of a view is its reversed point list."""
    cv2 = _cv2()
    obj = board.led_points()
    options = []
    for v in views:
        flipped = _pose(cv2, obj, v.image_points[::-1].copy(), K, dist)
        options.append([v.cam_from_board.compose(v.hold.mocap_from_board.inverse()),
                        flipped.compose(v.hold.mocap_from_board.inverse()), flipped])
    best, best_score = None, math.inf
    for r_ in range(len(views)):
        for o in (0, 1):
            ref = options[r_][o]
            choice = [int(np.argmin([rotation_angle_deg(op[k].R, ref.R) for k in (0, 1)]))
                      for op in options]
            score = float(np.median([rotation_angle_deg(options[i][c].R, ref.R)
                                     for i, c in enumerate(choice)]))
            if score < best_score:
                best, best_score = choice, score
    for v, c, op in zip(views, best, options, strict=True):
        if c == 1:
            v.image_points = v.image_points[::-1].copy()
            v.cam_from_board = op[2]
            v.flipped = True


def _mocap_points(views: list[View], board: Board) -> tuple[np.ndarray, np.ndarray]:
    obj = np.concatenate([v.hold.mocap_from_board.apply(board.led_points()) for v in views])
    return obj, np.concatenate([v.image_points for v in views])


def _solve_extrinsics(views: list[View], board: Board, K, dist) -> tuple[Rigid, list[Rigid]]:
    """One PnP over every LED of every view in mocap coordinates (intrinsics held), and the
    per-view estimates camera-from-board ∘ board-from-mocap it starts from."""
    cv2 = _cv2()
    per_view = [v.cam_from_board.compose(v.hold.mocap_from_board.inverse()) for v in views]
    guess = mean_rigid(per_view)
    obj, img = _mocap_points(views, board)
    ok, r, t = cv2.solvePnP(obj, img, K, dist, guess.rvec().reshape(3, 1),
                            guess.t.reshape(3, 1), True, cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("solvePnP over all board views failed")
    r, t = cv2.solvePnPRefineLM(obj, img, K, dist, r, t)
    return Rigid.from_rvec(r, t), per_view


def _joint_refine(views: list[View], board: Board, K, dist, first: Rigid, model: str):
    """Intrinsics and camera-from-mocap together, from all LEDs at the poses the mocap
    measured: one non-planar view spanning every hold's depth. Per-view board poses are free
    in the board-only solve, which leaves the focal length and the depth trading off; the
    mocap pins the depth."""
    cv2 = _cv2()
    obj, img = _mocap_points(views, board)
    flags = _flags(model) | cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_USE_EXTRINSIC_GUESS
    rv, tv = first.rvec().reshape(3, 1), first.t.reshape(3, 1)
    try:
        rms, K2, d2, rvs, tvs, std_in, std_ex, _ = cv2.calibrateCameraExtended(
            [obj.astype(np.float32).reshape(-1, 1, 3)], [img.astype(np.float32).reshape(-1, 1, 2)],
            (int(2 * K[0, 2] + 1), int(2 * K[1, 2] + 1)), np.array(K, np.float64).copy(),
            np.array(dist, np.float64).copy(), [rv], [tv], flags=flags)
    except cv2.error as exc:
        raise CalibrationError(f"joint intrinsics/extrinsics solve failed: {exc}") from None
    d2 = np.asarray(d2, np.float64).ravel()[:5]
    d2 = np.concatenate([d2, np.zeros(5 - d2.size)])
    si, se = np.ravel(std_in), np.ravel(std_ex)
    joint = {"rms_px": float(rms),
             "intrinsics_sigma": {"fx": float(si[0]), "fy": float(si[1]), "cx": float(si[2]),
                                  "cy": float(si[3]), "k1": float(si[4]), "k2": float(si[5])},
             "rvec_sigma_rad": se[:3].tolist(), "tvec_sigma_m": se[3:6].tolist()}
    return np.asarray(K2, np.float64), d2, Rigid.from_rvec(rvs[0], tvs[0]), joint


def _chain(views: list[View], board: Board, K, dist, cam_from_mocap: Rigid) -> dict:
    """Reprojection of every LED through the mocap's board pose and the calibration."""
    cv2 = _cv2()
    obj, img = _mocap_points(views, board)
    proj, _ = cv2.projectPoints(obj, cam_from_mocap.rvec(), cam_from_mocap.t, K, dist)
    res = proj.reshape(-1, 2) - img
    n = board.n_leds
    per_view = [float(np.sqrt(np.mean(np.sum(res[i * n:(i + 1) * n] ** 2, axis=1))))
                for i in range(len(views))]
    return {"rms_px": float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))),
            "per_view_rms_px": per_view}


def _extrinsics_sigma(views: list[View], board: Board, K, dist, est: Rigid,
                      per_view: list[Rigid], model: str) -> dict:
    """1-σ of the camera's position in the mocap frame (−Rᵀt) and of its rotation, from the
    joint solve's covariance (pose and intrinsics together, the residual's variance)."""
    cv2 = _cv2()
    obj, img = _mocap_points(views, board)
    proj, jac = cv2.projectPoints(obj, est.rvec(), est.t, K, dist)
    res = proj.reshape(-1, 2) - img
    n_dist = {"radial2": 2, "radial3": 5, "full": 5}[model]
    cols = list(range(10)) + [10 + i for i in range(n_dist)
                              if model != "radial3" or i in (0, 1, 4)]
    J = jac[:, cols]
    var = float(np.sum(res ** 2)) / max(res.size - J.shape[1], 1)
    cov = var * np.linalg.pinv(J.T @ J)[:6, :6]
    # the camera position's Jacobian with respect to (rvec, tvec), numerically
    r0, t0 = est.rvec(), est.t
    G = np.zeros((3, 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = 1e-7
        c1 = Rigid.from_rvec(r0 + d[:3], t0 + d[3:]).inverse().t
        c0 = Rigid.from_rvec(r0 - d[:3], t0 - d[3:]).inverse().t
        G[:, i] = (c1 - c0) / 2e-7
    pos = math.sqrt(float(np.trace(G @ cov @ G.T)))
    rot = math.degrees(math.sqrt(float(np.trace(cov[:3, :3]))))
    c = [v.inverse().t for v in per_view]
    spread_t = float(np.sqrt(np.mean(np.sum((np.array(c) - est.inverse().t) ** 2, axis=1))))
    spread_r = float(np.sqrt(np.mean([rotation_angle_deg(v.R, est.R) ** 2 for v in per_view])))
    return {"camera_position_mm": 1e3 * pos, "rotation_deg": rot,
            "per_view_spread_position_mm": 1e3 * spread_t,
            "per_view_spread_rotation_deg": spread_r, "views": len(per_view),
            "note": "1-sigma of the joint solve (pose with intrinsics); per-view spreads are of "
                    "the board-only per-view estimates (with its focal/depth trade-off)"}
