"""The numba decoders against plain reference decoders written from the format rules (OpenEB
semantics), on random word streams that use every word type; and random bytes, split at random
points, decode the same however split and never crash."""

from __future__ import annotations

import warnings

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from edge_ttc.events import EventFormatWarning, StreamDecoder

W, H = 640, 480  # random 11-bit addresses fall outside often: the geometry checks are tested
FUZZ = settings(max_examples=100, deadline=None)


def ref_evt3(words, width=W, height=H):
    """EVT 3.0 as the module docstring states it, one word at a time."""
    ev, trig = [], []
    c = dict.fromkeys(("out_of_geometry", "corrupt_words", "words_before_time_high",
                       "time_wraps", "skipped_words", "time_steps_back"), 0)
    has_time, base, high, low, y, bx, pol = False, 0, 0, 0, 0, 0, 0
    for w in map(int, words):
        k, t = w >> 12, base + (high << 12) + low
        if not has_time and k != 0x8:
            c["words_before_time_high"] += 1
            continue
        if k == 0x8:
            if has_time and high - (w & 0xFFF) >= 2048:
                base += 1 << 24
                c["time_wraps"] += 1
            elif has_time and (w & 0xFFF) - high > 2048:  # a step back across the wrap
                base -= 1 << 24
                c["time_steps_back"] += 1
            has_time, high = True, w & 0xFFF
        elif k == 0x6:
            low = w & 0xFFF
        elif k == 0x0:
            y = w & 0x7FF
        elif k == 0x2:
            x = w & 0x7FF
            if x < width and y < height:
                ev.append((t, x, y, (w >> 11) & 1))
            else:
                c["out_of_geometry"] += 1
        elif k == 0x3:
            bx, pol = w & 0x7FF, (w >> 11) & 1
        elif k in (0x4, 0x5):
            nbits = 12 if k == 0x4 else 8
            for j in range(nbits):
                if (w >> j) & 1:
                    if bx + j < width and y < height:
                        ev.append((t, bx + j, y, pol))
                    else:
                        c["out_of_geometry"] += 1
            bx += nbits
        elif k == 0xA:
            trig.append((t, w & 1, (w >> 8) & 0xF))
        elif k in (0x7, 0xE, 0xF):
            c["skipped_words"] += 1
        else:
            c["corrupt_words"] += 1
    return ev, trig, c


def ref_evt21(words, width=W, height=H, legacy=False):
    """EVT 2.1 as the module docstring states it, one word at a time."""
    ev, trig = [], []
    c = dict.fromkeys(("out_of_geometry", "corrupt_words", "words_before_time_high",
                       "time_wraps", "skipped_words", "time_steps_back"), 0)
    has_time, base, high = False, 0, 0
    for w in map(int, words):
        if legacy:
            w = ((w & 0xFFFFFFFF) << 32) | (w >> 32)
        k = w >> 60
        if not has_time and k != 0x8:
            c["words_before_time_high"] += 1
            continue
        t = base + (high << 6) + ((w >> 54) & 0x3F)
        if k == 0x8:
            new = (w >> 32) & 0xFFFFFFF
            if has_time and high - new >= 1 << 27:
                base += 1 << 34
                c["time_wraps"] += 1
            has_time, high = True, new
        elif k <= 0x1:
            x, y = (w >> 43) & 0x7FF, (w >> 32) & 0x7FF
            for j in range(32):
                if (w >> j) & 1:
                    if x + j < width and y < height:
                        ev.append((t, x + j, y, k))
                    else:
                        c["out_of_geometry"] += 1
        elif k == 0xA:
            trig.append((t, (w >> 32) & 1, (w >> 40) & 0x1F))
        elif k >= 0xE:
            c["skipped_words"] += 1
        else:
            c["corrupt_words"] += 1
    return ev, trig, c


def _decode(fmt, data, cuts=(), endianness="little"):
    dec = StreamDecoder(fmt, W, H, endianness=endianness)
    parts, last = [], 0
    for cut in [*sorted(cuts), len(data)]:
        parts.append(dec.feed(data[last:cut]))
        last = cut
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EventFormatWarning)  # a cut last word, as fed
        dec.close()
    ev = np.concatenate(parts)
    c = dec.counters
    c.pop("truncated_bytes")
    return [tuple(map(int, e)) for e in ev.tolist()], [tuple(map(int, g)) for g in
                                                        dec.triggers().tolist()], c


# EVT 3.0 words: mostly the types a camera sends, every other type now and then
_EVT3_KINDS = st.sampled_from([0x0, 0x2, 0x2, 0x6, 0x8, 0x3, 0x4, 0x5, 0xA, 0xE, 0x7, 0xF,
                               0x1, 0x9, 0xB, 0xC, 0xD])


@st.composite
def evt3_words(draw):
    n = draw(st.integers(0, 300))
    kinds = draw(st.lists(_EVT3_KINDS, min_size=n, max_size=n))
    vals = draw(st.lists(st.integers(0, 0xFFF), min_size=n, max_size=n))
    small = draw(st.booleans())  # addresses inside the geometry, or anywhere in 11 bits
    words = [(k << 12) | (v % 400 if small and k in (0, 2, 3) else v)
             for k, v in zip(kinds, vals, strict=True)]
    return np.array(words, dtype="<u2")


@st.composite
def evt21_words(draw):
    n = draw(st.integers(0, 120))
    out = []
    for _ in range(n):
        k = draw(st.sampled_from([0x0, 0x1, 0x1, 0x8, 0xA, 0xE, 0xF, 0x3, 0x9]))
        hi = draw(st.integers(0, (1 << 28) - 1))
        if k <= 0x1 and draw(st.booleans()):
            hi = (hi & ~((0x7FF << 11) | 0x7FF)) | (draw(st.integers(0, 600)) << 11) | (
                draw(st.integers(0, 470)))
        out.append((k << 60) | (hi << 32) | draw(st.integers(0, 0xFFFFFFFF)))
    return np.array(out, dtype="<u8")


@FUZZ
@given(evt3_words(), st.lists(st.integers(0, 600), max_size=4))
def test_evt3_matches_reference_however_split(words, cuts):
    data = words.tobytes()
    want = ref_evt3(words)
    assert _decode("evt3", data) == want
    assert _decode("evt3", data, [c for c in cuts if c <= len(data)]) == want


@FUZZ
@given(evt21_words(), st.lists(st.integers(0, 1000), max_size=4), st.booleans())
def test_evt21_matches_reference_however_split(words, cuts, legacy):
    if legacy:  # the same words in the older order: halves swapped
        words = (words << np.uint64(32)) | (words >> np.uint64(32))
    data = words.tobytes()
    order = "legacy" if legacy else "little"
    want = ref_evt21(words, legacy=legacy)
    assert _decode("evt21", data, endianness=order) == want
    assert _decode("evt21", data, [c for c in cuts if c <= len(data)], order) == want


@FUZZ
@given(st.sampled_from(["evt3", "evt2", "evt21", "dat"]), st.binary(max_size=2000),
       st.lists(st.integers(0, 2000), max_size=5))
def test_random_bytes_decode_the_same_however_split(fmt, data, cuts):
    whole = _decode(fmt, data)
    assert _decode(fmt, data, [c for c in cuts if c <= len(data)]) == whole
    assert all(0 <= x < W and 0 <= y < H and p in (0, 1) for _, x, y, p in whole[0])


def test_evt3_edges_match_reference():
    """The boundaries random words rarely hit: the last column and row and one past, a vector
    that runs off the right edge, a TIME_HIGH drop of exactly half the range and one less."""
    words = [0x8000 | 3000, 0x6000 | 5,
             0x0000 | (H - 1), 0x2000 | (W - 1), 0x2000 | W, 0x0000 | H, 0x2000 | 7,
             0x0000 | 10, 0x3000 | (W - 14), 0x4FFF, 0x4FFF, 0x5000 | 0xFF,
             0x8000 | (3000 - 2047), 0x2000 | 1, 0x8000 | 3001, 0x8000 | (3001 - 2048),
             0x2000 | 2, 0x8000 | 4095, 0x6000 | 4095, 0x2000 | 3, 0x8000 | 0, 0x2000 | 4]
    words = np.array(words, dtype="<u2")
    want = ref_evt3(words)
    # x = W, y = H, the second vector's 10 columns past the edge, the VECT_8 past it
    assert want[2]["out_of_geometry"] == 1 + 1 + 10 + 8 and want[2]["time_wraps"] == 2
    for cut in range(0, 2 * len(words) + 1):
        assert _decode("evt3", words.tobytes(), [cut]) == want
