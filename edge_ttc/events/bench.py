"""Decode benchmark: our readers against faery, expelliarmus and evlib, stream by stream.

The streams are what users have:

- ``evt3_gen41``, ``evt3_triggers``, ``evt2_gen3``: the shared real recordings' own bytes
  (a Gen4.1 EVT 3.0 file with vector words, a 1280x720 EVT 3.0 file with triggers, ERC and
  monitoring words, a Gen3 EVT 2.0 file), tiled by concatenating the body words with every
  TIME_HIGH shifted so time runs on: nothing is re-encoded;
- ``evt3_word_dense``: a camera-like EVT 3.0 stream at a lower rate, one ADDR_Y + ADDR_X per
  event and TIME_LOW on change;
- ``evt3_vector_dense``, ``evt21_vector_dense``: moving edges at a high rate (row runs), as
  the sensor packs them into vector words (our writer);
- ``evt21_gen3``: the Gen3 recording's events as EVT 2.1 (no EVT 2.1 recording is shared).

Everything runs pinned to one core, so the figures are events per second per core. Each tool
is timed in two modes, like against like:

- ``stream``: iterate the file in chunks and touch every chunk (faery's stream, expelliarmus'
  ``read_chunk``, our ``EventReader.blocks(reuse=True)``, which decodes from memory-mapped
  windows of the file; ``edge_ttc_unmapped`` is the same with plain reads, as the real-time
  runtime does it, reported beside the others but not a peer);
- ``whole``: one array with every event (expelliarmus' ``read``, faery's chunks concatenated,
  evlib's ``load_events``, our ``read_events``), which pays for allocating and faulting in the
  result.

A peer that cannot read a stream is reported with its error. Where no peer streams a format
(EVT 2.1: only evlib reads it, whole), the stream ratio is taken against the whole-file peers
and says so. The streaming RSS figure comes from a separate process that streams a file of at
least 2 GB.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from edge_ttc.events import EVENT_DTYPE, EventReader, read_events, write_events
from edge_ttc.events.header import MAX_HEADER_BYTES, parse_header

OURS, OURS_UNMAPPED = "edge_ttc", "edge_ttc_unmapped"
HELP = "decode speed per stream against faery, expelliarmus and evlib (one core), streaming RSS"

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
# real stream: (file, RAW format)
REAL_STREAMS = {
    "evt3_gen41": ("expelliarmus_evt3_gen41_219596ev.raw", "evt3"),
    "evt3_triggers": ("roscodecs_evt3_1280x720_triggers.raw", "evt3"),
    "evt2_gen3": ("expelliarmus_evt2_gen3_539481ev.raw", "evt2"),
}
# RAW format: (word dtype, shift of the type, bits of a TIME_HIGH value)
_WORDS = {"evt3": (np.dtype("<u2"), 12, 12), "evt2": (np.dtype("<u4"), 28, 28)}
SYNTHETIC = ("evt3_word_dense", "evt3_vector_dense", "evt21_vector_dense")
STREAM_NAMES = (*REAL_STREAMS, "evt21_gen3", *SYNTHETIC)
WORD_DENSE_RATE = 20  # events per µs: ~4.1 B/event, one TIME_LOW per ~20 events
GEOMETRY = (1280, 720)


def tile_raw(src: Path, dst: Path, fmt: str, n_events: int) -> int:
    """Write ``src``'s header and its body words repeated until ``n_events`` are reached, each
    copy's TIME_HIGH words shifted so that its first follows the last of the copy before by
    one step (the wrap where the count passes the TIME_HIGH range, as a sensor's does).
    Returns the events written (whole copies)."""
    data = src.read_bytes()
    header = parse_header(data[:MAX_HEADER_BYTES], str(src))
    word, shift, bits = _WORDS[fmt]
    body = data[header.body_offset:]
    words = np.frombuffer(body[: len(body) // word.itemsize * word.itemsize], word)
    is_high = (words >> shift) == 0x8
    high = (words[is_high] & ((1 << bits) - 1)).astype(np.int64)
    steps = np.diff(high)
    span = int(((steps + (1 << (bits - 1))) % (1 << bits) - (1 << (bits - 1))).sum())
    per_copy = read_events(src).size
    copies = max(1, -(-n_events // per_copy))
    with dst.open("wb") as f:
        f.write(data[: header.body_offset])
        for k in range(copies):
            w = words.copy()
            w[is_high] = (0x8 << shift) | ((high + k * (span + 1)) % (1 << bits))
            w.tofile(f)
    return copies * per_copy


def word_dense_evt3(dst: Path, n: int, width: int, height: int, seed: int = 0) -> int:
    """Uniform events at ``WORD_DENSE_RATE``, written as a camera writes a sparse scene: per
    event an ADDR_Y and an ADDR_X word, TIME_HIGH and TIME_LOW only when they change."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, max(1, n // WORD_DENSE_RATE), n)) + (1 << 12)
    x, y, p = rng.integers(0, width, n), rng.integers(0, height, n), rng.integers(0, 2, n)
    new_t = np.ones(n, bool)
    new_t[1:] = t[1:] != t[:-1]
    new_high = np.ones(n, bool)
    new_high[1:] = (t[1:] >> 12) != (t[:-1] >> 12)
    count = 2 + new_t + new_high
    pos = np.cumsum(count) - count  # first word of each event
    words = np.empty(int(count.sum()), np.uint16)
    words[pos[new_high]] = 0x8000 | ((t[new_high] >> 12) & 0xFFF)
    low_pos = pos + new_high
    words[low_pos[new_t]] = 0x6000 | (t[new_t] & 0xFFF)
    addr = low_pos + new_t
    words[addr] = y
    words[addr + 1] = 0x2000 | (p << 11) | x
    with dst.open("wb") as f:
        f.write(f"% evt 3.0\n% format EVT3;height={height};width={width}\n"
                f"% geometry {width}x{height}\n% end\n".encode())
        words.tofile(f)
    return n


def _tile_events(ev: np.ndarray, n: int) -> np.ndarray:
    ev = ev[np.argsort(ev["t"], kind="stable")]
    period = int(ev["t"][-1] - ev["t"][0]) + 1
    k = -(-n // ev.size)
    out = np.tile(ev, k)[:n]
    out["t"] += (np.arange(n, dtype=np.int64) // ev.size) * period - ev["t"][0]
    return out


def row_runs(n: int, width: int, height: int, seed: int = 0) -> np.ndarray:
    """Row runs of 1-20 pixels at ~20 Mev/s, the shape a moving edge gives."""
    rng = np.random.default_rng(seed)
    runs = rng.integers(1, 21, n // 5)
    starts = np.repeat(np.cumsum(runs) - runs, runs)
    idx = np.arange(starts.size) - starts
    x0 = np.repeat(rng.integers(0, width - 21, runs.size), runs)
    ev = np.empty(starts.size, EVENT_DTYPE)
    ev["t"] = np.repeat(np.cumsum(rng.integers(0, 2, runs.size)), runs)
    ev["x"] = x0 + idx
    ev["y"] = np.repeat(rng.integers(0, height, runs.size), runs)
    ev["p"] = np.repeat(rng.integers(0, 2, runs.size), runs)
    return ev[:n]


def make_streams(out_dir: Path, n_events: int, real: Path = REAL) -> dict[str, dict]:
    """Build (once; kept for reruns) every stream's file. Real streams need ``real``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    streams: dict[str, dict] = {}
    w, h = GEOMETRY
    for name, (src_name, fmt) in REAL_STREAMS.items():
        src = real / src_name
        if not src.exists():
            streams[name] = {"absent": f"{src} not found"}
            continue
        path = out_dir / f"{name}_{n_events}.raw"
        if not path.exists():
            tile_raw(src, path, fmt, n_events)
        streams[name] = {"format": fmt, "file": path, "source": f"{src_name}, tiled"}
    gen3 = real / REAL_STREAMS["evt2_gen3"][0]
    if gen3.exists():
        path = out_dir / f"evt21_gen3_{n_events}.raw"
        if not path.exists():
            write_events(path, _tile_events(read_events(gen3), n_events), 640, 480, "evt21")
        streams["evt21_gen3"] = {"format": "evt21", "file": path,
                                 "source": f"{gen3.name}'s events, written as EVT 2.1"}
    else:
        streams["evt21_gen3"] = {"absent": f"{gen3} not found"}
    for name in SYNTHETIC:
        fmt = name.split("_")[0]
        path = out_dir / f"{name}_{n_events}.raw"
        if not path.exists():
            if name == "evt3_word_dense":
                word_dense_evt3(path, n_events, w, h)
            else:
                write_events(path, row_runs(n_events, w, h), w, h, format=fmt)
        streams[name] = {"format": fmt, "file": path, "source": "synthetic"}
    return streams


def _best(fn: Callable[[], int], repeat: int) -> tuple[float, int]:
    n = fn()  # warm-up: numba compile, page cache
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        n = fn()
        best = min(best, time.perf_counter() - t0)
    return best, n


def _ours(path: Path, mode: str, mapped: bool = True) -> Callable[[], int]:
    if mode == "whole":
        return lambda: read_events(path).size
    return lambda: sum(b.size for b in EventReader(path, mapped=mapped).blocks(reuse=True))


def _faery(path: Path, mode: str, fmt: str) -> Callable[[], int] | None:
    try:
        import faery
    except ImportError:
        return None
    if mode == "whole":
        return lambda: np.concatenate(list(faery.events_stream_from_file(path))).size
    return lambda: sum(c.size for c in faery.events_stream_from_file(path))


def _expelliarmus(path: Path, mode: str, fmt: str) -> Callable[[], int] | None:
    try:
        from expelliarmus import Wizard
    except ImportError:
        return None
    if fmt not in ("evt2", "evt3"):
        return None

    def whole() -> int:
        ev = Wizard(encoding=fmt, fpath=str(path)).read()
        if ev is None:  # it prints what it did not recognise and returns nothing
            raise RuntimeError("read() returned None")
        return ev.size

    def chunks() -> int:
        wiz = Wizard(encoding=fmt, fpath=str(path), chunk_size=1 << 19)
        return sum(c.size for c in wiz.read_chunk())

    return whole if mode == "whole" else chunks


def _evlib(path: Path, mode: str, fmt: str) -> Callable[[], int] | None:
    try:
        import evlib
    except ImportError:
        return None
    if mode != "whole":
        return None  # it loads whole files only
    return lambda: len(evlib.load_events(str(path), sort=False).collect())


PEERS = {"faery": _faery, "expelliarmus": _expelliarmus, "evlib": _evlib}


def _time(fn: Callable[[], int] | None, repeat: int) -> dict | None:
    if fn is None:
        return None  # not installed (pip install '.[bench]'), or no such mode
    try:
        seconds, n = _best(fn, repeat)
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as exc:  # a peer's Rust panic is a BaseException
        first = (str(exc).splitlines() or [""])[0][:200]
        return {"error": f"{type(exc).__name__}: {first}"}
    return {"mev_s": round(n / seconds / 1e6, 1), "events": n, "seconds": seconds}


def bench_stream(path: Path, fmt: str, repeat: int) -> dict:
    result: dict = {"file": str(path), "format": fmt, "bytes": path.stat().st_size}
    for mode in ("whole", "stream"):
        row: dict = {OURS: _time(_ours(path, mode), repeat)}
        if mode == "stream":  # also the runtime's way: plain reads, no memory map
            row[OURS_UNMAPPED] = _time(_ours(path, mode, mapped=False), repeat)
        for name, make in PEERS.items():
            row[name] = _time(make(path, mode, fmt), repeat)
        result[mode] = row
    ours = result["whole"][OURS]
    result["events"] = ours["events"]
    result["bytes_per_event"] = round(result["bytes"] / max(ours["events"], 1), 2)
    for mode in ("whole", "stream"):
        _ratio(result, mode)
    return result


def _ratio(result: dict, mode: str) -> None:
    """The ratio of ours to the fastest peer that read the stream (all of it) in ``mode``, or
    where none streams it, in whole-file mode."""
    row = result[mode]
    n = row[OURS]["events"]
    peer_mode = mode
    peers = _peers(row, n)
    if not peers and mode == "stream":
        peer_mode, peers = "whole", _peers(result["whole"], n)
    if not peers:
        return
    fastest = min(peers, key=peers.get)
    row["fastest_peer"] = fastest if peer_mode == mode else f"{fastest} ({peer_mode})"
    # From the times, not the rounded rates (a slow peer on a small stream rounds to 0).
    row["ratio_vs_fastest_peer"] = round(peers[fastest] / row[OURS]["seconds"], 2)


def _peers(row: dict, n: int) -> dict[str, float]:
    """Peers that read all ``n`` events, with their best times."""
    return {k: v["seconds"] for k, v in row.items()
            if k in PEERS and v and "seconds" in v and v["events"] == n}


def stream_rss(path: Path, min_bytes: int) -> dict:
    """Stream a file of at least ``min_bytes`` (the body repeated) in a fresh process and
    report its peak RSS."""
    big = path.with_name(path.stem + f"_x{min_bytes >> 20}MiB.raw")
    if not big.exists() or big.stat().st_size < min_bytes:
        data = path.read_bytes()
        end = parse_header(data[:MAX_HEADER_BYTES], str(path)).body_offset
        with big.open("wb") as f:
            f.write(data[:end])
            written = end
            while written < min_bytes:
                f.write(data[end:])
                written += len(data) - end
    # VmHWM, not ru_maxrss: Linux carries ru_maxrss across exec from the (large) parent.
    code = (
        "import sys, time, json\n"
        "from edge_ttc.events import iter_events\n"
        "t0 = time.perf_counter(); n = 0\n"
        "for c in iter_events(sys.argv[1], chunk_events=1 << 20): n += c.size\n"
        "dt = time.perf_counter() - t0\n"
        "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
        "rss = int(hwm.split()[1]) / 1024\n"
        "print(json.dumps({'events': n, 'seconds': dt, 'max_rss_mb': rss}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(big)], capture_output=True, text=True,
                         check=True)
    res = json.loads(out.stdout)
    res["file_bytes"] = big.stat().st_size
    res["mev_s"] = round(res["events"] / res.pop("seconds") / 1e6, 1)
    res["max_rss_mb"] = round(res["max_rss_mb"], 1)
    return res


def run_decode_bench(n_events: int = 20_000_000, out_dir: Path = Path("bench-out"),
                     repeat: int = 5, rss_bytes: int = 2 << 30, pin: bool = True,
                     only: tuple[str, ...] = (), real: Path = REAL) -> dict:
    if pin and hasattr(os, "sched_setaffinity"):  # per-core figures
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    streams = make_streams(out_dir, n_events, real)
    report: dict = {"events_per_stream": n_events, "cores": 1, "streams": {}}
    ratios: dict[str, dict] = {}
    for name, s in streams.items():
        if only and name not in only:
            continue
        if "absent" in s:
            report["streams"][name] = s
            continue
        res = bench_stream(s["file"], s["format"], repeat)
        res["source"] = s["source"]
        report["streams"][name] = res
        ratios[name] = {m: res[m].get("ratio_vs_fastest_peer") for m in ("whole", "stream")}
    report["ratios"] = ratios
    found = [r for v in ratios.values() for r in v.values() if r is not None]
    report["min_ratio"] = min(found) if found else None
    gen41 = report["streams"].get("evt3_gen41", {})
    if rss_bytes and "file" in gen41:
        report["streaming_rss"] = stream_rss(Path(gen41["file"]), rss_bytes)
    return report


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--events", type=int, default=20_000_000, help="events per stream")
    parser.add_argument("--out", type=Path, default=Path("bench-out"),
                        help="folder for the generated stream files (kept for reruns)")
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per tool (best kept)")
    parser.add_argument("--rss-gb", type=float, default=2.0,
                        help="size of the streaming-RSS file in GiB (0 skips it)")
    parser.add_argument("--stream", action="append", default=[], choices=STREAM_NAMES,
                        help="only this stream (repeatable)")


def run(args: argparse.Namespace) -> dict:
    return run_decode_bench(args.events, args.out, args.repeat, int(args.rss_gb * (1 << 30)),
                            only=tuple(args.stream))
