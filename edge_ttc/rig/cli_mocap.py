"""`edge-ttc mocap`: look into a motion-capture export, or turn a marker into a trajectory."""

from __future__ import annotations

import argparse

import numpy as np

from edge_ttc.rig.cli_common import (
    add_mocap_arguments,
    add_sync_arguments,
    load_mocap,
    out_path,
    print_json,
    show_warnings,
)

HELP = "motion-capture CSV (VICON, OptiTrack, generic): list markers, import a trajectory"


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    info = sub.add_parser("info", help="markers, channels, rate, frames and gaps of an export")
    add_mocap_arguments(info, "--csv")
    imp = sub.add_parser("import", help="a marker (or several: their centroid) as a trajectory")
    add_mocap_arguments(imp, "--csv")
    imp.add_argument("--marker", nargs="+", required=True, metavar="NAME",
                     help="marker name(s); several give their centroid (a rigid body)")
    imp.add_argument("--max-gap-ms", type=float, default=10.0,
                     help="fill gaps up to this long (default 10 ms); longer ones stay empty")
    imp.add_argument("--calibration", default=None,
                     help="calibration.json: write the camera frame on the DVS clock (needs "
                          "--sync or --events with the sync options)")
    imp.add_argument("--events", default=None, help="the DVS recording, to find the clock sync")
    add_sync_arguments(imp)
    imp.add_argument("--rate-hz", type=float, default=10000.0,
                     help="camera-frame output sample rate (default 10000)")
    imp.add_argument("-o", "--out", required=True, help="output CSV")


def _info(args) -> int:
    data = load_mocap(args)
    markers = {}
    for name, pos in data.markers.items():
        seen = ~np.isnan(pos).any(axis=1)
        markers[name] = {"unit_in_file": data.stated_units.get(name), "seen_fraction":
                         float(seen.mean()), "frames_seen": int(seen.sum())}
    print_json({"file": data.source, "format": data.format, "rate_hz": data.rate_hz,
                "frames": int(data.frames.size),
                "duration_s": float(data.t_s[-1] - data.t_s[0]), "markers": markers,
                "analog": {n: {"unit": c.unit, "samples": int(c.values.size)}
                           for n, c in data.analog.items()}})
    return 0


def _import(args) -> int:
    from edge_ttc.rig.assemble import AssembleOptions, camera_trajectory
    from edge_ttc.rig.calib import Calibration
    from edge_ttc.rig.errors import RigError
    from edge_ttc.rig.mocap import marker_track

    data = load_mocap(args)
    out = out_path(args.out)
    if args.calibration is None:
        track = marker_track(data, args.marker, args.max_gap_ms * 1e-3)
        rows = np.column_stack([track.t_s, track.pos])
        np.savetxt(out, rows, delimiter=",", header="t_mocap_s,x_mocap_m,y_mocap_m,z_mocap_m",
                   comments="", fmt="%.9f")
        print_json({"out": str(out), "frame": "mocap world, mocap clock (no calibration given)",
                    "marker": track.name, "frames": int(track.t_s.size),
                    "frames_seen": int(track.valid().sum()),
                    "gaps": [g.describe() for g in track.gaps]})
        return 0
    calib = Calibration.load(args.calibration)
    if args.sync:
        from edge_ttc.rig.sync import ClockSync

        sync = ClockSync.load(args.sync)
    elif args.events:
        from edge_ttc.rig.cli_common import load_events, sync_from_args

        ev, w, h = load_events(args.events)
        sync = sync_from_args(args, ev, w, h, data, args.events)
    else:
        raise RigError("--calibration needs the clock sync too: --sync SYNC.json, or --events "
                       "RAW with the sync options")
    opts = AssembleOptions(rate_hz=args.rate_hz, max_gap_s=args.max_gap_ms * 1e-3)
    traj = camera_trajectory(data, args.marker, calib, sync, opts)
    rows = np.column_stack([traj.t_us.astype(np.float64), traj.pos])
    np.savetxt(out, rows, delimiter=",", header="t_us,x_m,y_m,z_m", comments="",
               fmt=["%d", "%.9f", "%.9f", "%.9f"])
    print_json({"out": str(out), "frame": "camera, DVS clock", "impact": traj.impact,
                **traj.info})
    return 0


def run(args) -> int:
    ctx = show_warnings()
    try:
        return _info(args) if args.verb == "info" else _import(args)
    finally:
        ctx.__exit__(None, None, None)
