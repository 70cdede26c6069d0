"""Decode benchmark: our readers against faery and expelliarmus on the same 20 M-event files.

Everything runs pinned to one core, so the figures are events per second per core. Each tool
is timed in two modes, like against like:

- ``stream``: iterate the file in chunks and touch every chunk (faery's stream, expelliarmus'
  ``read_chunk``, our ``EventReader.blocks(reuse=True)``, which decodes from memory-mapped
  windows of the file; ``edge_ttc_unmapped`` is the same with plain reads, as the real-time
  runtime does it, reported beside the others but not a peer);
- ``whole``: one array with every event (expelliarmus' ``read``, faery's chunks concatenated,
  our ``read_events``), which pays for allocating and faulting in the result.

The files are the shared real recordings (Gen4.1 EVT 3.0 with vector words, Gen3 EVT 2.0),
tiled with time continuing to 20 M events and written by our writer; a synthetic stream with
row runs stands in when the shared data is absent. The streaming RSS figure comes from a
separate process that streams a file of at least 2 GB.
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

OURS_UNMAPPED = "edge_ttc_unmapped"
HELP = "decode speed against faery and expelliarmus (one core), and streaming RSS"

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
SOURCES = {
    "evt3": ("expelliarmus_evt3_gen41_219596ev.raw", (1280, 720)),
    "evt2": ("expelliarmus_evt2_gen3_539481ev.raw", (640, 480)),
}


def _tile(ev: np.ndarray, n: int) -> np.ndarray:
    ev = ev[np.argsort(ev["t"], kind="stable")]
    period = int(ev["t"][-1] - ev["t"][0]) + 1
    k = -(-n // ev.size)
    out = np.tile(ev, k)[:n]
    out["t"] += (np.arange(n, dtype=np.int64) // ev.size) * period - ev["t"][0]
    return out


def _synthetic(n: int, width: int, height: int, seed: int = 0) -> np.ndarray:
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


def make_files(out_dir: Path, n_events: int) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {}
    for fmt, (name, (w, h)) in SOURCES.items():
        path = out_dir / f"bench_{n_events}_{fmt}.raw"
        if not path.exists():
            src = REAL / name
            ev = _tile(read_events(src), n_events) if src.exists() else _synthetic(n_events, w, h)
            write_events(path, ev, w, h, format=fmt)
        files[fmt] = path
    return files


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
    return lambda: sum(b.size for b in EventReader(path, block_bytes=1 << 20, mapped=mapped)
                       .blocks(reuse=True))


def _faery(path: Path, mode: str) -> Callable[[], int] | None:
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
    if mode == "whole":
        return lambda: Wizard(encoding=fmt, fpath=str(path)).read().size

    def chunks() -> int:
        wiz = Wizard(encoding=fmt, fpath=str(path), chunk_size=1 << 19)
        return sum(c.size for c in wiz.read_chunk())

    return chunks


def bench_format(path: Path, fmt: str, repeat: int) -> dict:
    result: dict = {"file": str(path), "bytes": path.stat().st_size}
    for mode in ("stream", "whole"):
        row: dict = {}
        tools = {"edge_ttc": _ours(path, mode), "faery": _faery(path, mode),
                 "expelliarmus": _expelliarmus(path, mode, fmt)}
        if mode == "stream":  # also the runtime's way: plain reads, no memory map
            tools[OURS_UNMAPPED] = _ours(path, mode, mapped=False)
        for name, fn in tools.items():
            if fn is None:
                row[name] = None  # not installed: pip install '.[bench]'
                continue
            seconds, n = _best(fn, repeat)
            row[name] = {"mev_s": round(n / seconds / 1e6, 1), "events": n}
        peers = {k: v["mev_s"] for k, v in row.items()
                 if k not in ("edge_ttc", OURS_UNMAPPED) and v}
        if peers:
            fastest = max(peers, key=peers.get)
            row["fastest_peer"] = fastest
            row["ratio_vs_fastest_peer"] = round(row["edge_ttc"]["mev_s"] / peers[fastest], 2)
        result[mode] = row
    return result


def stream_rss(path: Path, min_bytes: int) -> dict:
    """Stream a file of at least ``min_bytes`` (the body repeated; time keeps wrapping forward)
    in a fresh process and report its peak RSS."""
    big = path.with_name(path.stem + f"_x{min_bytes >> 20}MiB.raw")
    if not big.exists() or big.stat().st_size < min_bytes:
        data = path.read_bytes()
        end = data.index(b"% end\n") + 6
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
                     repeat: int = 3, rss_bytes: int = 2 << 30, pin: bool = True) -> dict:
    if pin and hasattr(os, "sched_setaffinity"):  # per-core figures
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    files = make_files(out_dir, n_events)
    report = {"events_per_file": n_events, "cores": 1}
    for fmt, path in files.items():
        report[fmt] = bench_format(path, fmt, repeat)
    if rss_bytes:
        report["streaming_rss"] = stream_rss(files["evt3"], rss_bytes)
    return report


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--events", type=int, default=20_000_000, help="events per test file")
    parser.add_argument("--out", type=Path, default=Path("bench-out"),
                        help="folder for the generated test files (kept for reruns)")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs per tool (best kept)")
    parser.add_argument("--rss-gb", type=float, default=2.0,
                        help="size of the streaming-RSS file in GiB (0 skips it)")


def run(args: argparse.Namespace) -> dict:
    return run_decode_bench(args.events, args.out, args.repeat, int(args.rss_gb * (1 << 30)))
