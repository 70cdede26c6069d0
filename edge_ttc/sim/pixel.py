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


@nb.njit(cache=True, inline="always")
def _inside(box, x, y):
    return box[0] <= x < box[2] and box[1] <= y < box[3]


@nb.njit(cache=True, inline="always")
def _near(box, x, y, margin):
    return (box[2] > box[0] and box[0] - margin <= x < box[2] + margin
            and box[1] - margin <= y < box[3] + margin)


WAKE_PX = 32  # a distractor's unsettled wake: ~25 ms of settling at <= 1 px/ms


@nb.njit(cache=True, inline="always")
def _union(r, box):
    """Grow region r = (x0, y0, x1, y1) by a non-empty box."""
    if box[2] > box[0]:
        return min(r[0], box[0]), min(r[1], box[1]), max(r[2], box[2]), max(r[3], box[3])
    return r


@nb.njit(cache=True, inline="always")
def _add_rect(rects, nr, box):
    if box[2] > box[0] and box[3] > box[1]:
        rects[nr, 0], rects[nr, 1], rects[nr, 2], rects[nr, 3] = box[0], box[1], box[2], box[3]
        return nr + 1
    return nr


@nb.njit(cache=True)
def _row_spans(rects, nr, y, spans):
    """The x-ranges of the rectangles that cover row y, sorted by start; returns their count."""
    m = 0
    for r in range(nr):
        if rects[r, 1] <= y < rects[r, 3]:
            j = m
            while j > 0 and spans[j - 1, 0] > rects[r, 0]:
                spans[j, 0], spans[j, 1] = spans[j - 1, 0], spans[j - 1, 1]
                j -= 1
            spans[j, 0], spans[j, 1] = rects[r, 0], rects[r, 2]
            m += 1
    return m


@nb.njit(cache=True)
def run_pixels(t_steps, geom, boxes, moving, motion, dxm, dym, dzm, scale, bg, illum,
               body, tip, dark, lf, lref, tblock, dnext, c_on, c_off,
               cutoff_hz, cutoff_min, refractory_us, settle_eps, capacity, skip,
               extras):
    """Advance the pixel state over the sub-steps; returns (t, x, y, p, n) of the events.

    ``lf`` (filtered log intensity), ``lref`` (reference), ``tblock`` (end of the refractory
    period, µs) and ``dnext`` are updated in place so a caller may run the steps in pieces.

    ``motion[k]`` bounds how far (px) the silhouette has moved up to step k. A pixel whose
    distance to the outline is d cannot change before the object has moved about d further, so
    it is not visited again until then (``dnext``); ``skip=False`` visits every pixel of the
    region, which gives the same events, only slower.

    ``extras`` (``no_extras`` builds an empty one):
    - a distractor capsule drawn behind the object: rows ``dgeom``, boxes ``dboxes``, its own
      motion bound ``dmotion`` and skip state ``dnext_d``, reflectance ``drefl``;
    - a flickering patch: illumination times 1 + fmap·fmod[k] inside ``fbox``, its pixels
      visited at the steps ``fvisit`` marks;
    - pixels whose low-pass has not settled are visited at the steps ``svisit`` marks (and
      whenever a region holds them). A pixel visited after a gap (a flickering or unsettled one)
      takes the segment from its last visit (``tv``), so its low-pass and event times stay
      exact in the gap's terms.
    """
    dgeom, dboxes, dmotion, drefl, dnext_d, fmap, fbox, fmod, fvisit, svisit, tv = extras
    has_flicker = fbox[2] > fbox[0]
    height, width = bg.shape
    ev_t = np.empty(capacity, dtype=np.int64)
    ev_x = np.empty(capacity, dtype=np.uint16)
    ev_y = np.empty(capacity, dtype=np.uint16)
    ev_p = np.empty(capacity, dtype=np.uint8)
    n = 0
    # boxes of the pixels whose low-pass has not settled: those in the distractor's wake
    # (it moves slowly, so they stay near it) and the rest
    unsettled = (width, height, 0, 0)
    unsettled_d = (width, height, 0, 0)
    two_pi = 2.0 * math.pi
    lowpass = cutoff_hz > 0.0
    rects = np.zeros((5, 4), np.int64)
    spans = np.zeros((5, 2), np.int64)
    for k in range(1, t_steps.shape[0]):
        t0 = t_steps[k - 1]
        t1 = t_steps[k]
        # The step's regions, kept apart: the box around two far-apart ones would be mostly
        # pixels with nothing to do.
        nr = 0
        if svisit[k]:
            nr = _add_rect(rects, nr, unsettled)
            nr = _add_rect(rects, nr, unsettled_d)
            unsettled = (width, height, 0, 0)
            unsettled_d = (width, height, 0, 0)
        if moving[k]:
            nr = _add_rect(rects, nr, _union(_union((width, height, 0, 0), boxes[k - 1]),
                                             boxes[k]))
        nr = _add_rect(rects, nr, _union(_union((width, height, 0, 0), dboxes[k - 1]),
                                         dboxes[k]))
        flick = has_flicker and fvisit[k]
        if flick:
            nr = _add_rect(rects, nr, (fbox[0], fbox[1], fbox[2], fbox[3]))
        if nr == 0:
            continue
        ry0, ry1 = rects[:nr, 1].min(), rects[:nr, 3].max()
        g = geom[k]
        has_tip = g[7] >= 0.0 and tip != body
        dk = motion[k]
        dmk = dmotion[k]
        bx0, by0, bx1, by1 = boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3]
        dbox, dbox_prev = dboxes[k], dboxes[k - 1]
        fk = fmod[k]
        for y in range(ry0, ry1):
            m = _row_spans(rects, nr, y, spans)
            x_done = 0
            for j in range(m):
                for x in range(max(spans[j, 0], x_done), spans[j, 1]):
                    in_dc = _inside(dbox, x, y)
                    need_d = ((in_dc or _inside(dbox_prev, x, y))
                              and (not skip or dnext_d[y, x] <= dmk))
                    patch = has_flicker and _inside(fbox, x, y)
                    settling = svisit[k] and tv[y, x] > -np.inf and not patch
                    if (skip and dnext[y, x] > dk and not need_d and not (flick and patch)
                            and not settling):
                        continue
                    refl = bg[y, x]
                    if in_dc:
                        d2 = capsule_hit(dxm[y, x], dym[y, x], dzm[y, x], dgeom[k])[0]
                        d2 *= scale[y, x]
                        c2 = min(max(0.5 - d2, 0.0), 1.0)
                        if c2 > 0.0:
                            refl = (1.0 - c2) * refl + c2 * drefl
                        # as for the object below: nothing changes before the outline arrives
                        dnext_d[y, x] = dmk + 0.8 * (abs(d2) - 1.5) if abs(d2) > 1.5 else dmk
                    else:
                        dnext_d[y, x] = dmk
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
                    if has_flicker:
                        intensity *= 1.0 + fmap[y, x] * fk
                    target = math.log(intensity + dark)
                    ta = tv[y, x] if tv[y, x] > -np.inf else t0
                    dt = t1 - ta
                    l0 = lf[y, x]
                    track = patch
                    if lowpass:
                        fc = cutoff_hz * min(max(intensity, cutoff_min), 1.0)
                        l1 = l0 + (1.0 - math.exp(-two_pi * fc * dt * 1e-6)) * (target - l0)
                        if abs(target - l1) < settle_eps:
                            l1 = target
                        elif not patch:  # the patch has visits of its own
                            track = True
                            if _near(dbox, x, y, WAKE_PX):
                                unsettled_d = _union(unsettled_d, (x, y, x + 1, y + 1))
                            else:
                                unsettled = _union(unsettled, (x, y, x + 1, y + 1))
                    else:
                        l1 = target
                    tv[y, x] = t1 if track else -np.inf
                    if l1 == l0:
                        continue
                    lf[y, x] = l1
                    # crossings along the segment (ts, ls) -> (t1, l1)
                    ts, ls = ta, l0
                    ref = lref[y, x]
                    tb = tblock[y, x]
                    if tb > ta:
                        if tb >= t1:
                            lref[y, x] = l1  # blind for the whole step: reference follows
                            continue
                        ls = l0 + (l1 - l0) * (tb - ta) / dt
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
                            ls = l0 + (l1 - l0) * (tb - ta) / dt
                            ts = tb
                            ref = ls
                        else:
                            ts, ls = te, level
                    lref[y, x] = ref
                x_done = max(x_done, spans[j, 1])
    return ev_t, ev_x, ev_y, ev_p, n


def extras(n_steps: int, height: int, width: int, svisit: np.ndarray | None = None,
           distractor: tuple | None = None, flicker: tuple | None = None) -> tuple:
    """``run_pixels``'s ``extras``: ``distractor`` = (rows, boxes, motion, reflectance),
    ``flicker`` = (fmap, fbox, fmod, fvisit), ``svisit`` the steps that revisit unsettled
    pixels (default every step); each absent part is empty."""
    if distractor is None:
        distractor = (np.zeros((n_steps, 9)), np.zeros((n_steps, 4), np.int64),
                      np.zeros(n_steps), 0.5)
    if flicker is None:
        flicker = (np.zeros((height, width)), np.zeros(4, np.int64), np.zeros(n_steps),
                   np.zeros(n_steps, np.bool_))
    if svisit is None:
        svisit = np.ones(n_steps, np.bool_)
    rows, boxes, motion, refl = distractor
    return (rows, boxes, motion, float(refl), np.full((height, width), -np.inf), *flicker,
            svisit, np.full((height, width), -np.inf))


def no_extras(n_steps: int, height: int, width: int) -> tuple:
    """``run_pixels``'s ``extras`` for a scene with only the object."""
    return extras(n_steps, height, width)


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


def leak_events(rng: np.random.Generator, width: int, height: int, t_end_us: float,
                rate_hz: float) -> np.ndarray:
    """Leak events: each pixel's reference drifts down at its own rate (the mean ``rate_hz``
    spread by up to a factor of two either way), so it fires ON events at that period, from a
    random phase."""
    if rate_hz <= 0 or t_end_us <= 0:
        return np.empty(0, dtype=EVENT_DTYPE)
    n_px = width * height
    period = 1e6 / (rate_hz * 2.0 ** rng.uniform(-1.0, 1.0, n_px))
    first = rng.uniform(0.0, 1.0, n_px) * period
    count = np.maximum(np.ceil((t_end_us - first) / period), 0).astype(np.int64)
    idx = np.repeat(np.arange(n_px), count)
    k = np.arange(idx.size) - np.repeat(np.cumsum(count) - count, count)
    ev = np.empty(idx.size, dtype=EVENT_DTYPE)
    ev["t"] = np.floor(first[idx] + k * period[idx]).astype(np.int64)
    ev["x"] = idx % width
    ev["y"] = idx // width
    ev["p"] = 1
    return ev


def jitter_times(rng: np.random.Generator, events: np.ndarray, std_us: float) -> np.ndarray:
    """Events with Gaussian latency noise on their times (never before 0), re-sorted."""
    if std_us <= 0 or events.size == 0:
        return events
    out = events.copy()
    t = events["t"] + rng.normal(0.0, std_us, events.size)
    out["t"] = np.floor(np.maximum(t, 0.0)).astype(np.int64)
    return out[np.argsort(out["t"], kind="stable")]


@nb.njit(cache=True)
def _fifo(t, service_us, queue_us):
    out = np.empty(t.shape[0], dtype=np.int64)
    keep = np.zeros(t.shape[0], dtype=np.bool_)
    free = -np.inf  # when the readout can take the next event
    for i in range(t.shape[0]):
        start = max(float(t[i]), free)
        if start - t[i] > queue_us:
            continue  # the queue is full: the sensor drops it
        out[i] = np.int64(math.floor(start))
        keep[i] = True
        free = start + service_us
    return out, keep


def readout_limit(events: np.ndarray, rate_mev_s: float,
                  queue_us: float) -> tuple[np.ndarray, int]:
    """Sorted events through a readout serving ``rate_mev_s`` at most: an event leaves when
    the ones before it have (its time stamped then), or is dropped if it would wait longer
    than ``queue_us``. Returns (events, number dropped)."""
    if rate_mev_s <= 0 or events.size == 0:
        return events, 0
    t, keep = _fifo(events["t"], 1.0 / rate_mev_s, float(queue_us))
    out = events[keep]
    out["t"] = t[keep]
    return out, int(events.size - out.size)
