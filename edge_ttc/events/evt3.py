"""Prophesee RAW EVT 3.0 decoding, streaming (numba).

EVT 3.0 is a stream of 16-bit little-endian words; the top 4 bits give the type. The decoder is
a state machine (current y, vector base x and polarity, time) so a multi-word event may straddle
any chunk boundary. Semantics follow OpenEB (Prophesee's reference decoder):

- TIME_HIGH (0x8) sets bits 23..12 of the time; TIME_LOW (0x6) *replaces* bits 11..0. A
  TIME_LOW smaller than the previous one is a small step back in time (real sensors do this),
  not a wrap.
- The 24-bit time wraps: a TIME_HIGH that drops by half the range or more adds 2**24 µs.
- Words before the first TIME_HIGH carry no usable time and are dropped (and counted).
- ADDR_Y (0x0) sets y; ADDR_X (0x2) emits one event; VECT_BASE_X (0x3) sets x and polarity for
  VECT_12 (0x4) / VECT_8 (0x5), whose set bits emit events at base+i; each advances the base by
  12 / 8.
- EXT_TRIGGER (0xA) goes to the trigger output; OTHERS (0xE, e.g. ERC counters, IMU) and the
  CONTINUED_4/12 words (0x7, 0xF) that follow them are skipped; any other type is corrupt,
  skipped and counted. Events outside the sensor geometry are dropped and counted.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from edge_ttc.events.dtype import put_event

# state slots (int64 array carried between chunks)
S_HAS_TIME, S_TIME_HIGH, S_TIME_BASE, S_TIME_LOW, S_Y, S_BASE_X, S_POL, S_WIDTH, S_HEIGHT = range(9)
STATE_SIZE = 9

# counter slots
C_OUT_OF_GEOMETRY, C_CORRUPT, C_BEFORE_TIME, C_WRAPS, C_SKIPPED = range(5)
COUNTER_NAMES = ("out_of_geometry", "corrupt_words", "words_before_time_high", "time_wraps",
                 "skipped_words")

MAX_EVENTS_PER_WORD = 12
TIME_HIGH_WRAP_DROP = 2048  # half of the 12-bit TIME_HIGH range


def new_state(width: int, height: int) -> np.ndarray:
    state = np.zeros(STATE_SIZE, dtype=np.int64)
    state[S_WIDTH] = width
    state[S_HEIGHT] = height
    return state


@nb.njit(cache=True, nogil=True, inline="always")
def _vector(mask, out, n_out, t, base_x, y, pol, width, y_ok):
    """The events of a VECT_12/VECT_8 mask (bit k: an event at x = base_x + k), those outside
    the geometry dropped. Returns (n_out, dropped)."""
    dropped = 0
    bx = base_x
    while mask:
        if mask & 1:
            if bx < width and y_ok:
                put_event(out, n_out, t, bx, y, pol)
                n_out += 1
            else:
                dropped += 1
        mask >>= 1
        bx += 1
    return n_out, dropped


@nb.njit(cache=True, nogil=True)
def _run_checked(words, i, end, out, n_out, t_high, time_low, y, base_x, pol, width, height):
    """``_run`` with every ADDR_X event tested against the geometry (dropped and counted)."""
    dropped = 0
    y_ok = y < height
    t = t_high + time_low
    while i < end:
        w = np.int64(words[np.uint64(i)])
        kind = w >> 12
        if kind & 0xD == 0:  # ADDR_Y (0x0) or ADDR_X (0x2), most words: without a branch
            v = w & 0x7FF
            is_x = kind >> 1
            y = y if is_x else v
            y_ok = y < height
            # The record is written either way (the room is there); only an event counts.
            put_event(out, n_out, t, v, y, (w >> 11) & 1)
            ok = is_x & (v < width) & y_ok
            n_out += ok
            dropped += is_x - ok
        elif kind == 0x4 or kind == 0x5:  # VECT_12 / VECT_8: bit k is an event at base + k
            nbits = 12 if kind == 0x4 else 8
            n_out, lost = _vector(w & ((1 << nbits) - 1), out, n_out, t, base_x, y, pol, width,
                                  y < height)
            dropped += lost
            base_x += nbits
        elif kind == 0x6:  # TIME_LOW
            time_low = w & 0xFFF
            t = t_high + time_low
        elif kind == 0x3:  # VECT_BASE_X
            base_x = w & 0x7FF
            pol = (w >> 11) & 1
        else:
            break
        i += 1
    return i, n_out, time_low, y, base_x, pol, dropped


@nb.njit(cache=True, nogil=True)
def _run(words, i, end, out, n_out, t_high, time_low, y, base_x, pol, width, height):
    """The words that fill a TIME_HIGH period (ADDR_Y, ADDR_X, VECT_BASE_X, VECT_12/8,
    TIME_LOW) from ``i`` until a word of another type or ``end``, in a loop with nothing else
    in it: the loop over every type kept its state on the stack. ``t_high`` = time base +
    TIME_HIGH << 12. Returns (next word, n_out, time_low, y, base_x, pol, dropped).

    ADDR_X events are not tested against the geometry one by one: the run keeps the largest
    x and y it met, and only a run where one is outside is decoded again by ``_run_checked``
    (as EVT 2.0's ``_cd_run`` does; the per-event test was a third of the loop's work). Vector
    events keep their own test: they are few per word and the mask loop branches anyway."""
    i0, n0, time_low0, y0, base_x0, pol0 = i, n_out, time_low, y, base_x, pol
    dropped = 0
    mx = np.int64(0)  # largest x and y of the run's ADDR_X events
    my = np.int64(0)
    t = t_high + time_low
    while i < end:
        w = np.int64(words[np.uint64(i)])
        kind = w >> 12
        if kind & 0xD == 0:  # ADDR_Y (0x0) or ADDR_X (0x2), most words: without a branch
            v = w & 0x7FF
            is_x = kind >> 1
            y = y if is_x else v
            # The record is written either way (the room is there); only an event counts.
            put_event(out, n_out, t, v, y, (w >> 11) & 1)
            n_out += is_x
            mx = max(mx, v * is_x)
            my = max(my, y * is_x)
        elif kind == 0x4 or kind == 0x5:  # VECT_12 / VECT_8: bit k is an event at base + k
            nbits = 12 if kind == 0x4 else 8
            n_out, lost = _vector(w & ((1 << nbits) - 1), out, n_out, t, base_x, y, pol, width,
                                  y < height)
            dropped += lost
            base_x += nbits
        elif kind == 0x6:  # TIME_LOW
            time_low = w & 0xFFF
            t = t_high + time_low
        elif kind == 0x3:  # VECT_BASE_X
            base_x = w & 0x7FF
            pol = (w >> 11) & 1
        else:
            break
        i += 1
    if mx < width and my < height:
        return i, n_out, time_low, y, base_x, pol, dropped
    return _run_checked(words, i0, end, out, n0, t_high, time_low0, y0, base_x0, pol0, width,
                        height)


@nb.njit(cache=True, nogil=True)
def decode_words(words, start, out, n_out, trig, n_trig, state, counters):
    """Decode ``words[start:]`` into the output columns from index ``n_out`` on.

    Stops early, before a word, when the event output could overflow (fewer than 12 free slots)
    or the trigger output is full. Returns ``(next_word, n_out, n_trig)``; the caller resumes at
    ``next_word`` with more room. ``state`` and ``counters`` are updated in place.
    """
    cap = out.shape[0]
    trig_cap = trig.shape[0]
    has_time = state[S_HAS_TIME]
    time_high = state[S_TIME_HIGH]
    time_base = state[S_TIME_BASE]
    time_low = state[S_TIME_LOW]
    y = state[S_Y]
    base_x = state[S_BASE_X]
    pol = state[S_POL]
    width = state[S_WIDTH]
    height = state[S_HEIGHT]
    i = start
    n = words.shape[0]
    dropped = 0
    if has_time == 0:  # no usable time before the first TIME_HIGH
        while i < n and (words[i] >> 12) != 0x8:
            counters[C_BEFORE_TIME] += 1
            i += 1
    while i < n:
        # Words that surely fit the outputs are decoded without a capacity check each.
        m = min(n - i, (cap - n_out) // MAX_EVENTS_PER_WORD, trig_cap - n_trig)
        if m <= 0:
            break
        end = i + m
        while i < end:
            w = np.int64(words[i])
            kind = w >> 12
            if kind <= 0x6 and kind != 0x1:
                i, n_out, time_low, y, base_x, pol, lost = _run(
                    words, i, end, out, n_out, time_base + (time_high << 12), time_low, y,
                    base_x, pol, width, height)
                dropped += lost
                continue
            i += 1
            if kind == 0x8:  # TIME_HIGH
                high = w & 0xFFF
                if has_time == 1 and time_high - high >= TIME_HIGH_WRAP_DROP:
                    time_base += 1 << 24
                    counters[C_WRAPS] += 1
                has_time = 1
                time_high = high
            elif kind == 0xA:  # EXT_TRIGGER
                g = trig[n_trig]
                g.t = time_base + (time_high << 12) + time_low
                g.value = w & 1
                g.id = (w >> 8) & 0xF
                n_trig += 1
            elif kind == 0xE or kind == 0x7 or kind == 0xF:
                counters[C_SKIPPED] += 1
            else:
                counters[C_CORRUPT] += 1
    counters[C_OUT_OF_GEOMETRY] += dropped
    state[S_HAS_TIME] = has_time
    state[S_TIME_HIGH] = time_high
    state[S_TIME_BASE] = time_base
    state[S_TIME_LOW] = time_low
    state[S_Y] = y
    state[S_BASE_X] = base_x
    state[S_POL] = pol
    return i, n_out, n_trig
