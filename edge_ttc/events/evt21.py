"""Prophesee RAW EVT 2.1 decoding, streaming (numba).

EVT 2.1 is EVT 2.0 widened to 64-bit little-endian words whose CD words carry a 32-pixel
vector, the format Prophesee recommends for high event rates. Type in bits 60..63 (OpenEB
semantics):

- CD_OFF (0x0) / CD_ON (0x1): the low 6 bits of time in 54..59, x in 43..53, y in 32..42 and a
  32-bit mask in 0..31 whose bit k is an event at (x + k, y);
- TIME_HIGH (0x8): bits 32..59 are time >> 6. Time is 34 bits; a TIME_HIGH that drops by half
  the range or more is a wrap and adds 2**34 µs;
- EXT_TRIGGER (0xA): value bit 32, channel id bits 40..44, low time bits 54..59;
- OTHERS (0xE) and CONTINUED (0xF) are skipped; other types are corrupt (skipped, counted).

Sensors write the word little-endian by default; the older "legacy" order (OpenEB's
``endianness=legacy``) has its two 32-bit halves swapped, which ``S_LEGACY`` undoes.
Words before the first TIME_HIGH are dropped and counted; events outside the geometry too.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.cpython.unsafe.numbers import trailing_zeros

from edge_ttc.events.dtype import put_event
from edge_ttc.events.evt3 import C_BEFORE_TIME, C_CORRUPT, C_OUT_OF_GEOMETRY, C_SKIPPED, C_WRAPS

S_HAS_TIME, S_TIME_HIGH, S_TIME_BASE, S_WIDTH, S_HEIGHT, S_LEGACY = range(6)
STATE_SIZE = 6

MAX_EVENTS_PER_WORD = 32
TIME_HIGH_WRAP_DROP = 1 << 27  # half of the 28-bit TIME_HIGH range
LOW32 = 0xFFFFFFFF


def new_state(width: int, height: int, legacy: bool = False) -> np.ndarray:
    state = np.zeros(STATE_SIZE, dtype=np.int64)
    state[S_WIDTH] = width
    state[S_HEIGHT] = height
    state[S_LEGACY] = int(legacy)
    return state


@nb.njit(cache=True, nogil=True, inline="always")
def _word(words, i, legacy):
    w = np.int64(words[np.uint64(i)])
    if legacy:
        return ((w >> 32) & LOW32) | (w << 32)
    return w


@nb.njit(cache=True, nogil=True)
def max_events(words, legacy) -> int:
    """How many events ``words`` can hold at most (the set bits of its CD masks): the output
    is allocated once at that size."""
    total = 0
    for i in range(words.shape[0]):
        w = _word(words, i, legacy)
        if ((w >> 60) & 0xF) <= 0x1:
            m = w & LOW32
            while m:  # popcount
                m &= m - 1
                total += 1
    return total


@nb.njit(cache=True, nogil=True)
def decode_words(words, start, out, n_out, trig, n_trig, state, counters):
    """Same contract as ``evt3.decode_words`` (up to 32 events per word)."""
    cap = out.shape[0]
    trig_cap = trig.shape[0]
    has_time = state[S_HAS_TIME]
    time_high = state[S_TIME_HIGH]
    time_base = state[S_TIME_BASE]
    width = state[S_WIDTH]
    height = state[S_HEIGHT]
    legacy = state[S_LEGACY] != 0
    hi = time_base + (time_high << 6)
    i = start
    n = words.shape[0]
    dropped = 0
    if has_time == 0:  # no usable time before the first TIME_HIGH
        while i < n and ((_word(words, i, legacy) >> 60) & 0xF) != 0x8:
            counters[C_BEFORE_TIME] += 1
            i += 1
    while i < n:
        # Words that surely fit the outputs are decoded without a capacity check each.
        m = min(n - i, (cap - n_out) // MAX_EVENTS_PER_WORD, trig_cap - n_trig)
        if m <= 0:
            break
        end = i + m
        while i < end:
            w = _word(words, i, legacy)
            i += 1
            kind = (w >> 60) & 0xF
            if kind <= 0x1:
                t = hi + ((w >> 54) & 0x3F)
                x = (w >> 43) & 0x7FF
                y = (w >> 32) & 0x7FF
                y_ok = np.int64(y < height)
                mask = w & LOW32
                # Lowest set bit first: one iteration per event, each kept or dropped
                # without a branch.
                while mask:
                    k = trailing_zeros(mask)
                    mask &= mask - 1
                    put_event(out, n_out, t, x + k, y, kind)
                    ok = np.int64(x + k < width) & y_ok
                    n_out += ok
                    dropped += 1 - ok
            elif kind == 0x8:
                high = (w >> 32) & 0xFFFFFFF
                if has_time == 1 and time_high - high >= TIME_HIGH_WRAP_DROP:
                    time_base += 1 << 34
                    counters[C_WRAPS] += 1
                has_time = 1
                time_high = high
                hi = time_base + (time_high << 6)
            elif kind == 0xA:
                g = trig[n_trig]
                g.t = hi + ((w >> 54) & 0x3F)
                g.value = (w >> 32) & 1
                g.id = (w >> 40) & 0x1F
                n_trig += 1
            elif kind >= 0xE:
                counters[C_SKIPPED] += 1
            else:
                counters[C_CORRUPT] += 1
    counters[C_OUT_OF_GEOMETRY] += dropped
    state[S_HAS_TIME] = has_time
    state[S_TIME_HIGH] = time_high
    state[S_TIME_BASE] = time_base
    return i, n_out, n_trig
