"""Helpers shared by the simulator tests: reduced-size configs and cached simulations."""

from __future__ import annotations

import os
from functools import lru_cache

import numpy as np

from edge_ttc.sim import SimConfig, apply_overrides, render, simulate, with_noise
from edge_ttc.sim.camera import Camera, ray_maps

# Half the resolution with half the focal length: the same field of view and the same scenes,
# a quarter of the pixels.
SMALL = ("camera.width=320", "camera.height=240", "camera.fx=266.5", "camera.fy=266.5")


def slow_scale() -> float:
    """Heavier tests run reduced unless EDGE_TTC_SLOW_SCALE asks for more (1.0 = full)."""
    return float(os.environ.get("EDGE_TTC_SLOW_SCALE", "0.25"))


def small_cfg(obj: str, *extra: str, noise: str = "none") -> SimConfig:
    return apply_overrides(with_noise(SimConfig(object=obj), noise), [*SMALL, *extra])


@lru_cache(maxsize=64)
def run(obj: str, extra: tuple[str, ...] = (), noise: str = "none", seed: int = 11,
        index: int = 0):
    """A cached simulation (the simulator is deterministic, so tests may share results)."""
    return simulate(small_cfg(obj, *extra, noise=noise), seed, index)


def silhouette_at(result, cam: Camera, t_us: np.ndarray, x, y) -> np.ndarray:
    """Signed distance (px) of pixels to the true silhouette at their own times."""
    pos, vel = result.scene.trajectory.state(np.asarray(t_us, dtype=np.float64))
    geom = render.geometry_rows(result.scene.shape, pos, vel)
    m = ray_maps(cam)
    return render.silhouette_distance_px(np.asarray(x, np.int64), np.asarray(y, np.int64), geom,
                                         m.dx, m.dy, m.dz, m.px_per_rad)
