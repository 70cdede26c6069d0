"""Prophesee DAT (``Event2d`` / ``EventCD``) decoding, streaming (numba).

After the ``%`` header come two bytes (event type, event size = 8), then 8-byte records:
uint32 timestamp (µs), uint32 with x in bits 0..13, y in bits 14..27, polarity in 28..31.
The 32-bit timestamp wraps every 71.6 minutes; a drop of half the range or more is a wrap.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from edge_ttc.events.dtype import put_event

S_LAST_T, S_TIME_BASE, S_WIDTH, S_HEIGHT = range(4)
STATE_SIZE = 4
RECORD_BYTES = 8
EVENT_TYPES = {0x00: "Event2d", 0x0C: "EventCD"}


def new_state(width: int, height: int) -> np.ndarray:
    state = np.zeros(STATE_SIZE, dtype=np.int64)
    state[S_WIDTH] = width
    state[S_HEIGHT] = height
    return state


@nb.njit(cache=True, nogil=True)
def decode_words(words, start, out, n_out, trig, n_trig, state, counters):
    """``words`` is uint64 (one record each); same contract as ``evt3.decode_words``.

    DAT has no trigger records; the trigger outputs are there so every format shares one driver.
    """
    cap = out.shape[0]
    last_t = state[S_LAST_T]
    base = state[S_TIME_BASE]
    width = state[S_WIDTH]
    height = state[S_HEIGHT]
    i = start
    n = words.shape[0]
    while i < n:
        if n_out >= cap:
            break
        w = words[i]
        i += 1
        ts = np.int64(w & 0xFFFFFFFF)
        data = np.int64(w >> 32)
        if last_t - ts >= (1 << 31):
            base += 1 << 32
            counters[3] += 1
        last_t = ts
        x = data & 0x3FFF
        y = (data >> 14) & 0x3FFF
        if x < width and y < height:
            put_event(out, n_out, base + ts, x, y, 1 if (data >> 28) & 0xF else 0)
            n_out += 1
        else:
            counters[0] += 1
    state[S_LAST_T] = last_t
    state[S_TIME_BASE] = base
    return i, n_out, n_trig
