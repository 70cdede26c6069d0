"""The classical looming baseline the paper tried (§IV-D): a non-learned row for every table.

Per readout, from the events of the last readout period inside the region the network sees
(evaluation passes the profile's crop, so both estimators get the same pixels):

1. **object events**: events with at least ``min_support`` other events in their 3×3
   neighbourhood within the window (isolated background activity and hot pixels have none);
2. **convex hull** of those events (monotone chain over each row's extreme pixels, which
   span the same hull), its area A and centroid (u, v);
3. **effective diameter** d = 2·√(A/π) of the disc with the hull's area.

Looming: d = f·D/Z, so 1/d is linear in time for a constant approach speed and reaches 0 at
impact. A least-squares line through 1/d over the last ``fit_readouts`` measurements gives
τ = (1/d)/(−d(1/d)/dt), i.e. τ ≈ d/(dd/dt). With the object's true diameter D (a classical
tracker is told the size of what it tracks), Z = f·D/d puts the centroid in metres,
X = (u − c_x)·Z/f and Y = (v − c_y)·Z/f; lines through X(t) and Y(t) evaluated at the impact time
give the impact point, hence R and θ.

A readout without a fresh estimate keeps the last one (τ counted down); before the first there
is none, which ``fill_missing`` turns into a stated default for scoring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge_ttc.bins import R_EDGES_M, r_bin, theta_bin, theta_deg


@dataclass(frozen=True)
class BaselineConfig:
    window_us: int = 0  # events per measurement; 0 = the profile's readout period
    min_support: int = 2  # other events in the 3×3 neighbourhood for an event to count
    # Measurements cut by the sensor's edge are dropped (their hull is not the object's).
    min_events: int = 20  # fewer object events: no measurement
    fit_readouts: int = 8  # measurements in each line fit
    min_fit: int = 3  # fewer measurements: no estimate


@dataclass
class BaselineTrack:
    """Per readout: measurements (d, u, v) and estimates (τ, X, Y, bins); NaN = none."""

    t_us: np.ndarray
    diameter_px: np.ndarray
    u_px: np.ndarray
    v_px: np.ndarray
    n_events: np.ndarray
    tau_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    r_bin: np.ndarray  # -1: no estimate
    theta_bin: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.tau_s)


def monotone_chain(points: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise, no repeated end point) of integer 2-D points (n, 2)."""
    pts = np.unique(np.asarray(points, np.int64), axis=0)  # sorted by x, then y
    if len(pts) <= 2:
        return pts

    def half(seq) -> list:
        out: list = []
        for p in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0:
                    break
                out.pop()
            out.append((int(p[0]), int(p[1])))
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1], dtype=np.int64)


def polygon_area_centroid(poly: np.ndarray) -> tuple[float, float, float]:
    """(area, cx, cy) of a simple polygon; degenerate ones fall back to the vertex mean."""
    p = np.asarray(poly, np.float64)
    if len(p) < 3:
        m = p.mean(axis=0) if len(p) else np.array([np.nan, np.nan])
        return 0.0, float(m[0]), float(m[1])
    x, y = p[:, 0], p[:, 1]
    xs, ys = np.roll(x, -1), np.roll(y, -1)
    cross = x * ys - xs * y
    a = 0.5 * cross.sum()
    if abs(a) < 1e-9:
        return 0.0, float(x.mean()), float(y.mean())
    cx = ((x + xs) * cross).sum() / (6.0 * a)
    cy = ((y + ys) * cross).sum() / (6.0 * a)
    return abs(float(a)), float(cx), float(cy)


def row_extremes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Each row's leftmost and rightmost point: the same convex hull as all the points."""
    order = np.lexsort((x, y))
    xs, ys = x[order], y[order]
    first = np.r_[True, ys[1:] != ys[:-1]]
    last = np.r_[ys[1:] != ys[:-1], True]
    return np.column_stack([np.r_[xs[first], xs[last]], np.r_[ys[first], ys[last]]])


def supported(x: np.ndarray, y: np.ndarray, width: int, height: int, min_support: int):
    """Mask of events with >= ``min_support`` other events in their 3×3 neighbourhood."""
    if x.size == 0:
        return np.zeros(0, bool)
    x0, y0 = int(x.min()), int(y.min())
    w, h = int(x.max()) - x0 + 3, int(y.max()) - y0 + 3
    counts = np.bincount((y - y0 + 1) * w + (x - x0 + 1), minlength=w * h).reshape(h, w)
    box = np.zeros((h, w), np.int64)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            box[1:-1, 1:-1] += counts[1 + dy:h - 1 + dy, 1 + dx:w - 1 + dx]
    own = counts[y - y0 + 1, x - x0 + 1]
    return box[y - y0 + 1, x - x0 + 1] - own >= min_support


def measure(events: np.ndarray, region: tuple[int, int, int, int], cfg: BaselineConfig):
    """(d px, u, v, n object events) for one window of events inside ``region`` (u0, v0, u1,
    v1; exclusive ends); NaNs when there is no object or its hull touches the region's edge."""
    u0, v0, u1, v1 = region
    x = events["x"].astype(np.int64)
    y = events["y"].astype(np.int64)
    inside = (x >= u0) & (x < u1) & (y >= v0) & (y < v1)
    x, y = x[inside], y[inside]
    keep = supported(x, y, u1 - u0, v1 - v0, cfg.min_support)
    n = int(keep.sum())
    if n < cfg.min_events:
        return np.nan, np.nan, np.nan, n
    hull = monotone_chain(row_extremes(x[keep], y[keep]))
    lo, hi = hull.min(axis=0), hull.max(axis=0)
    if lo[0] <= u0 or lo[1] <= v0 or hi[0] >= u1 - 1 or hi[1] >= v1 - 1:
        return np.nan, np.nan, np.nan, n  # cut by the edge: the size is not the object's
    area, cu, cv = polygon_area_centroid(hull)
    return 2.0 * np.sqrt(area / np.pi), cu, cv, n


def _line(t: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """(value at t = 0, slope) of the least-squares line; t is centred by the caller."""
    slope, icpt = np.polyfit(t, v, 1)
    return float(icpt), float(slope)


def track(events: np.ndarray, t_us: np.ndarray, camera: dict, diameter_m: float,
          readout_period_us: int, cfg: BaselineConfig | None = None,
          r_edges_m=R_EDGES_M, region: tuple[int, int, int, int] | None = None
          ) -> BaselineTrack:
    """Measurements and estimates at each readout time ``t_us`` (events with t < t_us), from
    the events inside ``region`` (sensor pixels u0, v0, u1, v1; default the whole sensor)."""
    cfg = cfg or BaselineConfig()
    region = region or (0, 0, int(camera["width"]), int(camera["height"]))
    window = cfg.window_us or readout_period_us
    t_us = np.asarray(t_us, np.int64)
    n = t_us.size
    d, u, v, cnt = (np.full(n, np.nan) for _ in range(4))
    ev_t = events["t"]
    lo = np.searchsorted(ev_t, t_us - window, side="left")
    hi = np.searchsorted(ev_t, t_us, side="left")
    for k in range(n):
        d[k], u[k], v[k], cnt[k] = measure(events[lo[k]:hi[k]], region, cfg)
    est = _estimates(t_us, d, u, v, camera, diameter_m, cfg)
    tau, xm, ym = _carry_forward(t_us, *est)
    rb = np.full(n, -1, np.int64)
    tb = np.full(n, -1, np.int64)
    ok = np.isfinite(tau)
    if ok.any():
        r = np.minimum(np.hypot(xm[ok], ym[ok]), np.nextafter(r_edges_m[-1], 0))
        rb[ok] = r_bin(r, r_edges_m)
        tb[ok] = theta_bin(theta_deg(xm[ok], ym[ok]))
    return BaselineTrack(t_us, d, u, v, cnt, tau, xm, ym, rb, tb)


def _estimates(t_us, d, u, v, camera, diameter_m, cfg: BaselineConfig):
    n = t_us.size
    tau, xm, ym = (np.full(n, np.nan) for _ in range(3))
    f = 0.5 * (camera["fx"] + camera["fy"])
    good = np.flatnonzero(np.isfinite(d) & (d > 0))
    for k in range(n):
        idx = good[good <= k][-cfg.fit_readouts:]
        if idx.size < cfg.min_fit or idx[-1] != k:
            continue
        ts = (t_us[idx] - t_us[k]) * 1e-6  # seconds, 0 at this readout
        s0, s_slope = _line(ts, 1.0 / d[idx])
        if not (s_slope < 0 and s0 > 0):
            continue  # not approaching: no time to collision
        tau[k] = s0 / -s_slope
        z = f * diameter_m / d[idx]
        x0, xs = _line(ts, (u[idx] - camera["cx"]) * z / camera["fx"])
        y0, ys = _line(ts, (v[idx] - camera["cy"]) * z / camera["fy"])
        xm[k], ym[k] = x0 + xs * tau[k], y0 + ys * tau[k]
    return tau, xm, ym


def _carry_forward(t_us, tau, xm, ym):
    """Readouts without a fresh estimate keep the last one, its τ counted down."""
    tau, xm, ym = tau.copy(), xm.copy(), ym.copy()
    last = -1
    for k in range(t_us.size):
        if np.isfinite(tau[k]):
            last = k
        elif last >= 0:
            tau[k] = tau[last] - (t_us[k] - t_us[last]) * 1e-6
            xm[k], ym[k] = xm[last], ym[last]
    return tau, xm, ym


def fill_missing(tr: BaselineTrack) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(τ, R bin, θ bin) with every readout scored: no estimate yet counts as τ̂ = 0 (a 100 %
    error), R bin 0 and θ bin 0, so a silent baseline cannot look good by abstaining."""
    tau = np.where(np.isfinite(tr.tau_s), tr.tau_s, 0.0)
    rb = np.where(tr.r_bin >= 0, tr.r_bin, 0)
    tb = np.where(tr.theta_bin >= 0, tr.theta_bin, 0)
    return tau, rb, tb
