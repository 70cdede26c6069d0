"""The filterbank written out from its definition (issue 5), in float64, one dense step at a time.

Shared by the filterbank tests: nothing here is shared with the package's kernel.
"""

from __future__ import annotations

import numpy as np

from edge_ttc.events import EVENT_DTYPE
from edge_ttc.profiles import load_profile


def dense_reference(events, profile, full_resolution: bool = False):
    """(t_us[N], y[N, C, H, W] float64) at every readout boundary, from the first event's
    readout window to the latest event's, by the recursion y = α·y + (1-α)·x per 200 µs step.

    ``full_resolution=True`` filters every sensor pixel and then sums 2x2 (d×d) blocks and
    crops, instead of mapping events to (x//d, y//d) first."""
    fb = load_profile(profile).filterbank
    step, period = fb.step_us, fb.readout_period_us
    x0, y0, w, h = fb.crop
    d = fb.downscale
    t = events["t"].astype(np.int64)
    if full_resolution:
        u, v = events["x"].astype(np.int64) - x0 * d, events["y"].astype(np.int64) - y0 * d
        gw, gh = w * d, h * d
    else:
        u, v = events["x"] // d - x0, events["y"] // d - y0
        gw, gh = w, h
    inside = (u >= 0) & (u < gw) & (v >= 0) & (v < gh)
    u, v, t = u[inside], v[inside], t[inside]
    pol = (events["p"][inside] != 0).astype(np.int64)
    j = t // step
    first_step = int(events["t"][0]) // period * (period // step)
    last_step = (int(events["t"].max()) // period + 1) * (period // step) - 1
    order = np.argsort(j, kind="stable")
    j, u, v, pol = j[order], u[order], v[order], pol[order]
    starts = np.searchsorted(j, np.arange(first_step, last_step + 2))

    if fb.representation == "bins477":
        return _bins(events, fb, first_step, last_step, full_resolution)
    alpha = np.exp(-step / np.asarray(fb.taus_us, dtype=np.float64))[None, :, None, None]
    y = np.zeros((2, len(fb.taus_us), gh, gw))
    times, out = [], []
    x = np.zeros((2, 1, gh, gw))
    for k, n in enumerate(range(first_step, last_step + 1)):
        a, b = starts[k], starts[k + 1]
        x[:] = 0
        np.add.at(x, (pol[a:b], 0, v[a:b], u[a:b]), 1.0)
        y = alpha * y + (1 - alpha) * x
        if ((n + 1) * step) % period == 0:
            times.append((n + 1) * step)
            out.append(_pool(y.reshape(-1, gh, gw), d) if full_resolution else
                       y.reshape(-1, gh, gw).copy())
    return np.asarray(times, dtype=np.int64), np.asarray(out)


def _bins(events, fb, first_step, last_step, full_resolution):
    step, period, d = fb.step_us, fb.readout_period_us, fb.downscale
    x0, y0, w, h = fb.crop
    k = period // step
    times = np.arange(first_step // k + 1, last_step // k + 2, dtype=np.int64) * period
    out = np.zeros((times.size, 2, h, w))
    u, v = events["x"] // d - x0, events["y"] // d - y0
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    for n, b in enumerate(times):
        sel = ok & (events["t"] >= b - fb.bins_us) & (events["t"] < b)
        np.add.at(out[n], ((events["p"][sel] != 0).astype(int), v[sel], u[sel]), 1.0)
    return times, out


def _pool(y: np.ndarray, d: int) -> np.ndarray:
    c, gh, gw = y.shape
    return y.reshape(c, gh // d, d, gw // d, d).sum(axis=(2, 4))


def random_events(n: int, t0: int, span_us: int, width: int, height: int, seed: int = 0,
                  rate_bursts: bool = True) -> np.ndarray:
    """Sorted events: uniform noise plus a few dense blobs (many events per pixel and step)."""
    rng = np.random.default_rng(seed)
    t = rng.integers(t0, t0 + span_us, n)
    x = rng.integers(0, width, n)
    y = rng.integers(0, height, n)
    if rate_bursts:
        m = n // 3
        x[:m] = np.clip(rng.normal(width / 2, 2, m), 0, width - 1)
        y[:m] = np.clip(rng.normal(height / 2, 2, m), 0, height - 1)
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"], ev["x"], ev["y"], ev["p"] = t, x, y, rng.integers(0, 2, n)
    return ev[np.argsort(ev["t"], kind="stable")]


def small_profile(**filterbank):
    """The dart profile on a 32x24 sensor with a 12x8 crop of 2x2 cells (fast dense
    references)."""
    overrides = {"sensor.width": 32, "sensor.height": 24, "filterbank.downscale": 2,
                 "filterbank.crop": [2, 1, 12, 8]}
    overrides.update({f"filterbank.{k}": v for k, v in filterbank.items()})
    return load_profile("dart", overrides)
