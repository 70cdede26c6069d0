"""Event-level augmentations that respect parallax, and the balancer that chooses them.

The paper grows a few dozen throws into thousands of training examples by editing the events
with the motion-capture depth (its §Augmentation). Every function here is pure (the input array
is never written), seeded, and returns the edited events with the ground truth moved with them:

    mask = object_mask(truth, events)                           # object vs background split
    ev2, truth2 = shift_impact(truth, events, (0.02, -0.01), seed=1)
    ev3, truth3 = rotate(truth, events, 40.0, seed=2)
    ev4, truth4 = augment(truth, events, Augmentation(rotation_deg=40, shift_m=(0.02, 0)))

Object / background. An event belongs to the object when its pixel lies inside the object's
projected silhouette at the event's own time, or within ``margin_px`` of it (trajectory +
intrinsics + object size: the simulator's capsule model). Everything else is background or
noise and is never moved, so hot pixels stay where the sensor has them.

Impact shift by (ΔX, ΔY). The whole flight translates parallel to the camera plane, so a point
of the object at depth Z moves in the image by f·ΔX/Z, f·ΔY/Z: near points move more (parallax),
and one constant image shift is wrong for all but one depth. Each event takes the depth of the
object point its pixel sees (the first point of the capsule its ray meets; for a pixel just
outside the outline, the axis point nearest its ray): a 72 mm dart 10 cm away has its back 2x
as far as its front. ``depth="centre"`` uses the centre's Z(t) instead. The move is made in
undistorted normalised coordinates, so lens distortion is respected.

Event density. A DVS edge makes events in proportion to the area it sweeps, and a shift changes
how fast the object's image moves (a flight aimed nearer the optical axis barely moves in the
image): the parallax-moved events have the right places but the original's counts: 17-54 % too
many for a 2 cm shift of a dart towards the axis, 36-68 % for 4 cm (8 shots measured).
``density=True`` rescales them: per 200 µs and per kind of edge
(body/scene, tip/scene, tip/body), the ratio of the pixel area the outline sweeps after and
before the move (computed from the geometry alone, ``swept_area``) multiplies the original's
event count, by random thinning or by copies one pixel aside. The original's events stand for
the unknown contrasts, so no photometry is needed.

Rotation by φ about the optical axis. In normalised coordinates it is R_z(φ), the homography
K·R_z(φ)·K⁻¹ of the pinhole, whatever the depth; image speeds keep their size, so counts need no
rescaling. The impact point rotates with it, θ → θ + φ.

Sub-pixel positions are rounded stochastically (up with probability equal to the fractional
part), so the expected position is exact and no shift is biased towards whole pixels. Events
that leave the sensor are dropped. Knobs that keep polarity: ``jitter_us`` (Gaussian time jitter
of the object's events), ``drop`` (their random dropout), ``noise_hz`` (extra background
activity per pixel, half ON).

What an event edit cannot do: parts of the object that come into view after the move make no
events (the edit has none to move), the object passes over different background (different
contrast), and the silhouette's shape changes with the viewing angle. So shifts stay small: the
balancer (``plan_variants``) aims each copy at a cell of the 4 × 12 (R, θ) grid with a rotation
(exact) and only the radial rest as a shift (``tests/test_augment.py`` measures both against
fresh simulations).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from edge_ttc.bins import N_R_BINS, N_THETA_BINS, R_EDGES_M, THETA_EDGES_DEG, r_bin, theta_bin
from edge_ttc.errors import ConfigError
from edge_ttc.events import EVENT_DTYPE
from edge_ttc.labels import GroundTruth, rotation_z
from edge_ttc.sim.render import capsule_hit

DEPTHS = ("surface", "centre")


@dataclass(frozen=True)
class Augmentation:
    """One augmented copy of a recording (angles in degrees, shifts in metres)."""

    rotation_deg: float = 0.0
    shift_m: tuple[float, float] = (0.0, 0.0)
    jitter_us: float = 0.0
    drop: float = 0.0
    noise_hz: float = 0.0
    seed: int = 0
    # Sensor-side edits of every event (object and scene alike), labels unchanged; see
    # ``sensor_edits`` for what each stands for.
    thin: float = 0.0
    hot_pixels: int = 0
    hot_rate_hz: float = 0.0
    swap_polarity: bool = False

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.rotation_deg, *self.shift_m)):
            raise ConfigError(f"augmentation angles and shifts must be finite: {self}")
        if self.jitter_us < 0 or self.noise_hz < 0 or not 0 <= self.drop < 1:
            raise ConfigError(f"need jitter_us >= 0, noise_hz >= 0, 0 <= drop < 1: {self}")
        if not 0 <= self.thin < 1 or self.hot_pixels < 0 or self.hot_rate_hz < 0:
            raise ConfigError(f"need 0 <= thin < 1, hot_pixels >= 0, hot_rate_hz >= 0: {self}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["shift_m"] = list(self.shift_m)
        return d

    @property
    def moves(self) -> bool:
        return self.rotation_deg != 0.0 or self.shift_m != (0.0, 0.0)


# -- object / background split ---------------------------------------------------------------
TIME_TOLERANCE_US = 5.0  # event times are floored to µs and interpolated inside a sub-step
INTERIOR_PX = 1.5  # deeper inside the silhouette than this, an event is the tip's edge
BODY, TIP, TIP_BODY = 0, 1, 2  # which edge made an event: body|scene, tip|scene, tip|body
N_KINDS = 3


@nb.njit(cache=True)
def _first_hit(dx, dy, dz, g):
    """Distance along the unit ray to its first intersection with capsule g (inf: none)."""
    ax, ay, az = g[0], g[1], g[2]
    wx, wy, wz = g[3] - ax, g[4] - ay, g[5] - az
    rho = g[6]
    best = np.inf
    for cx, cy, cz in ((ax, ay, az), (ax + wx, ay + wy, az + wz)):
        b = cx * dx + cy * dy + cz * dz
        disc = b * b - (cx * cx + cy * cy + cz * cz - rho * rho)
        if disc >= 0.0 and b - math.sqrt(disc) > 0.0:
            best = min(best, b - math.sqrt(disc))
    length = math.sqrt(wx * wx + wy * wy + wz * wz)
    if length > 1e-12:
        ux, uy, uz = wx / length, wy / length, wz / length
        d_u = dx * ux + dy * uy + dz * uz
        a_u = ax * ux + ay * uy + az * uz
        px, py, pz = dx - d_u * ux, dy - d_u * uy, dz - d_u * uz  # ray dir ⟂ axis
        qx, qy, qz = ax - a_u * ux, ay - a_u * uy, az - a_u * uz  # A ⟂ axis
        qa = px * px + py * py + pz * pz
        qb = -2.0 * (px * qx + py * qy + pz * qz)
        qc = qx * qx + qy * qy + qz * qz - rho * rho
        disc = qb * qb - 4.0 * qa * qc
        if qa > 1e-18 and disc >= 0.0:
            t = (-qb - math.sqrt(disc)) / (2.0 * qa)
            along = t * d_u - a_u
            if t > 0.0 and 0.0 <= along <= length:
                best = min(best, t)
    return best


@nb.njit(cache=True)
def _event_kernel(dx, dy, dz, geoms, scale):
    """Per event: signed distance (px, < 0 inside) to the silhouette, depth Z (m) of the
    object point it sees, and the kind of edge that made it."""
    n = dx.shape[0]
    dist = np.empty(n)
    depth = np.empty(n)
    kind = np.empty(n, np.int8)
    for i in range(n):
        g = geoms[i]
        d_sil, _, d_tip = capsule_hit(dx[i], dy[i], dz[i], g)
        dist[i] = d_sil * scale[i]
        hit = _first_hit(dx[i], dy[i], dz[i], g) if d_sil < 0.0 else np.inf
        if hit < np.inf:
            depth[i] = hit * dz[i]
        else:
            depth[i] = _nearest_axis_depth(dx[i], dy[i], dz[i], g)
        kind[i] = _edge_kind(dist[i], d_tip * scale[i], g[7] >= 0.0)
    return dist, depth, kind


@nb.njit(cache=True, inline="always")
def _edge_kind(d_sil_px, d_tip_px, has_tip):
    """The edge an event at this pixel comes from: deep inside the silhouette the tip's edge;
    near the outline the tip's part of it when the tip is (about) the nearest part, even
    just outside (an event of the tip leaving), else the body's."""
    if not has_tip:
        return BODY
    if d_sil_px < -INTERIOR_PX:
        return TIP_BODY
    return TIP if d_tip_px <= d_sil_px + 0.5 else BODY


@nb.njit(cache=True)
def _nearest_axis_depth(dx, dy, dz, g):
    """Z of the capsule axis point nearest the ray (an outline pixel sees the object there)."""
    ax, ay, az = g[0], g[1], g[2]
    wx, wy, wz = g[3] - ax, g[4] - ay, g[5] - az
    a_d = ax * dx + ay * dy + az * dz
    w_d = wx * dx + wy * dy + wz * dz
    px, py, pz = ax - a_d * dx, ay - a_d * dy, az - a_d * dz
    qx, qy, qz = wx - w_d * dx, wy - w_d * dy, wz - w_d * dz
    qq = qx * qx + qy * qy + qz * qz
    s = 0.0
    if qq > 1e-18:
        s = min(max(-(px * qx + py * qy + pz * qz) / qq, 0.0), 1.0)
    return az + s * wz


def geometry(truth: GroundTruth, t_us) -> np.ndarray:
    """The simulator's capsule rows (n, GEOM_WIDTH) for the object at ``t_us``; after the
    object is gone it stays where it was last (as the simulator draws it)."""
    from edge_ttc.sim import render

    t = np.minimum(np.asarray(t_us, np.float64), truth.t_gone_us)
    pos, vel = truth.state(t)
    present = (t >= truth.t_appear_us - TIME_TOLERANCE_US).astype(np.float64)
    return render.geometry_rows(truth.shape, pos, vel, present)


def event_geometry(truth: GroundTruth, events: np.ndarray):
    """(signed distance in px to the silhouette, depth Z in m of the object point seen, kind
    of edge) for each event, with the object where the trajectory has it at the event's
    time (+0.5 µs: times are floored to whole µs)."""
    from edge_ttc.sim.camera import ray_maps

    cam = truth.camera
    x = np.minimum(events["x"].astype(np.int64), cam.width - 1)
    y = np.minimum(events["y"].astype(np.int64), cam.height - 1)
    m = ray_maps(cam)
    g = geometry(truth, events["t"].astype(np.float64) + 0.5)
    return _event_kernel(m.dx[y, x], m.dy[y, x], m.dz[y, x], g, m.px_per_rad[y, x])


def object_mask(truth: GroundTruth, events: np.ndarray, margin_px: float = 3.0) -> np.ndarray:
    """True for the events of the object: in its silhouette or within ``margin_px`` of it,
    while it is in the scene (appeared, in front of the camera, not yet gone)."""
    if events.size == 0:
        return np.zeros(0, bool)
    dist, depth, _ = event_geometry(truth, events)
    t = events["t"].astype(np.float64)
    alive = ((t >= truth.t_appear_us - TIME_TOLERANCE_US)
             & (t <= truth.t_gone_us + TIME_TOLERANCE_US) & (depth > 0))
    return alive & (dist <= margin_px)


# -- moving object events ----------------------------------------------------------------------
def _stochastic_round(u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Integer pixel with E[result] = u exactly (pixel centres at integers)."""
    return np.floor(u + rng.random(u.shape)).astype(np.int64)


def _normalised(cam, x, y) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates of pixel centres."""
    xd = (np.asarray(x, np.float64) - cam.cx) / cam.fx
    yd = (np.asarray(y, np.float64) - cam.cy) / cam.fy
    return cam.undistort(xd, yd)


def moved_normalised(truth: GroundTruth, ev: np.ndarray, obj: np.ndarray, rotation_deg: float,
                     shift_m: tuple[float, float],
                     depth: str = "surface") -> tuple[np.ndarray, np.ndarray]:
    """Where events land in undistorted normalised coordinates (before rounding): rotated,
    and the ``obj`` ones shifted by ΔX/Z, ΔY/Z at their own depth."""
    if depth not in DEPTHS:
        raise ConfigError(f"depth must be one of {list(DEPTHS)}, got {depth!r}")
    xn, yn = _normalised(truth.camera, ev["x"], ev["y"])
    c, s = math.cos(math.radians(rotation_deg)), math.sin(math.radians(rotation_deg))
    xr, yr = c * xn - s * yn, s * xn + c * yn
    if shift_m != (0.0, 0.0) and obj.any():
        if depth == "centre":
            z = truth.state(ev["t"][obj].astype(np.float64))[0][:, 2]
        else:
            z = event_geometry(truth, ev[obj])[1]
        z = np.maximum(z, 1e-3)  # seen in front of the camera; a stray one stays finite
        xr[obj] += shift_m[0] / z
        yr[obj] += shift_m[1] / z
    return xr, yr


def move_events(truth: GroundTruth, events: np.ndarray, mask: np.ndarray, rotation_deg: float,
                shift_m: tuple[float, float], rng: np.random.Generator,
                depth: str = "surface",
                move_background: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The events with the object's (``mask``) rotated about the optical axis and then
    shifted with parallax; the others kept, or with ``move_background`` rotated too (a roll of
    the whole camera). Order and times are kept; events leaving the sensor are dropped.
    Returns (events, which input events were kept); ``events`` is not modified."""
    cam = truth.camera
    idx = np.arange(events.size) if move_background else np.flatnonzero(mask)
    out = events.copy()
    keep = np.ones(events.size, bool)
    if idx.size == 0:
        return out, keep
    xr, yr = moved_normalised(truth, events[idx], mask[idx], rotation_deg, shift_m, depth)
    xd, yd = cam.distort(xr, yr)
    u = _stochastic_round(cam.fx * xd + cam.cx, rng)
    v = _stochastic_round(cam.fy * yd + cam.cy, rng)
    ok = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    out["x"][idx[ok]] = u[ok]
    out["y"][idx[ok]] = v[ok]
    keep[idx[~ok]] = False
    return out[keep], keep


# -- event density -------------------------------------------------------------------------------
DENSITY_BIN_US = 200  # the filterbank's step: factors follow the flight at its resolution
SWEEP_STEP_PX = 1.0  # the outline moves at most this between two coverage samples
MAX_DENSITY = 4.0  # copies per event at most (where the original barely made any)


@nb.njit(cache=True)
def _swept(geoms, boxes, dxm, dym, dzm, scale):
    """Per step k (from row k-1 to row k), the pixel area each kind of edge swept: the summed
    change of anti-aliased coverage (of the body or the tip part of the outline, by the rule
    events are told apart by), and the pixels deep inside the silhouette that changed between
    tip and body. One outline evaluation per pixel and step: the last step's is kept in
    full-frame buffers (outside its box a pixel's coverage is 0, which the buffers hold)."""
    h, w = dxm.shape
    cov = np.zeros((h, w))
    d_sil = np.full((h, w), np.inf)
    d_tip = np.full((h, w), np.inf)
    n = geoms.shape[0]
    out = np.zeros((n, N_KINDS))
    for k in range(n):
        g = geoms[k]
        j = max(k - 1, 0)
        x0, y0 = min(boxes[j, 0], boxes[k, 0]), min(boxes[j, 1], boxes[k, 1])
        x1, y1 = max(boxes[j, 2], boxes[k, 2]), max(boxes[j, 3], boxes[k, 3])
        has_tip = g[7] >= 0.0
        for y in range(y0, y1):
            for x in range(x0, x1):
                s = scale[y, x]
                c1, s1, t1 = 0.0, np.inf, np.inf
                if g[8] > 0.0:
                    a, _, b = capsule_hit(dxm[y, x], dym[y, x], dzm[y, x], g)
                    s1, t1 = a * s, b * s
                    c1 = min(max(0.5 - s1, 0.0), 1.0)
                c0, s0, t0 = cov[y, x], d_sil[y, x], d_tip[y, x]
                if k > 0:
                    if has_tip and s0 < -INTERIOR_PX and s1 < -INTERIOR_PX:
                        if (t0 <= 0.0) != (t1 <= 0.0):
                            out[k, TIP_BODY] += 1.0
                    elif c1 != c0:
                        # the part that covers the pixel more is the one that came or left
                        kind = _edge_kind(s1, t1, has_tip) if c1 >= c0 else _edge_kind(
                            s0, t0, has_tip)
                        out[k, TIP if kind == TIP else BODY] += abs(c1 - c0)
                cov[y, x], d_sil[y, x], d_tip[y, x] = c1, s1, t1
    return out


def swept_area(truth: GroundTruth, edges_us: np.ndarray) -> np.ndarray:
    """(len(edges) - 1, 3): pixel area swept by each kind of edge in each time bin, from the
    trajectory, the object's size and the intrinsics alone (no photometry), on the sensor."""
    from edge_ttc.sim import render
    from edge_ttc.sim.camera import ray_maps
    from edge_ttc.sim.recording import image_motion

    cam = truth.camera
    grid = np.arange(edges_us[0], edges_us[-1] + 10.0, 10.0)
    grid[-1] = min(grid[-1], edges_us[-1])
    cum = np.concatenate([[0.0], np.cumsum(image_motion(cam, truth.shape,
                                                         geometry(truth, grid)))])
    steps = np.interp(np.arange(0.0, cum[-1], SWEEP_STEP_PX), cum, grid)
    times = np.unique(np.concatenate([steps, edges_us.astype(np.float64)]))
    g = geometry(truth, times)
    m = ray_maps(cam)
    per_step = _swept(g, render.pixel_boxes(cam, g), m.dx, m.dy, m.dz, m.px_per_rad)
    which = np.searchsorted(edges_us, times[1:], side="left") - 1
    out = np.zeros((edges_us.size - 1, 3))
    np.add.at(out, np.clip(which, 0, out.shape[0] - 1), per_step[1:])
    return out


def density_factors(truth: GroundTruth, moved: GroundTruth, edges_us: np.ndarray) -> np.ndarray:
    """(bins, 3) expected event-count factors of the moved flight over the original: a DVS
    makes events in proportion to the area its edges sweep (more pixels crossed, more
    events), and a shift changes how fast the object's image moves. The original's events
    stand for the unknown contrasts of each kind of edge; the ratio of swept areas scales
    them. 1 where the original swept nothing of that kind."""
    a, b = swept_area(truth, edges_us), swept_area(moved, edges_us)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(a > 1e-9, b / a, 1.0)
    return np.clip(g, 0.0, MAX_DENSITY)


def event_factors(truth: GroundTruth, moved: GroundTruth, obj: np.ndarray,
                  kept: np.ndarray) -> np.ndarray:
    """Expected copies of each kept object event (``obj[kept]``): the original's events of its
    time bin and edge kind, times their swept-area ratio, shared among those that survived
    the move (the rest left the sensor)."""
    b = DENSITY_BIN_US
    t = obj["t"].astype(np.int64)
    edges = np.arange(t.min() // b * b, (t.max() // b + 2) * b, b, dtype=np.int64)
    g = density_factors(truth, moved, edges)
    kind = event_geometry(truth, obj)[2]
    cell = np.clip((t - edges[0]) // b, 0, g.shape[0] - 1) * N_KINDS + kind
    target = np.bincount(cell, minlength=g.size) * g.ravel()
    n_kept = np.bincount(cell[kept], minlength=g.size)
    share = target / np.maximum(n_kept, 1)
    return np.clip(share[cell[kept]], 0.0, MAX_DENSITY)


def resample(events: np.ndarray, factor: np.ndarray, rng: np.random.Generator, width: int,
             height: int) -> tuple[np.ndarray, np.ndarray]:
    """Each event kept floor(f) + Bernoulli(frac f) times (so E[count] = f); the extra copies
    land about one pixel away in a random direction (stand-ins for the extra pixels a faster
    outline crosses; off the sensor they are dropped). Times and order are kept. Returns
    (events, index of the input event each came from)."""
    n = np.floor(factor).astype(np.int64)
    n += rng.random(factor.size) < factor - n
    src = np.repeat(np.arange(events.size), n)
    out = events[src]
    first = np.ones(src.size, bool)
    first[1:] = src[1:] != src[:-1]
    extra = np.flatnonzero(~first)
    if extra.size:
        a = rng.uniform(0.0, 2.0 * math.pi, extra.size)
        u = _stochastic_round(out["x"][extra] + np.cos(a), rng)
        v = _stochastic_round(out["y"][extra] + np.sin(a), rng)
        inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
        out["x"][extra[inside]], out["y"][extra[inside]] = u[inside], v[inside]
        keep = np.ones(out.size, bool)
        keep[extra[~inside]] = False
        out, src = out[keep], src[keep]
    return out, src


# -- the augmentations -------------------------------------------------------------------------
def shift_impact(truth: GroundTruth, events: np.ndarray, shift_m: tuple[float, float],
                 seed: int = 0, margin_px: float = 3.0, depth: str = "surface",
                 density: bool = True,
                 mask: np.ndarray | None = None) -> tuple[np.ndarray, GroundTruth]:
    """Move the impact point by ``shift_m`` = (ΔX, ΔY) metres: each object event moves by
    f·ΔX/Z, f·ΔY/Z at its own depth Z (``density``: and the object's event count follows the
    moved flight's image speed). Returns (events, moved truth)."""
    aug = Augmentation(shift_m=(float(shift_m[0]), float(shift_m[1])), seed=seed)
    return augment(truth, events, aug, margin_px=margin_px, depth=depth, density=density,
                   mask=mask)


def rotate(truth: GroundTruth, events: np.ndarray, rotation_deg: float, seed: int = 0,
           margin_px: float = 3.0, move_background: bool = False,
           mask: np.ndarray | None = None) -> tuple[np.ndarray, GroundTruth]:
    """Rotate the object's flight by ``rotation_deg`` about the optical axis (+X towards +Y):
    K·R_z(φ)·K⁻¹ on its events, θ label + φ. ``move_background`` rotates every event (a roll
    of the whole camera) instead of only the object's."""
    aug = Augmentation(rotation_deg=float(rotation_deg), seed=seed)
    return augment(truth, events, aug, margin_px=margin_px, mask=mask,
                   move_background=move_background)


def augment(truth: GroundTruth, events: np.ndarray, aug: Augmentation, margin_px: float = 3.0,
            depth: str = "surface", density: bool = True, mask: np.ndarray | None = None,
            move_background: bool = False,
            variant: str | None = None) -> tuple[np.ndarray, GroundTruth]:
    """Apply one ``Augmentation``: rotation, then shift (with ``density``, the object's event
    count rescaled to the moved flight), then dropout, jitter and noise.

    ``mask``: a precomputed ``object_mask`` (a recording augmented many times splits once);
    ``variant`` names the returned truth. Returns the events (sorted by time, a new
    ``EVENT_DTYPE`` array) and the transformed ground truth."""
    _check_events(events)
    if aug.moves and not truth.camera_is_exact:
        raise ConfigError(f"recording {truth.name!r}: its lens model has terms (p1, p2, k3) "
                          "the augmentation does not model; moving its events would be wrong")
    if mask is None:
        mask = object_mask(truth, events, margin_px)
    elif mask.shape != (events.size,):
        raise ConfigError(f"mask has shape {mask.shape}, events {events.shape}")
    # Separate streams: turning one knob on does not change the draws of the others.
    ss = np.random.SeedSequence(int(aug.seed), spawn_key=(0xA06,))
    r_move, r_dens, r_jit, r_drop, r_noise = (np.random.default_rng(s) for s in ss.spawn(5))
    moved = truth.transformed(aug.rotation_deg, aug.shift_m, variant) if aug.moves else (
        dataclasses.replace(truth, name=variant or truth.name))
    out, is_obj = events.copy(), mask
    if aug.moves:
        out, kept = move_events(truth, events, mask, aug.rotation_deg, aug.shift_m, r_move,
                                depth, move_background)
        is_obj = mask[kept]
        if density and aug.shift_m != (0.0, 0.0) and is_obj.any():
            factor = np.ones(out.size)
            factor[is_obj] = event_factors(truth, moved, events[mask], kept[mask])
            cam = truth.camera
            out, src = resample(out, factor, r_dens, cam.width, cam.height)
            is_obj = is_obj[src]
    if aug.drop > 0:
        keep = ~is_obj | (r_drop.random(out.size) >= aug.drop)
        out, is_obj = out[keep], is_obj[keep]
    if aug.jitter_us > 0:
        out = time_jitter(out, aug.jitter_us, r_jit, is_obj)
    if aug.noise_hz > 0:
        t0, t1 = (int(events["t"][0]), int(events["t"][-1]) + 1) if events.size else (0, 0)
        cam = truth.camera
        out = merge(out, noise_events(r_noise, cam.width, cam.height, t0, t1, aug.noise_hz))
    return sensor_edits(out, aug, truth.camera.width, truth.camera.height), moved


def sensor_edits(events: np.ndarray, aug: Augmentation, width: int,
                 height: int) -> np.ndarray:
    """The edits that stand for another sensor filming the same flight; none moves the object,
    so every label is the original's.

    - ``thin``: each event dropped with this probability: a less sensitive sensor (higher
      thresholds, lower contrast) makes proportionally fewer events along the same edges;
    - ``hot_pixels`` at ``hot_rate_hz`` each: Poisson events at fixed random pixels;
    - ``swap_polarity``: ON and OFF exchanged: the same flight with the contrast reversed
      (a bright object on a dark scene for a dark one on a bright scene), which changes the
      sign of every log-intensity step and not its size.
    """
    if not (aug.thin or aug.hot_pixels or aug.swap_polarity):
        return events
    ss = np.random.SeedSequence(int(aug.seed), spawn_key=(0x5E45,))
    r_thin, r_hot = (np.random.default_rng(s) for s in ss.spawn(2))
    out = events
    if aug.thin > 0:
        out = out[r_thin.random(out.size) >= aug.thin]
    if aug.hot_pixels > 0 and aug.hot_rate_hz > 0 and out.size:
        t0, t1 = int(out["t"][0]), int(out["t"][-1]) + 1
        idx = r_hot.choice(width * height, size=min(aug.hot_pixels, width * height),
                           replace=False)
        counts = r_hot.poisson(aug.hot_rate_hz * (t1 - t0) * 1e-6, idx.size)
        px = np.repeat(idx, counts)
        hot = np.empty(px.size, EVENT_DTYPE)
        hot["t"] = r_hot.integers(t0, t1, px.size)
        hot["x"], hot["y"] = px % width, px // width
        hot["p"] = r_hot.random(px.size) < 0.5
        out = merge(out, hot[np.argsort(hot["t"], kind="stable")])
    if aug.swap_polarity:
        out = out.copy()
        out["p"] = 1 - out["p"]
    return out


def _check_events(events: np.ndarray) -> None:
    if getattr(events, "dtype", None) != EVENT_DTYPE or events.ndim != 1:
        raise ConfigError(f"events must be a 1-D EVENT_DTYPE array, got "
                          f"{getattr(events, 'dtype', type(events))}")


def time_jitter(events: np.ndarray, sigma_us: float, rng: np.random.Generator,
                mask: np.ndarray | None = None) -> np.ndarray:
    """Gaussian jitter (σ µs) of the times of the ``mask`` events (all if None), polarity
    kept, re-sorted by time; times never go below 0."""
    out = events.copy()
    sel = np.ones(events.size, bool) if mask is None else mask
    dt = np.rint(rng.normal(0.0, sigma_us, int(sel.sum()))).astype(np.int64)
    out["t"][sel] = np.maximum(out["t"][sel] + dt, 0)
    return out[np.argsort(out["t"], kind="stable")]


def noise_events(rng: np.random.Generator, width: int, height: int, t0_us: int, t1_us: int,
                 rate_hz: float) -> np.ndarray:
    """Uniform background activity: ``rate_hz`` per pixel, half ON, sorted by time."""
    n = int(rng.poisson(rate_hz * width * height * max(t1_us - t0_us, 0) * 1e-6))
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(t0_us, max(t1_us, t0_us + 1), n))
    ev["x"] = rng.integers(0, width, n)
    ev["y"] = rng.integers(0, height, n)
    ev["p"] = rng.random(n) < 0.5
    return ev


def merge(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Two time-sorted event arrays as one (ties: ``a`` first)."""
    both = np.concatenate([a, b])
    return both[np.argsort(both["t"], kind="stable")]


# -- the balancer --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Base:
    """What the balancer needs of one recording: its impact and its number of examples."""

    name: str
    impact_x_m: float
    impact_y_m: float
    n_examples: int


@dataclass(frozen=True)
class Variant:
    """One planned copy of a recording: the original (``variant == "orig"``) or augmented."""

    source: str
    variant: str
    rotation_deg: float
    shift_m: tuple[float, float]
    impact_m: tuple[float, float]
    cell: tuple[int, int]  # (r_bin, theta_bin) of the impact after the move
    n_examples: int
    seed: int

    def augmentation(self, jitter_us: float = 0.0, drop: float = 0.0,
                     noise_hz: float = 0.0, **sensor) -> Augmentation:
        """This copy's augmentation; ``sensor``: ``Augmentation``'s sensor-side fields."""
        return Augmentation(self.rotation_deg, self.shift_m, jitter_us, drop, noise_hz,
                            self.seed, **sensor)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["shift_m"], d["impact_m"], d["cell"] = (list(self.shift_m), list(self.impact_m),
                                                  list(self.cell))
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Variant:
        return cls(d["source"], d["variant"], float(d["rotation_deg"]), tuple(d["shift_m"]),
                   tuple(d["impact_m"]), tuple(d["cell"]), int(d["n_examples"]), int(d["seed"]))


def cell_of(x_m: float, y_m: float) -> tuple[int, int]:
    r = math.hypot(x_m, y_m)
    th = math.degrees(math.atan2(y_m, x_m)) % 360.0
    return int(r_bin(r, R_EDGES_M)), int(theta_bin(th, THETA_EDGES_DEG))


def cell_histogram(variants: Sequence[Variant]) -> np.ndarray:
    """Examples per (R bin, θ bin) cell, (4, 12)."""
    h = np.zeros((N_R_BINS, N_THETA_BINS), np.int64)
    for v in variants:
        h[v.cell] += v.n_examples
    return h


def plan_variants(bases: Sequence[Base], n_augment: int, seed: int, r_max_m: float = 0.2,
                  jitter_m: float = 0.01) -> list[Variant]:
    """The originals plus ``n_augment`` copies of each base, each aimed at one (R, θ) cell so
    that the cells end up with even example counts.

    Greedy on example counts, largest copies first: a copy goes to one of the cells within half
    a copy's worth of the emptiest, the one it reaches with the smallest shift. The impact is
    turned to a random angle in the cell by a rotation (exact), and moved radially into the R
    bin with ``jitter_m`` of random spread (the open last bin ends at ``r_max_m``): shifts stay
    as small as balance allows. Deterministic for a given ``seed`` and order of ``bases``."""
    if n_augment < 0:
        raise ConfigError(f"the number of augmented copies must be >= 0, got {n_augment}")
    if not R_EDGES_M[-2] < r_max_m:
        raise ConfigError(f"r_max_m ({r_max_m}) must lie above the last R edge "
                          f"({R_EDGES_M[-2]} m)")
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0xBA1,)))
    plan = [Variant(b.name, "orig", 0.0, (0.0, 0.0), (b.impact_x_m, b.impact_y_m),
                    cell_of(b.impact_x_m, b.impact_y_m), b.n_examples, 0) for b in bases]
    counts = cell_histogram(plan).astype(np.float64)
    slots = [(i, k) for i in range(len(bases)) for k in range(n_augment)]
    slots = [slots[j] for j in rng.permutation(len(slots))]
    slots.sort(key=lambda s: -bases[s[0]].n_examples)
    for i, k in slots:
        b = bases[i]
        cell = _choose_cell(counts, b, rng, r_max_m)
        target = _point_in(cell, b, rng, r_max_m, jitter_m)
        rot, shift = _move_to(b, target, rng)
        vseed = int(np.random.SeedSequence(int(seed), spawn_key=(0x5EED, i, k))
                    .generate_state(1)[0])
        plan.append(Variant(b.name, f"a{k + 1:03d}", rot, shift, target, cell, b.n_examples,
                            vseed))
        counts[cell] += b.n_examples
    return plan


def _r_range(i: int, r_max_m: float) -> tuple[float, float]:
    return R_EDGES_M[i], min(R_EDGES_M[i + 1], r_max_m)


BALANCE_SLACK = 0.5  # a copy may go to a cell up to half a copy fuller than the emptiest


def _choose_cell(counts: np.ndarray, b: Base, rng: np.random.Generator,
                 r_max_m: float) -> tuple[int, int]:
    r0 = math.hypot(b.impact_x_m, b.impact_y_m)
    near = counts <= counts.min() + BALANCE_SLACK * b.n_examples
    need = np.array([max(lo - r0, r0 - hi, 0.0) for lo, hi in
                     (_r_range(i, r_max_m) for i in range(counts.shape[0]))])
    cost = np.where(near, need[:, None] + 1e-9 * counts, np.inf)
    best = np.flatnonzero(cost.ravel() <= cost.min() + 1e-12)
    return divmod(int(best[rng.integers(best.size)]), counts.shape[1])


MIN_TARGET_R_M = 0.005  # an impact this near the centre still has a well-defined θ
EDGE_MARGIN_M, EDGE_MARGIN_DEG = 5e-4, 0.05  # targets stay clear of rounding at bin edges


def _point_in(cell: tuple[int, int], b: Base, rng: np.random.Generator, r_max_m: float,
              jitter_m: float) -> tuple[float, float]:
    """A target impact in the cell: R near the base's own (within ``jitter_m``), θ uniform."""
    i, j = cell
    lo, hi = _r_range(i, r_max_m)
    lo, hi = max(lo + EDGE_MARGIN_M, MIN_TARGET_R_M), hi - EDGE_MARGIN_M
    r0 = min(max(math.hypot(b.impact_x_m, b.impact_y_m), lo), hi)
    r = min(max(r0 + rng.uniform(-jitter_m, jitter_m), lo), hi)
    th = math.radians(rng.uniform(THETA_EDGES_DEG[j] + EDGE_MARGIN_DEG,
                                  THETA_EDGES_DEG[j + 1] - EDGE_MARGIN_DEG))
    return r * math.cos(th), r * math.sin(th)


def _move_to(b: Base, target, rng: np.random.Generator) -> tuple[float, tuple[float, float]]:
    """The rotation that turns the impact to the target's angle and the (radial) shift that
    then lands it on the target."""
    if math.hypot(b.impact_x_m, b.impact_y_m) > 1e-4:
        rot = math.degrees(math.atan2(target[1], target[0])
                           - math.atan2(b.impact_y_m, b.impact_x_m))
    else:
        rot = rng.uniform(-180.0, 180.0)  # an impact at the centre has no angle to turn
    rot = (rot + 180.0) % 360.0 - 180.0
    p = rotation_z(rot)[:2, :2] @ np.array([b.impact_x_m, b.impact_y_m])
    return rot, (float(target[0] - p[0]), float(target[1] - p[1]))
