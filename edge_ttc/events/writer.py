"""Writing Prophesee RAW files (EVT 3.0, EVT 2.0 and EVT 2.1) that Prophesee's tools and
third-party decoders read: a modern ``%`` header (``% format``, ``% geometry``, ``% end``) and a
body in the exact word layout the decoders in this package read.

EVT 3.0 packs events that share a timestamp, row and polarity into vector words where that
saves space (a VECT_BASE_X plus one VECT_12 per 12 columns, instead of one ADDR_X per event);
EVT 2.1 packs them, as the sensor does, into one word per 32-column block (x aligned on 32).
Both keep the input order, so a round trip returns the very same array.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path

import numba as nb
import numpy as np

from edge_ttc import __version__, atomic
from edge_ttc.errors import EventFormatError
from edge_ttc.events.dtype import EVENT_DTYPE, TRIGGER_DTYPE

CHUNK_EVENTS = 1 << 20  # encode this many events per kernel call: bounded memory for any size

# Time gaps are bridged with intermediate TIME_HIGH words so a decoder can count wraps. OpenEB
# detects a 24-bit wrap only on a drop of nearly the whole range (within 10 units), so steps must
# stay below that; 8 units (32.8 ms) also satisfies the "drop of half the range" rule.
EVT3_FILL_STEP = 8
EVT2_FILL_STEP = 1 << 26  # TIME_HIGH units (64 µs): a quarter of the 28-bit range
MAX_START_US = 1 << 30  # first timestamps past this need too many leading TIME_HIGH words


# format: (name in "% format", "% evt" version, word dtype)
_FORMATS = {
    "evt3": ("EVT3", "3.0", np.uint16),
    "evt2": ("EVT2", "2.0", np.uint32),
    "evt21": ("EVT21", "2.1", np.uint64),
}


def _header(fmt: str, width: int, height: int) -> bytes:
    date = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S")
    name, version, _ = _FORMATS[fmt]
    lines = [
        f"% date {date}",
        f"% evt {version}",
        f"% format {name};height={height};width={width}",
        f"% geometry {width}x{height}",
        f"% generator edge-ttc {__version__}",
    ]
    if fmt == "evt21":
        lines.append("% endianness little")  # as OpenEB writes it; the default order
    lines.append("% end")
    return ("\n".join(lines) + "\n").encode("ascii")


@nb.njit(cache=True, nogil=True)
def _evt3_time(out, n, t, state):
    """Emit TIME_HIGH (bridging gaps) and TIME_LOW words so the decoder's time becomes ``t``."""
    high = t >> 12
    low = t & 0xFFF
    cur_high = state[0]
    if high != cur_high:
        # A first time past the 24-bit range is reached by counting wraps up from zero.
        h = (0 if high >= 4096 else high) if cur_high < 0 else cur_high + EVT3_FILL_STEP
        while h < high:
            out[n] = 0x8000 | (h & 0xFFF)
            n += 1
            h += EVT3_FILL_STEP
        out[n] = 0x8000 | (high & 0xFFF)
        n += 1
        state[0] = high
        state[1] = -1
    if low != state[1]:
        out[n] = 0x6000 | low
        n += 1
        state[1] = low
    return n


@nb.njit(cache=True, nogil=True)
def _evt3_run_end(t, x, y, p, i, n_ev, window_start):
    """End of the events from ``i`` on that fit a 12-wide vector window at ``window_start``.

    They must share t, y, p with event ``i`` and have strictly increasing x inside the window.
    """
    j = i
    last_x = window_start - 1
    while j < n_ev and t[j] == t[i] and y[j] == y[i] and p[j] == p[i]:
        xj = np.int64(x[j])
        if xj <= last_x or xj >= window_start + 12:
            break
        last_x = xj
        j += 1
    return j


@nb.njit(cache=True, nogil=True)
def _encode_evt3(t, x, y, p, tt, tv, tid, out, state):
    """Encode events and triggers (both sorted by t, merged by time) into 16-bit words."""
    n = 0
    i = 0
    k = 0
    n_ev = t.shape[0]
    n_tr = tt.shape[0]
    while i < n_ev or k < n_tr:
        if k < n_tr and (i >= n_ev or tt[k] <= t[i]):
            n = _evt3_time(out, n, tt[k], state)
            out[n] = 0xA000 | (np.int64(tid[k]) << 8) | tv[k]
            n += 1
            k += 1
            continue
        n = _evt3_time(out, n, t[i], state)
        if y[i] != state[2]:
            out[n] = np.int64(y[i])
            n += 1
            state[2] = y[i]
        j = _evt3_run_end(t, x, y, p, i, n_ev, np.int64(x[i]))
        if j - i < 3:
            out[n] = 0x2000 | (np.int64(p[i]) << 11) | x[i]
            n += 1
            i += 1
            continue
        base = np.int64(x[i])
        out[n] = 0x3000 | (np.int64(p[i]) << 11) | base
        n += 1
        while j > i:
            mask = 0
            for m in range(i, j):
                mask |= 1 << (np.int64(x[m]) - base)
            out[n] = 0x4000 | mask
            n += 1
            i = j
            base += 12
            if i < n_ev and t[i] == t[i - 1] and y[i] == y[i - 1] and p[i] == p[i - 1]:
                j = _evt3_run_end(t, x, y, p, i, n_ev, base)
    return n


@nb.njit(cache=True, nogil=True)
def _evt2_time(out, n, t, state):
    high = t >> 6
    cur = state[0]
    if high != cur:
        h = (0 if high >= (1 << 28) else high) if cur < 0 else cur + EVT2_FILL_STEP
        while h < high:
            out[n] = 0x80000000 | (h & 0xFFFFFFF)
            n += 1
            h += EVT2_FILL_STEP
        out[n] = 0x80000000 | (high & 0xFFFFFFF)
        n += 1
        state[0] = high
    return n


@nb.njit(cache=True, nogil=True)
def _encode_evt2(t, x, y, p, tt, tv, tid, out, state):
    n = 0
    i = 0
    k = 0
    n_ev = t.shape[0]
    n_tr = tt.shape[0]
    while i < n_ev or k < n_tr:
        if k < n_tr and (i >= n_ev or tt[k] <= t[i]):
            n = _evt2_time(out, n, tt[k], state)
            out[n] = (0xA << 28) | ((tt[k] & 0x3F) << 22) | (np.int64(tid[k]) << 8) | tv[k]
            n += 1
            k += 1
            continue
        n = _evt2_time(out, n, t[i], state)
        out[n] = (np.int64(p[i]) << 28) | ((t[i] & 0x3F) << 22) | (np.int64(x[i]) << 11) | y[i]
        n += 1
        i += 1
    return n


EVT21_TIME_HIGH = np.int64(0x8) << 60
EVT21_TRIGGER = np.int64(0xA) << 60


@nb.njit(cache=True, nogil=True)
def _evt21_time(out, n, t, state):
    high = t >> 6
    cur = state[0]
    if high != cur:
        h = (0 if high >= (1 << 28) else high) if cur < 0 else cur + EVT2_FILL_STEP
        while h < high:
            out[n] = EVT21_TIME_HIGH | ((h & 0xFFFFFFF) << 32)
            n += 1
            h += EVT2_FILL_STEP
        out[n] = EVT21_TIME_HIGH | ((high & 0xFFFFFFF) << 32)
        n += 1
        state[0] = high
    return n


@nb.njit(cache=True, nogil=True)
def _encode_evt21(t, x, y, p, tt, tv, tid, out, state):
    """Events and triggers (both sorted by t, merged by time) into 64-bit words: the events
    from ``i`` on that share t, y, p and the 32-column block of event ``i``, with x increasing,
    go into one CD word."""
    n = 0
    i = 0
    k = 0
    n_ev = t.shape[0]
    n_tr = tt.shape[0]
    while i < n_ev or k < n_tr:
        if k < n_tr and (i >= n_ev or tt[k] <= t[i]):
            n = _evt21_time(out, n, tt[k], state)
            out[n] = (EVT21_TRIGGER | ((tt[k] & 0x3F) << 54) | (np.int64(tid[k]) << 40)
                      | (np.int64(tv[k]) << 32))
            n += 1
            k += 1
            continue
        n = _evt21_time(out, n, t[i], state)
        base = np.int64(x[i]) & ~31
        mask = np.int64(0)
        last_x = np.int64(-1)
        j = i
        while (j < n_ev and t[j] == t[i] and y[j] == y[i] and p[j] == p[i]
               and np.int64(x[j]) > last_x and np.int64(x[j]) < base + 32):
            last_x = np.int64(x[j])
            mask |= np.int64(1) << (last_x - base)
            j += 1
        out[n] = ((np.int64(p[i]) << 60) | ((t[i] & 0x3F) << 54) | (base << 43)
                  | (np.int64(y[i]) << 32) | mask)
        n += 1
        i = j
    return n


def _validate(events: np.ndarray, triggers: np.ndarray, width: int, height: int, fmt: str):
    if events.dtype != EVENT_DTYPE:
        raise EventFormatError(f"events must have EVENT_DTYPE, got {events.dtype}")
    if fmt not in _FORMATS:
        raise EventFormatError(f"cannot write format {fmt!r}: choose one of {', '.join(_FORMATS)}")
    if not (0 < width <= 2048 and 0 < height <= 2048):
        raise EventFormatError(f"geometry {width}x{height} does not fit 11-bit RAW addresses")
    for name, arr in (("events", events), ("triggers", triggers)):
        if arr.size == 0:
            continue
        ts = arr["t"]
        if ts[0] < 0:
            raise EventFormatError(f"{name} have negative timestamps")
        if ts[0] >= MAX_START_US:
            raise EventFormatError(
                f"{name} start at t={int(ts[0])} µs, past {MAX_START_US} µs: subtract a time offset"
            )
        if np.any(np.diff(ts) < 0):
            raise EventFormatError(f"{name} must be sorted by t")
    if events.size and (events["x"].max() >= width or events["y"].max() >= height):
        raise EventFormatError(f"events lie outside the {width}x{height} geometry")
    if events.size and events["p"].max() > 1:
        raise EventFormatError("polarity must be 0 or 1")


def write_events(
    path: str | os.PathLike,
    events: np.ndarray,
    width: int,
    height: int,
    format: str = "evt3",
    triggers: np.ndarray | None = None,
) -> Path:
    """Write ``events`` (``EVENT_DTYPE``, sorted by t) as a Prophesee RAW file; returns the path.

    ``triggers`` (``TRIGGER_DTYPE``, sorted by t) are interleaved as EXT_TRIGGER words.
    The file is written to a temporary name and renamed, so a failure never leaves half a file.
    """
    triggers = np.empty(0, TRIGGER_DTYPE) if triggers is None else triggers
    _validate(events, triggers, width, height, format)
    path = Path(path)
    encode = {"evt3": _encode_evt3, "evt2": _encode_evt2, "evt21": _encode_evt21}[format]
    word = _FORMATS[format][2]
    state = np.array([-1, -1, -1], dtype=np.int64)  # time high, time low, y
    with atomic.replacing(path) as tmp, tmp.open("wb") as f:
        f.write(_header(format, width, height))
        for ev, tr in _chunks(events, triggers):
            span_words = _fill_words(format, ev, tr, state)
            out = np.empty(4 * (ev.size + tr.size) + span_words + 16, dtype=word)
            n = encode(ev["t"], ev["x"], ev["y"], ev["p"],
                       tr["t"], tr["value"], tr["id"], out, state)
            out[:n].tofile(f)
    return path


def _fill_words(fmt: str, ev: np.ndarray, tr: np.ndarray, state: np.ndarray) -> int:
    """Upper bound on the gap-bridging TIME_HIGH words a chunk needs."""
    ts = [a["t"] for a in (ev, tr) if a.size]
    if not ts:
        return 0
    t_max = max(int(a[-1]) for a in ts)
    t_min = min(int(a[0]) for a in ts)
    unit, step = (4096, EVT3_FILL_STEP) if fmt == "evt3" else (64, EVT2_FILL_STEP)  # 2.0, 2.1
    start = state[0] if state[0] >= 0 else 0
    return (max(t_max // unit - start, 0) + (t_max - t_min) // unit) // step + 2


def _chunks(events: np.ndarray, triggers: np.ndarray):
    """Pieces of (events, triggers) in time order, each of bounded size."""
    if events.size == 0:
        yield events, triggers
        return
    bounds = [*range(0, events.size, CHUNK_EVENTS), events.size]
    t_cut = [events["t"][b] for b in bounds[1:-1]]
    tr_bounds = [0, *np.searchsorted(triggers["t"], t_cut, side="left").tolist(), triggers.size]
    for c in range(len(bounds) - 1):
        yield (events[bounds[c] : bounds[c + 1]],
               triggers[tr_bounds[c] : tr_bounds[c + 1]])
