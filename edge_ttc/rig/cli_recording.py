"""`edge-ttc recording`: assemble rig recordings (events + mocap + calibration) into recording
folders, alone or a whole session from its manifest; simulate such a session."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from edge_ttc import overrides
from edge_ttc.rig.cli_common import (
    add_mocap_arguments,
    add_sync_arguments,
    load_events,
    load_mocap,
    print_json,
    show_warnings,
    sync_from_args,
)
from edge_ttc.rig.errors import RigError

HELP = "rig recordings -> recording folders (assemble, assemble-session); simulate a rig session"


def _options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rate-hz", type=float, default=10000.0, help="trajectory.csv rate")
    p.add_argument("--max-gap-ms", type=float, default=10.0, help="fill marker gaps up to this")
    p.add_argument("--max-extrapolate-ms", type=float, default=10.0,
                   help="a track may stop this short of the camera plane (default 10 ms)")
    p.add_argument("--preroll-ms", type=float, default=200.0,
                   help="events kept before the first sync blink or tracked sample (default "
                        "200 ms; earlier ones, e.g. other shots in the same file, are dropped)")
    p.add_argument("--keep-sync-events", action="store_true",
                   help="keep the sync LED's events (default: its pixels are blanked while "
                        "it blinks)")
    p.add_argument("--allow-unseen-object", action="store_true",
                   help="write the recording even when no events show the object where the "
                        "mocap puts it (default: an error, it means a mix-up)")


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    asm = sub.add_parser("assemble", help="one shot: events + mocap + calibration -> a folder")
    asm.add_argument("--events", required=True, help="the shot's DVS recording")
    add_mocap_arguments(asm)
    asm.add_argument("--marker", nargs="+", required=True, metavar="NAME",
                     help="the object's marker(s) (several: their centroid)")
    asm.add_argument("--calibration", required=True, help="from `edge-ttc calibrate spatial`")
    add_sync_arguments(asm)
    asm.add_argument("--object", choices=("ball", "dart"), required=True,
                     help="what was thrown (its size: --diameter-m, --length-m, --tip-length-m)")
    asm.add_argument("--diameter-m", type=float, required=True, help="object diameter (m)")
    asm.add_argument("--length-m", type=float, default=0.0, help="dart length (m)")
    asm.add_argument("--tip-length-m", type=float, default=0.0, help="dart tip length (m)")
    asm.add_argument("--out", required=True, help="the set folder (index.json is updated)")
    asm.add_argument("--name", default=None,
                     help="recording folder name (default: the events file's folder name)")
    _options(asm)
    ses = sub.add_parser("assemble-session",
                         help="calibrate from a session's board recording, assemble its shots")
    ses.add_argument("session", help="session manifest JSON (see edge_ttc/rig/README.md, or "
                                     "`simulate-session`'s session.json)")
    ses.add_argument("--out", required=True, help="the set folder to write")
    ses.add_argument("--model", choices=("radial2", "radial3", "full"), default="radial2",
                     help="lens distortion model the calibration fits (default radial2)")
    _options(ses)
    sim = sub.add_parser("simulate-session",
                         help="a simulated rig session: board recording, shots, VICON CSVs")
    sim.add_argument("--object", choices=("ball", "dart"), required=True,
                     help="what the simulated rig throws")
    sim.add_argument("--shots", type=int, default=2, help="shots to simulate (default 2)")
    sim.add_argument("--seed", type=int, default=0, help="session seed (default 0)")
    sim.add_argument("--out", required=True, help="session folder to write (session.json, "
                                                  "calibration/, shots/, VICON CSVs)")
    sim.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="SECTION.KEY=VALUE",
                     help="override a RigSimConfig field, e.g. rig.poses=6 (repeatable; the "
                          "section may be left out)")


def _opts(args):
    from edge_ttc.rig.assemble import AssembleOptions

    return AssembleOptions(rate_hz=args.rate_hz, max_gap_s=args.max_gap_ms * 1e-3,
                           max_extrapolate_s=args.max_extrapolate_ms * 1e-3,
                           keep_sync_events=args.keep_sync_events,
                           preroll_us=args.preroll_ms * 1e3,
                           allow_unseen_object=args.allow_unseen_object)


def _assemble(args) -> int:
    from edge_ttc.rig.assemble import ObjectSpec, assemble, hashed, update_index
    from edge_ttc.rig.calib import Calibration

    ev, w, h = load_events(args.events)
    data = load_mocap(args)
    calib = Calibration.load(args.calibration)
    sync = sync_from_args(args, ev, w, h, data, args.events)
    obj = ObjectSpec(args.object, args.diameter_m, args.length_m, args.tip_length_m)
    name = args.name or Path(args.events).resolve().parent.name
    sources = {"events": hashed(args.events), "mocap": hashed(args.csv),
               "calibration": hashed(args.calibration), "markers": args.marker,
               "mocap_format": args.format}
    meta = assemble(ev, w, h, data, args.marker, calib, sync, obj, Path(args.out) / name,
                    _opts(args), sources)
    update_index(args.out, name, meta)
    print_json(_summary(name, meta))
    return 0


def _summary(name: str, meta: dict) -> dict:
    imp = meta["impact"]
    return {"name": name, "impact_t_us": imp["t_us"], "impact_xy_m": [imp["x_m"], imp["y_m"]],
            "r_bin": imp["r_bin"], "theta_bin": imp["theta_bin"],
            "t_first_event_us": meta["t_first_event_us"],
            "sync_offset_us": meta["rig"]["sync"]["offset_us"],
            "label_uncertainty": meta["label_uncertainty"]}


def _session(args) -> int:
    from edge_ttc.rig.session import assemble_session

    report = assemble_session(args.session, args.out, model=args.model, opts=_opts(args))
    print_json(report)
    return 0


def _simulate(args) -> int:
    from edge_ttc.rig.simrig import RigSimConfig, simulate_session

    if args.shots < 0:
        raise RigError("--shots must be >= 0")
    rc = RigSimConfig(object=args.object, shots=args.shots, seed=args.seed)
    rc = overrides.apply(rc, args.overrides, "rig")
    session = simulate_session(rc, args.out)
    print(json.dumps({"out": args.out, "shots": [s["name"] for s in session["shots"]],
                      "calibration": session["calibration"]}, indent=2))
    return 0


def run(args) -> int:
    ctx = show_warnings()
    try:
        return {"assemble": _assemble, "assemble-session": _session,
                "simulate-session": _simulate}[args.verb](args)
    finally:
        ctx.__exit__(None, None, None)
