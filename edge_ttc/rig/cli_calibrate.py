"""`edge-ttc calibrate`: DVS ↔ motion-capture clock (temporal) and camera (spatial)."""

from __future__ import annotations

import argparse

from edge_ttc.rig.cli_common import (
    add_mocap_arguments,
    add_sync_arguments,
    load_events,
    load_mocap,
    out_path,
    parse_roi,
    print_json,
    show_warnings,
    sync_from_args,
)

HELP = "rig calibration: clock offset from sync LED blinks; camera and extrinsics from an LED board"


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    tem = sub.add_parser("temporal", help="clock offset (and drift) from the sync LED's blinks")
    tem.add_argument("--events", required=True, help="the DVS recording (RAW, DAT, AEDAT4)")
    add_mocap_arguments(tem)
    add_sync_arguments(tem, allow_file=False)
    tem.add_argument("-o", "--out", required=True, help="output sync JSON")
    spa = sub.add_parser("spatial", help="intrinsics, distortion and DVS <-> mocap transform "
                                         "from a blinking LED board recording")
    spa.add_argument("--events", required=True, help="the board recording's events")
    add_mocap_arguments(spa)
    spa.add_argument("--board", required=True, help="board JSON: LED grid and marker positions")
    add_sync_arguments(spa)
    spa.add_argument("--model", choices=("radial2", "radial3", "full"), default="radial2",
                     help="distortion: radial2 = k1, k2 (edge-ttc's camera model; default), "
                          "radial3 adds k3, full adds tangential p1, p2")
    spa.add_argument("--min-views", type=int, default=4, help="board holds needed (default 4)")
    spa.add_argument("-o", "--out", required=True, help="output calibration JSON")


def _temporal(args) -> int:
    ev, w, h = load_events(args.events)
    data = load_mocap(args)
    sync = sync_from_args(args, ev, w, h, data, args.events)
    sync.save(out_path(args.out))
    d = sync.to_dict()
    print_json({k: d[k] for k in ("offset_us", "t_ref_s", "drift_ppm", "drift_fitted",
                                  "sigma_offset_us", "n_matched", "n_dvs", "n_mocap", "roi")})
    return 0


def _spatial(args) -> int:
    from edge_ttc.rig.assemble import hashed
    from edge_ttc.rig.calib import Board, calibrate

    ev, w, h = load_events(args.events)
    data = load_mocap(args)
    board = Board.load(args.board)
    sync = sync_from_args(args, ev, w, h, data, args.events)
    exclude = tuple(sync.roi) if sync.roi else parse_roi(args.led_roi)
    calib = calibrate(ev, w, h, data, board, sync, model=args.model, min_views=args.min_views,
                      exclude=exclude, sources={"events": hashed(args.events),
                                                "mocap": hashed(args.csv),
                                                "board": hashed(args.board)})
    calib.save(out_path(args.out))
    c = calib.camera_dict()
    rep = calib.report
    print_json({"camera": {k: c[k] for k in ("fx", "fy", "cx", "cy")} | {
                    "k1": c["distortion"]["k1"], "k2": c["distortion"]["k2"]},
                "intrinsics_sigma": rep["intrinsics_sigma"], "reprojection": {
                    k: rep["reprojection"][k] for k in ("intrinsic_rms_px", "mocap_chain_rms_px")},
                "extrinsics_sigma": rep["extrinsics_sigma"],
                "camera_in_mocap_m": calib.mocap_from_cam.t.tolist(),
                "views": len(rep["views"]), "dropped_views": rep["dropped_views"],
                "sync": {"offset_us": sync.offset_us, "sigma_offset_us": sync.sigma_offset_us}})
    return 0


def run(args) -> int:
    ctx = show_warnings()
    try:
        return _temporal(args) if args.verb == "temporal" else _spatial(args)
    finally:
        ctx.__exit__(None, None, None)
