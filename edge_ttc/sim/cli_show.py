"""`edge-ttc show`: a picture of a simulated recording for a person to look at.

Event frames at a few times before impact (ON red, OFF blue) with the ground-truth silhouette
drawn on, the direction and distance of the impact point from the image centre, the impact point
on the polar grid, and the depth / event rate over time.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from edge_ttc.errors import EdgeTTCError

HELP = "draw event frames of a simulated recording with its ground truth (PNG)"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", metavar="FOLDER|FILE",
                        help="a recording with ground truth: a folder written by `edge-ttc "
                             "simulate` (or `recording assemble`), or its events.raw")
    parser.add_argument("recording", nargs="?", metavar="FOLDER",
                        help="the same as --source FOLDER (kept for the shorter spelling)")
    parser.add_argument("--out", required=True, help="output image (PNG)")
    parser.add_argument("--frames", type=int, default=6, help="event frames to draw (default 6)")
    parser.add_argument("--window-us", type=float, default=None,
                        help="events per frame: this long before the frame time "
                             "(default 1000 for a dart, 3000 for a ball: the readout periods)")


def run(args) -> int:
    try:
        import matplotlib
    except ImportError:
        raise EdgeTTCError("show needs matplotlib: pip install 'edge-ttc[viz]'") from None
    matplotlib.use("Agg")
    from edge_ttc.sim.figure import draw_recording
    from edge_ttc.sim.recording import recording_folder

    if args.frames < 1 or args.frames > 12:
        raise EdgeTTCError("--frames must be in 1..12")
    if bool(args.source) == bool(args.recording):
        raise EdgeTTCError("give the recording once: --source FOLDER or FOLDER")
    out = draw_recording(recording_folder(args.source or args.recording), Path(args.out),
                         args.frames, args.window_us)
    print(out)
    return 0
