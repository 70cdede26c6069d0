"""Event sources for the real-time loop: files, live byte streams, added background, repeats.

A source hands out events in stream order, cut at times the loop chooses::

    ev = src.next_chunk(upto_us)   # events with t < upto_us not yet delivered (a view, valid
                                   # until the next call); src.caught_up: all of them delivered
    src.at_end                     # nothing will ever come again

Cuts happen at the first event at or past ``upto_us`` in stream order (the rule of
``edge_ttc.events.iter_events``), so the few events a sensor stamps slightly late stay where
they arrived. Memory is bounded: files are decoded block by block into one reused buffer.

- ``FileSource``: a recording (any format ``edge_ttc.events`` reads, or a recording folder),
  optionally replayed ``repeat`` times back to back with time continuing (each lap is shifted
  by the first lap's span rounded up to the readout period, so every lap sees the same window
  boundaries).
- ``StreamSource``: RAW EVT 3.0 (or 2.0, 2.1) bytes from a pipe, e.g. a live camera on stdin; an
  optional ``%`` header is read first. ``arrival_ns`` is when the current bytes arrived.
- ``BackgroundSource``: adds uniform background events (random pixel and polarity,
  stratified uniform times) at a rate in Mev/s, optionally with a burst at another rate, to
  any source: the rates a busy scene or a flickering light would add.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numba as nb
import numpy as np

from edge_ttc.errors import EdgeTTCError, EventFormatError
from edge_ttc.events import EVENT_DTYPE, EventReader, StreamDecoder
from edge_ttc.events.header import (
    MAX_HEADER_BYTES,
    header_endianness,
    header_evt_version,
    header_geometry,
    parse_header,
)
from edge_ttc.events.reader import RAW_VERSIONS

_EMPTY = np.zeros(0, EVENT_DTYPE)
FLOOR_NONE = -(1 << 62)
FAST_BLOCK_BYTES = 1 << 20
PACED_BLOCK_BYTES = 16 << 10  # ~8k words: a block decodes in ~0.1 ms, never a latency spike


class SourceError(EdgeTTCError):
    """An event source cannot be opened or read."""


@nb.njit(cache=True, nogil=True)
def _cut(t, pos, upto, floor):
    """Index of the first event at or past ``upto`` from ``pos`` on (stream order), or of the
    first before ``floor`` (the clock jumped back: the loop starts again there)."""
    n = t.shape[0]
    i = pos
    while i < n and floor <= t[i] < upto:
        i += 1
    return i


def recording_file(path: str | os.PathLike) -> Path:
    """A recording folder's ``events.raw``, or the path itself."""
    p = Path(path)
    if p.is_dir() and (p / "events.raw").is_file():
        return p / "events.raw"
    return p


class FileSource:
    """A recording file streamed in bounded memory, ``repeat`` laps with time continuing."""

    live = False

    def __init__(self, path: str | os.PathLike, geometry=None, repeat: int = 1,
                 align_us: int = 1000, block_bytes: int = FAST_BLOCK_BYTES):
        if repeat < 1:
            raise SourceError(f"repeat must be >= 1, got {repeat}")
        self.path = recording_file(path)
        self.reader = EventReader(self.path, geometry, block_bytes=block_bytes, mapped=False)
        self.width, self.height = self.reader.info.width, self.reader.info.height
        self.format = self.reader.info.format
        self.repeat, self.align_us = int(repeat), int(align_us)
        self._gen = None
        self._blk, self._pos = _EMPTY, 0
        self._ahead: np.ndarray | None = None  # a block decoded by read_ahead, not yet current
        self._drained = False  # read_ahead found the end: nothing after the current block
        self._rest = np.zeros(1 << 12, EVENT_DTYPE)  # read_ahead's copy of the current rest
        self._lap, self._offset, self._span = 0, 0, 0
        self._t_first: int | None = None
        self._t_last = -(1 << 62)
        self.counters: dict[str, int] = {}
        self.at_end = False
        self.caught_up = False
        self.events_read = 0
        self.floor_us = FLOOR_NONE  # next_chunk stops at an event before this (a jump back)

    @property
    def t_first_us(self) -> int | None:
        return self._t_first

    def describe(self) -> dict:
        return {"kind": "file", "path": str(self.path), "format": self.format,
                "geometry": [self.width, self.height], "repeat": self.repeat}

    def _decode(self) -> np.ndarray | None:
        """The next non-empty block, lap offset applied; None after the last lap."""
        while True:
            if self._gen is None:
                self._gen = self.reader.blocks(reuse=True)
            blk = next(self._gen, None)
            if blk is None:
                self._end_lap()
                if self._lap >= self.repeat:
                    return None
                continue
            if blk.size == 0:
                continue
            if self._offset:
                blk["t"] += self._offset
            if self._t_first is None:
                self._t_first = int(blk["t"][0])
            if self._lap == 0:
                self._t_last = max(self._t_last, int(blk["t"].max()))
            self.events_read += blk.size
            return blk

    def _next_block(self) -> bool:
        blk, self._ahead = self._ahead, None
        if blk is None and not self._drained:
            blk = self._decode()
        if blk is None:
            self.at_end = True
            return False
        self._blk, self._pos = blk, 0
        return True

    def read_ahead(self, until_us: int) -> None:
        """Decode the next block now if the current one ends before ``until_us``.

        The paced loop calls this just after a boundary, in the step's slack; otherwise the
        decode (0.04-0.1 ms, a lap's re-open 0.15 ms) falls wherever the block runs out, often
        in the last slice before the next boundary, on the critical path. The reader reuses
        its buffer, so the current block's undelivered rest is copied out first."""
        if self._ahead is not None or self._drained or self.at_end:
            return
        blk, pos = self._blk, self._pos
        n = blk.shape[0] - pos
        if n and int(blk["t"][blk.shape[0] - 1]) >= until_us:
            return
        if n > self._rest.shape[0]:
            self._rest = np.zeros(2 * n, EVENT_DTYPE)
        self._rest[:n] = blk[pos:]
        self._blk, self._pos = self._rest[:n], 0
        self._ahead = self._decode()
        self._drained = self._ahead is None

    def _end_lap(self) -> None:
        for k, v in self.reader.counters.items():
            self.counters[k] = self.counters.get(k, 0) + v
        self._gen = None
        self._lap += 1
        if self._lap == 1 and self._t_first is not None:
            a = self.align_us
            start = (self._t_first // a) * a
            self._span = -(-(self._t_last + 1 - start) // a) * a
        self._offset = self._lap * self._span

    def next_chunk(self, upto_us: int) -> np.ndarray:
        if self._pos >= self._blk.shape[0] and (self.at_end or not self._next_block()):
            self.caught_up = True
            return _EMPTY
        blk, pos = self._blk, self._pos
        cut = _cut(blk["t"], pos, upto_us, self.floor_us)
        self._pos = cut
        self.caught_up = cut < blk.shape[0]
        return blk[pos:cut]

    def t_next(self) -> int | None:
        """Time of the next undelivered event (decoding ahead if needed); None at the end."""
        if self._pos >= self._blk.shape[0] and (self.at_end or not self._next_block()):
            return None
        return int(self._blk["t"][self._pos])

    def close(self) -> None:
        if self._gen is not None:
            self._gen.close()
            self._gen = None


class BlockSource:
    """What a source that receives its events block by block shares: ``_fill()`` puts the
    next block in ``_blk`` (from 0 at ``_pos``) or returns False at the end, and the chunks,
    the next event's time and the staleness figure are cut from it here. Subclasses set
    ``_blk``, ``_pos``, ``at_end``, ``caught_up`` and ``floor_us``."""

    _blk: np.ndarray
    _pos: int
    at_end: bool
    caught_up: bool
    floor_us: int

    def _fill(self) -> bool:
        raise NotImplementedError

    def next_chunk(self, upto_us: int) -> np.ndarray:
        while self._pos >= self._blk.shape[0]:
            if self.at_end or not self._fill():
                self.caught_up = True
                return _EMPTY
        blk, pos = self._blk, self._pos
        cut = _cut(blk["t"], pos, upto_us, self.floor_us)
        self._pos = cut
        self.caught_up = cut < blk.shape[0]
        return blk[pos:cut]

    def t_next(self) -> int | None:
        while self._pos >= self._blk.shape[0]:
            if self.at_end or not self._fill():
                return None
        return int(self._blk["t"][self._pos])

    def buffered_until(self) -> int:
        """Sensor time of the last event already received (live staleness check)."""
        n = self._blk.shape[0]
        return int(self._blk["t"][n - 1]) if n else -(1 << 62)


class StreamSource(BlockSource):
    """RAW event bytes from a pipe or live camera (``-`` = stdin), decoded as they arrive."""

    live = True

    def __init__(self, fd: int, geometry: tuple[int, int] | None = None, fmt: str | None = None,
                 read_bytes: int = 1 << 16, name: str = "<stdin>",
                 default_geometry: tuple[int, int] | None = None):
        self.fd, self.name, self.read_bytes = fd, name, read_bytes
        head, body = self._read_header()
        stated = header_geometry(head) if head is not None else None
        if stated and geometry and tuple(stated) != tuple(geometry):
            raise SourceError(f"{name}: header says {stated[0]}x{stated[1]} but "
                              f"{geometry[0]}x{geometry[1]} was given")
        geo = stated or geometry or default_geometry
        if geo is None:
            raise SourceError(f"{name}: the stream states no geometry; pass --geometry WxH")
        self.width, self.height = int(geo[0]), int(geo[1])
        version = header_evt_version(head) if head is not None else None
        if head is None and fmt is None:  # random bytes decode as events too: say so instead
            raise SourceError(f"{name}: no RAW '%' header; pass --format evt3 (or evt2) to "
                              "read a headerless stream")
        self.format = fmt or version or "evt3"
        if self.format not in RAW_VERSIONS:
            raise SourceError(f"{name}: stream encoding {self.format!r} is not supported "
                              f"({', '.join(RAW_VERSIONS)} are)")
        self.dec = StreamDecoder(self.format, self.width, self.height, name,
                                 endianness=_stream_endianness(head, self.format, name))
        self._blk, self._pos = _EMPTY, 0
        self._pending = body
        self.arrival_ns = time.perf_counter_ns()
        self.at_end = False
        self.caught_up = False
        self._t_first: int | None = None
        self.events_read = 0
        self.counters: dict[str, int] = {}
        self.floor_us = FLOOR_NONE  # next_chunk stops at an event before this (a jump back)

    @property
    def t_first_us(self) -> int | None:
        return self._t_first

    def describe(self) -> dict:
        return {"kind": "stream", "name": self.name, "format": self.format,
                "geometry": [self.width, self.height]}

    def _read(self) -> bytes:
        try:
            return os.read(self.fd, self.read_bytes)
        except OSError as exc:  # EIO: the writer of a pty went away
            if exc.errno in (5,):
                return b""
            raise SourceError(f"{self.name}: read failed: {exc.strerror}") from None

    def _read_header(self):
        """(parsed header or None, the body bytes read along with it)."""
        buf = b""
        while True:
            data = self._read()
            buf += data
            if not buf.startswith(b"%"):
                if buf or not data:
                    return None, buf
                continue
            end = _header_end(buf)
            if end is not None:
                return parse_header(buf[:end], self.name), buf[end:]
            if not data or len(buf) > MAX_HEADER_BYTES:
                raise SourceError(f"{self.name}: stream ends inside its '%' header")

    def _fill(self) -> bool:
        data = self._pending or self._read()
        self._pending = b""
        if not data:
            self.dec.close()
            self.counters = self.dec.counters
            self.at_end = True
            return False
        self.arrival_ns = time.perf_counter_ns()
        ev = self.dec.feed(data, copy=False)
        if ev.shape[0] and self._t_first is None:
            self._t_first = int(ev["t"][0])
        self._blk, self._pos = ev, 0
        self.events_read += ev.shape[0]
        return True

    def close(self) -> None:
        pass


def _stream_endianness(head, fmt: str, name: str) -> str:
    """EVT 2.1's word order from the header (``little`` unless it says ``legacy``)."""
    if head is None or fmt != "evt21":
        return "little"
    try:
        return header_endianness(head, name)
    except EventFormatError as exc:
        raise SourceError(str(exc)) from None


def _header_end(buf: bytes) -> int | None:
    """Where a ``%`` header ends in ``buf``, or None if more bytes are needed."""
    pos = 0
    while buf[pos:pos + 1] == b"%":
        end = buf.find(b"\n", pos)
        if end < 0:
            return None
        line = buf[pos + 1:end].strip().lower()
        pos = end + 1
        if line == b"end":
            return pos
    return pos if pos < len(buf) else None


# ---- added background ----------------------------------------------------------------------


@dataclass(frozen=True)
class Burst:
    """``rate_mev_s`` from ``start_ms`` (after the stream's first event) for ``duration_ms``."""

    rate_mev_s: float
    start_ms: float
    duration_ms: float

    @classmethod
    def parse(cls, text: str) -> Burst:
        try:
            rate, start, dur = (float(v) for v in text.split(","))
        except ValueError:
            raise SourceError(f"--burst {text!r}: expected RATE_MEV_S,START_MS,DURATION_MS"
                              ) from None
        if rate < 0 or start < 0 or dur <= 0:
            raise SourceError(f"--burst {text!r}: rate, start must be >= 0, duration > 0")
        return cls(rate, start, dur)


@nb.njit(cache=True, nogil=True)
def _background(out, k0, t_lo, span, n, width, height, state):
    """n events in [t_lo, t_lo + span): stratified uniform times (sorted by construction),
    uniform pixel and polarity from a xorshift64 generator."""
    s = state[0]
    inv53 = 1.0 / 9007199254740992.0
    for k in range(n):
        s ^= s << np.uint64(13)
        s ^= s >> np.uint64(7)
        s ^= s << np.uint64(17)
        u = float(s >> np.uint64(11)) * inv53
        r = s * np.uint64(0x2545F4914F6CDD1D)
        lo = r & np.uint64(0xFFFFFFFF)
        hi = r >> np.uint64(32)
        e = out[k0 + k]
        e.t = t_lo + np.int64((k + u) * span / n)
        e.x = np.uint16((lo * np.uint64(width)) >> np.uint64(32))
        e.y = np.uint16((hi * np.uint64(height)) >> np.uint64(32))
        e.p = np.uint8((s >> np.uint64(3)) & np.uint64(1))
    state[0] = s
    return k0 + n


@nb.njit(cache=True, nogil=True)
def _merge(a, b, nb_, out):
    """Merge stream ``a`` with sorted ``b[:nb_]`` into ``out`` (a first on ties)."""
    i = j = k = 0
    na = a.shape[0]
    while i < na or j < nb_:
        if j >= nb_ or (i < na and a[i].t <= b[j].t):
            e = a[i]
            i += 1
        else:
            e = b[j]
            j += 1
        o = out[k]
        o.t, o.x, o.y, o.p = e.t, e.x, e.y, e.p
        k += 1
    return k


class BackgroundSource:
    """``inner`` plus uniform background events at ``rate_mev_s`` (and an optional burst)."""

    def __init__(self, inner, rate_mev_s: float, burst: Burst | None = None, seed: int = 0,
                 max_events: int = 1 << 17):
        if rate_mev_s < 0:
            raise SourceError(f"--rate-mev-s must be >= 0, got {rate_mev_s}")
        self.inner = inner
        # looked up once: read_ahead runs every paced step, and not every inner source has it
        self._inner_read_ahead = getattr(inner, "read_ahead", None)
        self.rate, self.burst = float(rate_mev_s), burst
        self.width, self.height = inner.width, inner.height
        self.live = inner.live
        self.max_events = int(max_events)
        self._bg = np.zeros(self.max_events, EVENT_DTYPE)
        self._out = np.zeros(self.max_events + (1 << 18), EVENT_DTYPE)
        self._state = np.array([(seed * 0x9E3779B97F4A7C15 + 0x2545F4914F6CDD1D) % 2**64 or 1],
                               np.uint64)
        self._t_lo: int | None = None
        self._t_last_inner = -(1 << 62)
        self._carry = 0.0
        self._burst_us: tuple[int, int] | None = None
        self.caught_up = False
        self.at_end = False
        self.background_events = 0

    @property
    def t_first_us(self) -> int | None:
        return self.inner.t_first_us

    @property
    def counters(self) -> dict:
        return self.inner.counters

    @property
    def floor_us(self) -> int:
        return self.inner.floor_us

    @floor_us.setter
    def floor_us(self, value: int) -> None:
        self.inner.floor_us = value
        if self._t_lo is not None and value > self._t_lo:  # the clock jumped on: no background
            self._t_lo = value                               # for the time it jumped over

    @property
    def events_read(self) -> int:
        return self.inner.events_read + self.background_events

    def describe(self) -> dict:
        d = self.inner.describe()
        d["background_mev_s"] = self.rate
        if self.burst:
            d["burst"] = {"rate_mev_s": self.burst.rate_mev_s, "start_ms": self.burst.start_ms,
                          "duration_ms": self.burst.duration_ms}
        return d

    def _start(self) -> bool:
        t0 = self.inner.t_next()
        if t0 is None:
            return False
        self._t_lo = t0
        if self.burst:
            a = t0 + int(self.burst.start_ms * 1000)
            self._burst_us = (a, a + int(self.burst.duration_ms * 1000))
        return True

    def _rate_at(self, t: int) -> float:
        """Events per µs at time t (the burst replaces the base rate)."""
        b = self._burst_us
        if b is not None and b[0] <= t < b[1]:
            return self.burst.rate_mev_s
        return self.rate

    def _limit(self, upto: int) -> int:
        """Cut the span so the background of one call fits its buffer."""
        top = max(self.rate, self.burst.rate_mev_s if self.burst else 0.0)
        if top <= 0:
            return upto
        most = self._t_lo + max(1, int(self.max_events / top) - 1)
        return min(upto, most)

    def _generate(self, t_lo: int, t_hi: int) -> int:
        b = self._burst_us
        if b is None or t_hi <= b[0] or t_lo >= b[1]:  # one rate over the whole span
            want = self._rate_at(t_lo) * (t_hi - t_lo) + self._carry
            k = min(int(want), self.max_events)
            self._carry = want - int(want)
            return _background(self._bg, 0, t_lo, t_hi - t_lo, k, self.width, self.height,
                               self._state) if k else 0
        n, t = 0, t_lo
        edges = sorted({min(max(b[0], t_lo), t_hi), min(max(b[1], t_lo), t_hi), t_hi})
        for edge in edges:
            if edge <= t:
                continue
            want = self._rate_at(t) * (edge - t) + self._carry
            k = int(want)
            self._carry = want - k
            k = min(k, self.max_events - n)
            n = _background(self._bg, n, t, edge - t, k, self.width, self.height, self._state)
            t = edge
        return n

    def next_chunk(self, upto_us: int) -> np.ndarray:
        if self._t_lo is None and not self._start():
            self.at_end = self.caught_up = True
            return _EMPTY
        lim = self._limit(upto_us)
        ev = self.inner.next_chunk(lim)
        if ev.shape[0]:
            self._t_last_inner = max(self._t_last_inner, int(ev["t"][ev.shape[0] - 1]))
        if self.inner.at_end:
            t_hi = min(lim, self._t_last_inner + 1)
        elif self.inner.caught_up:
            t_hi = lim
        else:
            t_hi = self._t_last_inner + 1 if ev.shape[0] else self._t_lo
        t_hi = max(t_hi, self._t_lo)
        n = self._generate(self._t_lo, t_hi)
        self._t_lo = t_hi
        self.background_events += n
        self.caught_up = self.inner.caught_up and lim == upto_us
        self.at_end = self.inner.at_end and self._t_lo >= self._t_last_inner + 1
        if self.inner.at_end:
            self.caught_up = True
        if n == 0:
            return ev
        need = ev.shape[0] + n
        if need > self._out.shape[0]:
            self._out = np.zeros(2 * need, EVENT_DTYPE)  # only if a block was unusually dense
        k = _merge(ev, self._bg, n, self._out)
        return self._out[:k]

    def t_next(self) -> int | None:
        return self.inner.t_next()

    def read_ahead(self, until_us: int) -> None:
        if self._inner_read_ahead is not None:
            self._inner_read_ahead(until_us)

    def buffered_until(self) -> int:
        return self.inner.buffered_until()

    def close(self) -> None:
        self.inner.close()


def warm_up() -> None:
    """Compile (or load from cache) the source kernels before a timed loop."""
    a = np.zeros(4, EVENT_DTYPE)
    a["t"] = [1, 2, 3, 4]
    bg = np.zeros(8, EVENT_DTYPE)
    out = np.zeros(16, EVENT_DTYPE)
    _cut(a["t"], 0, 3, FLOOR_NONE)
    n = _background(bg, 0, 0, 10, 4, 640, 480, np.ones(1, np.uint64))
    _merge(a[:4], bg, n, out)


def open_source(spec: str, profile, *, geometry=None, repeat: int = 1, rate_mev_s: float = 0.0,
                burst: Burst | None = None, paced: bool = False, seed: int = 0,
                follow: bool = False, idle_s: float | None = None, fmt: str | None = None):
    """A source from the command line's ``--source``: a file or folder, or ``-`` for stdin
    (``fmt`` names the format of a headerless stream); with ``follow`` a RAW file still being
    written, or a DV stream (``runtime.live``)."""
    geo = geometry
    if isinstance(geo, str):
        from edge_ttc.events.header import parse_geometry_text

        geo = parse_geometry_text(geo)
    live = follow or is_live_spec(spec)
    if live and repeat != 1:
        raise SourceError("--repeat needs a file source, not a live one")
    if live:
        from edge_ttc.runtime.live import DEFAULT_IDLE_S, open_live

        src = open_live(spec, profile, geometry=geo, follow=follow,
                        idle_s=DEFAULT_IDLE_S if idle_s is None else idle_s)
    elif spec == "-":
        if repeat != 1:
            raise SourceError("--repeat needs a file source, not stdin")
        src = StreamSource(0, geo, fmt=fmt,
                           default_geometry=(profile.sensor.width, profile.sensor.height))
    else:
        try:
            src = FileSource(spec, geo, repeat=repeat,
                             align_us=profile.filterbank.readout_period_us,
                             block_bytes=PACED_BLOCK_BYTES if paced else FAST_BLOCK_BYTES)
        except EventFormatError as exc:
            raise SourceError(str(exc)) from None
    if rate_mev_s > 0 or burst is not None:
        src = BackgroundSource(src, rate_mev_s, burst, seed=seed)
    return src


def is_live_spec(spec: str) -> bool:
    """A DV network stream or camera (``runtime.live``), not a file."""
    return spec.startswith("tcp://") or spec == "inivation" or spec.startswith("inivation:")
