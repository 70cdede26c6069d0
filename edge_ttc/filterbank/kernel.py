"""The filterbank's numba kernels: the only code that turns events into filter state and readouts.

Both the offline ``render()`` (training data) and the streaming ``FilterBank`` (runtime) drive
these two functions, ``ingest`` and ``readout``, over the same state, which is why their tensors
are byte-identical (docs/design.md §3).

Exact lazy decay. Each channel c keeps a reference step r_c. An event at step j adds
``(1-α)·α^-(j-r_c)`` to S and the filter value after step n is ``y[n] = α^(n-r_c)·S``; no pass
over the state happens per step. A readout computes α^(n-r_c)·S for every value (one read-only
pass); channel c is *folded* (``S ← α^(n-r_c)·S``, ``r_c ← n``, in that same pass) only when its
growth (n-r_c)·Δ/τ_c would pass ``GROWTH_LIMIT`` (e^30) by the next readout. With the dart
profile the 200 µs channels fold every 6th readout (growth e^5 per 1 ms), the 0.5 s channels
every 15 s; the weights therefore stay below e^max(30, period/τ_min) (e^30 for dart and ball;
the profile refuses period/τ_min > 60), far inside float32, whose relative precision does not
care about the scale. Folding rarely is also more accurate than folding at every readout: a
slow channel is not rounded 1000 times a second.
The fold schedule depends only on the boundary sequence, never on the chunking or on whether a
readout is materialised, so skipped readouts leave the state bit-identical.

Flush. A folded value below 1e-20 becomes 0, so decayed pixels never reach float32 denormals
(slow on x86) in later products; 1e-20 times any sane scale quantises to 0 (folded or not), so
no output byte depends on it.

Late events. EVT 3.0 streams step back a few µs now and then. An event stamped before the open
window (whose readout already went out) is added with its true weight for its own step, so every
later readout is exactly what it would have been had it arrived in time; only the readout already
sent misses it. Such events are counted (``late``). The memoryless ``bins477`` representation
cannot include them and drops them (they are counted too).

State layout: rows of 4-pixel blocks, ``S[v, u//4, c, u%4]`` (float32, flat). An event touches
its polarity's 10 channels × 4 bytes at a stride of 16 bytes (3 cache lines); a channel-major
state needs 10 cache lines per event (measured: half the ingest speed). The readout quantises a
block's C·4 contiguous floats as one vectorised loop and stores each channel's 4 bytes as one
uint32 into its C-H-W row (a pixel-major state needs a scalar transpose there: 3-4 ms), or
writes the C·4 bytes unchanged into the patch-major layout (H/4, W/4, 4, C, 4), which is the
block order itself. The 20-channel case is compiled with C as a constant (unrolled inner loops);
other channel counts (bins477, other filter sets) take the same code with C at run time.

Events arrive as the ``EVENT_DTYPE`` record array itself: one base pointer with a constant
13-byte stride keeps the ingest loop in registers (four strided column views spilled).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

BLOCK = 4
GROWTH_LIMIT = 30.0  # fold a channel before α^-(n-r) passes e^30
FLUSH = np.float32(1e-20)
HALF = np.float32(0.5)
TOP = np.float32(255.0)

# Slots of the int64 cursor array (the streaming state besides S and the references).
R_STEP = 0  # last step of the open readout window
STARTED = 1
PENDING = 2  # the next event lies past the window: its readout is due
ST0 = 3  # [ST0, ST1): the step the weights in ``wcur`` are for (a cache)
ST1 = 4
N_IN = 5
N_OUTSIDE = 6
N_LATE = 7
N_READOUTS = 8
SEEN = 9  # events consumed (in the crop or not) since the last readout
CURSOR_LEN = 10

# Slots of the int64 config array.
CFG_STEP = 0
CFG_K = 1
CFG_H = 2
CFG_NB = 3
CFG_C = 4
CFG_NF = 5
CFG_BINS = 6
CFG_LEN = 7


@njit(cache=True, nogil=True)
def ingest(ev, i, xoff, yoff, S, ref, wcur, la, cfg, cur):
    """Add events i.. of ``ev`` to S until the end or the first event past the open window
    (then ``cur[PENDING] = 1``: call ``readout`` and come back). ``xoff[x]``, ``yoff[y]``: the
    state offsets of a sensor column / row, -1 outside the crop. Returns the next index.

    Events come in runs that share a step; each run goes through ``_run``, a loop with nothing
    but the adds in it. (One loop over every case kept its bounds and weights on the stack:
    82 against 112 Mev/s on 20 Mev/s noise.)"""
    n = ev.shape[0]
    step, K, NF, bins_us = cfg[CFG_STEP], cfg[CFG_K], cfg[CFG_NF], cfg[CFG_BINS]
    if i < n and cur[STARTED] == 0:
        R0 = (ev[i].t // step // K + 1) * K - 1
        cur[R_STEP], cur[STARTED], cur[ST0], cur[ST1] = R0, 1, 0, 0
        ref[:] = R0 - K
    R = cur[R_STEP]
    st0, st1 = cur[ST0], cur[ST1]
    win0, win1 = (R - K + 1) * step, (R + 1) * step
    on = np.uint64(NF * BLOCK)
    i0, n_out, n_late = i, 0, 0
    cur[PENDING] = 0
    while i < n:
        te = ev[i].t
        if te >= win1:
            cur[PENDING] = 1
            break
        if st0 <= te < st1:
            i, k = _run(ev, i, n, st0, st1, xoff, yoff, on, S, wcur, NF)
            n_out += k
            continue
        if te < win0 or bins_us:
            outside = _one(ev[i], te, win1 - bins_us, step, xoff, yoff, on, S, ref, la, wcur,
                           NF, bins_us)
            n_out += outside
            if te < win0 and not outside:
                n_late += 1
            st0 = st1 = 0  # ``_one`` overwrote the cached weights
            i += 1
            continue
        j = te // step
        _step_weights(j, ref, la, wcur, NF)
        st0, st1 = j * step, j * step + step
    cur[ST0], cur[ST1] = st0, st1
    cur[N_IN] += i - i0 - n_out
    cur[N_OUTSIDE] += n_out
    cur[N_LATE] += n_late
    cur[SEEN] += i - i0
    return i


@njit(cache=True, nogil=True)
def _offset(e, xoff, yoff, on):
    """The state offset of an event's first channel, or -1 outside the crop."""
    if e.x >= xoff.shape[0] or e.y >= yoff.shape[0]:
        return -1
    xo, yo = xoff[e.x], yoff[e.y]
    if (xo | yo) < 0:
        return -1
    return xo + yo + (np.int64(on) if e.p else 0)


@njit(cache=True, nogil=True)
def _run(ev, i, n, t0, t1, xoff, yoff, on, S, wcur, NF):
    """Add events i.. while t0 <= t < t1 (one step, whose weights ``wcur`` holds).
    Returns (next index, events outside the crop)."""
    if NF == 10:
        return _run10(ev, i, n, t0, t1, xoff, yoff, on, S, wcur)
    n_out = 0
    while i < n:
        e = ev[np.uint64(i)]
        if not t0 <= e.t < t1:
            break
        i += 1
        o = _offset(e, xoff, yoff, on)
        if o < 0:
            n_out += 1
            continue
        base = np.uint64(o)
        for f in range(NF):
            S[base + np.uint64(f * BLOCK)] += wcur[f]
    return i, n_out


@njit(cache=True, nogil=True)
def _run10(ev, i, n, t0, t1, xoff, yoff, on, S, wcur):
    """``_run`` for 10 filters (every profile here), the weights held in scalars: as array
    elements every store to S (which might alias them, for all the compiler knows) made it
    load all ten again. The loop head repeats ``_run``'s; sharing it would cost the scalars."""
    w0, w1, w2, w3, w4 = wcur[0], wcur[1], wcur[2], wcur[3], wcur[4]
    w5, w6, w7, w8, w9 = wcur[5], wcur[6], wcur[7], wcur[8], wcur[9]
    n_out = 0
    while i < n:
        e = ev[np.uint64(i)]
        if not t0 <= e.t < t1:
            break
        i += 1
        o = _offset(e, xoff, yoff, on)
        if o < 0:
            n_out += 1
            continue
        b = np.uint64(o)
        S[b] += w0
        S[b + np.uint64(4)] += w1
        S[b + np.uint64(8)] += w2
        S[b + np.uint64(12)] += w3
        S[b + np.uint64(16)] += w4
        S[b + np.uint64(20)] += w5
        S[b + np.uint64(24)] += w6
        S[b + np.uint64(28)] += w7
        S[b + np.uint64(32)] += w8
        S[b + np.uint64(36)] += w9
    return i, n_out


@njit(cache=True, nogil=True)
def _one(e, te, bin0, step, xoff, yoff, on, S, ref, la, wcur, NF, bins_us):
    """One event the runs do not take: late (before the open window: added with its own
    step's weights) or of the memoryless bins (counted when inside the last ``bins_us``).
    Returns 1 if it lies outside the crop."""
    o = _offset(e, xoff, yoff, on)
    if o < 0:
        return 1
    base = np.uint64(o)
    if bins_us:
        if te >= bin0:
            S[base] += np.float32(1.0)
        return 0
    _step_weights(te // step, ref, la, wcur, NF)
    for f in range(NF):
        S[base + np.uint64(f * BLOCK)] += wcur[f]
    return 0


@njit(cache=True, nogil=True)
def _step_weights(j, ref, la, wcur, NF):
    """wcur[f] = (1-α_f)·α_f^-(j-r_f): what one event at step j adds to filter f."""
    for f in range(NF):
        wcur[f] = np.float32(-math.expm1(la[f]) * math.exp(-(j - ref[f]) * la[f]))


@njit(cache=True, nogil=True)
def readout(S, ref, la, s4, cfg, cur, chw32, patch8, yout, materialise):
    """The readout at the end of the open window, then open the next window.

    If ``materialise``: quantise into ``chw32`` (C, H, W/4: a uint32 view of the C-H-W bytes)
    and/or ``patch8`` (H/4, W/4, 4, C·4: the patch-major bytes), and the float values into
    ``yout`` (C, H, W), each only if non-empty. Either way, fold the channels that are due.
    Returns the boundary time in µs."""
    R, K = cur[R_STEP], cfg[CFG_K]
    H, NB, C, bins_us = cfg[CFG_H], cfg[CFG_NB], cfg[CFG_C], cfg[CFG_BINS]
    f4 = np.empty(C * BLOCK, np.float32)
    due = np.zeros(C, np.bool_)
    for c in range(C):
        if bins_us:
            fc = np.float32(1.0)
        else:
            fc = np.float32(math.exp((R - ref[c]) * la[c]))
            due[c] = -(R + K - ref[c]) * la[c] > GROWTH_LIMIT
        f4[c * BLOCK:(c + 1) * BLOCK] = fc
    folds = np.flatnonzero(due)
    if materialise:
        if C == 20:
            _rows(S, f4, s4, folds, bins_us > 0, H, NB, 20, chw32, patch8, yout)
        else:
            _rows(S, f4, s4, folds, bins_us > 0, H, NB, C, chw32, patch8, yout)
    elif bins_us:
        S[:] = 0
    elif folds.size:
        _fold(S, f4, folds, H * NB, C)
    for c in folds:
        ref[c] = R
    cur[R_STEP] = R + K
    cur[PENDING] = 0
    cur[ST0] = 0
    cur[ST1] = 0
    cur[SEEN] = 0
    cur[N_READOUTS] += 1
    return (R + 1) * cfg[CFG_STEP]


@njit(cache=True, nogil=True, inline="always")
def _rows(S, f4, s4, folds, clear, H, NB, C, chw32, patch8, yout):
    plain = folds.size == 0 and not clear and yout.shape[0] == 0
    if plain and chw32.shape[0] > 0 and patch8.shape[0] == 0:
        _rows_chw(S, f4, s4, H, NB, C, chw32)
    elif plain and patch8.shape[0] > 0 and chw32.shape[0] == 0:
        _rows_patch(S, f4, s4, H, NB, C, patch8)
    else:
        _rows_any(S, f4, s4, folds, clear, H, NB, C, chw32, patch8, yout)


@njit(cache=True, nogil=True, inline="always")
def _rows_chw(S, f4, s4, H, NB, C, chw32):
    CB = C * BLOCK
    tmp = np.empty(CB, np.uint8)
    tmp32 = tmp.view(np.uint32)
    for v in range(H):
        for b in range(NB):
            _quantise_block(S, (v * NB + b) * CB, f4, s4, tmp, 0, CB)
            for c in range(C):
                chw32[c, v, b] = tmp32[c]


@njit(cache=True, nogil=True, inline="always")
def _rows_patch(S, f4, s4, H, NB, C, patch8):
    CB = C * BLOCK
    pflat = patch8.reshape(patch8.size)
    for v in range(H):
        pv, dy = v >> 2, v & 3
        for b in range(NB):
            _quantise_block(S, (v * NB + b) * CB, f4, s4, pflat, ((pv * NB + b) * 4 + dy) * CB, CB)


@njit(cache=True, nogil=True, inline="always")
def _rows_any(S, f4, s4, folds, clear, H, NB, C, chw32, patch8, yout):
    CB = C * BLOCK
    tmp = np.empty(CB, np.uint8)
    tmp32 = tmp.view(np.uint32)
    want_chw, want_patch, want_y = chw32.shape[0] > 0, patch8.shape[0] > 0, yout.shape[0] > 0
    pflat = patch8.reshape(patch8.size)
    for v in range(H):
        pv, dy = v >> 2, v & 3
        for b in range(NB):
            base = (v * NB + b) * CB
            if want_patch:
                _quantise_block(S, base, f4, s4, pflat, ((pv * NB + b) * 4 + dy) * CB, CB)
            if want_chw:
                _quantise_block(S, base, f4, s4, tmp, 0, CB)
                for c in range(C):
                    chw32[c, v, b] = tmp32[c]
            if want_y:
                for j in range(CB):
                    c, lane = j // BLOCK, j % BLOCK
                    yout[c, v, b * BLOCK + lane] = S[base + j] * f4[j]
            if clear:
                S[base:base + CB] = 0
            else:
                for c in folds:
                    for o in range(base + c * BLOCK, base + (c + 1) * BLOCK):
                        S[o] = _decayed(S[o], f4[o - base])


@njit(cache=True, nogil=True, inline="always")
def _quantise_block(S, base, f4, s4, out, obase, CB):
    """q = min(255, floor(y·s + 0.5)), y = α^(n-r)·S, for one block's CB contiguous values.
    y >= 0, so the int conversion (truncation) is the floor."""
    for j in range(CB):
        q = (S[base + j] * f4[j]) * s4[j] + HALF
        q = q if q < TOP else TOP
        out[obase + j] = np.uint8(np.int32(q))


@njit(cache=True, nogil=True, inline="always")
def _decayed(s, f):
    val = s * f
    return val if val >= FLUSH else np.float32(0.0)


@njit(cache=True, nogil=True)
def _fold(S, f4, folds, n_blocks, C):
    """S ← α^(n-r)·S for the due channels only (a readout that is not materialised)."""
    CB = C * BLOCK
    for blk in range(n_blocks):
        base = blk * CB
        for c in folds:
            for o in range(base + c * BLOCK, base + (c + 1) * BLOCK):
                S[o] = _decayed(S[o], f4[o - base])
