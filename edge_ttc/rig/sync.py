"""Temporal calibration: the DVS clock against the motion-capture clock, from blinking LEDs.

Before each shot a sync box blinks a white LED (seen by the DVS) and an IR LED (seen by the
mocap, as an analog channel recording its drive, or as a marker that is visible only while lit)
together. The DVS sees each switch-on as an ON burst: many pixels of one small region fire
within microseconds. ``event_onsets`` finds such regions (cells with repeated multi-pixel ON
bursts) and times each burst by its pixels' first events; ``analog_onsets`` and
``visibility_onsets`` time the rising edges on the mocap side. ``match_onsets`` pairs the two
sequences (the offset that makes the most onsets agree; a tie between offsets is an error, not
a guess) and fits ``t_dvs_us = offset_us + (1 + drift_ppm·1e-6)·(t_mocap_s − t_ref_s)·1e6``,
fitting the drift only when the blinks span long enough to measure it.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from edge_ttc.rig.errors import RigWarning, SyncError
from edge_ttc.rig.mocap import AnalogChannel, MocapData

DRIFT_MIN_SPAN_S = 2.0  # shorter blink trains cannot separate drift from onset noise
DRIFT_ASSUMED_PPM = 50.0  # unfitted drift: a crystal's worst case, enters the uncertainty


@dataclass(frozen=True)
class Onsets:
    """Blink switch-on times (µs on the DVS side, s on the mocap side) with 1-σ each."""

    t: np.ndarray
    sigma: np.ndarray
    source: str
    detail: dict = field(default_factory=dict)


# -- the DVS side ------------------------------------------------------------------------------
def _burst_cells(on: np.ndarray, width: int, cell_px: int, bin_us: int, min_pixels: int):
    """Cells (cy·ncx + cx) with, per cell, the start times (µs) of the time bins holding an ON
    burst of >= min_pixels distinct pixels."""
    t0 = int(on["t"].min())
    b = (on["t"] - t0) // bin_us
    pix = on["y"].astype(np.int64) * width + on["x"]
    nb = int(b.max()) + 1
    pb = np.unique(pix * nb + b)
    p, bb = pb // nb, pb % nb
    ncx = (width + cell_px - 1) // cell_px
    cell = (p // width // cell_px) * ncx + (p % width) // cell_px
    keys, counts = np.unique(cell * nb + bb, return_counts=True)
    burst = keys[counts >= min_pixels]
    cells, first, n_bursts = np.unique(burst // nb, return_index=True, return_counts=True)
    times = [t0 + (burst[f:f + n] % nb) * bin_us for f, n in zip(first, n_bursts, strict=True)]
    return cells, n_bursts, times, ncx


def candidate_regions(events: np.ndarray, width: int, height: int, cell_px: int = 8,
                      bin_us: int = 1000, min_pixels: int = 4, min_bursts: int = 3,
                      limit: int = 4096) -> list[tuple[tuple[int, int, int, int], np.ndarray]]:
    """Regions (x0, y0, x1, y1) that burst repeatedly, most bursts first (non-adjacent cells),
    each with its bursts' coarse times (µs, to ``bin_us``)."""
    on = events[events["p"] == 1]
    if on.size == 0:
        return []
    cells, n_bursts, times, ncx = _burst_cells(on, width, cell_px, bin_us, min_pixels)
    order = np.argsort(-n_bursts, kind="stable")
    taken: set[tuple[int, int]] = set()
    out = []
    for i in order:
        if n_bursts[i] < min_bursts or len(out) >= limit:
            break
        cy, cx = divmod(int(cells[i]), ncx)
        if any((cx + a, cy + b) in taken for a in (-1, 0, 1) for b in (-1, 0, 1)):
            continue
        taken.add((cx, cy))
        roi = (max((cx - 1) * cell_px, 0), max((cy - 1) * cell_px, 0),
               min((cx + 2) * cell_px, width), min((cy + 2) * cell_px, height))
        tb = times[i]
        runs = tb[np.concatenate([[True], np.diff(tb) > bin_us])]  # a long burst counts once
        out.append((roi, runs.astype(np.float64)))
    return out


def best_count(d: np.ndarray, m_s: np.ndarray, tol_us: float) -> int:
    """The most DVS onsets one clock offset can pair with mocap onsets (drift ignored)."""
    if d.size == 0 or m_s.size == 0:
        return 0
    m_us = np.sort(m_s) * 1e6
    d = np.sort(d)
    offsets = (d[:, None] - m_us[None, :]).ravel()
    return max(_count_matches(d, m_us, o, tol_us) for o in offsets)


def region_onsets(events: np.ndarray, roi: tuple[int, int, int, int], min_pixels: int = 4,
                  gap_us: int = 2000, quantile: float = 0.2) -> Onsets:
    """ON-burst onsets of the LED inside ``roi``.

    The LED's pixels are those that fire in at least half of the region's bursts (so a hot
    pixel or a passing edge does not count). A burst is a run of ON events with no gap longer
    than ``gap_us`` touching >= ``min_pixels`` LED pixels; its onset is the ``quantile`` of its
    pixels' first event times (robust to a stray noise event before the switch).
    """
    x0, y0, x1, y1 = roi
    sel = ((events["p"] == 1) & (events["x"] >= x0) & (events["x"] < x1)
           & (events["y"] >= y0) & (events["y"] < y1))
    ev = events[sel]
    empty = Onsets(np.zeros(0), np.zeros(0), f"events ON bursts in {roi}", {"roi": list(roi)})
    if ev.size == 0:
        return empty
    t = ev["t"].astype(np.int64)
    pix = ev["y"].astype(np.int64) * 65536 + ev["x"]
    groups = _split(t, gap_us)
    bursts = [g for g in groups if np.unique(pix[g]).size >= min_pixels]
    if not bursts:
        return empty
    seen: dict[int, int] = {}
    for g in bursts:
        for p in np.unique(pix[g]).tolist():
            seen[p] = seen.get(p, 0) + 1
    led = np.array([p for p, n in seen.items() if n >= 0.5 * len(bursts)], dtype=np.int64)
    times, sigmas, sizes = [], [], []
    for g in bursts:
        keep = np.isin(pix[g], led)
        if np.unique(pix[g][keep]).size < min_pixels:
            continue
        tg, pg = t[g][keep], pix[g][keep]
        order = np.lexsort((tg, pg))
        first = np.ones(order.size, bool)
        first[1:] = pg[order][1:] != pg[order][:-1]
        ft = tg[order][first].astype(np.float64)
        times.append(float(np.quantile(ft, quantile)))
        mad = float(np.median(np.abs(ft - np.median(ft))))
        sigmas.append(max(1.4826 * mad / math.sqrt(ft.size), 1.0))
        sizes.append(int(ft.size))
    return Onsets(np.array(times), np.array(sigmas), f"events ON bursts in {list(roi)}",
                  {"roi": list(roi), "led_pixels": int(led.size), "burst_pixels": sizes})


def _split(t: np.ndarray, gap_us: int) -> list[np.ndarray]:
    cut = np.nonzero(np.diff(t) > gap_us)[0] + 1
    return np.split(np.arange(t.size), cut)


# -- the mocap side ----------------------------------------------------------------------------
def analog_onsets(ch: AnalogChannel, source: str = "mocap") -> Onsets:
    """Rising edges of an analog channel: a Schmitt trigger at 25 %/75 % of its range finds
    each edge, the 50 % crossing (linear between samples) times it."""
    v, t = ch.values, ch.t_s
    ok = ~np.isnan(v)
    v, t = v[ok], t[ok]
    if v.size < 4:
        raise SyncError(f"{source}: analog channel {ch.name!r} has no samples")
    lo, hi = np.percentile(v, [1, 99])
    noise = 1.4826 * float(np.median(np.abs(np.diff(v) - np.median(np.diff(v))))) / math.sqrt(2)
    if not hi - lo > max(10 * noise, 1e-12):
        raise SyncError(f"{source}: analog channel {ch.name!r} shows no blink (range "
                        f"{hi - lo:.3g} {ch.unit} against noise {noise:.3g} {ch.unit})")
    low_th, high_th, mid = lo + 0.25 * (hi - lo), lo + 0.75 * (hi - lo), 0.5 * (lo + hi)
    dt = float(np.median(np.diff(t)))
    times, sig = [], []
    state_high = v[0] > mid
    last_low = 0
    for i in range(1, v.size):
        if not state_high:
            if v[i] < low_th:
                last_low = i
            if v[i] > high_th:
                state_high = True
                j = last_low + int(np.argmax(v[last_low:i + 1] >= mid)) - 1
                j = max(j, 0)
                dv = v[j + 1] - v[j]
                frac = (mid - v[j]) / dv if dv > 0 else 0.5
                times.append(t[j] + frac * (t[j + 1] - t[j]))
                one_step = dv > 0.5 * (hi - lo)
                sig.append(dt / math.sqrt(12) if one_step else max(noise * dt / dv, 1e-7))
        elif v[i] < low_th:
            state_high = False
            last_low = i
    return Onsets(np.array(times), np.array(sig), f"{source}: analog {ch.name!r} rising edges",
                  {"channel": ch.name, "range": float(hi - lo), "noise": noise})


def visibility_onsets(data: MocapData, marker: str) -> Onsets:
    """Frames where an IR LED marker reappears. The switch happened between the last dark
    frame and this one: the estimate is half a frame earlier, σ = frame/√12."""
    name = data.resolve_marker(marker)
    vis = ~np.isnan(data.markers[name]).any(axis=1)
    k = np.nonzero(vis[1:] & ~vis[:-1])[0] + 1
    dt = 1.0 / data.rate_hz
    t = data.t_s[k] - 0.5 * dt
    return Onsets(t, np.full(t.size, dt / math.sqrt(12)),
                  f"{data.source}: marker {name!r} visibility", {"marker": name})


# -- pairing and the clock fit -----------------------------------------------------------------
@dataclass(frozen=True)
class ClockSync:
    offset_us: float  # DVS time at mocap time t_ref_s
    t_ref_s: float
    drift_ppm: float
    drift_fitted: bool
    sigma_offset_us: float
    sigma_drift_ppm: float
    n_matched: int
    n_dvs: int
    n_mocap: int
    residuals_us: list[float]
    dvs_source: str
    mocap_source: str
    roi: list[int] | None = None
    pairs: list[list[float]] = field(default_factory=list)  # [t_dvs_us, t_mocap_s]

    def to_dvs_us(self, t_mocap_s):
        t = np.asarray(t_mocap_s, np.float64)
        return self.offset_us + (1.0 + self.drift_ppm * 1e-6) * (t - self.t_ref_s) * 1e6

    def to_mocap_s(self, t_dvs_us):
        t = np.asarray(t_dvs_us, np.float64)
        return self.t_ref_s + (t - self.offset_us) * 1e-6 / (1.0 + self.drift_ppm * 1e-6)

    def sigma_us_at(self, t_mocap_s) -> np.ndarray:
        """1-σ of ``to_dvs_us`` at these mocap times (the unfitted drift's worst case counts)."""
        dt = np.asarray(t_mocap_s, np.float64) - self.t_ref_s
        sd = self.sigma_drift_ppm if self.drift_fitted else DRIFT_ASSUMED_PPM
        return np.sqrt(self.sigma_offset_us ** 2 + (dt * sd) ** 2)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["model"] = "t_dvs_us = offset_us + (1 + drift_ppm*1e-6) * (t_mocap_s - t_ref_s) * 1e6"
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ClockSync:
        names = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in names})

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.write_text(json.dumps({"format": "edge-ttc clock sync 1", **self.to_dict()},
                                   indent=2) + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> ClockSync:
        try:
            d = json.loads(Path(path).read_text())
            return cls.from_dict(d)
        except (OSError, ValueError, TypeError) as exc:
            raise SyncError(f"{path}: not a clock sync file: {exc}") from None


def _count_matches(d: np.ndarray, m_us: np.ndarray, offset: float, tol: float) -> int:
    mapped = m_us + offset
    j = np.clip(np.searchsorted(mapped, d), 1, mapped.size - 1) if mapped.size > 1 else None
    if j is None:
        return int(np.sum(np.abs(d - mapped[0]) <= tol))
    near = np.minimum(np.abs(d - mapped[j - 1]), np.abs(d - mapped[j]))
    return int(np.sum(near <= tol))


def match_onsets(dvs: Onsets, mocap: Onsets, tol_us: float = 2000.0, drift: str = "auto",
                 offset_hint_us: float | None = None, min_matches: int = 3) -> ClockSync:
    """Pair DVS onsets (µs) with mocap onsets (s) and fit the clock relation."""
    d, m = np.sort(dvs.t), np.sort(mocap.t)
    if d.size == 0:
        raise SyncError(f"no LED blink found in the events ({dvs.source})")
    if m.size == 0:
        raise SyncError(f"no blink found on the mocap side ({mocap.source})")
    m_us = m * 1e6
    offsets = (d[:, None] - m_us[None, :]).ravel()
    counts = np.array([_count_matches(d, m_us, o, tol_us) for o in offsets])
    best = counts.max()
    if best < min_matches:
        raise SyncError(f"only {best} blink(s) agree between the events ({d.size} onsets, "
                        f"{dvs.source}) and the mocap ({m.size} onsets, {mocap.source}) "
                        f"within {tol_us:.0f} µs; need {min_matches}")
    winners = np.sort(offsets[counts == best])
    clusters = np.split(winners, np.nonzero(np.diff(winners) > tol_us)[0] + 1)
    centres = [float(np.median(c)) for c in clusters]
    if len(centres) > 1:
        if offset_hint_us is None:
            listed = ", ".join(f"{c:.0f}" for c in centres)
            raise SyncError(f"ambiguous blink pairing: offsets {listed}"
                            f" µs each match {best} blinks (a regular blink pattern?); pass "
                            "--offset-hint-us or blink an irregular pattern")
        centres.sort(key=lambda c: abs(c - offset_hint_us))
    offset0 = centres[0]
    pairs = _pairs(d, m_us, offset0, tol_us)
    if len(pairs) < best:
        warnings.warn("some blinks matched ambiguously; kept the nearest", RigWarning,
                      stacklevel=2)
    sig_d = dvs.sigma[np.argsort(dvs.t, kind="stable")]
    sig_m = mocap.sigma[np.argsort(mocap.t, kind="stable")]
    i_d = np.array([p[0] for p in pairs])
    i_m = np.array([p[1] for p in pairs])
    pd_, pm = d[i_d], m[i_m]
    theory = np.sqrt(sig_d[i_d] ** 2 + (sig_m[i_m] * 1e6) ** 2)
    fit = _fit(pd_, pm, theory, drift)
    unmatched = (d.size - len(pairs), m.size - len(pairs))
    if any(unmatched):
        warnings.warn(f"{unmatched[0]} event blink(s) and {unmatched[1]} mocap blink(s) had no "
                      "partner (missed or spurious blinks)", RigWarning, stacklevel=2)
    return ClockSync(**fit, n_dvs=int(d.size), n_mocap=int(m.size),
                     dvs_source=dvs.source, mocap_source=mocap.source,
                     roi=dvs.detail.get("roi"))


def _pairs(d, m_us, offset, tol) -> list[tuple[int, int]]:
    """(index into d, index into m) of each DVS onset's nearest mocap onset within ``tol``."""
    mapped = m_us + offset
    out, used = [], set()
    for i, a in enumerate(d):
        j = int(np.argmin(np.abs(mapped - a)))
        if abs(mapped[j] - a) <= tol and j not in used:
            used.add(j)
            out.append((i, j))
    return out


def _fit(d: np.ndarray, m: np.ndarray, theory: np.ndarray, drift: str) -> dict:
    """Least squares d = a + b·(m − m̄)·1e6, dropping >5σ outliers once."""
    keep = np.ones(d.size, bool)
    for _ in range(2):
        t_ref = float(m[keep].mean())
        x = (m[keep] - t_ref) * 1e6
        span = float(m[keep].max() - m[keep].min())
        fit_drift = drift == "fit" or (drift == "auto" and keep.sum() >= 4
                                       and span >= DRIFT_MIN_SPAN_S)
        if fit_drift:
            b, a = np.polyfit(x, d[keep], 1)
        else:
            b, a = 1.0, float(np.mean(d[keep] - x))
        res_all = d - (a + b * (m - t_ref) * 1e6)
        dof = keep.sum() - (2 if fit_drift else 1)
        s_emp = math.sqrt(float(np.sum(res_all[keep] ** 2)) / dof) if dof > 0 else 0.0
        s = max(s_emp, float(np.sqrt(np.mean(theory[keep] ** 2))))
        new = np.abs(res_all) <= max(5 * s, 1.0)
        if new.sum() < 2 or np.array_equal(new, keep):
            break
        if not new.all():
            warnings.warn(f"dropped {int((~new).sum())} blink pair(s) off the clock fit by more "
                          f"than {5 * s:.0f} µs", RigWarning, stacklevel=3)
        keep = new
    n = int(keep.sum())
    sxx = float(np.sum(((m[keep] - t_ref)) ** 2))
    return {
        "offset_us": float(a), "t_ref_s": t_ref, "drift_ppm": float((b - 1.0) * 1e6),
        "drift_fitted": bool(fit_drift), "sigma_offset_us": s / math.sqrt(n),
        "sigma_drift_ppm": float(s / math.sqrt(sxx)) if fit_drift and sxx > 0 else 0.0,
        "n_matched": n, "residuals_us": [float(r) for r in res_all[keep]],
        "pairs": [[float(a_), float(b_)] for a_, b_ in zip(d[keep], m[keep], strict=True)],
    }


def mocap_onsets(data: MocapData, channel: str | None = None, marker: str | None = None
                 ) -> Onsets:
    """Blink onsets from the named analog channel, else the named IR marker's visibility, else
    the one analog channel whose name says IR, sync or LED."""
    if channel:
        return analog_onsets(data.channel(channel), data.source)
    if marker:
        return visibility_onsets(data, marker)
    guess = [n for n in data.analog if any(k in n.lower() for k in ("ir", "sync", "led"))]
    if len(guess) == 1:
        return analog_onsets(data.analog[guess[0]], data.source)
    raise SyncError(f"{data.source}: name the sync source: --sync-channel (analog channels: "
                    f"{', '.join(data.analog) or 'none'}) or --sync-marker (markers: "
                    f"{', '.join(data.markers) or 'none'})")


def synchronise(events: np.ndarray, width: int, height: int, data: MocapData,
                channel: str | None = None, marker: str | None = None,
                roi: tuple[int, int, int, int] | None = None, tol_us: float | None = None,
                drift: str = "auto", offset_hint_us: float | None = None,
                min_matches: int = 3, max_sigma_us: float = 300.0,
                events_source: str = "events") -> ClockSync:
    """The clock relation of one DVS recording and one mocap capture.

    Without ``roi`` every region with repeated ON bursts is a candidate (the LED board's LEDs
    are, too); the one whose onsets agree with the most mocap onsets wins.
    """
    mo = mocap_onsets(data, channel, marker)
    if tol_us is None:
        tol_us = max(2000.0, 3e6 / data.rate_hz) if marker and not channel else 2000.0
    if roi:
        regions = [tuple(roi)]
    else:
        # coarse bursts first: only regions that could pair get the precise treatment
        cands = candidate_regions(events, width, height)
        coarse = [(best_count(tc, mo.t, tol_us + 1000), r) for r, tc in cands]
        coarse = sorted([c for c in coarse if c[0] >= min_matches], key=lambda c: -c[0])
        regions = [r for _, r in coarse]
        if cands and not regions:
            raise SyncError(f"{events_source}: no LED blink train in the events matches "
                            f"{mo.source} ({mo.t.size} onsets): {len(cands)} blinking regions, "
                            f"none pairs {min_matches}+ blinks within {tol_us:.0f} µs")
    if not regions:
        raise SyncError(f"{events_source}: no LED blink found: no region has 3 or more ON bursts "
                        "of 4+ pixels; is the sync LED in view? (or pass --led-roi X0,Y0,X1,Y1)")
    best, best_key, errors = None, None, []
    on_events = events[events["p"] == 1]
    for k, r in enumerate(regions):
        if best_key is not None and roi is None and best_key[0] >= coarse[k][0]:
            break  # no region left can pair more blinks
        on = region_onsets(on_events, r)
        if on.t.size == 0:
            errors.append(f"{r}: no bursts")
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RigWarning)
                cs = match_onsets(on, mo, tol_us, drift, offset_hint_us, min_matches)
        except SyncError as exc:
            errors.append(str(exc))
            continue
        key = (cs.n_matched, -cs.sigma_offset_us)
        if best_key is None or key > best_key:
            best, best_key = (on, cs), key
    if best is None:
        detail = errors[0] if len(errors) == 1 else f"{len(regions)} candidate regions, none agree"
        raise SyncError(f"{events_source}: no LED blink train in the events matches {mo.source} "
                        f"({mo.t.size} onsets): {detail}")
    on, _ = best
    cs = match_onsets(on, mo, tol_us, drift, offset_hint_us, min_matches)  # warnings shown once
    cs = ClockSync(**{**asdict(cs), "dvs_source": f"{events_source}: {on.source}"})
    if cs.sigma_offset_us > max_sigma_us:
        raise SyncError(f"clock offset uncertainty {cs.sigma_offset_us:.0f} µs exceeds "
                        f"{max_sigma_us:.0f} µs ({cs.n_matched} blinks, {mo.source}); labels "
                        "would shift by that much: use the analog IR channel, more blinks, or "
                        "raise --max-sync-sigma-us knowingly")
    return cs
