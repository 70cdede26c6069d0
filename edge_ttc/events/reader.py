"""Opening event recordings: format detection by content, streaming decode, rechunking.

``StreamDecoder`` turns bytes of a RAW/DAT body into events whatever the cut points, so the
same code serves files, stdin and a live camera. AEDAT4 is packet-based and read through the
``aedat`` package instead.
"""

from __future__ import annotations

import mmap
import os
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edge_ttc.errors import EventFormatError, EventFormatWarning
from edge_ttc.events import dat, evt2, evt3, evt21
from edge_ttc.events.dtype import EVENT_DTYPE, TRIGGER_DTYPE
from edge_ttc.events.header import (
    MAX_HEADER_BYTES,
    header_endianness,
    header_evt_version,
    header_geometry,
    parse_geometry_text,
    parse_header,
)

FORMATS = ("evt3", "evt2", "evt21", "dat", "aedat4")
RAW_VERSIONS = ("evt3", "evt2", "evt21")
AEDAT4_MAGIC = b"#!AER-DAT4.0"
# Streaming read size: large enough to amortise a call, small enough that the events of a block
# (up to 13 bytes per word) stay in the core's cache (4 MB blocks streamed 1.3-2x slower).
BLOCK_BYTES = 256 << 10
TRIGGER_BLOCK = 4096
MAP_WINDOW = 16 << 20  # bytes of a file mapped at a time when streaming (RSS +16 MB)

_KERNELS: dict[str, tuple[Callable, np.dtype, int]] = {
    # format: (kernel, word dtype, max events per word)
    "evt3": (evt3.decode_words, np.dtype("<u2"), evt3.MAX_EVENTS_PER_WORD),
    "evt2": (evt2.decode_words, np.dtype("<u4"), 1),
    "evt21": (evt21.decode_words, np.dtype("<u8"), evt21.MAX_EVENTS_PER_WORD),
    "dat": (dat.decode_words, np.dtype("<u8"), 1),
}

Geometry = tuple[int, int] | str | None


@dataclass(frozen=True)
class RecordingInfo:
    """What a recording's header says, before any event is decoded."""

    path: str
    format: str
    width: int
    height: int
    header: dict[str, str] = field(default_factory=dict)
    body_offset: int = 0
    size_bytes: int = 0
    geometry_source: str = "header"
    endianness: str = "little"  # EVT 2.1 only: "legacy" has the 32-bit halves swapped


def _as_geometry(geometry: Geometry) -> tuple[int, int] | None:
    if geometry is None:
        return None
    if isinstance(geometry, str):
        return parse_geometry_text(geometry)
    width, height = (int(v) for v in geometry)
    if width <= 0 or height <= 0:
        raise EventFormatError(f"bad geometry {geometry!r}: width and height must be positive")
    return width, height


def _check_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    if not p.exists():
        raise EventFormatError(f"{p}: no such file")
    if p.is_dir():
        raise EventFormatError(f"{p}: is a directory, not an event recording")
    if p.stat().st_size == 0:
        raise EventFormatError(f"{p}: empty file")
    return p


def events_file(path: str | os.PathLike) -> Path:
    """The event file a command reads for ``path``: the file itself, or a recording folder's
    ``events.raw`` (the simulator's and the rig's format), so every command takes either."""
    p = Path(path)
    if p.is_dir():
        if not (p / "events.raw").is_file():
            raise EventFormatError(f"{p}: a folder without events.raw; expected an event file "
                                   "(EVT 3.0 / 2.1 / 2.0 RAW, DAT, AEDAT4) or a recording folder")
        return p / "events.raw"
    if not p.exists():
        raise EventFormatError(f"{p}: no such file or folder; expected an event file or a "
                               "recording folder")
    return p


UNSTATED_GEOMETRY = (1 << 14, 1 << 14)  # a DAT file's address range, when it states no size


def _resolve_geometry(path: Path, stated: tuple[int, int] | None, given: Geometry, hint: str):
    explicit = _as_geometry(given)
    if stated and explicit and stated != explicit:
        raise EventFormatError(
            f"{path}: header says {stated[0]}x{stated[1]} but {explicit[0]}x{explicit[1]} was given"
        )
    if stated:
        return stated, "header"
    if explicit:
        return explicit, "argument"
    raise EventFormatError(f"{path}: {hint}; pass the sensor size (--geometry WIDTHxHEIGHT)")


def open_recording(path: str | os.PathLike, geometry: Geometry = None) -> RecordingInfo:
    """Identify a recording by its content and read its header. Raises EventFormatError."""
    p = _check_path(path)
    try:
        with p.open("rb") as f:
            head = f.read(MAX_HEADER_BYTES)
    except OSError as exc:
        raise EventFormatError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    size = p.stat().st_size
    if head.startswith(AEDAT4_MAGIC):
        return _open_aedat4(p, size, geometry)
    if not head.startswith(b"%"):
        raise EventFormatError(
            f"{p}: not an event recording (no Prophesee '%' header and no AEDAT4 signature)"
        )
    header = parse_header(head, str(p))
    text = "\n".join(header.lines)
    version = header_evt_version(header)
    endianness = "little"
    if version in RAW_VERSIONS:
        fmt, body = version, header.body_offset
        if fmt == "evt21":
            endianness = header_endianness(header, str(p))
    elif version is not None:
        raise EventFormatError(
            f"{p}: RAW encoding {version!r} is not supported ({', '.join(RAW_VERSIONS)} are)"
        )
    elif "Data file containing" in text or header.get("Version") is not None:
        fmt, body = "dat", header.body_offset + 2
        _check_dat_record(p, head, header.body_offset)
    else:
        raise EventFormatError(f"{p}: header has no '% evt' or '% format' line: unknown encoding")
    if fmt == "dat" and not header_geometry(header) and not _as_geometry(geometry):
        # N-CARS and other DAT sets state no geometry, and their events need none to be read:
        # the 14-bit address range stands in; commands that map pixels ask for --geometry.
        (width, height), source = UNSTATED_GEOMETRY, "unstated"
    else:
        (width, height), source = _resolve_geometry(
            p, header_geometry(header), geometry, "header states no geometry"
        )
    return RecordingInfo(str(p), fmt, width, height, header.as_dict(), body, size, source,
                         endianness)


def _check_dat_record(path: Path, head: bytes, offset: int) -> None:
    if len(head) < offset + 2:
        raise EventFormatError(f"{path}: DAT file ends before its event type/size bytes")
    kind, size = head[offset], head[offset + 1]
    if kind not in dat.EVENT_TYPES or size != dat.RECORD_BYTES:
        raise EventFormatError(
            f"{path}: DAT event type 0x{kind:02x} size {size} is not supported "
            "(Event2d/EventCD, 8 bytes)"
        )


def _open_aedat4(path: Path, size: int, geometry: Geometry) -> RecordingInfo:
    import aedat

    try:
        streams = aedat.Decoder(str(path)).id_to_stream()
    except Exception as exc:  # the Rust decoder raises plain exceptions on bad files
        raise EventFormatError(f"{path}: bad AEDAT4 file: {exc}") from exc
    event_streams = [s for s in streams.values() if s.get("type") == "events"]
    if not event_streams:
        raise EventFormatError(f"{path}: AEDAT4 file has no event stream")
    s = event_streams[0]
    stated = (int(s["width"]), int(s["height"])) if "width" in s else None
    (width, height), source = _resolve_geometry(path, stated, geometry, "no event stream size")
    header = {"streams": ",".join(f"{k}:{v.get('type')}" for k, v in sorted(streams.items()))}
    return RecordingInfo(str(path), "aedat4", width, height, header, 0, size, source)


class StreamDecoder:
    """Decode a RAW EVT 2.0/2.1/3.0 or DAT body fed in arbitrary byte pieces.

    ``feed(data)`` returns the events completed by ``data``: a new array, or with
    ``copy=False`` a view of the decoder's own buffer that the next call overwrites (no
    allocation per call: what a real-time loop wants). Partial words carry to the next call.
    ``close()`` reports a cut last word as truncation. Counters say what was skipped or
    dropped; triggers accumulate apart. ``endianness="legacy"`` is EVT 2.1's older word order.
    """

    def __init__(self, fmt: str, width: int, height: int, source: str = "<stream>",
                 endianness: str = "little"):
        if fmt not in _KERNELS:
            raise EventFormatError(f"{source}: no streaming decoder for format {fmt!r}")
        if endianness not in ("little", "legacy") or (endianness == "legacy" and fmt != "evt21"):
            raise EventFormatError(f"{source}: endianness {endianness!r} is not one of {fmt}'s")
        self.format = fmt
        self.source = source
        self._kernel, self._word, self._per_word = _KERNELS[fmt]
        self._legacy = endianness == "legacy"
        if fmt == "evt21":
            self._state = evt21.new_state(width, height, self._legacy)
        else:
            self._state = {"evt3": evt3, "evt2": evt2, "dat": dat}[fmt].new_state(width, height)
        self._counters = np.zeros(len(evt3.COUNTER_NAMES), dtype=np.int64)
        self._carry = b""
        self._out = np.empty(0, EVENT_DTYPE)  # reused when feed(copy=False)
        self._trig = np.empty(TRIGGER_BLOCK, TRIGGER_DTYPE)
        self._triggers: list[np.ndarray] = []
        self.truncated_bytes = 0

    def feed(self, data: bytes | bytearray | memoryview | np.ndarray,
             copy: bool = True) -> np.ndarray:
        buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data
        buf = buf.reshape(-1).view(np.uint8)
        size = self._word.itemsize
        if self._carry:
            need = size - len(self._carry)
            head = self._carry + buf[:need].tobytes()
            if len(head) < size:
                self._carry = head
                return np.empty(0, EVENT_DTYPE)
            first = self._decode(np.frombuffer(head, dtype=self._word), copy=True)
            rest = self._feed_aligned(buf[need:], copy)
            return np.concatenate([first, rest]) if first.size else rest
        return self._feed_aligned(buf, copy)

    def _feed_aligned(self, buf: np.ndarray, copy: bool) -> np.ndarray:
        size = self._word.itemsize
        n_words = buf.size // size
        self._carry = buf[n_words * size :].tobytes()
        return self._decode(buf[: n_words * size].view(self._word), copy)

    def _room(self, words: np.ndarray) -> int:
        """Output records ``words`` need: one per word for the formats that carry at most one
        event a word, else the count of events the vector words can hold."""
        if self.format == "evt3":
            return evt3.max_events(words) + evt3.MAX_EVENTS_PER_WORD
        if self.format == "evt21":
            return evt21.max_events(words, self._legacy) + evt21.MAX_EVENTS_PER_WORD
        return words.size + 1

    def _decode(self, words: np.ndarray, copy: bool) -> np.ndarray:
        if copy:
            out = np.empty(self._room(words), EVENT_DTYPE)
        else:
            # The reused buffer holds a record per word at least, is sized by counting only
            # when it must be replaced, and grows when a block needs more (vector-dense): no
            # counting pass per block.
            if self._out.size < words.size + 16:
                self._out = np.empty(max(self._room(words), words.size + 16), EVENT_DTYPE)
            out = self._out
        trig = self._trig
        start, n_out, n_trig = 0, 0, 0
        while True:
            start, n_out, n_trig = self._kernel(
                words, start, out, n_out, trig, n_trig, self._state, self._counters
            )
            if n_trig == trig.size:
                self._triggers.append(trig.copy())
                n_trig = 0
            if start >= words.size:
                break
            if out.size - n_out < self._per_word:
                out = _grow(out, n_out, self._room(words[start:]))
                if not copy:
                    self._out = out
        if n_trig:
            self._triggers.append(trig[:n_trig].copy())
        if not copy:
            return out[:n_out]
        # Shrinking in place gives the unused tail back (a large array's pages were never
        # touched) without the copy a slice's .copy() would make.
        out.resize(n_out, refcheck=False)
        return out

    def close(self) -> None:
        """End of input: a partial last word is a truncated recording (warned, not raised)."""
        if self._carry:
            self.truncated_bytes = len(self._carry)
            warnings.warn(
                f"{self.source}: truncated: the last {len(self._carry)} byte(s) are a cut word; "
                "every complete event was decoded",
                EventFormatWarning,
                stacklevel=2,
            )
            self._carry = b""

    @property
    def counters(self) -> dict[str, int]:
        c = {name: int(v) for name, v in zip(evt3.COUNTER_NAMES, self._counters, strict=True)}
        c["truncated_bytes"] = self.truncated_bytes
        return c

    def triggers(self) -> np.ndarray:
        if not self._triggers:
            return np.empty(0, TRIGGER_DTYPE)
        return np.concatenate(self._triggers)


def _grow(out: np.ndarray, n_used: int, extra: int) -> np.ndarray:
    bigger = np.empty(max(2 * out.size, n_used + extra + 16), EVENT_DTYPE)
    bigger[:n_used] = out[:n_used]
    return bigger


def warn_counters(source: str, counters: dict[str, int]) -> None:
    """Say what a decode skipped: corrupt words and events outside the sensor geometry."""
    if counters.get("corrupt_words"):
        warnings.warn(
            f"{source}: skipped {counters['corrupt_words']} corrupt word(s); good events kept",
            EventFormatWarning,
            stacklevel=3,
        )
    if counters.get("out_of_geometry"):
        warnings.warn(
            f"{source}: dropped {counters['out_of_geometry']} event(s) outside the sensor geometry",
            EventFormatWarning,
            stacklevel=3,
        )
    if counters.get("time_steps_back"):
        warnings.warn(
            f"{source}: {counters['time_steps_back']} TIME_HIGH word(s) stepped back across the "
            "time wrap (a corrupt word and the one after it); the clock was kept",
            EventFormatWarning,
            stacklevel=3,
        )


class EventReader:
    """A recording opened for decoding; iterate ``blocks()`` for events in bounded memory.

    After the iteration ends, ``counters`` and ``triggers()`` describe the whole file.
    """

    def __init__(self, path: str | os.PathLike, geometry: Geometry = None,
                 block_bytes: int = BLOCK_BYTES, mapped: bool = True):
        self.info = open_recording(path, geometry)
        self.block_bytes = block_bytes
        # Memory-mapped windows decode faster, but their page faults and unmapping (a TLB
        # shootdown on every core) land in whatever step happens to be running, so a real-time
        # loop passes mapped=False. (An A/B of the runtime here showed no difference above
        # this VM's noise, p50 1.2-2.4 ms either way: the faults are avoided on principle.)
        self.mapped = mapped
        self.counters: dict[str, int] = {}
        self._triggers = np.empty(0, TRIGGER_DTYPE)

    def blocks(self, reuse: bool = False) -> Iterator[np.ndarray]:
        """Decoded events, block by block. ``reuse=True`` yields views of one reused buffer,
        each valid only until the next block is requested (no allocation per block)."""
        if self.info.format == "aedat4":
            yield from self._aedat4_blocks()
        else:
            yield from self._raw_blocks(reuse)

    def _raw_blocks(self, reuse: bool) -> Iterator[np.ndarray]:
        info = self.info
        dec = StreamDecoder(info.format, info.width, info.height, info.path, info.endianness)
        step = self.block_bytes
        with open(info.path, "rb") as f:
            pos = info.body_offset
            windows = _mapped_windows(f, pos, info.size_bytes) if self.mapped else ()
            for body in windows:
                for k in range(0, body.size, step):
                    events = dec.feed(body[k:k + step], copy=not reuse)
                    if events.size:
                        yield events
                pos += body.size
            # Read what the mapping did not cover: a file that cannot be mapped, or bytes
            # appended since it was opened (a recording still being written).
            f.seek(pos)
            buf = bytearray(step)
            view = memoryview(buf)
            while (n := f.readinto(buf)) > 0:
                events = dec.feed(view[:n], copy=not reuse)
                if events.size:
                    yield events
        dec.close()
        self.counters = dec.counters
        self._triggers = dec.triggers()
        warn_counters(info.path, self.counters)

    def _aedat4_blocks(self) -> Iterator[np.ndarray]:
        from edge_ttc.events.aedat4 import iter_aedat4

        yield from iter_aedat4(self.info, self.counters, self._set_triggers)

    def _set_triggers(self, triggers: np.ndarray) -> None:
        self._triggers = triggers

    def triggers(self) -> np.ndarray:
        return self._triggers


def _mapped_windows(f, start: int, end: int) -> Iterator[np.ndarray]:
    """The bytes [start, end) of an open file as read-only arrays over successive memory
    maps of ``MAP_WINDOW`` bytes. Decoding straight from the page cache skips readinto's copy
    (EVT 2.0 streaming 480 -> 550 Mev/s); each window is unmapped when its array is dropped,
    so memory stays bounded. Stops quietly where the file cannot be mapped. (A file cut short
    by another process while it is mapped would fault on access; recordings are appended to,
    not truncated, and plain reads, ``mapped=False``, are there for anything else.)"""
    gran = mmap.ALLOCATIONGRANULARITY
    pos = start
    while pos < end:
        base = pos - pos % gran
        length = min(MAP_WINDOW, end - base)
        try:
            m = mmap.mmap(f.fileno(), length, offset=base, access=mmap.ACCESS_READ)
        except (OSError, ValueError):
            return
        yield np.frombuffer(m, np.uint8)[pos - base:]
        pos = base + length


def read_events(path: str | os.PathLike, geometry: Geometry = None) -> np.ndarray:
    """Every CD event of a recording, as one ``EVENT_DTYPE`` array in file order."""
    reader = EventReader(path, geometry)
    info = reader.info
    if info.format == "aedat4":
        parts = list(reader.blocks())
        return np.concatenate(parts) if parts else np.empty(0, EVENT_DTYPE)
    # One pass over the memory-mapped body straight into the result: no copy of the file.
    dec = StreamDecoder(info.format, info.width, info.height, info.path, info.endianness)
    if info.size_bytes > info.body_offset:
        body = np.memmap(info.path, dtype=np.uint8, mode="r", offset=info.body_offset)
        events = dec.feed(body)
        del body
    else:
        events = np.empty(0, EVENT_DTYPE)
    dec.close()
    warn_counters(info.path, dec.counters)
    return events


def read_triggers(path: str | os.PathLike, geometry: Geometry = None) -> np.ndarray:
    """External trigger edges of a recording (``TRIGGER_DTYPE``), kept apart from CD events."""
    reader = EventReader(path, geometry)
    for _ in reader.blocks():
        pass
    return reader.triggers()


def iter_events(
    path: str | os.PathLike,
    chunk_events: int | None = None,
    window_us: int | None = None,
    geometry: Geometry = None,
) -> Iterator[np.ndarray]:
    """Stream a recording in bounded memory.

    ``chunk_events=N``: arrays of exactly N events (the last may be shorter).
    ``window_us=W``: one array per window [kW, (k+1)W) of absolute time, from the first event's
    window to the last's, empty windows included. Windows are cut in stream order at the first
    event at or past the boundary, so the few events a sensor stamps slightly late (EVT 3.0
    TIME_LOW steps back a few µs) stay in the window they arrived in, never reordered.
    Neither: the decoder's natural blocks.
    """
    if chunk_events is not None and window_us is not None:
        raise ValueError("give chunk_events or window_us, not both")
    blocks = EventReader(path, geometry).blocks()
    if chunk_events is not None:
        if chunk_events <= 0:
            raise ValueError("chunk_events must be positive")
        return rechunk_count(blocks, chunk_events)
    if window_us is not None:
        if window_us <= 0:
            raise ValueError("window_us must be positive")
        return (events for _, events in rechunk_windows(blocks, window_us))
    return blocks


def rechunk_count(blocks: Iterator[np.ndarray], n: int) -> Iterator[np.ndarray]:
    """Re-cut a stream of event arrays into arrays of exactly ``n`` (last one shorter)."""
    pending: list[np.ndarray] = []
    have = 0
    for block in blocks:
        pos = 0
        while block.size - pos + have >= n:
            take = n - have
            piece = block[pos : pos + take]
            yield np.concatenate([*pending, piece]) if pending else piece.copy()
            pending, have, pos = [], 0, pos + take
        if pos < block.size:
            pending.append(block[pos:])
            have += block.size - pos
    if have:
        yield np.concatenate(pending)


def rechunk_windows(
    blocks: Iterator[np.ndarray], window_us: int
) -> Iterator[tuple[int, np.ndarray]]:
    """Re-cut a stream of event arrays into ``(window_start_us, events)`` time windows."""
    pending: list[np.ndarray] = []
    current: int | None = None  # index of the open window
    for block in blocks:
        if not block.size:
            continue
        win = np.maximum.accumulate(block["t"] // window_us)
        if current is not None:
            win = np.maximum(win, current)
        else:
            current = int(win[0])
        cuts = np.flatnonzero(np.diff(win)) + 1
        starts = np.concatenate([[0], cuts])
        ends = np.concatenate([cuts, [block.size]])
        for s, e in zip(starts, ends, strict=True):
            w = int(win[s])
            while current < w:
                yield current * window_us, _take(pending)
                pending = []
                current += 1
            pending.append(block[s:e])
    if current is not None:
        yield current * window_us, _take(pending)


def _take(parts: list[np.ndarray]) -> np.ndarray:
    if not parts:
        return np.empty(0, EVENT_DTYPE)
    return parts[0].copy() if len(parts) == 1 else np.concatenate(parts)
