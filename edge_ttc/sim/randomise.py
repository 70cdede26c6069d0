"""Per-recording sensor and scene randomisation: one draw from ``[randomise]``'s ranges.

``draw(cfg, rng)`` returns a concrete configuration (randomisation off, every drawn knob set,
each per-recording range collapsed to the drawn value) and the drawn values by dotted key.
Simulating the concrete configuration with the same (set seed, index) gives the same
recording: the scene, texture, pixel and noise streams are untouched by the draw, which has a
stream of its own (``scene.STREAMS``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from edge_ttc.sim.config import RandomiseConfig, SimConfig


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi)))) if lo > 0 else float(lo)


def _contrasting(rng: np.random.Generator, r: RandomiseConfig) -> tuple[float, float]:
    """(object, background mean) reflectances at least ``contrast_min`` apart in log."""
    bg = _uniform(rng, r.reflectance_min, r.reflectance_max)
    obj = bg
    for _ in range(100):
        obj = _uniform(rng, r.reflectance_min, r.reflectance_max)
        if abs(math.log(obj / bg)) >= r.contrast_min:
            break
    return obj, bg


def _sensor(rng: np.random.Generator, r: RandomiseConfig) -> dict:
    return {
        "dvs.threshold_on": _uniform(rng, r.threshold_min, r.threshold_max),
        "dvs.threshold_off": _uniform(rng, r.threshold_min, r.threshold_max),
        "dvs.threshold_sigma": _uniform(rng, r.mismatch_min, r.mismatch_max),
        "dvs.refractory_us": _log_uniform(rng, r.refractory_us_min, r.refractory_us_max),
        "dvs.cutoff_hz": _log_uniform(rng, r.cutoff_hz_min, r.cutoff_hz_max),
        "dvs.cutoff_min_fraction": r.cutoff_min_fraction,
        "dvs.leak_rate_hz": _log_uniform(rng, r.leak_rate_hz_min, r.leak_rate_hz_max),
        "dvs.ba_rate_hz": _log_uniform(rng, r.ba_rate_hz_min, r.ba_rate_hz_max),
        "dvs.hot_pixel_fraction": _log_uniform(rng, r.hot_pixel_fraction_min,
                                               r.hot_pixel_fraction_max),
        "dvs.hot_pixel_rate_hz": _log_uniform(rng, r.hot_pixel_rate_hz_min,
                                              r.hot_pixel_rate_hz_max),
        "dvs.timestamp_jitter_us": _log_uniform(rng, r.timestamp_jitter_us_min,
                                                r.timestamp_jitter_us_max),
        "dvs.readout_rate_mev_s": _log_uniform(rng, r.readout_rate_mev_s_min,
                                               r.readout_rate_mev_s_max),
        "dvs.readout_queue_us": _log_uniform(rng, r.readout_queue_us_min, r.readout_queue_us_max),
        "dvs.sensor_seed": int(rng.integers(0, 2**31 - 1)),
    }


def _scene(rng: np.random.Generator, r: RandomiseConfig) -> dict:
    obj, bg = _contrasting(rng, r)
    lux = _log_uniform(rng, r.lux_min, r.lux_max)
    flicker = bool(rng.random() < r.flicker_probability)
    depth = _uniform(rng, r.flicker_depth_min, r.flicker_depth_max)
    area = _uniform(rng, r.flicker_area_min, r.flicker_area_max)
    mains = 100.0 if rng.random() < 0.5 else 120.0  # 50 Hz or 60 Hz mains
    tiles = bool(rng.random() < r.tiles_probability)
    tile_px = _uniform(rng, r.tile_px_min, r.tile_px_max)
    return {
        "scene.lux_min": lux, "scene.lux_max": lux,
        "scene.background_min": bg, "scene.background_max": bg,
        "scene.object_reflectance_min": obj, "scene.object_reflectance_max": obj,
        "scene.texture_contrast": _uniform(rng, r.texture_contrast_min, r.texture_contrast_max),
        "scene.texture_scale_px": _log_uniform(rng, r.texture_scale_px_min,
                                               r.texture_scale_px_max),
        "scene.tile_px": tile_px if tiles else 0.0,
        "scene.clutter_count": int(rng.integers(0, r.clutter_max + 1)),
        "scene.flicker_depth": depth if flicker else 0.0,
        "scene.flicker_area": area,
        "scene.flicker_hz": mains,
        "scene.tilt_deg": _uniform(rng, 0.0, r.tilt_deg_max),
        "scene.tilt_axis_deg": _uniform(rng, 0.0, 360.0),
    }


def _distractor(rng: np.random.Generator, r: RandomiseConfig) -> dict:
    on = bool(rng.random() < r.distractor_probability)
    diameter = _uniform(rng, r.distractor_diameter_m_min, r.distractor_diameter_m_max)
    return {
        "distractor.enabled": on,
        "distractor.diameter_m": diameter,
        "distractor.length_m": diameter * _uniform(rng, 1.0, 4.0),
        "distractor.depth_m": _uniform(rng, r.distractor_depth_m_min, r.distractor_depth_m_max),
        "distractor.speed_mps": _uniform(rng, r.distractor_speed_mps_min,
                                         r.distractor_speed_mps_max),
        "distractor.reflectance": _uniform(rng, r.reflectance_min, r.reflectance_max),
    }


def _optics(rng: np.random.Generator, r: RandomiseConfig, cfg: SimConfig) -> dict:
    cam = cfg.camera
    scale = _log_uniform(rng, r.focal_scale_min, r.focal_scale_max)
    aspect = _uniform(rng, 0.995, 1.005)  # square pixels, calibrated to within half a percent
    dx, dy = rng.uniform(-r.principal_offset_px, r.principal_offset_px, 2)
    return {
        "camera.fx": cam.fx * scale, "camera.fy": cam.fy * scale * aspect,
        "camera.cx": cam.cx_px + float(dx), "camera.cy": cam.cy_px + float(dy),
        "camera.k1": _uniform(rng, r.k1_min, r.k1_max),
        "camera.k2": _uniform(rng, r.k2_min, r.k2_max),
    }


def _object(rng: np.random.Generator, r: RandomiseConfig, cfg: SimConfig) -> dict:
    s = _uniform(rng, r.size_scale_min, r.size_scale_max)
    if cfg.object == "ball":
        return {"ball.diameter_m": cfg.ball.diameter_m * s}
    d = cfg.dart
    return {"dart.diameter_m": d.diameter_m * s, "dart.length_m": d.length_m * s,
            "dart.tip_length_m": d.tip_length_m * s}


def draw(cfg: SimConfig, rng: np.random.Generator) -> tuple[SimConfig, dict]:
    """The concrete configuration of one recording and the values drawn for it."""
    r = cfg.randomise
    drawn = {**_sensor(rng, r), **_scene(rng, r), **_distractor(rng, r),
             **_optics(rng, r, cfg), **_object(rng, r, cfg)}
    return apply(cfg, drawn), drawn


def apply(cfg: SimConfig, values: dict) -> SimConfig:
    """``cfg`` with dotted-key ``values`` set (typed values, not text) and randomisation off."""
    sections: dict[str, dict] = {}
    for key, value in values.items():
        head, _, name = key.partition(".")
        sections.setdefault(head, {})[name] = value
    changes = {head: dataclasses.replace(getattr(cfg, head), **kv)
               for head, kv in sections.items()}
    changes["randomise"] = dataclasses.replace(cfg.randomise, enabled=False)
    return dataclasses.replace(cfg, **changes)
