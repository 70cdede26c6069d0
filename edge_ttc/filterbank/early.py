"""Early readout: most of a readout's work before its boundary, the same bytes after it.

Made by ``FilterBank.early_readout()``; the real-time loop uses it (``[latency]
early_readout_us``) to take most of a readout off the path after the boundary.

A readout at boundary b quantises y = α^(R_b − r_c)·S for every state value (``kernel``).
The factors α^(R_b − r_c) depend only on b, never on the events, so the whole readout can be
computed ``early_readout_us`` before b from the state as it is then. Events that arrive after
that change S only in the 4-pixel blocks they land in; at the boundary only those blocks are
quantised again (same kernel function, same float32 arithmetic, so the same bytes), and the
filterbank's own readout runs without materialising (``FilterBank.skip_readout``), which
advances and folds the state exactly as a materialised readout would.

What stays on the critical path after b is the requantisation of the late blocks (a few
hundred at 1-5 Mev/s) instead of all 14 400 blocks. The test compares every readout with
``filterbank.render`` byte for byte.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from edge_ttc.filterbank import kernel as K

if TYPE_CHECKING:
    from edge_ttc.filterbank.stream import FilterBank


@njit(cache=True, nogil=True)
def _factors(ref, la, cfg, cur, f4):
    """f4[c·4 : c·4+4] = α_c^(R − r_c) for the open window, exactly as ``kernel.readout``."""
    R, C, bins_us = cur[K.R_STEP], cfg[K.CFG_C], cfg[K.CFG_BINS]
    for c in range(C):
        fc = np.float32(1.0) if bins_us else np.float32(math.exp((R - ref[c]) * la[c]))
        for j in range(c * K.BLOCK, (c + 1) * K.BLOCK):
            f4[j] = fc


@njit(cache=True, nogil=True)
def early_all(S, ref, la, s4, cfg, cur, f4, pflat):
    """Quantise every block of the current state for the open window's boundary into the
    patch-major output (flat view of (H/4, W/4, 4, C, 4)). Read-only on the state."""
    _factors(ref, la, cfg, cur, f4)
    H, NB, C = cfg[K.CFG_H], cfg[K.CFG_NB], cfg[K.CFG_C]
    if C == 20:  # the profiles' case: a constant trip count, unrolled and vectorised
        _all_blocks(S, f4, s4, pflat, H, NB, 20)
    else:
        _all_blocks(S, f4, s4, pflat, H, NB, C)


@njit(cache=True, nogil=True, inline="always")
def _all_blocks(S, f4, s4, pflat, H, NB, C):
    CB = C * K.BLOCK
    for v in range(H):
        pv, dy = v >> 2, v & 3
        for b in range(NB):
            K._quantise_block(S, (v * NB + b) * CB, f4, s4, pflat,
                              ((pv * NB + b) * 4 + dy) * CB, CB)


@njit(cache=True, nogil=True)
def mark_blocks(ev, xoff, yoff, cfg, flags, blocks, n):
    """Add the blocks the in-crop events of ``ev`` land in to ``blocks[:n]`` (``flags`` marks
    members). Returns the new count."""
    nx, ny = xoff.shape[0], yoff.shape[0]
    CB = cfg[K.CFG_C] * K.BLOCK
    for i in range(ev.shape[0]):
        e = ev[i]
        if e.x >= nx or e.y >= ny:
            continue
        xo, yo = xoff[e.x], yoff[e.y]
        if (xo | yo) < 0:
            continue
        blk = (xo + yo) // CB
        if flags[blk] == 0:
            flags[blk] = 1
            blocks[n] = blk
            n += 1
    return n


@njit(cache=True, nogil=True)
def patch_blocks(S, s4, cfg, f4, blocks, n, flags, pflat):
    """Requantise the marked blocks (factors from ``early_all``) and clear the marks."""
    NB, C = cfg[K.CFG_NB], cfg[K.CFG_C]
    if C == 20:
        _some_blocks(S, s4, f4, blocks, n, flags, pflat, NB, 20)
    else:
        _some_blocks(S, s4, f4, blocks, n, flags, pflat, NB, C)


@njit(cache=True, nogil=True, inline="always")
def _some_blocks(S, s4, f4, blocks, n, flags, pflat, NB, C):
    CB = C * K.BLOCK
    for k in range(n):
        blk = blocks[k]
        v, b = blk // NB, blk % NB
        pv, dy = v >> 2, v & 3
        K._quantise_block(S, blk * CB, f4, s4, pflat, ((pv * NB + b) * 4 + dy) * CB, CB)
        flags[blk] = 0


class EarlyReadout:
    """Early readouts of one ``FilterBank`` (patch4 layout) into caller-owned buffers.

    Per boundary: ``start(dest)`` some time before it, ``mark(events)`` for every chunk fed
    after that, ``finish(dest)`` at the boundary (``dest`` is then the readout, byte for byte),
    then ``FilterBank.skip_readout()`` to advance the state; or ``cancel()`` to drop it.
    """

    def __init__(self, fb: FilterBank):
        if fb.layout != "patch4":
            raise ValueError("early readout writes the patch4 layout only")
        self.fb = fb
        c, h, w = fb.profile.filterbank.shape
        n_blocks = h * (w // K.BLOCK)
        self._f4 = np.zeros(c * K.BLOCK, np.float32)
        self._flags = np.zeros(n_blocks, np.uint8)
        self._blocks = np.zeros(n_blocks, np.int64)
        self.n_marked = 0
        self.active = False
        self.patched_total = 0

    def start(self, dest: np.ndarray) -> None:
        """Read the whole state out into ``dest`` for the open window's boundary."""
        fb = self.fb
        early_all(fb._S, fb._ref, fb._la, fb._s4, fb._cfg, fb._cur, self._f4,
                  dest.reshape(-1))
        self.n_marked = 0
        self.active = True

    def mark(self, events: np.ndarray) -> None:
        """Events ingested after ``start``: their blocks need requantising."""
        if self.active and events.shape[0]:
            fb = self.fb
            self.n_marked = mark_blocks(events, fb._xoff, fb._yoff, fb._cfg, self._flags,
                                        self._blocks, self.n_marked)

    def finish(self, dest: np.ndarray) -> int:
        """At the boundary (before the filterbank's own readout): requantise the marked
        blocks into ``dest``. Returns how many."""
        fb, n = self.fb, self.n_marked
        patch_blocks(fb._S, fb._s4, fb._cfg, self._f4, self._blocks, n, self._flags,
                     dest.reshape(-1))
        self.patched_total += n
        self.n_marked = 0
        self.active = False
        return n

    def cancel(self) -> None:
        """Drop an early readout (the boundary is shed): clear the marks."""
        if self.n_marked:
            self._flags[self._blocks[:self.n_marked]] = 0
        self.n_marked = 0
        self.active = False
