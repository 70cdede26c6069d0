"""`edge-ttc info`: what is in an event recording (format, geometry, counts, rates, triggers)."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

HELP = "describe an event recording: format, geometry, event count, time span, rates, triggers"
PEAK_BIN_US = 1000  # peak rate is the busiest 1 ms


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", metavar="FILE|FOLDER",
                        help="recording: EVT 3.0 / 2.1 / 2.0 RAW, DAT, AEDAT4, or a recording "
                             "folder (its events.raw), as run and profile take it")
    parser.add_argument("file", nargs="?", metavar="FILE",
                        help="the same as --source FILE (kept for the shorter spelling)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--geometry", metavar="WxH", help="sensor size, for files whose header does not state it"
    )
    parser.add_argument(
        "--example",
        action="store_true",
        help="describe a small looming-object recording that edge-ttc writes itself",
    )


def summarize(path: str, geometry: str | None = None) -> dict:
    """Stream the file once and gather the figures `info` prints."""
    from edge_ttc.events import EventReader

    reader = EventReader(path, geometry)
    n = n_on = 0
    t_min, t_max = np.iinfo(np.int64).max, np.iinfo(np.int64).min
    bins: dict[int, int] = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for block in reader.blocks():
            n += block.size
            n_on += int(block["p"].sum(dtype=np.int64))
            t_min = min(t_min, int(block["t"].min()))
            t_max = max(t_max, int(block["t"].max()))
            keys, counts = np.unique(block["t"] // PEAK_BIN_US, return_counts=True)
            for k, c in zip(keys.tolist(), counts.tolist(), strict=True):
                bins[k] = bins.get(k, 0) + c
    info = reader.info
    duration = (t_max - t_min) / 1e6 if n else 0.0
    triggers = reader.triggers()
    return {
        "path": info.path,
        "format": info.format,
        "width": info.width,
        "height": info.height,
        "geometry_source": info.geometry_source,
        "events": n,
        "events_on": n_on,
        "t_min_us": t_min if n else None,
        "t_max_us": t_max if n else None,
        "duration_s": duration,
        "rate_mev_s": n / duration / 1e6 if duration > 0 else 0.0,
        "peak_rate_mev_s": max(bins.values()) / PEAK_BIN_US if bins else 0.0,
        "triggers": int(triggers.size),
        "dropped_out_of_geometry": reader.counters.get("out_of_geometry", 0),
        "corrupt_words": reader.counters.get("corrupt_words", 0),
        "truncated": bool(reader.counters.get("truncated_bytes", 0)),
        "header": info.header,
        "warnings": [str(w.message) for w in caught],
    }


def _print_text(s: dict) -> None:
    rows = [
        ("file", s["path"]),
        ("format", s["format"]),
        ("geometry", "not stated (commands that map pixels ask for --geometry WxH)"
         if s["geometry_source"] == "unstated"
         else f"{s['width']}x{s['height']} (from {s['geometry_source']})"),
        ("events", f"{s['events']} ({s['events_on']} ON)"),
        ("time", f"{s['t_min_us']} .. {s['t_max_us']} µs ({s['duration_s']:.6f} s)"),
        ("rate", f"{s['rate_mev_s']:.3f} Mev/s mean, {s['peak_rate_mev_s']:.3f} Mev/s peak (1 ms)"),
        ("triggers", str(s["triggers"])),
        ("dropped", f"{s['dropped_out_of_geometry']} outside geometry, "
                    f"{s['corrupt_words']} corrupt words"),
    ]
    for key, value in rows:
        print(f"{key:>9}: {value}")


def run(args: argparse.Namespace) -> int:
    from edge_ttc.errors import EdgeTTCError
    from edge_ttc.events import events_file

    if args.source and args.file:
        raise EdgeTTCError("give the recording once: --source FILE or FILE, not both")
    given = args.source or args.file
    if args.example == bool(given):
        raise EdgeTTCError("give a recording (--source FILE|FOLDER) or --example (one of them)")
    with tempfile.TemporaryDirectory() as tmp:
        path = str(events_file(given)) if given else None
        if args.example:
            from edge_ttc.events.example import write_example

            path = str(write_example(Path(tmp) / "example.raw"))
        elif (Path(path) / "events.raw").is_file():  # a recording folder, as `run` takes
            path = str(Path(path) / "events.raw")
        summary = summarize(path, args.geometry)
    for message in summary["warnings"]:
        print(f"edge-ttc info: warning: {message}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_text(summary)
    return 0
