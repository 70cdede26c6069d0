"""`edge-ttc demo`: a simulated dart shot, end to end, as the robot would see it.

It simulates one dart shot (no file needed), replays it at the sensor's clock through the
bundled model, and sends the frames over a pseudo-terminal to a receiver in another process
(the robot side: ``python -m edge_ttc.runtime.cli_demo --receiver``, which decodes the frames and
prints each one as it arrives). Afterwards it prints the true impact next to the alerts and the
latency summary.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

HELP = "simulate a dart shot and run it end to end: model, smoother, alerts over a pty"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", default="dart", help="profile (default: dart)")
    parser.add_argument("--model", help="ONNX model (default: the profile's bundled model)")
    parser.add_argument("--seed", type=int, default=7, help="simulation seed (default 7)")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="replay speed (default 1: the sensor's clock)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE", help="override a profile value")


def run(args: argparse.Namespace) -> int:
    from edge_ttc.runtime.realtime import pin_thread_env

    pin_thread_env()
    from edge_ttc.runtime import session as S

    profile = S.load(args.profile, args.overrides)
    obj = "ball" if profile.name == "ball" else "dart"
    runner, model_path = S.open_model(profile, args.model)  # fails first if there is no model
    out = sys.stdout
    out.write(f"edge-ttc demo: one simulated {obj} (seed {args.seed}), profile "
              f"{profile.name}, model {model_path}\n")
    out.flush()
    with tempfile.TemporaryDirectory(prefix="edge-ttc-demo-") as tmp:
        folder, meta = _simulate(obj, args.seed, Path(tmp))
        imp = meta["impact"]
        out.write(_truth(meta))
        out.flush()
        result, summary = _run(args, profile, runner, model_path, folder)
    out.write("\n")
    out.write(_alert_table(result.alerts, imp))
    out.write(_latency(summary))
    out.write("\n".join(_receiver_lines(summary)) + "\n")
    out.write(_notes(result.alerts, summary, profile))
    return 0


def _notes(log, r: dict, profile) -> str:
    """What a newcomer asks on seeing the output: one line each."""
    recs = log.records(0, log.n)
    lines = []
    if any("DEGRADED" in (x.get("flag_names") or "") for x in recs):
        lines.append(
            f"note: DEGRADED marks alerts within {profile.alerts.degraded_hold} readouts of a "
            f"readout the loop shed or finished past its {r['budget_ms']:g} ms budget (here "
            f"{r['late_steps']} late, {r['shed_readouts']} shed: a slow or shared machine); "
            "the estimate is the model's, made on fewer or later readouts")
    lines.append("note: the robot's impact (x, y) is the centre of the predicted R and theta "
                 "bins, not a measured point; the truth line gives the bins to compare")
    lines.append("note: the same seed gives the same events, but a real-time run sheds and "
                 "delays readouts as the machine's load varies, so alerts differ run to run; "
                 "`edge-ttc run --source REC` (no --realtime) processes every readout and "
                 "repeats exactly")
    return "\n".join(lines) + "\n"


def _simulate(obj: str, seed: int, tmp: Path):
    from edge_ttc.sim import SimConfig, simulate, with_noise, write_recording

    res = simulate(with_noise(SimConfig(object=obj), "default"), seed, 0)
    return write_recording(tmp / obj, res), res.meta


def _truth(meta: dict) -> str:
    from edge_ttc.bins import R_EDGES_M

    imp, fl = meta["impact"], meta["flight"]
    lo, hi = R_EDGES_M[imp["r_bin"]] * 1e3, R_EDGES_M[imp["r_bin"] + 1] * 1e3
    hi_txt = "inf" if hi == float("inf") else f"{hi:.0f}"
    th = 30 * imp["theta_bin"]
    return (f"truth: a {meta['object']['kind']} at {imp['speed_mps']:.1f} m/s, flight "
            f"{fl['duration_s'] * 1e3:.1f} ms, impact at t = {imp['t_us'] / 1e3:.1f} ms, "
            f"(x, y) = ({imp['x_m'] * 1e3:.0f}, {imp['y_m'] * 1e3:.0f}) mm: "
            f"R = {imp['r_m'] * 1e3:.0f} mm (bin {imp['r_bin']}, {lo:.0f}-{hi_txt} mm), "
            f"theta = {imp['theta_deg']:.0f} deg (bin {imp['theta_bin']}, {th}-{th + 30} deg)\n")


def _run(args, profile, runner, model_path, folder: Path):
    from edge_ttc.runtime import session as S
    from edge_ttc.runtime.infer import model_id
    from edge_ttc.runtime.loop import Loop, LoopOptions
    from edge_ttc.runtime.report import build_report
    from edge_ttc.runtime.sources import open_source

    source = open_source(str(folder), profile, paced=True)
    opts = LoopOptions(mode="paced", speed=args.speed)
    print("preparing the loop (the first run on a machine compiles its numba kernels: up to a "
          "minute; later runs start at once)", flush=True)
    loop = Loop(profile, runner, source, None, opts)
    loop.prepare()
    print("robot side (another process, decoding the serial frames as they arrive):", flush=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    frames = folder / "frames.jsonl"
    recv = S.PtyReceiver([sys.executable, "-m", "edge_ttc.runtime.cli_demo", "--receiver",
                          str(frames)], out=frames, capture=False, env=env)
    link = None
    try:
        link = S.open_link(profile, recv.path, None, model_id(runner.contract, runner.path))
        if not recv.wait_for(1):
            raise S.ReceiverError(f"the demo receiver on {recv.path} never got the HELLO")
        loop.link = link
        try:
            result = loop.run()
        finally:
            source.close()
    finally:
        if link is not None:
            link.flush(2.0)
            link.close()
        recv.finish()
    summary = build_report(result, profile=profile.name, model=str(model_path),
                           serial={"link": S.link_report(link), **recv.summary()})
    return result, summary


def _alert_table(log, imp: dict) -> str:
    recs = log.records(0, log.n)
    if not recs:
        return ("no alerts: the model never reached the alert threshold "
                "([alerts] tau_on_s, min_confidence)\n")
    lines = ["alerts (sender's record) against the truth:",
             "   t (ms)  tau pred  tau true   R bin (true)  theta bin (true)  conf R/theta  flags"]
    t_imp = imp["t_us"]
    for r in recs:
        true_tau = (t_imp - r["t_us"]) / 1e3
        lines.append(f"  {r['t_us'] / 1e3:7.1f}  {r['tau_s'] * 1e3:6.1f} ms {true_tau:6.1f} ms"
                     f"   {r['r_bin']:>2} ({imp['r_bin']})      {r['theta_bin']:>2} "
                     f"({imp['theta_bin']})            {r['r_conf']:.2f}/{r['theta_conf']:.2f}"
                     f"     {r['flag_names'] or '-'}")
    return "\n".join(lines) + "\n"


def _latency(r: dict) -> str:
    e, st = r["end_to_end_ms"], r["stages"]

    def p(name):
        v = st[name]
        return f"{name} {v['p50']}/{v['p99']}" if v.get("n") else f"{name} -"
    return (f"latency (ms, p50/p99) over {r['steps']} steps: end to end {e['p50']}/{e['p99']} "
            f"(max {e['max']}, budget {r['budget_ms']:g}); "
            + ", ".join(p(n) for n in ("ingest", "readout", "inference", "smoother", "send"))
            + f"; deadline misses {r['deadline_misses']}, shed {r['shed_readouts']}\n")


def _receiver_lines(r: dict) -> list[str]:
    ser = r.get("serial", {})
    c = ser.get("receiver_counters", {})
    errors = sum(v for k, v in c.items() if k not in ("type", "bytes", "frames", "seq_lost"))
    return [f"robot side received {ser.get('received', {})}: {c.get('frames', 0)} frames, "
            f"{errors} malformed, {c.get('seq_lost', 0)} lost"]


# ---- the receiver process (the robot side) -------------------------------------------------


def receiver_main(json_path: str) -> int:
    """Decode frames from stdin (a pty master); print each as it arrives; JSON to a file."""
    import json

    from firmware_bridge.cli_listen import record
    from firmware_bridge.codec import FrameDecoder
    from firmware_bridge.protocol import Alert, AlertFlags, Hello, Status

    dec = FrameDecoder()
    tty = sys.stdout
    log = open(json_path, "w")  # noqa: SIM115 - the sender reads it as JSON lines
    nbytes = 0
    while True:
        try:
            data = os.read(0, 4096)
        except OSError:  # EIO: the sender hung up
            break
        if not data:
            break
        nbytes += len(data)
        for msg in dec.feed(data):
            log.write(json.dumps(record(msg)) + "\n")
            log.flush()
            if isinstance(msg, Alert):
                flags = AlertFlags(msg.flags & 7).name or "-"
                tau = "saturated" if msg.saturated else f"{msg.tau_s * 1e3:5.1f} ms"
                tty.write(f"  robot: ALERT  tau {tau}  R bin {msg.r_bin}  theta bin "
                          f"{msg.theta_bin}  conf {msg.r_conf / 255:.2f}/"
                          f"{msg.theta_conf / 255:.2f}  impact ({msg.impact_x_mm}, "
                          f"{msg.impact_y_mm}) mm  {flags}\n")
            elif isinstance(msg, Hello):
                tty.write(f"  robot: HELLO  schema {'ok' if msg.matches_schema else 'MISMATCH'}"
                          f", model {msg.model_id:08x}, session {msg.session}\n")
            elif isinstance(msg, Status):
                tty.write(f"  robot: STATUS frames {msg.frames_sent}, dropped "
                          f"{msg.frames_dropped}, deadline misses {msg.deadline_misses}, last "
                          f"step {msg.last_step_us} us\n")
            tty.flush()
    log.write(json.dumps({"type": "COUNTERS", "bytes": nbytes, **dec.stats.as_dict()}) + "\n")
    log.close()
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--receiver":
        sys.exit(receiver_main(sys.argv[2]))
    sys.exit("usage: python -m edge_ttc.runtime.cli_demo --receiver FRAMES.jsonl")
