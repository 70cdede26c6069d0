"""Arguments and loading shared by `edge-ttc mocap`, `calibrate` and `recording`."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from edge_ttc.rig.errors import RigError, RigWarning
from edge_ttc.rig.mocap import FORMATS


def add_mocap_arguments(p: argparse.ArgumentParser, csv_flag: str = "--mocap") -> None:
    p.add_argument(csv_flag, dest="csv", required=True, metavar="CSV",
                   help="motion-capture CSV export")
    p.add_argument("--format", choices=FORMATS, required=True,
                   help="who wrote the CSV: VICON Nexus, OptiTrack Motive, or generic")
    p.add_argument("--units", choices=("mm", "cm", "m"), default=None,
                   help="length unit where the file does not state one (must agree if it does)")
    p.add_argument("--time-unit", choices=("s", "ms", "us"), default=None,
                   help="generic CSV: unit of the time column when its name does not say")


def add_sync_arguments(p: argparse.ArgumentParser, allow_file: bool = True) -> None:
    g = p.add_argument_group("clock sync (blinking LEDs)")
    if allow_file:
        g.add_argument("--sync", default=None, metavar="SYNC.json",
                       help="a clock sync from `edge-ttc calibrate temporal` (else found here)")
    g.add_argument("--sync-channel", default=None,
                   help="mocap analog channel recording the IR LED (e.g. 'Sync Box/IR' or 'IR')")
    g.add_argument("--sync-marker", default=None,
                   help="or: the IR LED's marker, visible only while lit (coarser)")
    g.add_argument("--led-roi", default=None, metavar="X0,Y0,X1,Y1",
                   help="sensor region of the white sync LED (default: found automatically)")
    g.add_argument("--drift", choices=("auto", "fit", "none"), default="auto",
                   help="fit the clock drift: auto = when the blinks span >= 2 s")
    g.add_argument("--offset-hint-us", type=float, default=None,
                   help="approximate DVS-minus-mocap offset, to break a tie of a regular "
                        "blink pattern")
    g.add_argument("--max-sync-sigma-us", type=float, default=300.0,
                   help="refuse a clock offset less certain than this (default 300 µs)")


def parse_roi(text: str | None) -> tuple[int, int, int, int] | None:
    if not text:
        return None
    try:
        x0, y0, x1, y1 = (int(v) for v in text.split(","))
    except ValueError:
        raise RigError(f"--led-roi expects X0,Y0,X1,Y1 (integers), got {text!r}") from None
    if x1 <= x0 or y1 <= y0:
        raise RigError(f"--led-roi {text}: empty region")
    return x0, y0, x1, y1


def load_events(path: str):
    from edge_ttc.events import open_recording, read_events

    info = open_recording(path)
    return read_events(path), info.width, info.height


def load_mocap(args):
    from edge_ttc.rig.mocap import read_mocap

    return read_mocap(args.csv, args.format, args.units, args.time_unit)


def sync_from_args(args, events, width: int, height: int, data, events_path: str):
    """The clock sync: ``--sync FILE`` if given, else found from this recording's blinks."""
    from edge_ttc.rig.sync import ClockSync, synchronise

    if getattr(args, "sync", None):
        return ClockSync.load(args.sync)
    return synchronise(events, width, height, data, channel=args.sync_channel,
                       marker=args.sync_marker, roi=parse_roi(args.led_roi), drift=args.drift,
                       offset_hint_us=args.offset_hint_us,
                       max_sigma_us=args.max_sync_sigma_us, events_source=events_path)


def show_warnings() -> warnings.catch_warnings:
    """Rig warnings as one line each on stderr (the data was usable, but look)."""

    def emit(message, category, filename, lineno, file=None, line=None):
        print(f"warning: {message}", file=sys.stderr)

    ctx = warnings.catch_warnings()
    ctx.__enter__()
    warnings.simplefilter("always", RigWarning)
    warnings.showwarning = emit
    return ctx


def print_json(obj) -> None:
    print(json.dumps(obj, indent=2))


def out_path(text: str) -> Path:
    p = Path(text)
    p.parent.mkdir(parents=True, exist_ok=True)
    return p
