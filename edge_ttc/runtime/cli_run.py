"""`edge-ttc run`: the product. Events in, collision alerts out over a serial line.

    edge-ttc run --source events.raw --serial /dev/ttyUSB0             # replay a recording
    edge-ttc run --source events.raw --realtime --alerts alerts.jsonl  # paced at the sensor clock
    camera_tool | edge-ttc run --source - --serial /dev/ttyUSB0        # live EVT 3.0 on stdin

Without --serial the frames go nowhere and the alerts are printed as JSON lines.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

HELP = "run the real-time loop: events -> filterbank -> model -> smoother -> serial alerts"


def add_common(parser: argparse.ArgumentParser, source_required: bool = True) -> None:
    """Arguments shared by run and profile."""
    parser.add_argument("--source", required=source_required, metavar="FILE|-",
                        help="recording file or folder (any supported format), - for a RAW "
                             "byte stream on stdin, tcp://HOST:PORT for a DV network stream "
                             "or inivation[:SERIAL] for an iniVation camera (the [live] extra)")
    parser.add_argument("--profile", default="dart", help="profile name or TOML file "
                        "(default: dart)")
    parser.add_argument("--model", help="ONNX model (default: the profile's [model] file)")
    parser.add_argument("--realtime", action="store_true",
                        help="pace a file at the sensor's clock (queueing delay is real)")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="paced replay speed, 1 = real time (default 1)")
    parser.add_argument("--workers", type=int, choices=(1, 2),
                        help="threads: 2 = ingest+readout / inference+serial (default: "
                             "the profile's for --realtime and stdin, 1 for fast replay)")
    parser.add_argument("--early-readout-us", type=int, metavar="US",
                        help="read out this long before each boundary (default: the "
                             "profile's; 0 = off)")
    parser.add_argument("--affinity", metavar="CPU[,CPU]",
                        help="pin the ingest (and inference) thread to these CPUs")
    parser.add_argument("--geometry", metavar="WxH", help="sensor size if the source does "
                        "not state it")
    parser.add_argument("--format", choices=("evt3", "evt2"), help="encoding of a stdin "
                        "stream without a RAW '%%' header (one with a header states it)")
    parser.add_argument("--max-seconds", type=float, metavar="S",
                        help="stop after S seconds of sensor time")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE", help="override a profile value "
                        "(repeatable), e.g. alerts.tau_on_s=0.04")
    parser.add_argument("--follow", action="store_true",
                        help="the --source RAW file is still being written: read it as it "
                             "grows (a live source) until --idle-seconds pass without new "
                             "bytes, or ^C")
    parser.add_argument("--idle-seconds", type=float, metavar="S",
                        help="a live source (--follow, tcp://, inivation) ends after S "
                             "seconds without new data (default 5)")


def configure(parser: argparse.ArgumentParser) -> None:
    add_common(parser)
    parser.add_argument("--serial", metavar="PORT", help="serial device or pyserial URL "
                        "(default: the profile's [serial] port; none: frames go nowhere)")
    parser.add_argument("--baud", type=int, help="line rate (default: the profile's, 921600)")
    parser.add_argument("--alerts", metavar="OUT.jsonl", help="write the alerts as JSON lines")
    parser.add_argument("--report", metavar="latency.json", help="write the latency report "
                        "(latency.md and latency.png next to it)")
    parser.add_argument("--predictions", metavar="OUT.npz",
                        help="save every processed readout's network outputs and posteriors")
    parser.add_argument("--quiet", action="store_true", help="do not print alerts on stdout")
    parser.add_argument("--mavlink", metavar="URL", help="also send each alert as a MAVLink 2 "
                        "COLLISION, with a 1 Hz HEARTBEAT: udpout:HOST:PORT or DEVICE[,BAUD] "
                        "(needs the [mavlink] extra)")


def parse_affinity(text: str | None) -> tuple[int, ...] | None:
    from edge_ttc.errors import ConfigError

    if not text:
        return None
    try:
        cpus = tuple(int(c) for c in text.split(","))
    except ValueError:
        raise ConfigError(f"--affinity {text!r}: expected CPU numbers like 0,1") from None
    if len(cpus) > 2 or any(c < 0 for c in cpus):
        raise ConfigError(f"--affinity {text!r}: one or two CPU numbers")
    return cpus


def loop_options(args, record_predictions: bool = False):
    from edge_ttc.runtime.loop import LoopOptions

    # A regular file redirected to stdin is a recording, not a camera: replayed, not shed.
    live = (args.source == "-" and not _stdin_is_a_file()) or _live(args)
    mode = "live" if live else ("paced" if args.realtime else "fast")
    return LoopOptions(mode=mode, workers=args.workers, early_readout_us=args.early_readout_us,
                       speed=args.speed, max_seconds=args.max_seconds,
                       record_predictions=record_predictions,
                       affinity=parse_affinity(args.affinity))


def _stdin_is_a_file() -> bool:
    import os
    import stat

    try:
        return stat.S_ISREG(os.fstat(0).st_mode)
    except OSError:
        return False


def run(args: argparse.Namespace) -> int:
    from edge_ttc.runtime.realtime import pin_thread_env

    pin_thread_env()
    from edge_ttc.errors import check_output_file
    from edge_ttc.runtime import session as S
    from edge_ttc.runtime.infer import model_id
    from edge_ttc.runtime.realtime import cpu_times, machine, steal_pct
    from edge_ttc.runtime.report import build_report, write_reports
    from edge_ttc.runtime.sources import open_source

    for option, path in (("--alerts", args.alerts), ("--report", args.report),
                         ("--predictions", args.predictions)):
        if path:  # before the run: a bad output path must not cost the whole run
            check_output_file(path, option, make_parents=option == "--report")
    profile = S.load(args.profile, args.overrides)
    opts = loop_options(args, record_predictions=bool(args.predictions))
    runner, model_path = S.open_model(profile, args.model)
    source = open_source(args.source, profile, geometry=args.geometry,
                         paced=opts.mode == "paced", fmt=args.format, **live_kwargs(args))
    from edge_ttc.profiles import check_geometry

    check_geometry(profile, source.width, source.height, args.source)
    port = args.serial if args.serial is not None else profile.serial.port
    port = "" if port in ("none", "-") else port
    link = S.open_link(profile, port, args.baud, model_id(runner.contract, runner.path)) \
        if port else None
    streams = []
    alerts_fh = open(args.alerts, "w") if args.alerts else None  # noqa: SIM115
    if alerts_fh:
        streams.append(alerts_fh)
    if not link and not args.quiet:
        streams.append(sys.stdout)
    mav = _open_mavlink(args, profile)
    m = machine()
    ticks = cpu_times()
    _SIGNALLED.clear()
    old_term = signal.signal(signal.SIGTERM, _interrupt)  # a service stop ends like ^C
    try:
        result, _ = S.Session(profile, runner, model_path, source, _out_link(link, mav),
                              opts, watched=link).run(streams)
    finally:
        m["cpu_steal_pct"] = steal_pct(ticks, cpu_times())
        signal.signal(signal.SIGTERM, old_term)
        if link is not None:
            link.flush(1.0)
            link.close()
        if alerts_fh:
            alerts_fh.close()
        if mav is not None:
            mav.flush(1.0)
            mav.close()
    report = build_report(result, profile=profile.name, model=str(model_path),
                          source=source.describe(), machine=m,
                          command="edge-ttc " + " ".join(sys.argv[1:]),
                          serial=S.link_report(link))
    if mav is not None:
        report["mavlink"] = mav.stats()
    if args.report:
        write_reports(Path(args.report).parent, report, result.rows,
                      title=f"{profile.name}: {args.source}")
        if Path(args.report).name != "latency.json":
            Path(args.report).write_text(json.dumps(report, indent=2, default=str) + "\n")
    if args.predictions:
        import numpy as np

        np.savez(args.predictions, **result.predictions)
    print(summary_line(report), file=sys.stderr)
    return exit_status(report, link is not None)


# Exit statuses a script can tell apart (README, Commands).
EXIT_NOT_DELIVERED = 3
EXIT_SIGINT, EXIT_SIGTERM = 130, 143
_SIGNALLED: list[int] = []


def exit_status(report: dict, serial: bool) -> int:
    """130 / 143 for a run stopped by SIGINT / SIGTERM, 3 when a serial port was given and no
    frame ever reached it, else 0."""
    if report.get("end") == "interrupted":
        return EXIT_SIGTERM if signal.SIGTERM in _SIGNALLED else EXIT_SIGINT
    if serial and not report.get("serial", {}).get("frames_written", 0):
        print(f"edge-ttc run: no frame reached the serial port "
              f"({report['serial'].get('last_error') or 'never connected'})", file=sys.stderr)
        return EXIT_NOT_DELIVERED
    return 0


def _live(args) -> bool:
    from edge_ttc.runtime.sources import is_live_spec

    return bool(getattr(args, "follow", False)) or is_live_spec(args.source or "")


def live_kwargs(args) -> dict:
    """open_source's keywords for a live source (--follow, --idle-seconds)."""
    return {"follow": bool(getattr(args, "follow", False)),
            "idle_s": getattr(args, "idle_seconds", None)}


def _open_mavlink(args, profile):
    """The MAVLink link of --mavlink (pymavlink is imported only then), or None."""
    if not getattr(args, "mavlink", None):
        return None
    from edge_ttc.runtime.mavlink import open_mavlink

    return open_mavlink(args.mavlink, profile.mavlink)


def _out_link(link, mav):
    if mav is None:
        return link
    from edge_ttc.runtime.mavlink import with_mavlink

    return with_mavlink(link, mav)


def _interrupt(signum, frame) -> None:
    _SIGNALLED.append(signum)
    raise KeyboardInterrupt


def summary_line(r: dict) -> str:
    e = r["end_to_end_ms"]
    trunc = r["counters"]["source"].get("truncated_bytes", 0)
    return (f"edge-ttc run: {r['steps']} steps ({r['mode']}, {r['end']}), end to end p50 "
            f"{e['p50']} p99 {e['p99']} max {e['max']} ms, deadline misses "
            f"{r['deadline_misses']} ({r['late_steps']} late, {r['shed_readouts']} shed), "
            f"alerts {r['alerts']}" + (f", truncated recording ({trunc} byte(s) cut)"
                                       if trunc else "")
            + (f", time discontinuities {r['time_discontinuities']}"
               if r.get("time_discontinuities") else "")
            + (f", serial {ser['frames_written']} frame(s) delivered, {ser['dropped']} dropped"
               if (ser := r.get("serial")) else ""))
