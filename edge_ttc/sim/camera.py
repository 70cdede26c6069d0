"""The simulated camera: pinhole + radial distortion, OpenCV axes (X right, Y down, Z forward).

Pixel centres sit at integer coordinates; the image centre of a W×H sensor is ((W-1)/2, (H-1)/2).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from edge_ttc.sim.config import CameraConfig


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> Camera:
        return cls(cfg.width, cfg.height, cfg.fx, cfg.fy, cfg.cx_px, cfg.cy_px, cfg.k1, cfg.k2)

    def to_dict(self) -> dict:
        return {
            "width": self.width, "height": self.height,
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "distortion": {"model": "radial", "k1": self.k1, "k2": self.k2},
            "axes": "X right, Y down, Z forward (out of the sensor); pixel centres at integers",
        }

    @property
    def distorted(self) -> bool:
        return self.k1 != 0.0 or self.k2 != 0.0

    def distort(self, xn, yn):
        """Normalised undistorted coordinates -> normalised distorted coordinates."""
        if not self.distorted:
            return xn, yn
        r2 = xn * xn + yn * yn
        g = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        return xn * g, yn * g

    def undistort(self, xd, yd, iterations: int = 20):
        """Inverse of ``distort`` by fixed-point iteration (exact for k = 0)."""
        if not self.distorted:
            return xd, yd
        xn, yn = xd, yd
        for _ in range(iterations):
            r2 = xn * xn + yn * yn
            g = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
            prev, xn, yn = xn, xd / g, yd / g
            if np.max(np.abs(xn - prev)) < 1e-13:  # converged to float precision
                break
        return xn, yn

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) camera-frame points (Z > 0) -> pixel coordinates u, v."""
        p = np.asarray(points, dtype=np.float64)
        xn, yn = self.distort(p[..., 0] / p[..., 2], p[..., 1] / p[..., 2])
        return self.fx * xn + self.cx, self.fy * yn + self.cy

    def sphere_extent(self, centres, radius) -> np.ndarray:
        """Pixel bounding boxes (..., 4) = (u0, v0, u1, v1) of spheres' silhouettes.

        Exact for the pinhole: the extreme columns are where planes through the camera's Y axis
        touch the sphere. With distortion the corners and edge midpoints are mapped, which is
        within a pixel for the mild distortions a lens like this has.
        """
        c = np.asarray(centres, dtype=np.float64)
        x, y, z = c[..., 0], c[..., 1], np.maximum(c[..., 2], 1e-9)
        lo_x, hi_x = _tangent_range(x, z, radius)
        lo_y, hi_y = _tangent_range(y, z, radius)
        if self.distorted:
            mid_x, mid_y = 0.5 * (lo_x + hi_x), 0.5 * (lo_y + hi_y)
            xs = np.stack([lo_x, mid_x, hi_x, lo_x, hi_x, lo_x, mid_x, hi_x])
            ys = np.stack([lo_y, lo_y, lo_y, mid_y, mid_y, hi_y, hi_y, hi_y])
            xd, yd = self.distort(np.clip(xs, -4, 4), np.clip(ys, -4, 4))
            lo_x, hi_x, lo_y, hi_y = xd.min(0), xd.max(0), yd.min(0), yd.max(0)
        return np.stack(
            [self.fx * lo_x + self.cx, self.fy * lo_y + self.cy,
             self.fx * hi_x + self.cx, self.fy * hi_y + self.cy], axis=-1)


def _tangent_range(a, z, radius):
    """Normalised coordinate range a/z spanned by a sphere, from the tangent angles."""
    d = np.hypot(a, z)
    phi = np.arctan2(a, z)
    delta = np.arcsin(np.clip(radius / np.maximum(d, 1e-12), 0.0, 1.0))
    lo = np.tan(np.clip(phi - delta, -1.55, 1.55))
    hi = np.tan(np.clip(phi + delta, -1.55, 1.55))
    return lo, hi


@dataclass(frozen=True)
class RayMaps:
    """Per-pixel unit ray directions and the pixels-per-radian scale used for anti-aliasing."""

    dx: np.ndarray
    dy: np.ndarray
    dz: np.ndarray
    px_per_rad: np.ndarray


@lru_cache(maxsize=4)
def ray_maps(cam: Camera) -> RayMaps:
    u = np.arange(cam.width, dtype=np.float64)
    v = np.arange(cam.height, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)
    xn, yn = cam.undistort((uu - cam.cx) / cam.fx, (vv - cam.cy) / cam.fy)
    norm = np.sqrt(xn * xn + yn * yn + 1.0)
    f = 0.5 * (cam.fx + cam.fy)
    # Radial pixel scale is f/cos²α, tangential f/cosα: the geometric mean is close enough for
    # the one-pixel anti-aliasing ramp.
    scale = f * norm**1.5
    maps = RayMaps(xn / norm, yn / norm, 1.0 / norm, scale)
    for a in (maps.dx, maps.dy, maps.dz, maps.px_per_rad):
        a.setflags(write=False)
    return maps
