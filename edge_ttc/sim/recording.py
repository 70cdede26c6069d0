"""One simulated recording end to end, the recording folder format, and sets of recordings.

A recording folder holds:

- ``events.raw``: EVT 3.0 (the project's writer), sensor time from 0 µs, sorted by t;
- ``trajectory.csv``: ``t_us,x_m,y_m,z_m`` of the object centre in the camera frame at
  ``scene.trajectory_rate_hz`` (10 kHz), from the object's appearance to the first sample past
  the impact (so the Z = 0 crossing can be interpolated from the file alone);
- ``recording.json``:
  ``object`` {kind, diameter_m, length_m, tip_length_m, reference_point, reflectances},
  ``camera`` {width, height, fx, fy, cx, cy, distortion {model, k1, k2}, axes},
  ``impact`` {t_us (float, sub-µs), x_m, y_m, r_m, theta_deg, r_bin, theta_bin,
  velocity_mps, speed_mps}, ``flight`` {t_start_us, duration_s, start_m, start_velocity_mps,
  speed_min_mps, speed_max_mps, gravity_axis}, ``t_first_event_us`` (first object event),
  ``t_appear_us``, ``t_near_us`` (object rendering stops: its front within scene.z_near_m),
  ``t_in_view_us`` [first, last] (silhouette overlaps the image) or null, ``duration_us``,
  ``lighting`` {lux, background_mean_reflectance}, ``dvs`` (every pixel-model knob, plus
  sensor_seed_used, n_hot_pixels, ba_rate_hz_effective), ``events`` {file, format, count,
  object_events, noise_events, substeps}, ``trajectory`` {file, rate_hz, columns, point},
  ``bins`` {r_edges_m (null = infinity), theta_edges_deg}, ``seed``, ``set_seed``, ``index``,
  ``simulator_version``, and ``config`` (the whole SimConfig: ``config.from_dict`` rebuilds
  it, and ``simulate(config, set_seed, index)`` the recording).

A set is a folder of recording folders (``<kind>_<index:05d>``) plus ``index.json``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from edge_ttc import __version__, atomic
from edge_ttc.bins import R_EDGES_M, THETA_EDGES_DEG
from edge_ttc.errors import EdgeTTCError
from edge_ttc.events import EVENT_DTYPE
from edge_ttc.sim import pixel, randomise, render
from edge_ttc.sim.camera import Camera, ray_maps
from edge_ttc.sim.config import SimConfig, from_dict
from edge_ttc.sim.scene import Scene, recording_seed, sample_scene, streams
from edge_ttc.sim.trajectory import gravity

SIMULATOR_VERSION = f"edge_ttc.sim 2 (edge-ttc {__version__})"
GRID_US = 5.0  # resolution at which the image motion is measured to place the sub-steps
RECORDING_FILES = ("events.raw", "trajectory.csv", "recording.json")


class SimulationError(EdgeTTCError):
    """A recording could not be simulated or written."""


@dataclass(frozen=True)
class SimResult:
    events: np.ndarray
    scene: Scene
    meta: dict
    traj_t_us: np.ndarray
    traj_pos: np.ndarray


@lru_cache(maxsize=4)
def _sensor(seed: int, width: int, height: int, dvs):
    maps = pixel.sensor_maps(seed, width, height, dvs)
    for m in maps:
        m.setflags(write=False)
    return maps


def image_motion(cam: Camera, shape, geom: np.ndarray) -> np.ndarray:
    """Per interval of ``geom`` rows, a bound (px) on how far the silhouette moved.

    Edges of a sphere's image move at most by its projected centre's displacement plus the
    change of its projected radius; a capsule's outline (the hull of its end spheres) at most
    by the larger of its two spheres'.
    """
    f = 0.5 * (cam.fx + cam.fy)
    motion = np.zeros(max(geom.shape[0] - 1, 0))
    for off in (render.GA, render.GB):
        c = geom[:, off:off + 3]
        z = np.maximum(c[:, 2], 1e-9)
        u, v = cam.project(np.column_stack([c[:, 0], c[:, 1], z]))
        r = f * shape.radius_m / z
        motion = np.maximum(motion, np.hypot(np.diff(u), np.diff(v)) + np.abs(np.diff(r)))
    return motion


def substep_times(scene: Scene, cam: Camera, cfg: SimConfig, t_near: float) -> np.ndarray:
    """Sub-step times (µs): the silhouette moves at most ``max_px_per_step`` between two.

    Image motion is measured on a fine grid (``image_motion``) while the object is in view;
    sub-steps sit at equal increments of the accumulated motion, never further apart than
    ``max_substep_us`` nor closer than ``min_substep_us``.
    """
    dvs = cfg.dvs
    tr = scene.trajectory
    t_end = scene.t_end_us
    t_a = max(tr.t_appear_us, 0.0)
    q = max(dvs.min_substep_us, 1e-3)
    # An appearing object is a jump: give it a sub-step of its own so its events are not
    # spread back over a long step.
    fixed = np.array([0.0, max(t_a - q, 0.0), t_a, t_near, t_end])
    # spaced a little under the maximum: thinning may drop a point that falls within q of another
    free = [np.arange(0.0, t_end, max(dvs.max_substep_us - q, q))]
    if t_near > t_a:
        grid = np.arange(t_a, t_near + GRID_US, GRID_US)
        grid[-1] = min(grid[-1], t_near)
        pos, vel = tr.state(grid)
        geom = render.geometry_rows(scene.shape, pos, vel)
        seen = pixel_boxes_nonempty(cam, geom)
        motion = image_motion(cam, scene.shape, geom)
        motion[~(seen[:-1] | seen[1:])] = 0.0
        dist = np.concatenate([[0.0], np.cumsum(motion)])
        targets = np.arange(dvs.max_px_per_step, dist[-1], dvs.max_px_per_step)
        free.append(np.interp(targets, dist, grid))
    return _thin(np.unique(np.clip(fixed, 0.0, t_end)),
                 np.unique(np.clip(np.concatenate(free), 0.0, t_end)), q)


def _thin(fixed: np.ndarray, free: np.ndarray, q: float) -> np.ndarray:
    """Merge sorted step times keeping all ``fixed`` ones and no two closer than ``q``."""
    t = np.concatenate([fixed, free])
    is_fixed = np.concatenate([np.ones(fixed.size, bool), np.zeros(free.size, bool)])
    order = np.argsort(t, kind="stable")
    t, is_fixed = t[order], is_fixed[order]
    out: list[float] = []
    out_fixed: list[bool] = []
    for ti, fi in zip(t.tolist(), is_fixed.tolist(), strict=True):
        if out and ti - out[-1] < q:
            if fi and not out_fixed[-1]:
                out[-1], out_fixed[-1] = ti, True
            elif fi and ti > out[-1]:
                out.append(ti)
                out_fixed.append(True)
            continue
        out.append(ti)
        out_fixed.append(fi)
    return np.array(out)


def pixel_boxes_nonempty(cam: Camera, geom: np.ndarray) -> np.ndarray:
    box = render.pixel_boxes(cam, geom)
    return box[:, 2] > box[:, 0]


def _step_geometry(scene: Scene, cam: Camera, t_steps: np.ndarray, t_near: float):
    tr = scene.trajectory
    t_geo = np.minimum(t_steps, t_near)
    pos, vel = tr.state(t_geo)
    present = (t_steps >= tr.t_appear_us).astype(np.float64)
    geom = render.geometry_rows(scene.shape, pos, vel, present)
    boxes = render.pixel_boxes(cam, geom)
    moving = np.zeros(t_steps.size, dtype=np.bool_)
    moving[1:] = (present[1:] != present[:-1]) | ((present[1:] > 0) & (t_steps[:-1] < t_near))
    motion = np.concatenate([[0.0], np.cumsum(image_motion(cam, scene.shape, geom))])
    # An appearing object is a jump no motion bound covers: make every pixel look again.
    jumps = np.nonzero(present[1:] != present[:-1])[0] + 1
    for j in jumps:
        motion[j:] += 1e9
    return geom, boxes, moving, motion


SETTLE_TICK_US = 50.0  # unsettled pixels outside every region are revisited this often


@dataclass(frozen=True)
class Extras:
    """What a recording films besides the object (a distractor, a flickering patch) as the
    pixel model takes them (``pixel.extras``), and their description for recording.json."""

    distractor: tuple  # rows, boxes, motion, reflectance
    flicker: tuple  # fmap, fbox, fmod, fvisit
    meta: dict

    def arrays(self, t_steps: np.ndarray, cam: Camera) -> tuple:
        tick = np.floor(t_steps / SETTLE_TICK_US)
        svisit = np.ones(t_steps.size, np.bool_)
        svisit[1:] = tick[1:] > tick[:-1]
        return pixel.extras(t_steps.size, cam.height, cam.width, svisit, self.distractor,
                            self.flicker)


@dataclass(frozen=True)
class _Sphere:
    radius_m: float


def _distractor(cfg: SimConfig, scene: Scene, cam: Camera, t_steps: np.ndarray,
                rng: np.random.Generator) -> tuple[tuple | None, dict | None]:
    """The distractor at each sub-step (None when it is off): a straight crossing at constant
    depth, behind every point of the flight, through a random point of the view at a random
    time."""
    d = cfg.distractor
    if not d.enabled:
        return None, None
    z = max(d.depth_m, float(scene.trajectory.pos[:, 2].max()) + d.length_m + 0.2)
    u, v = rng.uniform(0, cam.width), rng.uniform(0, cam.height)
    centre = np.array([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z])
    t_c = rng.uniform(0.0, scene.t_end_us)
    heading = rng.uniform(0.0, 2.0 * math.pi)
    axis_angle = rng.uniform(0.0, math.pi)
    vel = d.speed_mps * np.array([math.cos(heading), math.sin(heading), 0.0])
    half = 0.5 * (d.length_m - d.diameter_m)
    axis = half * np.array([math.cos(axis_angle), math.sin(axis_angle), 0.0])
    c = centre + np.outer((t_steps - t_c) * 1e-6, vel)
    rows = np.zeros((t_steps.size, render.GEOM_WIDTH))
    rows[:, render.GA:render.GA + 3] = c + axis
    rows[:, render.GB:render.GB + 3] = c - axis
    rows[:, render.G_RHO] = 0.5 * d.diameter_m
    rows[:, render.G_TIP] = -1.0
    rows[:, render.G_PRESENT] = 1.0
    motion = np.concatenate([[0.0], np.cumsum(image_motion(cam, _Sphere(0.5 * d.diameter_m),
                                                            rows))])
    meta = {"depth_m": z, "centre_m": centre.tolist(), "t_centre_us": t_c,
            "velocity_mps": vel.tolist(), "diameter_m": d.diameter_m, "length_m": d.length_m,
            "axis_deg": math.degrees(axis_angle), "reflectance": d.reflectance}
    return (rows, render.pixel_boxes(cam, rows), motion, d.reflectance), meta


def _flicker(cfg: SimConfig, cam: Camera, t_steps: np.ndarray,
             rng: np.random.Generator) -> tuple[tuple | None, dict | None]:
    sc = cfg.scene
    if sc.flicker_depth <= 0:
        return None, None
    fmap = render.flicker_map(cam, sc.flicker_area, sc.flicker_depth, rng)
    ys, xs = np.nonzero(fmap > 0)
    fbox = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], np.int64)
    phase = rng.uniform(0.0, 2.0 * math.pi)
    fmod = np.sin(2.0 * math.pi * sc.flicker_hz * t_steps * 1e-6 + phase)
    # 16 looks per period (the quiet sub-steps are <= 0.5 ms apart anyway)
    tick = np.floor(t_steps * sc.flicker_hz * 16 * 1e-6)
    fvisit = np.zeros(t_steps.size, np.bool_)
    fvisit[1:] = tick[1:] > tick[:-1]
    meta = {"hz": sc.flicker_hz, "depth": sc.flicker_depth, "area": sc.flicker_area,
            "box_px": fbox.tolist(), "phase_rad": phase}
    return (fmap, fbox, fmod, fvisit), meta


def scene_extras(cfg: SimConfig, scene: Scene, cam: Camera, t_steps: np.ndarray,
                 rng: np.random.Generator) -> Extras:
    distractor, dmeta = _distractor(cfg, scene, cam, t_steps, rng)
    flicker, fmeta = _flicker(cfg, cam, t_steps, rng)
    return Extras(distractor, flicker, {"distractor": dmeta, "flicker": fmeta})


def _initial_log_intensity(cfg, scene, geom, extras: Extras, maps, bg, illum) -> np.ndarray:
    refl0 = bg
    if extras.distractor is not None:
        rows, _, _, refl = extras.distractor
        refl0 = render.render_frame(rows[0], maps.dx, maps.dy, maps.dz, maps.px_per_rad,
                                    refl0, refl, refl)
    if geom[0, render.G_PRESENT] > 0:
        refl0 = render.render_frame(geom[0], maps.dx, maps.dy, maps.dz, maps.px_per_rad, refl0,
                                    scene.body_reflectance, scene.tip_reflectance)
    intensity = refl0 * illum
    if extras.flicker is not None:
        fmap, _, fmod, _ = extras.flicker
        intensity = intensity * (1.0 + fmap * fmod[0])
    return np.log(intensity + cfg.dvs.dark_level)


def simulate(cfg: SimConfig, set_seed: int, index: int, skip: bool = True,
             scene: Scene | None = None) -> SimResult:
    """Simulate recording ``index`` of the set seeded ``set_seed`` (pure: nothing written).

    ``skip=False`` visits every pixel of each sub-step's region (a check on the optimisation;
    the events are the same). ``scene``: film this scene instead of the sampled one (e.g. a
    moved copy from ``scene.transformed``) with the recording's own background, pixel state,
    noise and sensor: the streams are independent, so only the object changes. With
    ``cfg.randomise.enabled`` the recording's own configuration is drawn first
    (``randomise.draw``) and simulated as any other.
    """
    seed = recording_seed(set_seed, index)
    rng = streams(seed)
    drawn = None
    if cfg.randomise.enabled:
        cfg, drawn = randomise.draw(cfg, rng["randomise"])
    if scene is None:
        scene = sample_scene(cfg, rng["scene"])
    cam = Camera.from_config(cfg.camera)
    dvs = cfg.dvs
    sc = cfg.scene
    sensor_seed = dvs.sensor_seed if dvs.sensor_seed >= 0 else int(set_seed)
    c_on, c_off, hot = _sensor(sensor_seed, cam.width, cam.height, dvs)
    maps = ray_maps(cam)
    bg = render.background(cfg.object, cam, scene.background_mean, sc, rng["texture"])
    illum = render.illumination(cam, scene.lux, dvs.lux_ref, sc.vignetting)

    t_near = max(scene.t_near_us(sc.z_near_m), scene.trajectory.t_appear_us)
    t_steps = substep_times(scene, cam, cfg, t_near)
    geom, boxes, moving, motion = _step_geometry(scene, cam, t_steps, t_near)
    extras = scene_extras(cfg, scene, cam, t_steps, rng["extras"])
    lf = _initial_log_intensity(cfg, scene, geom, extras, maps, bg, illum)
    lref = lf.copy()
    if dvs.random_initial_ref:
        u = rng["pixels"].random(lf.shape)
        lref -= u * (c_on + c_off) - c_off  # uniform in (-c_off, c_on) below the level
    tblock = np.full(lf.shape, -np.inf)
    dnext = np.full(lf.shape, -np.inf)
    et, ex, ey, ep, n = pixel.run_pixels(
        t_steps, geom, boxes, moving, motion, maps.dx, maps.dy, maps.dz, maps.px_per_rad, bg,
        illum, scene.body_reflectance, scene.tip_reflectance, dvs.dark_level,
        lf, lref, tblock, dnext, c_on, c_off, dvs.cutoff_hz, dvs.cutoff_min_fraction,
        dvs.refractory_us, dvs.settle_eps, 1 << 16, skip, extras.arrays(t_steps, cam))
    obj = np.empty(n, dtype=EVENT_DTYPE)
    obj["t"], obj["x"], obj["y"], obj["p"] = et[:n], ex[:n], ey[:n], ep[:n]

    ba_rate = effective_ba_rate(dvs, scene.lux)
    noise = pixel.noise_events(rng["noise"], cam.width, cam.height, 0.0, scene.t_end_us,
                               ba_rate, dvs.ba_on_fraction, hot, dvs.hot_pixel_rate_hz)
    leak = pixel.leak_events(rng["readout"], cam.width, cam.height, scene.t_end_us,
                             dvs.leak_rate_hz)
    events = np.concatenate([obj, noise, leak])
    events = events[np.argsort(events["t"], kind="stable")]
    events = pixel.jitter_times(rng["readout"], events, dvs.timestamp_jitter_us)
    events, dropped = pixel.readout_limit(events, dvs.readout_rate_mev_s, dvs.readout_queue_us)

    t_traj, p_traj = scene.trajectory.samples(sc.trajectory_rate_hz)
    in_view = (boxes[:, 2] > boxes[:, 0]) & (t_steps <= t_near)
    visible = [float(t_steps[in_view][0]), float(t_steps[in_view][-1])] if in_view.any() else None
    if extras.distractor is not None or extras.flicker is not None:
        # the pixel model's events are no longer all the object's: keep those at the object
        obj = events[object_event_mask(events, t_traj, p_traj, scene.shape, cam,
                                       scene.trajectory.t_appear_us, t_near)]
    meta = _metadata(cfg, scene, cam, seed, set_seed, index, sensor_seed, hot.size, ba_rate,
                     t_near, visible, obj, noise.size, t_steps.size)
    meta["events"].update({"count": int(events.size), "leak_events": int(leak.size),
                           "dropped_by_readout": dropped})
    meta["extras"] = extras.meta
    if drawn is not None:
        meta["randomised"] = drawn
    return SimResult(events, scene, meta, t_traj, p_traj)


OBJECT_MARGIN_PX = 2.0  # an event this close to the object's box counts as the object's


def object_event_mask(events: np.ndarray, t_traj: np.ndarray, p_traj: np.ndarray, shape,
                      cam: Camera, t_from_us: float, t_to_us: float) -> np.ndarray:
    """Which events lie in the object's pixel box at their own time, in [t_from_us, t_to_us]:
    the object's events in a recording whose distractor or flickering lamp also make some.

    Computed from the trajectory as written (its samples at 1 nm, velocities by differences),
    so a recording folder alone gives the same answer (``repair_first_event``)."""
    p = np.round(np.asarray(p_traj, np.float64), 9)
    t_traj = np.asarray(t_traj, np.float64)
    v = np.gradient(p, t_traj * 1e-6, axis=0)
    mask = np.zeros(events.size, bool)
    idx = np.flatnonzero((events["t"] >= t_from_us) & (events["t"] <= t_to_us))
    for chunk in np.array_split(idx, max(1, idx.size // 200_000)):
        if not chunk.size:
            continue
        t = events["t"][chunk].astype(np.float64)
        pos = np.stack([np.interp(t, t_traj, p[:, i]) for i in range(3)], axis=1)
        vel = np.stack([np.interp(t, t_traj, v[:, i]) for i in range(3)], axis=1)
        box = render.pixel_boxes(cam, render.geometry_rows(shape, pos, vel), OBJECT_MARGIN_PX)
        x, y = events["x"][chunk], events["y"][chunk]
        mask[chunk] = (box[:, 0] <= x) & (x < box[:, 2]) & (box[:, 1] <= y) & (y < box[:, 3])
    return mask


def repair_first_event(folder: str | os.PathLike) -> tuple[int | None, int | None]:
    """Rewrite a recording.json whose ``t_first_event_us`` counted a distractor's or a lamp's
    events as the object's (simulator version 2 before the fix), by ``object_event_mask``;
    returns (old, new)."""
    from edge_ttc.events import read_events
    from edge_ttc.sim.scene import object_shape

    folder = Path(folder)
    meta, t_traj, p_traj = load_recording(folder)
    old = meta.get("t_first_event_us")
    extras = meta.get("extras") or {}
    if not (extras.get("distractor") or extras.get("flicker")):
        return old, old
    cfg = from_dict(meta["config"])
    cam = Camera.from_config(cfg.camera)
    ev = read_events(folder / "events.raw")
    obj = ev[object_event_mask(ev, t_traj, p_traj, object_shape(cfg), cam, meta["t_appear_us"],
                               meta["t_near_us"])]
    meta["t_first_event_us"] = int(obj["t"].min()) if obj.size else None
    meta["events"]["object_events"] = int(obj.size)
    atomic.write_json(folder / "recording.json", meta)
    return old, meta["t_first_event_us"]


def trajectory_gravity(cfg: SimConfig) -> np.ndarray:
    axis = (0.0, 0.0, -1.0) if cfg.object == "ball" else (0.0, 1.0, 0.0)
    return gravity(axis, cfg.scene)


def effective_ba_rate(dvs, lux: float) -> float:
    """Background activity per pixel at this illumination (more in dim light)."""
    return dvs.ba_rate_hz * (dvs.lux_ref / lux) ** dvs.ba_illum_exponent


def _finite(values):
    return [None if math.isinf(v) else v for v in values]


def _metadata(cfg, scene: Scene, cam, seed, set_seed, index, sensor_seed, n_hot, ba_rate,
              t_near, visible, obj_events, n_noise, n_steps) -> dict:
    tr = scene.trajectory
    p0, v0 = tr.state(tr.t_start_us)
    smin, smax = tr.speed_range()
    dvs = dict(cfg.to_dict()["dvs"])
    dvs.update({"sensor_seed_used": sensor_seed, "n_hot_pixels": int(n_hot),
                "ba_rate_hz_effective": ba_rate,
                "model": "log intensity, mismatch, refractory, interpolated timestamps, "
                         "intensity-dependent low-pass, Poisson background, hot pixels"})
    obj = scene.shape.to_dict()
    obj.update({"body_reflectance": scene.body_reflectance,
                "tip_reflectance": scene.tip_reflectance})
    return {
        "format": "edge-ttc simulated recording 1",
        "simulator_version": SIMULATOR_VERSION,
        "seed": seed, "set_seed": int(set_seed), "index": int(index),
        "object": obj,
        "camera": cam.to_dict(),
        "impact": scene.impact(),
        "flight": {
            "t_start_us": tr.t_start_us,
            "duration_s": (tr.t_impact_us - tr.t_start_us) * 1e-6,
            "start_m": [float(v) for v in p0], "start_velocity_mps": [float(v) for v in v0],
            "speed_min_mps": smin, "speed_max_mps": smax,
            "gravity_axis": "-Z" if scene.kind == "ball" else "+Y",
            "gravity_mps2": trajectory_gravity(cfg).tolist(),
        },
        "t_first_event_us": int(obj_events["t"].min()) if obj_events.size else None,
        "t_appear_us": tr.t_appear_us,
        "t_near_us": t_near,
        "t_in_view_us": visible,
        "duration_us": scene.t_end_us,
        "lighting": {"lux": scene.lux, "background_mean_reflectance": scene.background_mean},
        "dvs": dvs,
        "events": {"file": "events.raw", "format": "evt3", "count": int(obj_events.size + n_noise),
                   "object_events": int(obj_events.size), "noise_events": int(n_noise),
                   "substeps": int(n_steps)},
        "trajectory": {"file": "trajectory.csv", "rate_hz": cfg.scene.trajectory_rate_hz,
                       "columns": ["t_us", "x_m", "y_m", "z_m"], "point": "object centre"},
        "bins": {"r_edges_m": _finite(R_EDGES_M), "theta_edges_deg": list(THETA_EDGES_DEG)},
        "config": cfg.to_dict(),
    }


def write_recording(folder: str | os.PathLike, result: SimResult) -> Path:
    """Write the three files of a recording folder (created if needed)."""
    from edge_ttc.events import write_events

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cam = result.meta["camera"]
    write_events(folder / "events.raw", result.events, cam["width"], cam["height"], format="evt3")
    rows = np.column_stack([result.traj_t_us.astype(np.float64), result.traj_pos])
    np.savetxt(folder / "trajectory.csv", rows, delimiter=",", header="t_us,x_m,y_m,z_m",
               comments="", fmt=["%d", "%.9f", "%.9f", "%.9f"])
    (folder / "recording.json").write_text(json.dumps(result.meta, indent=2) + "\n")
    return folder


def load_recording(folder: str | os.PathLike) -> tuple[dict, np.ndarray, np.ndarray]:
    """(recording.json, trajectory t_us, trajectory positions) of a recording folder."""
    folder = Path(folder)
    for name in ("recording.json", "trajectory.csv"):
        if not (folder / name).is_file():
            raise SimulationError(f"{folder}: not a recording folder (no {name})")
    try:
        meta = json.loads((folder / "recording.json").read_text())
        data = np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
    except (ValueError, OSError) as exc:
        raise SimulationError(f"{folder}: unreadable recording files: {exc}") from None
    if data.shape[1] != 4:
        raise SimulationError(f"{folder / 'trajectory.csv'}: expected 4 columns t_us,x_m,y_m,z_m")
    return meta, data[:, 0], data[:, 1:]


def recording_folder(path: str | os.PathLike) -> Path:
    """The recording folder ``path`` names: the folder itself, or the folder of a file inside
    it (``events.raw``, ``recording.json``), so a command takes either."""
    p = Path(path)
    expected = ("expected a recording folder (recording.json, trajectory.csv, events.raw) or "
                "a file inside one")
    if not p.exists():
        raise SimulationError(f"{p}: no such file or folder; {expected}")
    if p.is_file():
        if not (p.parent / "recording.json").is_file():
            raise SimulationError(f"{p}: a file with no recording.json beside it (no ground "
                                  f"truth); {expected}")
        return p.parent
    return p


def recording_name(kind: str, index: int) -> str:
    return f"{kind}_{index:05d}"


def _reusable(out: Path, cfg: SimConfig, seed: int, count: int) -> list[dict]:
    """Entries of recordings ``out`` already holds from this same set (its index.json names the
    same simulator version, configuration and seed), below ``count``: a set grows, or a
    finished one is rerun, without simulating them again (each recording depends only on
    (seed, index), so they are the files a fresh run would write)."""
    index = out / "index.json"
    if not index.is_file():
        return []
    try:
        old = json.loads(index.read_text())
    except ValueError:
        return []
    if (old.get("simulator_version") != SIMULATOR_VERSION or old.get("seed") != seed
            or old.get("config") != cfg.to_dict()):
        return []
    keep = []
    for e in old.get("recordings", []):
        folder = out / str(e.get("name"))
        if e.get("index", count) < count and all(
                (folder / f).is_file() for f in ("recording.json", "trajectory.csv", "events.raw")
        ) and _same_recording(folder, e, cfg):
            keep.append(e)
    return keep


def _same_recording(folder: Path, entry: dict, cfg: SimConfig) -> bool:
    """Whether the folder still holds the recording the index names: a run of another set
    into the same folder, stopped before it wrote its own index, leaves the old index naming
    folders it overwrote."""
    try:
        meta = json.loads((folder / "recording.json").read_text())
    except (ValueError, OSError):
        return False
    return meta.get("seed") == entry.get("seed") and meta.get("config") == cfg.to_dict()


def _one(args) -> dict:
    cfg_dict, set_seed, index, out = args
    cfg = from_dict(cfg_dict)
    result = simulate(cfg, set_seed, index)
    name = recording_name(cfg.object, index)
    write_recording(Path(out) / name, result)
    m = result.meta
    return {"name": name, "index": index, "seed": m["seed"], "impact": m["impact"],
            "flight_s": m["flight"]["duration_s"], "events": m["events"]["count"],
            "object_events": m["events"]["object_events"],
            "t_first_event_us": m["t_first_event_us"], "duration_us": m["duration_us"]}


def simulate_set(cfg: SimConfig, count: int, seed: int, out: str | os.PathLike,
                 workers: int = 1, progress: Callable[[int, int], None] | None = None,
                 stop: Callable[[], bool] | None = None) -> dict:
    """Simulate ``count`` recordings into ``out``; the same seed gives the same files whatever
    ``workers`` is (each recording's seed depends only on (seed, index)). Recordings ``out``
    already holds from the same set are kept (``_reusable``).

    ``stop()`` true (a signal arrived): no new recording starts, the workers are ended, and
    index.json lists the recordings complete so far with ``"complete": false`` (a rerun of
    the same command keeps them and simulates the rest)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    entries: list[dict] = _reusable(out, cfg, int(seed), count)
    have = {e["index"] for e in entries}
    jobs = [(cfg.to_dict(), int(seed), i, str(out)) for i in range(count) if i not in have]
    stop = stop or (lambda: False)

    def done(entry: dict) -> None:
        entries.append(entry)
        if progress:
            progress(len(entries), count)
    try:
        if workers <= 1:
            for job in jobs:
                if stop():
                    break
                done(_one(job))
        else:
            _in_workers(jobs, workers, done, stop)
    finally:  # whatever ended the run, what is complete is listed
        entries.sort(key=lambda e: e["index"])
        index = {"format": "edge-ttc simulated set 1", "simulator_version": SIMULATOR_VERSION,
                 "object": cfg.object, "count": count, "seed": int(seed),
                 "config": cfg.to_dict(), "recordings": entries}
        if len(entries) < count:
            index["complete"] = False
        (out / "index.json").write_text(json.dumps(index, indent=2) + "\n")
    return index


def _in_workers(jobs: list, workers: int, done: Callable[[dict], None],
                stop: Callable[[], bool]) -> None:
    """Run ``jobs`` in ``workers`` processes; on ``stop()`` end them at once (a worker's
    recording in progress is lost: its folder is not in the index, so a rerun redoes it)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # fresh interpreters: no forked numba or thread state
    pool = ctx.Pool(workers, initializer=_ignore_interrupts)
    try:
        results = pool.imap_unordered(_one, jobs)
        left = len(jobs)
        while left and not stop():
            try:
                entry = results.next(timeout=0.2)
            except mp.TimeoutError:
                continue
            done(entry)
            left -= 1
    finally:
        pool.terminate()
        pool.join()


def _ignore_interrupts() -> None:
    """Workers leave ^C to the parent (which ends them): no traceback from each of them."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
