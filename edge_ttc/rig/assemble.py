"""Events + motion capture + calibration -> a recording folder in the simulator's format.

The object's marker track (gaps filled within the limit) is moved into the camera frame with
the calibration's DVS ↔ mocap transform and onto the DVS clock with the blink sync, smoothed
and resampled (local quadratic regression, exact on a ballistic arc) at 10 kHz up to the first
sample past the camera plane, so the impact (the Z = 0 crossing, as ``edge_ttc.labels`` finds
it) comes from the trajectory itself. A track that stops short of the plane is extrapolated by
a quadratic over its last samples, no further than ``max_extrapolate_s``. The recording folder
holds ``events.raw`` (EVT 3.0; the sync LED's pixels blanked while it blinks), ``trajectory.csv``
and ``recording.json`` (camera, object, impact, the object's first events, and under ``rig``
where every number came from and how uncertain the labels are); ``index.json`` of the set
folder lists it.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from edge_ttc import __version__
from edge_ttc.bins import R_EDGES_M, THETA_EDGES_DEG, polar, r_bin, theta_bin
from edge_ttc.hashing import file_sha256
from edge_ttc.rig.calib import Calibration
from edge_ttc.rig.errors import MocapError, RigError, RigWarning
from edge_ttc.rig.mocap import MocapData, Track, loess, marker_track, polyfit_extrapolate
from edge_ttc.rig.sync import ClockSync

FORMAT = "edge-ttc assembled recording 1"
SET_FORMAT = "edge-ttc recording set 1"
ASSEMBLER_VERSION = f"edge_ttc.rig.assemble 1 (edge-ttc {__version__})"


@dataclass(frozen=True)
class ObjectSpec:
    kind: str
    diameter_m: float
    length_m: float = 0.0
    tip_length_m: float = 0.0

    def __post_init__(self):
        if self.kind not in ("ball", "dart"):
            raise RigError(f"object kind must be ball or dart, got {self.kind!r}")
        if not 0.002 <= self.diameter_m <= 0.5:
            raise RigError(f"object diameter {self.diameter_m} m is implausible (metres?)")

    def to_dict(self) -> dict:
        return {"kind": self.kind, "diameter_m": self.diameter_m, "length_m": self.length_m,
                "tip_length_m": self.tip_length_m, "reference_point": "centre",
                "shape": "sphere" if self.kind == "ball" else "capsule along the velocity"}


@dataclass(frozen=True)
class AssembleOptions:
    rate_hz: float = 10000.0  # trajectory.csv sample rate (the simulator's)
    max_gap_s: float = 0.010  # longer marker gaps are not filled
    smooth_frames: float = 4.0  # LOESS bandwidth in mocap frames (0: interpolate, 3 frames)
    max_extrapolate_s: float = 0.010  # a track may stop this short of the camera plane
    min_speed_mps: float = 0.5  # an object never faster than this was not thrown (units?)
    postroll_us: float = 1000.0  # events kept after the impact
    preroll_us: float = 200000.0  # events kept before the first sync blink or tracked sample
    keep_sync_events: bool = False  # keep the sync LED's events
    sync_led_window_us: float = 150000.0  # after its last onset the LED may still switch off
    allow_unseen_object: bool = False  # write a recording whose object no event shows
    min_event_support: float = 0.5  # share of the flight's 1 ms windows with object events


@dataclass(frozen=True)
class CameraTrajectory:
    t_us: np.ndarray  # integer µs on the DVS clock
    pos: np.ndarray  # (n, 3) metres, camera frame
    impact: dict
    info: dict


def _segment(valid: np.ndarray, z: np.ndarray) -> tuple[int, int, int | None]:
    """The run of valid samples that ends at the camera plane: (start, end inclusive, index of
    the first sample at or past Z = 0 or None)."""
    idx = np.nonzero(valid)[0]
    cross = None
    for a, b in itertools.pairwise(idx):
        if b == a + 1 and z[a] > 0 >= z[b]:
            cross = int(b)
            break
    end = cross if cross is not None else int(idx[-1])
    start = end
    while start - 1 >= 0 and valid[start - 1]:
        start -= 1
    return start, end, cross


def camera_trajectory(data: MocapData, markers: list[str], calib: Calibration,
                      sync: ClockSync, opts: AssembleOptions | None = None
                      ) -> CameraTrajectory:
    """The object's centre on the DVS clock, camera frame, resampled, with its impact."""
    opts = opts or AssembleOptions()
    track: Track = marker_track(data, markers, opts.max_gap_s)
    valid = track.valid()
    if valid.sum() < 5:
        raise MocapError(f"{data.source}: marker {track.name!r} is seen in {int(valid.sum())} "
                         "frames only")
    pos = calib.cam_from_mocap.apply(track.pos)
    t_us = sync.to_dvs_us(track.t_s)
    s, e, cross = _segment(valid, pos[:, 2])
    dt = 1.0 / data.rate_hz
    speed = np.linalg.norm(np.diff(pos[s:e + 1], axis=0), axis=1) / dt
    if speed.size == 0 or np.nanmax(speed) < opts.min_speed_mps:
        top = float(np.nanmax(speed)) if speed.size else 0.0
        unit = data.stated_units.get(track.name.split("+")[0], "?")
        raise MocapError(f"{data.source}: marker {track.name!r} never moves faster than "
                         f"{top:.3f} m/s before the camera plane (read as {unit}): wrong units, "
                         "wrong marker, or no throw in this capture?")
    unfilled = [g for g in track.gaps if not g.filled and g.last_frame + 1 == track.frames[s]]
    if unfilled and s > 0 and speed[:3].mean() > opts.min_speed_mps:
        raise MocapError(f"{data.source}: {unfilled[0].describe()} during the flight; longer "
                         f"than --max-gap-ms {opts.max_gap_s * 1e3:g}: the flight cannot be "
                         "labelled without it")
    if valid[:s].any():
        warnings.warn(f"{data.source}: marker {track.name!r} track starts at frame "
                      f"{int(track.frames[s])} (earlier samples are cut off by a gap)",
                      RigWarning, stacklevel=2)
    ts, ps = t_us[s:e + 1], pos[s:e + 1]
    bw = max(opts.smooth_frames, 1.5) * dt * 1e6 * (1 + 1e-9)
    step = 1e6 / opts.rate_hz
    grid = np.arange(math.ceil(ts[0] / step), math.floor(ts[-1] / step) + 1) * step
    out = loess(ts, ps, grid, bw)
    extrapolated_us = 0.0
    crossing = np.nonzero((out[:-1, 2] > 0) & (out[1:, 2] <= 0))[0]
    if crossing.size:
        last = int(crossing[0]) + 1
        grid, out = grid[:last + 1], out[:last + 1]
    else:
        grid, out, extrapolated_us = _extrapolate(grid, out, ts, ps, step, opts, data, track)
    good = ~np.isnan(out).any(axis=1)
    grid, out = grid[good], out[good]
    if out[-1, 2] > 0 or grid.size < 3:
        raise MocapError(f"{data.source}: marker {track.name!r} never reaches the camera plane")
    vz = np.diff(out[-3:, 2])
    if np.any(vz >= 0):
        raise MocapError(f"{data.source}: marker {track.name!r} does not approach the camera "
                         "at the end of its track (Z not decreasing): wrong calibration?")
    residual = ps - loess(ts, ps, ts, bw)
    info = {"marker": track.name, "frames": [int(track.frames[s]), int(track.frames[e])],
            "gaps": [g.describe() for g in track.gaps], "smoothing_bandwidth_us": bw,
            "residual_rms_mm": float(1e3 * np.sqrt(np.nanmean(residual ** 2))),
            "extrapolated_us": extrapolated_us, "crossed_in_data": cross is not None}
    return CameraTrajectory(np.rint(grid).astype(np.int64), out, _impact(grid, out), info)


def _extrapolate(grid, out, ts, ps, step, opts, data, track):
    """Continue the track to the camera plane with a quadratic over its last 20 ms."""
    fit = ts >= ts[-1] - max(20e3, 6 * (ts[-1] - ts[-2]))
    limit = ts[-1] + opts.max_extrapolate_s * 1e6
    more = np.arange(grid[-1] + step, limit + step, step)
    ext = polyfit_extrapolate(ts[fit], ps[fit], more)
    below = np.nonzero(ext[:, 2] <= 0)[0]
    if below.size == 0:
        gap_m = float(ext[-1, 2]) if ext.size else float(ps[-1, 2])
        raise MocapError(f"{data.source}: marker {track.name!r} is lost {ps[-1, 2] * 1e3:.0f} mm "
                         f"before the camera plane; reaching it needs more than "
                         f"--max-extrapolate-ms {opts.max_extrapolate_s * 1e3:g} "
                         f"(still {gap_m * 1e3:.0f} mm short)")
    k = int(below[0])
    warnings.warn(f"{data.source}: marker {track.name!r} extrapolated "
                  f"{(more[k] - ts[-1]) / 1e3:.1f} ms ({ps[-1, 2] * 1e3:.0f} mm) to the camera "
                  "plane", RigWarning, stacklevel=3)
    return (np.concatenate([grid, more[:k + 1]]), np.concatenate([out, ext[:k + 1]]),
            float(more[k] - ts[-1]))


def _impact(t_us: np.ndarray, pos: np.ndarray) -> dict:
    """The first downward Z = 0 crossing, linear between samples (as ``edge_ttc.labels``)."""
    z = pos[:, 2]
    i = int(np.nonzero((z[:-1] > 0) & (z[1:] <= 0))[0][0])
    w = z[i] / (z[i] - z[i + 1])
    p = pos[i] + w * (pos[i + 1] - pos[i])
    t = float(t_us[i] + w * (t_us[i + 1] - t_us[i]))
    v = (pos[i + 1] - pos[i]) / ((t_us[i + 1] - t_us[i]) * 1e-6)
    r, th = polar(float(p[0]), float(p[1]))
    return {"t_us": t, "x_m": float(p[0]), "y_m": float(p[1]), "r_m": float(r),
            "theta_deg": float(th), "r_bin": int(r_bin(r)), "theta_bin": int(theta_bin(th)),
            "velocity_mps": [float(a) for a in v], "speed_mps": float(np.linalg.norm(v))}


def object_event_support(events: np.ndarray, traj: CameraTrajectory, calib: Calibration,
                         obj: ObjectSpec, window_us: int = 2000, margin_px: float = 3.0,
                         min_pixels: int = 4, sustain: int = 3) -> tuple[int | None, float]:
    """The object's first events, and how well the events follow its projected track.

    A 2 ms window *supports* the track when the pixels with events inside the projected
    silhouette (plus a margin) number at least ``min_pixels`` and five times what the
    background would light there (distinct pixels: a hot pixel's burst counts once). The first
    events are those of the first supporting window that ``sustain`` of the next five windows
    support too; the support is the share of supporting windows from there to the impact. A
    mocap track that is not this recording's object (or a wrong calibration) has events only
    by chance along it.
    """
    from edge_ttc.sim.camera import Camera

    c = calib.camera_dict()
    cam = Camera(c["width"], c["height"], c["fx"], c["fy"], c["cx"], c["cy"],
                 c["distortion"]["k1"], c["distortion"]["k2"])
    t = events["t"]
    radius = 0.5 * obj.diameter_m + 0.5 * obj.length_m
    area_rate = events.size / max(float(t[-1] - t[0]), 1.0) / (cam.width * cam.height)
    starts = np.arange(traj.t_us[0], traj.impact["t_us"] - 2 * window_us, window_us)
    hits, firsts = [], []
    for t0 in starts:
        p = np.stack([np.interp(t0 + window_us / 2, traj.t_us, traj.pos[:, k]) for k in range(3)])
        if p[2] <= 2 * radius:
            break
        box = cam.sphere_extent(p, radius)
        u0, v0 = max(box[0] - margin_px, 0), max(box[1] - margin_px, 0)
        u1, v1 = min(box[2] + margin_px, cam.width - 1), min(box[3] + margin_px, cam.height - 1)
        lo, hi = np.searchsorted(t, [t0, t0 + window_us])
        w = events[lo:hi]
        inside = (w["x"] >= u0) & (w["x"] <= u1) & (w["y"] >= v0) & (w["y"] <= v1)
        n_pix = np.unique(w["y"][inside].astype(np.int64) * cam.width + w["x"][inside]).size
        expected = area_rate * window_us * max(u1 - u0 + 1, 0) * max(v1 - v0 + 1, 0)
        hits.append(u1 > u0 and v1 > v0 and n_pix >= max(min_pixels, 5 * expected))
        firsts.append(int(w["t"][inside].min()) if inside.any() else None)
    h = np.array(hits, bool)
    for i in np.nonzero(h)[0]:
        if h[i + 1:i + 6].sum() >= min(sustain, h.size - i - 1):
            return firsts[i], float(h[i:].mean())
    return None, 0.0


def _sync_led_mask(events: np.ndarray, sync: ClockSync, opts: AssembleOptions) -> np.ndarray:
    """Events to keep: all but the sync LED region's while the LED blinks."""
    if opts.keep_sync_events or not sync.roi or not sync.pairs:
        return np.ones(events.size, bool)
    x0, y0, x1, y1 = sync.roi
    onsets = [p[0] for p in sync.pairs]
    t0, t1 = min(onsets) - 5000, max(onsets) + opts.sync_led_window_us
    inside = ((events["x"] >= x0 - 2) & (events["x"] < x1 + 2) & (events["y"] >= y0 - 2)
              & (events["y"] < y1 + 2) & (events["t"] >= t0) & (events["t"] <= t1))
    return ~inside


def assemble(events: np.ndarray, width: int, height: int, data: MocapData, markers: list[str],
             calib: Calibration, sync: ClockSync, obj: ObjectSpec, out: str | os.PathLike,
             opts: AssembleOptions | None = None, sources: dict | None = None) -> dict:
    """Write one recording folder ``out``; returns its recording.json document."""
    opts = opts or AssembleOptions()
    from edge_ttc.events import write_events

    if (width, height) != (calib.width, calib.height):
        raise RigError(f"events are {width}x{height} but the calibration is for "
                       f"{calib.width}x{calib.height}: another camera or mode?")
    if calib.model != "radial2":
        warnings.warn("the calibration has tangential/k3 terms; recording.json keeps them but "
                      "edge_ttc's camera model uses k1, k2 only", RigWarning, stacklevel=2)
    traj = camera_trajectory(data, markers, calib, sync, opts)
    if events.size:
        # the mocap trial usually starts before the DVS recording: nothing to label there
        keep_t = traj.t_us >= events["t"][0]
        if keep_t.sum() >= 2:
            traj = CameraTrajectory(traj.t_us[keep_t], traj.pos[keep_t], traj.impact, traj.info)
    imp = traj.impact
    # a DVS file holding several shots: this one's folder starts shortly before its sync
    # blinks or its track, whichever comes first, and ends just after its impact
    t_start = min([float(traj.t_us[0])] + [p[0] for p in sync.pairs[:1]]) - opts.preroll_us
    window = (events["t"] >= t_start) & (events["t"] <= imp["t_us"] + opts.postroll_us)
    led = ~_sync_led_mask(events, sync, opts)
    keep = window & ~led
    ev = events[keep]
    if ev.size == 0:
        raise RigError("no events before the impact: is this the shot's DVS recording?")
    if traj.t_us[0] > ev["t"][-1] or imp["t_us"] < ev["t"][0]:
        raise RigError(f"the flight (DVS {traj.t_us[0]}-{imp['t_us']:.0f} µs after sync) lies "
                       f"outside the events ({ev['t'][0]}-{ev['t'][-1]} µs): wrong pairing of "
                       "event and mocap files?")
    t_first, support = object_event_support(ev, traj, calib, obj)
    if t_first is None or support < opts.min_event_support:
        found = ("no events at the object's projected position along its whole track"
                 if t_first is None else f"the events follow the object's projected track in "
                 f"only {100 * support:.0f} % of its 2 ms windows")
        msg = (f"{found}: wrong calibration, or the events and the mocap are not of the same "
               "shot?")
        if not opts.allow_unseen_object:
            raise RigError(msg + " (--allow-unseen-object writes it anyway)")
        warnings.warn(msg + " No training examples will come from it.", RigWarning,
                      stacklevel=2)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_events(out / "events.raw", ev, width, height, format="evt3")
    rows = np.column_stack([traj.t_us.astype(np.float64), traj.pos])
    np.savetxt(out / "trajectory.csv", rows, delimiter=",", header="t_us,x_m,y_m,z_m",
               comments="", fmt=["%d", "%.9f", "%.9f", "%.9f"])
    meta = _metadata(ev, traj, calib, sync, obj, opts, t_first, int((led & window).sum()),
                     sources or {})
    meta["rig"]["event_support"] = support
    (out / "recording.json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def _t_near(traj: CameraTrajectory, obj: ObjectSpec) -> float:
    """When the object's front comes within the simulator's near plane (``scene.z_near_m``)
    of the camera: the labels, the augmentation and the simulator all count it as gone there
    (its image would grow without bound; the events that follow are kept)."""
    from edge_ttc.sim.config import SceneConfig
    from edge_ttc.sim.scene import ObjectShape, capsule

    shape = ObjectShape(obj.kind, obj.diameter_m, obj.length_m, obj.tip_length_m)
    vel = np.gradient(traj.pos, traj.t_us * 1e-6, axis=0)
    a, b = capsule(shape, traj.pos, vel)
    front = np.minimum(a[:, 2], b[:, 2]) - shape.radius_m
    near = np.nonzero(front <= SceneConfig().z_near_m)[0]
    return float(traj.t_us[near[0]]) if near.size else float(traj.impact["t_us"])


def _label_uncertainty(traj: CameraTrajectory, calib: Calibration, sync: ClockSync) -> dict:
    imp = traj.impact
    t_mocap = float(sync.to_mocap_s(imp["t_us"]))
    s_sync = float(sync.sigma_us_at(t_mocap))
    vz = abs(imp["velocity_mps"][2])
    s_traj = 1e-3 * traj.info["residual_rms_mm"] / max(vz, 1e-3) * 1e6
    ext = calib.report.get("extrinsics_sigma", {})
    s_pos = ext.get("camera_position_mm", math.nan)
    s_rot = math.radians(ext.get("rotation_deg", math.nan))
    dist_mm = 1e3 * math.hypot(imp["x_m"], imp["y_m"])
    s_xy_traj = math.sqrt(2.0) * traj.info["residual_rms_mm"]  # X and Y at the crossing
    # where the camera plane is, is uncertain by the extrinsics: the object crosses it earlier
    # or later by that distance over its speed
    s_plane = 1e-3 * math.hypot(s_pos, s_rot * dist_mm) / max(vz, 1e-3) * 1e6
    return {"tau_us": math.sqrt(s_sync ** 2 + s_traj ** 2 + s_plane ** 2), "tau_sync_us": s_sync,
            "tau_trajectory_us": s_traj, "tau_extrinsics_us": s_plane,
            "impact_xy_mm": math.sqrt(s_pos ** 2 + (s_rot * dist_mm) ** 2 + s_xy_traj ** 2),
            "note": "1-sigma; from the clock fit, the marker noise (per sample, an upper "
                    "bound after smoothing) and the extrinsics"}


def _metadata(ev, traj, calib, sync, obj, opts, t_first, n_masked, sources) -> dict:
    imp = traj.impact
    speeds = np.linalg.norm(np.diff(traj.pos, axis=0), axis=1) / (np.diff(traj.t_us) * 1e-6)
    return {
        "format": FORMAT,
        "assembler_version": ASSEMBLER_VERSION,
        "object": obj.to_dict(),
        "camera": calib.camera_dict(),
        "impact": imp,
        "flight": {"t_start_us": int(traj.t_us[0]),
                   "duration_s": (imp["t_us"] - traj.t_us[0]) * 1e-6,
                   "start_m": [float(v) for v in traj.pos[0]],
                   "speed_min_mps": float(speeds.min()), "speed_max_mps": float(speeds.max())},
        "t_first_event_us": t_first,
        "t_appear_us": float(traj.t_us[0]),
        "t_near_us": _t_near(traj, obj),
        "duration_us": float(imp["t_us"] + opts.postroll_us),
        "events": {"file": "events.raw", "format": "evt3", "count": int(ev.size),
                   "sync_led_events_removed": n_masked,
                   "window_us": [int(ev["t"][0]), int(ev["t"][-1])]},
        "trajectory": {"file": "trajectory.csv", "rate_hz": opts.rate_hz,
                       "columns": ["t_us", "x_m", "y_m", "z_m"],
                       "point": "object centre (mocap marker centroid)", **traj.info},
        "bins": {"r_edges_m": [None if math.isinf(v) else v for v in R_EDGES_M],
                 "theta_edges_deg": list(THETA_EDGES_DEG)},
        "label_uncertainty": _label_uncertainty(traj, calib, sync),
        "rig": {"sync": sync.to_dict(),
                "calibration": {"reprojection": calib.report.get("reprojection", {}),
                                "extrinsics_sigma": calib.report.get("extrinsics_sigma", {}),
                                "intrinsics_sigma": calib.report.get("intrinsics_sigma", {}),
                                "cam_from_mocap": calib.cam_from_mocap.to_dict()},
                "options": asdict(opts), "sources": sources},
    }


def hashed(path: str | os.PathLike) -> dict:
    return {"file": str(path), "sha256": file_sha256(path)}


def update_index(set_dir: str | os.PathLike, name: str, meta: dict) -> dict:
    """Add (or replace) recording ``name`` in the set folder's index.json."""
    set_dir = Path(set_dir)
    path = set_dir / "index.json"
    index = {"format": SET_FORMAT, "object": meta["object"]["kind"], "count": 0,
             "recordings": []}
    if path.is_file():
        try:
            index = json.loads(path.read_text())
        except ValueError as exc:
            raise RigError(f"{path}: unreadable index: {exc}") from None
        if index.get("object") not in (None, meta["object"]["kind"]):
            raise RigError(f"{path}: the set holds {index['object']} recordings, not "
                           f"{meta['object']['kind']}")
    entries = [e for e in index.get("recordings", []) if e.get("name") != name]
    entries.append({"name": name, "index": len(entries), "impact": meta["impact"],
                    "flight_s": meta["flight"]["duration_s"], "events": meta["events"]["count"],
                    "t_first_event_us": meta["t_first_event_us"],
                    "duration_us": meta["duration_us"],
                    "label_uncertainty": meta["label_uncertainty"]})
    entries.sort(key=lambda e: e["name"])
    for i, e in enumerate(entries):
        e["index"] = i
    index.update({"recordings": entries, "count": len(entries)})
    path.write_text(json.dumps(index, indent=2) + "\n")
    return index
