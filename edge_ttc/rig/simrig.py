"""The simulator as a DVS + VICON rig: calibration recordings and shots with sync blinks.

A simulated session is what a lab would bring home: a board recording (the 7×5 LED board held
still in a few poses in front of the camera, blinking at 2 Hz, tracked by the mocap) and shot
recordings (the simulator's ball drops or dart shots), each with a sync box blinking its white
and IR LEDs first, and for each a VICON-style CSV whose clock runs with an offset and a drift
against the DVS clock, with marker noise and short occlusions. The ground truth (intrinsics,
camera pose in the mocap world, clocks, the simulator's own recordings) goes to ``truth/`` and
``session.json`` so tests can score the pipeline; the pipeline itself never reads them.

Images reach the DVS through the simulator's own pixel model (``edge_ttc.sim.pixel.run_pixels``
with the sensor's mismatch maps): a change of the scene is a ramp in intensity over a few
sub-steps inside a region, the kernel's moving-object box set to that region (and its object
placed out of sight), so thresholds, refractory period and timestamp interpolation are the
simulator's. Background activity and hot pixels are its ``noise_events``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge_ttc.events import EVENT_DTYPE, write_events
from edge_ttc.rig.calib import Board
from edge_ttc.rig.geometry import Rigid, look_rotation, rodrigues, rotation_vector
from edge_ttc.rig.mocap import AnalogChannel, MocapData, write_vicon
from edge_ttc.sim import pixel, render
from edge_ttc.sim.camera import Camera, ray_maps
from edge_ttc.sim.config import CameraConfig, SimConfig, apply_overrides, with_noise
from edge_ttc.sim.recording import effective_ba_rate, recording_name, simulate, write_recording

FORMAT = "edge-ttc simulated rig session 1"


@dataclass(frozen=True)
class RigSimConfig:
    object: str = "ball"
    shots: int = 2
    seed: int = 0
    noise: str = "default"
    # the camera the calibration has to find (not the simulator's defaults, on purpose)
    fx: float = 541.0
    fy: float = 538.5
    cx: float = 322.4
    cy: float = 236.8
    k1: float = -0.12
    k2: float = 0.05
    lux: float = 800.0
    # motion capture
    mocap_rate_hz: float = 500.0
    analog_rate_hz: float = 10000.0
    marker_noise_m: float = 0.0003
    lead_min_s: float = 0.1  # the mocap trial starts this much before the DVS recording ...
    lead_max_s: float = 0.4  # ... drawn per recording
    drift_max_ppm: float = 40.0
    flight_gaps: int = 2  # short occlusions (1-3 frames) of the object marker per shot
    # the sync box: irregular intervals make the pairing of blinks unambiguous; each is 10 µs
    # past a whole number of analog samples, so the ten edges fall at ten different phases of
    # the 100 µs sampling and its quantisation averages out instead of adding up
    sync_start_ms: float = 30.0
    sync_intervals_ms: tuple[float, ...] = (40.01, 60.01, 45.01, 70.01, 50.01, 65.01, 40.01,
                                            55.01, 75.01)
    sync_on_ms: float = 25.0
    sync_led_px: tuple[float, float] = (24.0, 24.0)
    sync_led_depth_m: float = 0.5
    sync_led_amplitude: float = 4.0
    led_rise_us: float = 5.0
    ir_rise_us: float = 5.0  # RC time constant of the IR drive as the analog input records it
    ir_volts: float = 5.0
    analog_noise_v: float = 0.01
    # the LED board
    poses: int = 8
    hold_s: float = 1.25
    move_s: float = 0.4
    board_led_amplitude: float = 6.0  # LED peak intensity (1.0: white surface at lux_ref)
    board_led_rise_us: float = 100.0
    board_reflectance: float = 0.06
    psf_sigma_px: float = 1.3
    distance_min_m: float = 0.45
    distance_max_m: float = 0.75
    tilt_max_deg: float = 35.0
    calib_sync_at_end: bool = True  # the board recording's sync box blinks at its end too
    # the shots
    preroll_us: float = 700000.0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def camera(rc: RigSimConfig) -> Camera:
    return Camera.from_config(CameraConfig(640, 480, rc.fx, rc.fy, rc.cx, rc.cy, rc.k1, rc.k2))


def sim_config(rc: RigSimConfig) -> SimConfig:
    cfg = with_noise(SimConfig(object=rc.object), rc.noise)
    cfg = dataclasses.replace(cfg, camera=CameraConfig(640, 480, rc.fx, rc.fy, rc.cx, rc.cy,
                                                       rc.k1, rc.k2))
    return apply_overrides(cfg, [f"scene.preroll_us={rc.preroll_us}",
                                 f"dvs.sensor_seed={sensor_seed(rc)}"])


def sensor_seed(rc: RigSimConfig) -> int:
    return int(np.random.SeedSequence([rc.seed, 0x5E55]).generate_state(1)[0])


def _rng(rc: RigSimConfig, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([rc.seed, 0x816, *key]))


# -- clocks -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Clock:
    """t_dvs_us = a_us + b · t_mocap_s · 1e6 (mocap frame 1 is t_mocap = 0)."""

    a_us: float
    b: float

    def dvs_us(self, t_mocap_s):
        return self.a_us + self.b * np.asarray(t_mocap_s, np.float64) * 1e6

    def mocap_s(self, t_dvs_us):
        return (np.asarray(t_dvs_us, np.float64) - self.a_us) / (self.b * 1e6)

    def to_dict(self) -> dict:
        return {"a_us": self.a_us, "b": self.b, "drift_ppm": (self.b - 1.0) * 1e6,
                "model": "t_dvs_us = a_us + b * t_mocap_s * 1e6"}


def draw_clock(rc: RigSimConfig, rng: np.random.Generator) -> Clock:
    lead = rng.uniform(rc.lead_min_s, rc.lead_max_s)
    drift = rng.uniform(-rc.drift_max_ppm, rc.drift_max_ppm)
    return Clock(-lead * 1e6, 1.0 + drift * 1e-6)


def sync_schedule(rc: RigSimConfig) -> list[tuple[float, float]]:
    """(on, off) DVS times (µs) of the sync box's blinks."""
    t = rc.sync_start_ms * 1e3
    out = [(t, t + rc.sync_on_ms * 1e3)]
    for gap in rc.sync_intervals_ms:
        t += gap * 1e3
        out.append((t, t + rc.sync_on_ms * 1e3))
    return out


def ir_voltage(t_dvs_us: np.ndarray, schedule, rc: RigSimConfig) -> np.ndarray:
    """The IR drive through the analog input's RC: a sum of exponential edges."""
    v = np.zeros_like(t_dvs_us, dtype=np.float64)
    tau = max(rc.ir_rise_us, 1e-3)
    for on, off in schedule:
        for edge, sign in ((on, 1.0), (off, -1.0)):
            dt = t_dvs_us - edge
            v += sign * np.where(dt > 0, 1.0 - np.exp(-np.maximum(dt, 0) / tau), 0.0)
    return rc.ir_volts * v


def led_is_on(t_dvs_us: np.ndarray, schedule) -> np.ndarray:
    on = np.zeros(np.shape(t_dvs_us), bool)
    for a, b in schedule:
        on |= (t_dvs_us >= a) & (t_dvs_us < b)
    return on


# -- the DVS ------------------------------------------------------------------------------------
class PixelSim:
    """A DVS sensor watching a scene that changes by steps (LEDs, a board moved)."""

    def __init__(self, cam: Camera, cfg: SimConfig, image0: np.ndarray, rng: np.random.Generator):
        self.cam, self.dvs = cam, cfg.dvs
        self.c_on, self.c_off, self.hot = pixel.sensor_maps(cfg.dvs.sensor_seed, cam.width,
                                                            cam.height, cfg.dvs)
        self.maps = ray_maps(cam)
        self.image = image0.astype(np.float64)
        self.lf = np.log(self.image + self.dvs.dark_level)
        u = rng.random(self.lf.shape)
        self.lref = self.lf - (u * (self.c_on + self.c_off) - self.c_off)
        self.tblock = np.full(self.lf.shape, -np.inf)
        self.dnext = np.full(self.lf.shape, -np.inf)
        self.extras = pixel.no_extras(2, *self.lf.shape)  # and the kernel's other state
        self.parts: list[np.ndarray] = []
        # the kernel's object, parked behind and beside the camera: it never covers a pixel
        g = np.zeros((2, render.GEOM_WIDTH))
        g[:, render.GA:render.GA + 3] = g[:, render.GB:render.GB + 3] = [1e3, 1e3, -1e3]
        g[:, render.G_RHO], g[:, render.G_TIP] = 1e-6, -1.0
        self._geom = g
        self._ones = np.ones_like(self.image)

    def change(self, t0_us: float, t1_us: float, image: np.ndarray,
               region: tuple[int, int, int, int], steps: int) -> None:
        """Ramp the scene (in intensity) from the current image to ``image`` over [t0, t1]
        inside ``region`` (x0, y0, x1, y1)."""
        x0, y0, x1, y1 = region
        box = np.array([[x0, y0, x1, y1]] * 2, dtype=np.int64)
        start = self.image
        for j in range(1, steps + 1):
            frac = j / steps
            frame = start + (image - start) * frac
            ts = np.array([t0_us + (t1_us - t0_us) * (j - 1) / steps,
                           t0_us + (t1_us - t0_us) * frac])
            et, ex, ey, ep, n = pixel.run_pixels(
                ts, self._geom, box, np.array([False, True]), np.zeros(2), self.maps.dx,
                self.maps.dy, self.maps.dz, self.maps.px_per_rad, frame, self._ones, 0.5, 0.5,
                self.dvs.dark_level, self.lf, self.lref, self.tblock, self.dnext, self.c_on,
                self.c_off, self.dvs.cutoff_hz, self.dvs.cutoff_min_fraction,
                self.dvs.refractory_us, self.dvs.settle_eps, 1 << 14, False, self.extras)
            ev = np.empty(n, EVENT_DTYPE)
            ev["t"], ev["x"], ev["y"], ev["p"] = et[:n], ex[:n], ey[:n], ep[:n]
            self.parts.append(ev)
        self.image = image.astype(np.float64)

    def events(self, noise_rng: np.random.Generator | None = None, t_end_us: float = 0.0,
               lux: float = 1000.0) -> np.ndarray:
        parts = list(self.parts)
        if noise_rng is not None:
            dvs = self.dvs
            parts.append(pixel.noise_events(noise_rng, self.cam.width, self.cam.height, 0.0,
                                            t_end_us, effective_ba_rate(dvs, lux),
                                            dvs.ba_on_fraction, self.hot, dvs.hot_pixel_rate_hz))
        ev = np.concatenate(parts) if parts else np.empty(0, EVENT_DTYPE)
        ev = ev[(ev["t"] >= 0)]
        return ev[np.argsort(ev["t"], kind="stable")]


def spots(cam: Camera, points_cam: np.ndarray, amplitude: float, sigma_px: float) -> np.ndarray:
    """An image of Gaussian spots (the LEDs' point-spread) at the points' projections."""
    img = np.zeros((cam.height, cam.width))
    u, v = cam.project(points_cam)
    r = math.ceil(5 * sigma_px)
    for uu, vv in zip(np.atleast_1d(u), np.atleast_1d(v), strict=True):
        x0, x1 = max(int(uu) - r, 0), min(int(uu) + r + 2, cam.width)
        y0, y1 = max(int(vv) - r, 0), min(int(vv) + r + 2, cam.height)
        if x0 >= x1 or y0 >= y1:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        img[y0:y1, x0:x1] += amplitude * np.exp(-((xx - uu) ** 2 + (yy - vv) ** 2)
                                                / (2 * sigma_px ** 2))
    return img


def _region(mask: np.ndarray, pad: int, cam: Camera) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return (0, 0, 0, 0)
    return (max(int(xs.min()) - pad, 0), max(int(ys.min()) - pad, 0),
            min(int(xs.max()) + pad + 1, cam.width), min(int(ys.max()) + pad + 1, cam.height))


def sync_led_cam(rc: RigSimConfig, cam: Camera) -> np.ndarray:
    """The sync box's white LED in the camera frame, seen at pixel ``sync_led_px``."""
    u, v = rc.sync_led_px
    xn, yn = cam.undistort((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy)
    return np.array([xn, yn, 1.0]) * rc.sync_led_depth_m


def add_sync_blinks(sim: PixelSim, rc: RigSimConfig, cam: Camera, schedule) -> None:
    led = spots(cam, sync_led_cam(rc, cam)[None], rc.sync_led_amplitude, rc.psf_sigma_px)
    region = _region(led > 1e-3, 1, cam)
    off_img = sim.image.copy()
    on_img = off_img + led
    for on, off in schedule:
        sim.change(on, on + rc.led_rise_us, on_img, region, 3)
        sim.change(off, off + rc.led_rise_us, off_img, region, 3)


# -- the board ----------------------------------------------------------------------------------
def board_mask(cam: Camera, board: Board, cam_from_board: Rigid) -> np.ndarray:
    """Pixels whose ray hits the board (its LED grid plus the margin)."""
    maps = ray_maps(cam)
    d = np.stack([maps.dx, maps.dy, maps.dz], axis=-1)
    n = cam_from_board.R[:, 2]
    denom = d @ n
    s = (cam_from_board.t @ n) / np.where(np.abs(denom) < 1e-12, 1e-12, denom)
    hit = d * s[..., None]
    local = (hit - cam_from_board.t) @ cam_from_board.R
    m = board.margin_m
    x_max, y_max = (board.cols - 1) * board.pitch_m + m, (board.rows - 1) * board.pitch_m + m
    return ((s > 0) & (local[..., 0] >= -m) & (local[..., 0] <= x_max)
            & (local[..., 1] >= -m) & (local[..., 1] <= y_max))


def draw_board_poses(rc: RigSimConfig, cam: Camera, board: Board, rng) -> list[Rigid]:
    """Board poses in the camera frame: all LEDs well inside the image, the sync LED uncovered,
    tilts alternating in sign so the views constrain the focal length."""
    poses: list[Rigid] = []
    centre = np.array([(board.cols - 1) * board.pitch_m / 2, (board.rows - 1) * board.pitch_m / 2,
                       0.0])
    sync_px = np.array(rc.sync_led_px)
    for k in range(rc.poses):
        for _ in range(1000):
            z = rng.uniform(rc.distance_min_m, rc.distance_max_m)
            lim = rc.tilt_max_deg
            sx, sy = (1 if k % 2 else -1), (1 if (k // 2) % 2 else -1)
            ax = math.radians(sx * rng.uniform(0.3 * lim, lim))
            ay = math.radians(sy * rng.uniform(0.3 * lim, lim))
            az = math.radians(rng.uniform(-15, 15))
            R = rodrigues([ax, 0, 0]) @ rodrigues([0, ay, 0]) @ rodrigues([0, 0, az])
            c = np.array([rng.uniform(-0.2, 0.2) * z, rng.uniform(-0.15, 0.15) * z, z])
            pose = Rigid(R, c - R @ centre)
            u, v = cam.project(pose.apply(board.led_points()))
            inside = (u.min() >= 15 and v.min() >= 15 and u.max() <= cam.width - 16
                      and v.max() <= cam.height - 16)
            if not inside:
                continue
            mask = board_mask(cam, board, pose)
            su, sv = int(sync_px[0]), int(sync_px[1])
            if mask[max(sv - 8, 0):sv + 9, max(su - 8, 0):su + 9].any():
                continue
            poses.append(pose)
            break
        else:
            raise ValueError("could not place the board: loosen the pose ranges")
    return poses


def mocap_from_cam_pose(rc: RigSimConfig, rng) -> Rigid:
    """The camera in a Z-up mocap world: looking up (ball) or horizontally (dart)."""
    yaw = rng.uniform(0, 2 * math.pi)
    if rc.object == "ball":
        R = look_rotation([0, 0, 1], [math.cos(yaw), math.sin(yaw), 0])
        t = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.05, 0.3)])
    else:
        R = look_rotation([math.cos(yaw), math.sin(yaw), 0], [0, 0, 1])
        t = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.8, 1.4)])
    return Rigid(R, t)


def _interp_pose(a: Rigid, b: Rigid, s: float) -> Rigid:
    s = s * s * (3 - 2 * s)  # the hand accelerates and stops
    rel = rotation_vector(b.R @ a.R.T)
    return Rigid(rodrigues(rel * s) @ a.R, a.t + (b.t - a.t) * s)


@dataclass(frozen=True)
class Timeline:
    holds_us: list[tuple[float, float]]
    end_us: float


def board_timeline(rc: RigSimConfig, schedule) -> Timeline:
    t = schedule[-1][1] + 100e3
    holds = []
    for _ in range(rc.poses):
        holds.append((t, t + rc.hold_s * 1e6))
        t += (rc.hold_s + rc.move_s) * 1e6
    return Timeline(holds, holds[-1][1] + 50e3)


def board_pose_at(t_us: np.ndarray, timeline: Timeline, poses: list[Rigid]) -> list[Rigid]:
    out = []
    for t in np.atleast_1d(t_us):
        k = int(np.searchsorted([h[0] for h in timeline.holds_us], t, side="right")) - 1
        if k < 0:
            out.append(poses[0])
            continue
        h1 = timeline.holds_us[k][1]
        if t <= h1 or k + 1 >= len(poses):
            out.append(poses[k])
        else:
            nxt = timeline.holds_us[k + 1][0]
            out.append(_interp_pose(poses[k], poses[k + 1], (t - h1) / (nxt - h1)))
    return out


def simulate_calibration(rc: RigSimConfig, out: Path, board: Board) -> dict:
    """The board recording: events.raw and mocap.csv in ``out``; returns its truth."""
    cam = camera(rc)
    cfg = sim_config(rc)
    rng = _rng(rc, 1)
    clock = draw_clock(rc, rng)
    poses = draw_board_poses(rc, cam, board, rng)
    mocap_from_cam = mocap_from_cam_pose(rc, rng)
    schedule = sync_schedule(rc)
    timeline = board_timeline(rc, schedule)
    illum = render.illumination(cam, rc.lux, cfg.dvs.lux_ref, cfg.scene.vignetting)
    wall = render.background("dart", cam, 0.35, cfg.scene, rng)
    leds = [spots(cam, p.apply(board.led_points()), rc.board_led_amplitude, rc.psf_sigma_px)
            for p in poses]
    bases = [np.where(board_mask(cam, board, p), rc.board_reflectance, wall) * illum
             for p in poses]
    masks = [board_mask(cam, board, p) | (led > 1e-3) for p, led in zip(poses, leds, strict=True)]
    sim = PixelSim(cam, cfg, bases[0], rng)
    add_sync_blinks(sim, rc, cam, schedule)
    period = 1e6 / board.blink_hz
    t_b0 = timeline.holds_us[0][0] - 0.3 * period
    for k, (h0, h1) in enumerate(timeline.holds_us):
        region = _region(masks[k], 3, cam)
        n0 = math.ceil((h0 - t_b0) / period - 1e-9)
        state = ((h0 - t_b0) % period) < period / 2
        img_on, img_off = bases[k] + leds[k], bases[k]
        if k == 0:
            sim.change(h0 - 1000, h0, img_on if state else img_off, region, 1)
        n = n0 - 1  # the previous blink's switch-off may fall inside the hold
        while True:
            t_on = t_b0 + n * period
            for t, img in ((t_on, img_on), (t_on + period / 2, img_off)):
                if h0 <= t < h1:
                    sim.change(t, t + rc.board_led_rise_us, img, region, 6)
            if t_on > h1:
                break
            n += 1
        if k + 1 < len(poses):
            nxt = timeline.holds_us[k + 1][0]
            on_next = ((nxt - t_b0) % period) < period / 2
            target = bases[k + 1] + (leds[k + 1] if on_next else 0.0)
            region = _region(masks[k] | masks[k + 1], 3, cam)
            sim.change(h1, nxt, target, region, 24)
    if rc.calib_sync_at_end:
        # a second blink train after the last hold: the blinks then span the recording, so the
        # clock drift can be fitted
        shift = timeline.end_us + 50e3 - schedule[0][0]
        end_train = [(a + shift, b + shift) for a, b in schedule]
        add_sync_blinks(sim, rc, cam, end_train)
        schedule = schedule + end_train
        timeline = Timeline(timeline.holds_us, end_train[-1][1] + 50e3)
    events = sim.events(rng, timeline.end_us, rc.lux)
    out.mkdir(parents=True, exist_ok=True)
    write_events(out / "events.raw", events, cam.width, cam.height)
    t_frames = np.arange(0, clock.mocap_s(timeline.end_us), 1.0 / rc.mocap_rate_hz)
    t_dvs = clock.dvs_us(t_frames)
    pose_t = board_pose_at(t_dvs, timeline, poses)
    markers = {}
    for name, xyz in board.marker_points().items():
        p_cam = np.array([p.apply(xyz) for p in pose_t])
        markers[name] = mocap_from_cam.apply(p_cam) + rng.normal(0, rc.marker_noise_m,
                                                                 p_cam.shape)
    _add_sync_mocap(markers, rc, cam, mocap_from_cam, t_dvs, schedule)
    data = _mocap_data(out / "mocap.csv", rc, t_frames, markers, clock, schedule, rng)
    write_vicon(out / "mocap.csv", data, analog_rate_hz=rc.analog_rate_hz)
    return {"clock": clock.to_dict(), "mocap_from_cam": mocap_from_cam.to_dict(),
            "board_poses_cam": [p.to_dict() for p in poses],
            "holds_dvs_us": [list(h) for h in timeline.holds_us],
            "events": int(events.size)}


def _add_sync_mocap(markers, rc, cam, mocap_from_cam, t_dvs, schedule) -> None:
    ir = mocap_from_cam.apply(sync_led_cam(rc, cam) + np.array([0.01, 0.0, 0.0]))
    vis = led_is_on(t_dvs, schedule)
    pos = np.tile(ir, (t_dvs.size, 1))
    pos[~vis] = np.nan
    markers["Sync:IR"] = pos


def _mocap_data(path, rc, t_frames, markers, clock, schedule, rng) -> MocapData:
    n_sub = round(rc.analog_rate_hz / rc.mocap_rate_hz)
    t_an = (np.arange(t_frames.size * n_sub) / rc.analog_rate_hz)
    v = ir_voltage(clock.dvs_us(t_an), schedule, rc) + rng.normal(0, rc.analog_noise_v,
                                                                  t_an.size)
    ch = AnalogChannel("Sync Box/IR", t_an, v, "V")
    frames = np.arange(1, t_frames.size + 1)
    return MocapData(str(path), "vicon", rc.mocap_rate_hz, frames, t_frames, markers, {},
                     {ch.name: ch})


def simulate_sync(rc: RigSimConfig, clock: Clock, duration_us: float, key: int = 0
                  ) -> tuple[np.ndarray, MocapData]:
    """Only the sync box in front of the camera (and the sensor's noise): events and mocap."""
    cam, cfg = camera(rc), sim_config(rc)
    rng = _rng(rc, 3, key)
    schedule = sync_schedule(rc)
    sim = PixelSim(cam, cfg, np.full((cam.height, cam.width), 0.08 * rc.lux / 1000), rng)
    add_sync_blinks(sim, rc, cam, schedule)
    events = sim.events(rng, duration_us, rc.lux)
    t_frames = np.arange(0, clock.mocap_s(duration_us), 1.0 / rc.mocap_rate_hz)
    markers: dict[str, np.ndarray] = {}
    _add_sync_mocap(markers, rc, cam, mocap_from_cam_pose(rc, rng), clock.dvs_us(t_frames),
                    schedule)
    return events, _mocap_data("sync.csv", rc, t_frames, markers, clock, schedule, rng)


# -- shots --------------------------------------------------------------------------------------
def marker_name(rc: RigSimConfig) -> str:
    return "Ball:Ball" if rc.object == "ball" else "Dart:Dart"


def simulate_shot(rc: RigSimConfig, index: int, out: Path, truth_dir: Path,
                  mocap_from_cam: Rigid) -> dict:
    cam = camera(rc)
    cfg = sim_config(rc)
    result = simulate(cfg, rc.seed, index)
    rng = _rng(rc, 2, index)
    clock = draw_clock(rc, rng)
    schedule = sync_schedule(rc)
    lux = float(result.meta["lighting"]["lux"])
    base = np.full((cam.height, cam.width), 0.08 * lux / cfg.dvs.lux_ref)
    sim = PixelSim(cam, cfg, base, rng)
    add_sync_blinks(sim, rc, cam, schedule)
    led_events = sim.events()
    events = np.concatenate([result.events, led_events])
    events = events[np.argsort(events["t"], kind="stable")]
    out.mkdir(parents=True, exist_ok=True)
    write_events(out / "events.raw", events, cam.width, cam.height)
    write_recording(truth_dir, result)

    tr = result.scene.trajectory
    t_end = float(result.meta["duration_us"]) + 20e3
    t_frames = np.arange(0, clock.mocap_s(t_end), 1.0 / rc.mocap_rate_hz)
    t_dvs = clock.dvs_us(t_frames)
    pos_cam, _ = tr.state(t_dvs)
    beyond = t_dvs > tr.t_us[-1]  # the physics grid ends 1 ms past the plane: go on straight
    pos_cam[beyond] = tr.pos[-1] + np.outer((t_dvs[beyond] - tr.t_us[-1]) * 1e-6, tr.vel[-1])
    pos = mocap_from_cam.apply(pos_cam) + rng.normal(0, rc.marker_noise_m, pos_cam.shape)
    after = np.nonzero(t_dvs > tr.t_impact_us)[0]
    if after.size:
        pos[after[0] + 1:] = np.nan  # the object hit the camera: lost, bounced away
    if rc.object == "dart":
        pos[t_dvs < tr.t_appear_us] = np.nan  # inside the blaster
    flight = np.nonzero((t_dvs >= tr.t_start_us) & (t_dvs < tr.t_impact_us - 10e3))[0]
    gaps = []
    for _ in range(rc.flight_gaps if flight.size > 20 else 0):
        g0 = int(rng.integers(flight[0], flight[-1] - 3))
        g1 = g0 + int(rng.integers(1, 4))
        pos[g0:g1] = np.nan
        gaps.append([g0 + 1, g1])  # VICON frame numbers
    markers = {marker_name(rc): pos}
    _add_sync_mocap(markers, rc, cam, mocap_from_cam, t_dvs, schedule)
    data = _mocap_data(out / "mocap.csv", rc, t_frames, markers, clock, schedule, rng)
    write_vicon(out / "mocap.csv", data, analog_rate_hz=rc.analog_rate_hz)
    return {"clock": clock.to_dict(), "impact": result.meta["impact"], "gaps_frames": gaps,
            "t_first_event_us": result.meta["t_first_event_us"], "n_events": int(events.size)}


def _object_spec(rc: RigSimConfig) -> dict:
    cfg = SimConfig()
    if rc.object == "ball":
        return {"kind": "ball", "diameter_m": cfg.ball.diameter_m}
    d = cfg.dart
    return {"kind": "dart", "diameter_m": d.diameter_m, "length_m": d.length_m,
            "tip_length_m": d.tip_length_m}


def simulate_session(rc: RigSimConfig, out: str | os.PathLike,
                     board: Board | None = None) -> dict:
    """Write a whole simulated session to ``out``; returns (and writes) ``session.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    board = board or Board()
    board.save(out / "board.json")
    calib = simulate_calibration(rc, out / "calibration", board)
    mocap_from_cam = Rigid.from_dict(calib["mocap_from_cam"])
    shots = []
    for i in range(rc.shots):
        name = recording_name(rc.object, i)
        info = simulate_shot(rc, i, out / "shots" / name, out / "truth" / name, mocap_from_cam)
        shots.append({"name": name, "events": f"shots/{name}/events.raw",
                      "mocap": f"shots/{name}/mocap.csv", "marker": marker_name(rc),
                      "truth": f"truth/{name}", **info})
    cam = camera(rc)
    session = {
        "format": FORMAT, "config": rc.to_dict(), "board": "board.json",
        "mocap_format": "vicon", "sync_channel": "Sync Box/IR",
        "object": _object_spec(rc),
        "calibration": {"events": "calibration/events.raw", "mocap": "calibration/mocap.csv",
                        "sync_channel": "Sync Box/IR", "sync_marker": "Sync:IR"},
        "shots": shots,
        "truth": {"camera": cam.to_dict(), "mocap_from_cam": calib["mocap_from_cam"],
                  "calibration": calib, "object": rc.object},
    }
    (out / "session.json").write_text(json.dumps(session, indent=2) + "\n")
    return session
