"""Anti-aliased silhouettes and the static background.

Both objects are capsules (a sphere swept along a segment; the ball is a capsule of zero length).
A pixel's ray is tested against the capsule in 3D: its closest approach to the segment minus
the radius, over the depth, is the angular distance to the silhouette; times the local
pixels-per-radian it is a signed distance in pixels. Coverage is the one-pixel ramp
``clip(0.5 - d, 0, 1)``, a close stand-in for the pixel's area coverage, so sub-pixel motion
changes intensity smoothly (and so makes events) exactly as area sampling would.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from edge_ttc.sim.camera import Camera, ray_maps

# geom row layout shared by render, pixel model and the tests
GA, GB, G_RHO, G_TIP, G_PRESENT = 0, 3, 6, 7, 8
GEOM_WIDTH = 9


@nb.njit(cache=True, inline="always")
def capsule_hit(dx, dy, dz, g):
    """A unit ray against capsule row g: (signed distance to the silhouette, signed distance to
    the tip's outline, both in radians (< 0 inside); does the ray see the tip?).

    The dart's tip is the front part of the capsule, from the front sphere's centre to the
    fraction g[7] of the axis: a ray passing within the radius of that part sees the tip (the
    dart flies front first, so the tip is nearer than the body behind it). For a ball (g[7] < 0)
    there is one colour and the tip distance is infinite.
    """
    ax, ay, az = g[0], g[1], g[2]
    wx, wy, wz = g[3] - ax, g[4] - ay, g[5] - az
    rho = g[6]
    a_d = ax * dx + ay * dy + az * dz
    apx, apy, apz = ax - a_d * dx, ay - a_d * dy, az - a_d * dz
    w_d = wx * dx + wy * dy + wz * dz
    wpx, wpy, wpz = wx - w_d * dx, wy - w_d * dy, wz - w_d * dz
    ww = wpx * wpx + wpy * wpy + wpz * wpz
    s_free = 0.0
    if ww > 1e-18:
        s_free = -(apx * wpx + apy * wpy + apz * wpz) / ww
    s = min(max(s_free, 0.0), 1.0)
    qx, qy, qz = apx + s * wpx, apy + s * wpy, apz + s * wpz
    dist = math.sqrt(qx * qx + qy * qy + qz * qz)
    depth = max(a_d + s * w_d, 1e-9)
    d_sil = (dist - rho) / depth
    if g[7] < 0.0:
        return d_sil, True, np.inf
    st = min(max(s_free, 0.0), g[7])
    qx, qy, qz = apx + st * wpx, apy + st * wpy, apz + st * wpz
    d_tip = (math.sqrt(qx * qx + qy * qy + qz * qz) - rho) / max(a_d + st * w_d, 1e-9)
    return d_sil, d_tip <= 0.0, d_tip


@nb.njit(cache=True)
def silhouette_distance_px(xs, ys, geoms, dxm, dym, dzm, scale):
    """Signed distance (px, < 0 inside) of pixels (xs[i], ys[i]) to capsules geoms[i]."""
    out = np.empty(xs.shape[0])
    for i in range(xs.shape[0]):
        x, y = xs[i], ys[i]
        d, _, _ = capsule_hit(dxm[y, x], dym[y, x], dzm[y, x], geoms[i])
        out[i] = d * scale[y, x]
    return out


@nb.njit(cache=True)
def render_frame(geom, dxm, dym, dzm, scale, bg, body, tip):
    """The whole reflectance image with the object drawn (for pictures and tests, not speed)."""
    h, w = bg.shape
    out = bg.copy()
    for y in range(h):
        for x in range(w):
            d, is_tip, _ = capsule_hit(dxm[y, x], dym[y, x], dzm[y, x], geom)
            c = min(max(0.5 - d * scale[y, x], 0.0), 1.0)
            if c > 0.0:
                out[y, x] = (1.0 - c) * bg[y, x] + c * (tip if is_tip else body)
    return out


def geometry_rows(shape, centres, velocities, present=None) -> np.ndarray:
    """(n, GEOM_WIDTH) capsule rows for the object at these centre states."""
    from edge_ttc.sim.scene import capsule

    a, b = capsule(shape, centres, velocities)
    n = a.shape[0]
    g = np.empty((n, GEOM_WIDTH))
    g[:, GA:GA + 3] = a
    g[:, GB:GB + 3] = b
    g[:, G_RHO] = shape.radius_m
    g[:, G_TIP] = shape.tip_fraction if shape.kind == "dart" else -1.0
    g[:, G_PRESENT] = 1.0 if present is None else present
    return g


def pixel_boxes(cam: Camera, geom: np.ndarray, margin: float = 2.0) -> np.ndarray:
    """Integer boxes (n, 4) x0, y0, x1, y1 (exclusive) of the silhouettes inside the image.

    A capsule is the convex hull of its end spheres and perspective keeps convex hulls, so the
    union of the two spheres' boxes bounds it. Empty boxes are all zeros.
    """
    ea = cam.sphere_extent(geom[:, GA:GA + 3], geom[:, G_RHO])
    eb = cam.sphere_extent(geom[:, GB:GB + 3], geom[:, G_RHO])
    u0 = np.floor(np.minimum(ea[:, 0], eb[:, 0]) - margin)
    v0 = np.floor(np.minimum(ea[:, 1], eb[:, 1]) - margin)
    u1 = np.ceil(np.maximum(ea[:, 2], eb[:, 2]) + margin) + 1
    v1 = np.ceil(np.maximum(ea[:, 3], eb[:, 3]) + margin) + 1
    box = np.stack([
        np.clip(u0, 0, cam.width), np.clip(v0, 0, cam.height),
        np.clip(u1, 0, cam.width), np.clip(v1, 0, cam.height)], axis=1).astype(np.int64)
    empty = (box[:, 0] >= box[:, 2]) | (box[:, 1] >= box[:, 3]) | (geom[:, G_PRESENT] <= 0)
    empty |= (geom[:, GA + 2] <= 0) | (geom[:, GB + 2] <= 0)
    box[empty] = 0
    return box


def _upsample(grid: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear upsampling of a coarse grid to the image size (smooth value noise)."""
    gh, gw = grid.shape
    yy = np.linspace(0, gh - 1.001, height)
    xx = np.linspace(0, gw - 1.001, width)
    y0, x0 = yy.astype(int), xx.astype(int)
    fy, fx = (yy - y0)[:, None], (xx - x0)[None, :]
    # smoothstep weights hide the grid's seams
    fy, fx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)
    a = grid[y0][:, x0]
    b = grid[y0][:, x0 + 1]
    c = grid[y0 + 1][:, x0]
    d = grid[y0 + 1][:, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def background(kind: str, cam: Camera, mean: float, sc, rng: np.random.Generator) -> np.ndarray:
    """Static reflectance image: fractal value noise plus panel joints (ceiling or wall).

    For the ball it is a ceiling of acoustic tiles seen from below; for the dart the far wall.
    """
    h, w = cam.height, cam.width
    tex = np.zeros((h, w))
    weight = 1.0
    total = 0.0
    scale = max(sc.texture_scale_px, 2.0)
    for _ in range(4):
        gh, gw = int(h / scale) + 2, int(w / scale) + 2
        tex += weight * _upsample(rng.standard_normal((gh, gw)), h, w)
        total += weight * weight
        weight *= 0.5
        scale /= 2.0
    tex /= math.sqrt(total)
    img = mean * (1.0 + sc.texture_contrast * tex)
    if sc.tile_px > 0:
        img *= _joints(kind, h, w, sc.tile_px, rng)
    for _ in range(sc.clutter_count):
        _paint_shape(img, rng)
    return np.clip(img, 0.02, 1.0).astype(np.float64)


def _paint_shape(img: np.ndarray, rng: np.random.Generator) -> None:
    """A static shape (a rotated box or a disc, 8-80 px, anti-aliased) of another reflectance
    painted in place: clutter on the wall or ceiling, whose edges the object passes over."""
    h, w = img.shape
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    a, b = rng.uniform(4.0, 40.0, 2)
    angle = rng.uniform(0.0, math.pi)
    refl = rng.uniform(0.03, 0.95)
    disc = rng.random() < 0.5
    x0, x1 = int(max(cx - 58, 0)), int(min(cx + 58, w))
    y0, y1 = int(max(cy - 58, 0)), int(min(cy + 58, h))
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float64)
    u = (xx - cx) * math.cos(angle) + (yy - cy) * math.sin(angle)
    v = -(xx - cx) * math.sin(angle) + (yy - cy) * math.cos(angle)
    d = np.hypot(u, v) - a if disc else np.maximum(np.abs(u) - a, np.abs(v) - b)
    c = np.clip(0.5 - d, 0.0, 1.0)
    img[y0:y1, x0:x1] = (1.0 - c) * img[y0:y1, x0:x1] + c * refl


def flicker_map(cam: Camera, area: float, depth: float, rng: np.random.Generator) -> np.ndarray:
    """Per-pixel modulation depth of a lamp-lit patch: a rectangle of ``area`` of the image
    (random aspect and place) with soft edges (a few px of penumbra); 0 elsewhere."""
    h, w = cam.height, cam.width
    aspect = math.exp(rng.uniform(-0.7, 0.7))
    pw = min(math.sqrt(area * w * h * aspect), w)
    ph = min(area * w * h / pw, h)
    x0, y0 = rng.uniform(0, w - pw), rng.uniform(0, h - ph)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    d = np.maximum(np.maximum(x0 - xx, xx - (x0 + pw)), np.maximum(y0 - yy, yy - (y0 + ph)))
    return depth * np.clip(0.5 - d / 4.0, 0.0, 1.0)


def _joints(kind: str, h: int, w: int, pitch: float, rng) -> np.ndarray:
    """Multiplicative map of darker grid lines (tile joints / wall panel seams)."""
    ox, oy = rng.uniform(0, pitch, 2)
    angle = rng.uniform(-0.3, 0.3)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    u = xx * math.cos(angle) + yy * math.sin(angle) + ox
    v = -xx * math.sin(angle) + yy * math.cos(angle) + oy
    pitch_v = pitch if kind == "ball" else pitch * 1.6
    du = np.abs((u % pitch) - pitch / 2) - (pitch / 2 - 1.2)
    dv = np.abs((v % pitch_v) - pitch_v / 2) - (pitch_v / 2 - 1.2)
    line = np.clip(np.maximum(du, dv) + 0.5, 0.0, 1.0)  # 1 on a ~2.4 px joint, AA edges
    depth = 0.35 if kind == "ball" else 0.2
    return 1.0 - depth * line


def illumination(cam: Camera, lux: float, lux_ref: float, vignetting: float) -> np.ndarray:
    """Irradiance map (relative): scene illumination times the lens fall-off towards corners."""
    maps = ray_maps(cam)
    corner = math.hypot((cam.width - 1) / 2 / cam.fx, (cam.height - 1) / 2 / cam.fy)
    r2 = ((1.0 / maps.dz) ** 2 - 1.0) / max(corner * corner, 1e-12)
    # A distorted lens sees past the pinhole's corner angle: the fall-off never reaches 0.
    return (lux / lux_ref) * np.maximum(1.0 - vignetting * r2, 0.05)


@nb.njit(cache=True)
def distance_frame(geom, dxm, dym, dzm, scale):
    """Signed distance (px) of every pixel to the silhouette of capsule ``geom``."""
    h, w = dxm.shape
    out = np.empty((h, w))
    for y in range(h):
        for x in range(w):
            d, _, _ = capsule_hit(dxm[y, x], dym[y, x], dzm[y, x], geom)
            out[y, x] = d * scale[y, x]
    return out


@nb.njit(cache=True)
def outline_distance_px(xs, ys, geoms, dxm, dym, dzm, scale):
    """Distance (px) from pixels to the nearest outline of the object's image at its own time.

    The outline is the silhouette edge and, for the dart, the edge between tip and body colour
    inside it (a real edge the sensor sees).
    """
    out = np.empty(xs.shape[0])
    for i in range(xs.shape[0]):
        x, y = xs[i], ys[i]
        d, _, d_tip = capsule_hit(dxm[y, x], dym[y, x], dzm[y, x], geoms[i])
        best = abs(d)
        if d < 0.0:
            best = min(best, abs(d_tip))
        out[i] = best * scale[y, x]
    return out
