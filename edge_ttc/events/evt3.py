"""Prophesee RAW EVT 3.0 decoding, streaming (numba).

EVT 3.0 is a stream of 16-bit little-endian words; the top 4 bits give the type. The decoder is
a state machine (current y, vector base x and polarity, time) so a multi-word event may straddle
any chunk boundary. Semantics follow OpenEB (Prophesee's reference decoder):

- TIME_HIGH (0x8) sets bits 23..12 of the time; TIME_LOW (0x6) *replaces* bits 11..0. A
  TIME_LOW smaller than the previous one is a small step back in time (real sensors do this),
  not a wrap.
- The 24-bit time wraps: a TIME_HIGH that drops by half the range or more adds 2**24 µs.
  One that *rises* by more than half the range is read the same way round, as a step back
  across the wrap (counted, ``time_steps_back``): OpenEB takes it as a 8-16 s jump forward,
  so one corrupt TIME_HIGH (0x8FFF) and the true one after it moved the clock 16.8 s on for
  good; read modulo the range, a corrupt word and its successor add up to no jump at all.
  (The writer bridges gaps in steps of 8, far below half the range.) Times may go below 0
  for the words after a corrupt one at the very start of a stream.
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
from numba.cpython.unsafe.numbers import trailing_zeros

from edge_ttc.events.dtype import put_event

# state slots (int64 array carried between chunks)
S_HAS_TIME, S_TIME_HIGH, S_TIME_BASE, S_TIME_LOW, S_Y, S_BASE_X, S_POL, S_WIDTH, S_HEIGHT = range(9)
STATE_SIZE = 9

# counter slots
C_OUT_OF_GEOMETRY, C_CORRUPT, C_BEFORE_TIME, C_WRAPS, C_SKIPPED, C_BACK = range(6)
COUNTER_NAMES = ("out_of_geometry", "corrupt_words", "words_before_time_high", "time_wraps",
                 "skipped_words", "time_steps_back")

MAX_EVENTS_PER_WORD = 12
TIME_HIGH_WRAP_DROP = 2048  # half of the 12-bit TIME_HIGH range
# Bit k set for type k: CONTINUED_4 (0x7), OTHERS (0xE) and CONTINUED_12 (0xF), which a
# camera's ERC and monitoring interleave with the events.
SKIPPED_KINDS = (1 << 0x7) | (1 << 0xE) | (1 << 0xF)


def new_state(width: int, height: int) -> np.ndarray:
    state = np.zeros(STATE_SIZE, dtype=np.int64)
    state[S_WIDTH] = width
    state[S_HEIGHT] = height
    return state


@nb.njit(cache=True, nogil=True, inline="always")
def _vector(mask, out, n_out, t, x, y, pol, width, y_ok):
    """The events of a VECT_12/VECT_8 mask (bit k: an event at x + k), taken lowest set bit
    first (one iteration per event, not per bit), those outside the geometry dropped.
    Returns (n_out, dropped)."""
    dropped = 0
    while mask:
        k = trailing_zeros(mask)
        mask &= mask - 1
        put_event(out, n_out, t, x + k, y, pol)
        ok = (x + k < width) & y_ok
        n_out += ok
        dropped += 1 - ok
    return n_out, dropped


@nb.njit(cache=True, nogil=True)
def max_events(words) -> int:
    """How many events ``words`` can hold at most (ADDR_X words and the set bits of vector
    masks): the output is allocated once at that size."""
    total = 0
    for i in range(words.shape[0]):
        w = np.int64(words[i])
        kind = w >> 12
        total += kind == 0x2
        if kind == 0x4 or kind == 0x5:
            m = w & (0xFFF if kind == 0x4 else 0xFF)
            while m:  # popcount
                m &= m - 1
                total += 1
    return total


@nb.njit(cache=True, nogil=True, inline="always")
def _run(words, i, end, out, n_out, state, counters, checked):
    """Decode from ``i`` until ``end`` or the first word of a type the loop does not take
    (EXT_TRIGGER, corrupt), which is left for the caller. Returns ``(next word, n_out, ok)``.

    A loop apart from the rare types, with the state in locals, so that what it carries stays
    in registers (with the trigger and corrupt-word code in the loop the compiler kept the time
    and the word pointer on the stack). ADDR_Y and ADDR_X, most of the words, take one path
    without a branch between them (they follow each other without a pattern).

    ``checked=False``: ADDR_X events are not tested against the geometry one by one; the run
    keeps the largest x and y it wrote and returns ``ok=False``, having stored nothing, when
    one is outside: the caller decodes the run again with ``checked=True``, which drops and
    counts them. The test per event was a third of the loop's work."""
    width = state[S_WIDTH]
    height = state[S_HEIGHT]
    time_high = state[S_TIME_HIGH]
    t_high = state[S_TIME_BASE] + (time_high << 12)
    time_low = state[S_TIME_LOW]
    y = state[S_Y]
    t = t_high + time_low
    mx = np.int64(0)
    my = np.int64(0)
    dropped = 0
    skipped = 0
    wraps = 0
    back = 0
    while i < end:
        w = np.int64(words[np.uint64(i)])
        kind = w >> 12
        if kind & 0xD == 0:  # ADDR_Y (0x0) or ADDR_X (0x2)
            v = w & 0x7FF
            is_x = kind >> 1
            y = y if is_x else v
            # The record is written either way (the room is there); only an event counts.
            put_event(out, n_out, t, v, y, (w >> 11) & 1)
            if checked:
                ok = is_x & (v < width) & (y < height)
                n_out += ok
                dropped += is_x - ok
            else:
                n_out += is_x
                mx = max(mx, v * is_x)
                my = max(my, y * is_x)
        elif kind == 0x6:  # TIME_LOW
            time_low = w & 0xFFF
            t = t_high + time_low
        elif kind == 0x8:  # TIME_HIGH
            high = w & 0xFFF
            if time_high - high >= TIME_HIGH_WRAP_DROP:
                t_high += 1 << 24
                wraps += 1
            elif high - time_high > TIME_HIGH_WRAP_DROP:  # a step back across the wrap
                t_high -= 1 << 24
                back += 1
            t_high += (high - time_high) << 12
            time_high = high
            t = t_high + time_low
        elif kind == 0x4 or kind == 0x5:  # VECT_12 / VECT_8: bit k is an event at base + k
            nbits = 12 if kind == 0x4 else 8
            base_x = state[S_BASE_X]
            n_out, lost = _vector(w & ((1 << nbits) - 1), out, n_out, t, base_x, y,
                                  state[S_POL], width, y < height)
            dropped += lost
            state[S_BASE_X] = base_x + nbits
        elif kind == 0x3:  # VECT_BASE_X
            state[S_BASE_X] = w & 0x7FF
            state[S_POL] = (w >> 11) & 1
        elif (SKIPPED_KINDS >> kind) & 1:
            skipped += 1
        else:
            break
        i += 1
    if not checked and (mx >= width or my >= height):
        return i, n_out, False
    state[S_TIME_HIGH] = time_high
    state[S_TIME_BASE] = t_high - (time_high << 12)
    state[S_TIME_LOW] = time_low
    state[S_Y] = y
    counters[C_OUT_OF_GEOMETRY] += dropped
    counters[C_SKIPPED] += skipped
    counters[C_WRAPS] += wraps
    counters[C_BACK] += back
    return i, n_out, True


@nb.njit(cache=True, nogil=True)
def _run_fast(words, i, end, out, n_out, state, counters):
    return _run(words, i, end, out, n_out, state, counters, False)


@nb.njit(cache=True, nogil=True)
def _run_checked(words, i, end, out, n_out, state, counters):
    return _run(words, i, end, out, n_out, state, counters, True)


@nb.njit(cache=True, nogil=True)
def decode_words(words, start, out, n_out, trig, n_trig, state, counters):
    """Decode ``words[start:]`` into the output columns from index ``n_out`` on.

    Stops early, before a word, when the event output could overflow (fewer than 12 free slots)
    or the trigger output is full. Returns ``(next_word, n_out, n_trig)``; the caller resumes at
    ``next_word`` with more room. ``state`` and ``counters`` are updated in place.

    The words go to ``_run`` (every type a camera sends in numbers) until a trigger or a
    corrupt word, which is handled here, out of the loop that matters.
    """
    cap = out.shape[0]
    trig_cap = trig.shape[0]
    i = start
    n = words.shape[0]
    corrupt = 0
    if state[S_HAS_TIME] == 0:  # no usable time before the first TIME_HIGH
        while i < n and (words[i] >> 12) != 0x8:
            counters[C_BEFORE_TIME] += 1
            i += 1
        if i < n:  # the first TIME_HIGH sets the time: no wrap to judge against
            state[S_HAS_TIME] = 1
            state[S_TIME_HIGH] = words[i] & 0xFFF
            state[S_TIME_BASE] = 0
            i += 1
    while i < n:
        # Words that surely fit the outputs are decoded without a capacity check each.
        m = min(n - i, (cap - n_out) // MAX_EVENTS_PER_WORD, trig_cap - n_trig)
        if m <= 0:
            break
        end = i + m
        while i < end:
            # The vector words of a run changed S_BASE_X and S_POL: a redone run starts from
            # the same ones.
            base_x, pol = state[S_BASE_X], state[S_POL]
            j, n_next, ok = _run_fast(words, i, end, out, n_out, state, counters)
            if not ok:
                state[S_BASE_X], state[S_POL] = base_x, pol
                j, n_next, ok = _run_checked(words, i, end, out, n_out, state, counters)
            i, n_out = j, n_next
            if i >= end:
                break
            w = np.int64(words[i])
            i += 1
            if (w >> 12) == 0xA:  # EXT_TRIGGER
                g = trig[n_trig]
                g.t = state[S_TIME_BASE] + (state[S_TIME_HIGH] << 12) + state[S_TIME_LOW]
                g.value = w & 1
                g.id = (w >> 8) & 0xF
                n_trig += 1
            else:
                corrupt += 1
    counters[C_CORRUPT] += corrupt
    return i, n_out, n_trig
