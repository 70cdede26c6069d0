"""Prophesee RAW EVT 2.0 decoding, streaming (numba).

32-bit little-endian words, type in the top 4 bits (OpenEB semantics):

- CD_OFF (0x0) / CD_ON (0x1): y bits 0..10, x bits 11..21, the low 6 bits of time in 22..27;
- TIME_HIGH (0x8): bits 0..27 are time >> 6. Time is 34 bits; a TIME_HIGH that drops by half
  the range or more is a wrap and adds 2**34 µs; one that rises by more than half the range is
  a step back across the wrap (``time_steps_back``, as in ``evt3``);
- EXT_TRIGGER (0xA): value bit 0, channel id bits 8..12, low time bits 22..27;
- IMU (0xD), OTHERS (0xE), CONTINUED (0xF) are skipped; other types are corrupt (skipped, counted).

Words before the first TIME_HIGH are dropped and counted; events outside the geometry too.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from edge_ttc.events.dtype import put_event

S_HAS_TIME, S_TIME_HIGH, S_TIME_BASE, S_WIDTH, S_HEIGHT = range(5)
STATE_SIZE = 5

TIME_HIGH_WRAP_DROP = 1 << 27  # half of the 28-bit TIME_HIGH range


def new_state(width: int, height: int) -> np.ndarray:
    state = np.zeros(STATE_SIZE, dtype=np.int64)
    state[S_WIDTH] = width
    state[S_HEIGHT] = height
    return state


@nb.njit(cache=True, nogil=True)
def _cd_run(words, i, end, out, n_out, hi, width, height):
    """CD words from ``i`` until the first other word (or ``end``), in a loop with nothing else
    in it: the loop over every word type kept its bounds on the stack.
    Returns (next word, n_out, events outside the geometry).

    Every event is written and the run's largest x and y are kept; only a run that turns out
    to hold an event outside the geometry is decoded again with a test per event. A branch
    per event that keeps or drops it costs twice the whole loop (501 vs 746 Mev/s): the
    output index advances conditionally, so each store needs its address computed."""
    start, n_start = i, n_out
    mx = np.int64(0)
    my = np.int64(0)
    while i < end:
        w = np.int64(words[np.uint64(i)])
        kind = w >> 28
        if kind > 0x1:
            break
        i += 1
        x = (w >> 11) & 0x7FF
        y = w & 0x7FF
        mx = max(mx, x)
        my = max(my, y)
        put_event(out, n_out, hi + ((w >> 22) & 0x3F), x, y, kind)
        n_out += 1
    if mx < width and my < height:
        return i, n_out, 0
    return _cd_run_checked(words, start, end, out, n_start, hi, width, height)


@nb.njit(cache=True, nogil=True)
def _cd_run_checked(words, i, end, out, n_out, hi, width, height):
    """``_cd_run`` with events outside the geometry dropped and counted."""
    bad = 0
    while i < end:
        w = np.int64(words[np.uint64(i)])
        kind = w >> 28
        if kind > 0x1:
            break
        i += 1
        x = (w >> 11) & 0x7FF
        y = w & 0x7FF
        if x < width and y < height:
            put_event(out, n_out, hi + ((w >> 22) & 0x3F), x, y, kind)
            n_out += 1
        else:
            bad += 1
    return i, n_out, bad


@nb.njit(cache=True, nogil=True)
def decode_words(words, start, out, n_out, trig, n_trig, state, counters):
    """Same contract as ``evt3.decode_words`` (one event per word at most)."""
    cap = out.shape[0]
    trig_cap = trig.shape[0]
    has_time = state[S_HAS_TIME]
    time_high = state[S_TIME_HIGH]
    time_base = state[S_TIME_BASE]
    width = state[S_WIDTH]
    height = state[S_HEIGHT]
    hi = time_base + (time_high << 6)
    i = start
    n = words.shape[0]
    if has_time == 0:  # no usable time before the first TIME_HIGH
        while i < n and (words[i] >> 28) != 0x8:
            counters[2] += 1
            i += 1
    while i < n:
        # Words that surely fit the outputs are decoded without a capacity check each.
        m = min(n - i, cap - n_out, trig_cap - n_trig)
        if m <= 0:
            break
        end = i + m
        while i < end:
            w = np.int64(words[i])
            kind = w >> 28
            if kind <= 0x1:
                i, n_out, bad = _cd_run(words, i, end, out, n_out, hi, width, height)
                counters[0] += bad
                continue
            i += 1
            if kind == 0x8:
                high = w & 0xFFFFFFF
                if has_time == 1 and time_high - high >= TIME_HIGH_WRAP_DROP:
                    time_base += 1 << 34
                    counters[3] += 1
                elif has_time == 1 and high - time_high > TIME_HIGH_WRAP_DROP:
                    time_base -= 1 << 34  # a step back across the wrap (see evt3)
                    counters[5] += 1
                has_time = 1
                time_high = high
                hi = time_base + (time_high << 6)
            elif kind == 0xA:
                g = trig[n_trig]
                g.t = hi + ((w >> 22) & 0x3F)
                g.value = w & 1
                g.id = (w >> 8) & 0x1F
                n_trig += 1
            elif kind >= 0xD:
                counters[4] += 1
            else:
                counters[1] += 1
    state[S_HAS_TIME] = has_time
    state[S_TIME_HIGH] = time_high
    state[S_TIME_BASE] = time_base
    return i, n_out, n_trig
