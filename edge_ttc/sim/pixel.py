"""The DVS pixel model, in the style of ESIM / v2e, run over adaptive render sub-steps.

Per pixel: the log intensity ln(I + dark) of the anti-aliased render, optionally through a
first-order photoreceptor low-pass whose bandwidth grows with the pixel's intensity (dim pixels
are slow), compared with the memorised reference. Each crossing of the ON (OFF) threshold above
(below) the reference emits an event at the time linearly interpolated inside the sub-step and
moves the reference by one threshold, so a large change makes several events. After an event
the pixel is blind for the refractory period: the reference follows the input and is released
at the level reached, so change during the refractory time is lost, as in a real pixel.

Only pixels whose input can change are visited: the union of the object's boxes at the two ends
of a sub-step, plus pixels whose low-pass has not settled. The background is static, so the
rest of the sensor contributes only noise, which is drawn statistically (``noise_events``).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from edge_ttc.events import EVENT_DTYPE
from edge_ttc.sim.render import capsule_hit


@nb.njit(cache=True)
def _grow(a, n):
    b = np.empty(max(2 * a.shape[0], 1024), dtype=a.dtype)
    b[:n] = a[:n]
    return b


@nb.njit(cache=True)
def run_pixels(t_steps, geom, boxes, moving, motion, dxm, dym, dzm, scale, bg, illum,
               body, tip, dark, lf, lref, tblock, dnext, c_on, c_off,
               cutoff_hz, cutoff_min, refractory_us, settle_eps, capacity, skip):
    """Advance the pixel state over the sub-steps; returns (t, x, y, p, n) of the events.

    ``lf`` (filtered log intensity), ``lref`` (reference), ``tblock`` (end of the refractory
    period, µs) and ``dnext`` are updated in place so a caller may run the steps in pieces.

    ``motion[k]`` bounds how far (px) the silhouette has moved up to step k. A pixel whose
    distance to the outline is d cannot change before the object has moved about d further, so
    it is not visited again until then (``dnext``); ``skip=False`` visits every pixel of the
    region, which gives the same events, only slower.
    """
    height, width = bg.shape
    ev_t = np.empty(capacity, dtype=np.int64)
    ev_x = np.empty(capacity, dtype=np.uint16)
    ev_y = np.empty(capacity, dtype=np.uint16)
    ev_p = np.empty(capacity, dtype=np.uint8)
    n = 0
    ux0, uy0, ux1, uy1 = width, height, 0, 0  # pixels not settled after the last step
    two_pi = 2.0 * math.pi
    lowpass = cutoff_hz > 0.0
    for k in range(1, t_steps.shape[0]):
        t0 = t_steps[k - 1]
        t1 = t_steps[k]
        dt = t1 - t0
        rx0, ry0, rx1, ry1 = ux0, uy0, ux1, uy1
        if moving[k]:
            for j in (k - 1, k):
                if boxes[j, 2] > boxes[j, 0]:
                    rx0 = min(rx0, boxes[j, 0])
                    ry0 = min(ry0, boxes[j, 1])
                    rx1 = max(rx1, boxes[j, 2])
                    ry1 = max(ry1, boxes[j, 3])
        ux0, uy0, ux1, uy1 = width, height, 0, 0
        if rx0 >= rx1 or ry0 >= ry1:
            continue
        g = geom[k]
        has_tip = g[7] >= 0.0 and tip != body
        dk = motion[k]
        bx0, by0, bx1, by1 = boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3]
        for y in range(ry0, ry1):
            for x in range(rx0, rx1):
                if skip and dnext[y, x] > dk:
                    continue
                refl = bg[y, x]
                if bx0 <= x < bx1 and by0 <= y < by1:
                    d, is_tip, d_tip = capsule_hit(dxm[y, x], dym[y, x], dzm[y, x], g)
                    d_px = d * scale[y, x]
                    c = min(max(0.5 - d_px, 0.0), 1.0)
                    if c > 0.0:
                        refl = (1.0 - c) * refl + c * (tip if is_tip else body)
                    # Nothing changes at a pixel before the object has moved as far as the
                    # nearest outline (the silhouette, or inside it the tip's edge); 0.8 and
                    # 1.5 px cover the approximations of the motion bound and the AA ramp.
                    gap = abs(d_px)
                    if d_px < 0.0 and has_tip:
                        gap = min(gap, abs(d_tip * scale[y, x]))
                    dnext[y, x] = dk + 0.8 * (gap - 1.5) if gap > 1.5 else dk
                else:
                    dnext[y, x] = dk
                intensity = refl * illum[y, x]
                target = math.log(intensity + dark)
                l0 = lf[y, x]
                if lowpass:
                    fc = cutoff_hz * min(max(intensity, cutoff_min), 1.0)
                    l1 = l0 + (1.0 - math.exp(-two_pi * fc * dt * 1e-6)) * (target - l0)
                    if abs(target - l1) < settle_eps:
                        l1 = target
                    else:
                        dnext[y, x] = dk
                        ux0 = min(ux0, x)
                        uy0 = min(uy0, y)
                        ux1 = max(ux1, x + 1)
                        uy1 = max(uy1, y + 1)
                else:
                    l1 = target
                if l1 == l0:
                    continue
                lf[y, x] = l1
                # crossings along the segment (ts, ls) -> (t1, l1)
                ts, ls = t0, l0
                ref = lref[y, x]
                tb = tblock[y, x]
                if tb > t0:
                    if tb >= t1:
                        lref[y, x] = l1  # blind for the whole step: reference follows
                        continue
                    ls = l0 + (l1 - l0) * (tb - t0) / dt
                    ts = tb
                    ref = ls
                con = c_on[y, x]
                coff = c_off[y, x]
                while True:
                    if l1 - ref >= con:
                        level = ref + con
                        pol = 1
                    elif ref - l1 >= coff:
                        level = ref - coff
                        pol = 0
                    else:
                        break
                    te = ts + (level - ls) / (l1 - ls) * (t1 - ts)
                    if n == ev_t.shape[0]:
                        ev_t = _grow(ev_t, n)
                        ev_x = _grow(ev_x, n)
                        ev_y = _grow(ev_y, n)
                        ev_p = _grow(ev_p, n)
                    ev_t[n] = np.int64(math.floor(te))
                    ev_x[n] = x
                    ev_y[n] = y
                    ev_p[n] = pol
                    n += 1
                    ref = level
                    if refractory_us > 0.0:
                        tb = te + refractory_us
                        tblock[y, x] = tb
                        if tb >= t1:
                            ref = l1
                            break
                        ls = l0 + (l1 - l0) * (tb - t0) / dt
                        ts = tb
                        ref = ls
                    else:
                        ts, ls = te, level
                lref[y, x] = ref
    return ev_t, ev_x, ev_y, ev_p, n


def noise_events(rng: np.random.Generator, width: int, height: int, t0_us: float, t1_us: float,
                 rate_hz: float, on_fraction: float, hot_index: np.ndarray,
                 hot_rate_hz: float) -> np.ndarray:
    """Background activity (Poisson, ``rate_hz`` per pixel) and hot pixels, unsorted.

    Drawing the total count and spreading it uniformly over pixels and time is the same process
    as an independent Poisson stream per pixel, without visiting 300 000 pixels.
    """
    span_s = max(t1_us - t0_us, 0.0) * 1e-6
    n_ba = int(rng.poisson(rate_hz * width * height * span_s)) if rate_hz > 0 else 0
    n_hot = rng.poisson(hot_rate_hz * span_s, hot_index.size) if hot_rate_hz > 0 else None
    idx_parts = [rng.integers(0, width * height, n_ba)]
    if n_hot is not None and hot_index.size:
        idx_parts.append(np.repeat(hot_index, n_hot))
    idx = np.concatenate(idx_parts)
    ev = np.empty(idx.size, dtype=EVENT_DTYPE)
    ev["t"] = np.floor(rng.uniform(t0_us, t1_us, idx.size)).astype(np.int64)
    ev["x"] = idx % width
    ev["y"] = idx // width
    on = rng.random(idx.size) < np.where(np.arange(idx.size) < n_ba, on_fraction, 0.5)
    ev["p"] = on.astype(np.uint8)
    return ev


def sensor_maps(seed: int, width: int, height: int, dvs) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
    """Per-pixel ON/OFF thresholds (mismatch) and hot pixel indices: properties of one sensor."""
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0x5E750,)))
    c_on = dvs.threshold_on + dvs.threshold_sigma * rng.standard_normal((height, width))
    c_off = dvs.threshold_off + dvs.threshold_sigma * rng.standard_normal((height, width))
    c_on = np.maximum(c_on, dvs.threshold_min)
    c_off = np.maximum(c_off, dvs.threshold_min)
    n_hot = round(dvs.hot_pixel_fraction * width * height)
    hot = rng.choice(width * height, size=n_hot, replace=False) if n_hot else np.zeros(0, np.int64)
    return c_on, c_off, np.sort(hot).astype(np.int64)
