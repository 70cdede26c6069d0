"""`edge-ttc profile`: the loop as a benchmark; latency.json, latency.md, latency.png.

    edge-ttc profile --source rec/dart_00000 --realtime --rate-mev-s 5 --repeat 20 --out rep/
    edge-ttc profile --reference            # regenerates results/latency/ (all reference cases)

Frames go to a pseudo-terminal read by `edge-ttc listen` in another process (the robot side),
so the send stage is a real non-blocking write and the report says what the receiver got.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

from edge_ttc.hashing import file_sha256
from edge_ttc.runtime.cli_run import add_common, live_kwargs, loop_options

HELP = "benchmark the real-time loop on a recording: per-stage and end-to-end latency reports"

REFERENCE_CASES = (("dart", 1.0), ("dart", 5.0), ("dart", 20.0), ("ball", 20.0))
# "default": the profiles as shipped (SCHED_FIFO when the process may); "normal": what a
# process without that privilege gets.
REFERENCE_VARIANTS = (("default", ()), ("normal", ("latency.rt_priority=0",)))
REFERENCE_SEED = 2024
MIN_STEPS = 1000


def configure(parser: argparse.ArgumentParser) -> None:
    add_common(parser, source_required=False)
    parser.add_argument("what", nargs="?", choices=("derive",),
                        help="derive: write a profile for your camera from its calibration "
                             "(--calibration FILE --object dart -o mycam.toml)")
    parser.add_argument("-o", "--out", metavar="DIR", help="report folder (required unless "
                        "--reference); with derive, the profile file to write")
    parser.add_argument("--calibration", metavar="FILE", help="derive: the rig's "
                        "calibration.json, or OpenCV camera matrix + distortion (JSON/YAML)")
    parser.add_argument("--object", choices=("dart", "ball"),
                        help="derive: the object (the bundled model and profile to start from)")
    parser.add_argument("--rate-mev-s", type=float, default=0.0, metavar="R",
                        help="add uniform background events at R million events/s")
    parser.add_argument("--burst", metavar="RATE,START_MS,DURATION_MS",
                        help="a background burst, e.g. 50,200,100: 50 Mev/s for 100 ms "
                             "from 200 ms after the first event")
    parser.add_argument("--repeat", type=int, default=1, metavar="K",
                        help="replay the source K times back to back, time continuing")
    parser.add_argument("--serial", default="pty", metavar="pty|PORT|none",
                        help="pty (default): a pseudo-terminal read by a listener process")
    parser.add_argument("--listener", default="python", metavar="python|PATH",
                        help="the receiver on the pty: edge-ttc listen, or the C listener's "
                             "path")
    parser.add_argument("--seed", type=int, default=0, help="background event seed")
    parser.add_argument("--reference", action="store_true",
                        help="regenerate the reference reports (results/latency/, or --out): "
                             "simulated dart at 1, 5, 20 Mev/s and ball at 20 Mev/s, paced "
                             "(--model may contain {profile}, e.g. models/{profile}.onnx)")
    parser.add_argument("--only", choices=sorted({c[0] for c in REFERENCE_CASES}),
                        help="with --reference: rerun only this profile's cases (after its "
                             "model changed); the index keeps the other cases' reports as "
                             "they are in the folder")


def run(args: argparse.Namespace) -> int:
    from edge_ttc.runtime.realtime import pin_thread_env

    pin_thread_env()
    from edge_ttc.errors import ConfigError

    if args.what == "derive":
        return derive(args)
    if args.only and not args.reference:
        raise ConfigError("--only goes with --reference")
    if args.reference:
        return reference(args)
    if not args.source or not args.out:
        raise ConfigError("profile needs --source and --out (or --reference)")
    report = profile_once(args, args.profile, args.source, args.rate_mev_s, args.repeat,
                          Path(args.out))
    print(_line(report, args.out))
    return 0


def derive(args: argparse.Namespace) -> int:
    """`edge-ttc profile derive`: a profile for the camera in --calibration."""
    from edge_ttc.derive import derive_geometry, derived_toml, load_calibration
    from edge_ttc.errors import ConfigError
    from edge_ttc.profiles import load_profile, profile_from_dict

    if not args.calibration or not args.out:
        raise ConfigError("profile derive needs --calibration FILE and -o PROFILE.toml")
    base = load_profile(args.object or args.profile)
    cam = load_calibration(args.calibration)
    g = derive_geometry(base, cam, args.object or base.name)
    out = Path(args.out)
    text = derived_toml(Path(base.source), base, cam, g, out.stem)
    import tomllib

    profile_from_dict(tomllib.loads(text), where=str(out))  # what load_profile will check
    out.write_text(text)
    print(f"{out}: {cam.width}x{cam.height} f={cam.fx:.0f} px -> downscale {g.downscale}, crop "
          f"{list(g.crop)}, {g.focal_scale:.3f}x the trained angular scale "
          f"({g.fov_deg[0]:.1f}° x {g.fov_deg[1]:.1f}°), model of profile {base.name!r}")
    return 0


def profile_once(args, profile_spec: str, source_spec: str, rate: float, repeat: int,
                 out: Path, title: str = "", source_name: str = "") -> dict:
    """One profiled run into ``out``. ``source_name`` replaces the source's path in the report
    (the reference recordings live in a temporary folder that is gone afterwards)."""
    from edge_ttc.runtime import session as S
    from edge_ttc.runtime.infer import model_id
    from edge_ttc.runtime.realtime import cpu_probe_s, cpu_times, machine, steal_pct
    from edge_ttc.runtime.report import build_report, write_reports
    from edge_ttc.runtime.sources import Burst, open_source

    profile = S.load(profile_spec, args.overrides)
    opts = loop_options(args)
    model = args.model.replace("{profile}", profile.name) if args.model else None
    runner, model_path = S.open_model(profile, model)
    burst = Burst.parse(args.burst) if args.burst else None
    source = open_source(source_spec, profile, geometry=args.geometry, repeat=repeat,
                         rate_mev_s=rate, burst=burst, paced=opts.mode == "paced",
                         seed=args.seed, fmt=getattr(args, "format", None),
                         **live_kwargs(args))
    from edge_ttc.profiles import check_geometry

    check_geometry(profile, source.width, source.height, source_spec)
    out.mkdir(parents=True, exist_ok=True)
    receiver = link = None
    if args.serial == "pty":
        cmd = S.listener_command(args.listener)
        receiver = S.PtyReceiver(cmd, out / "frames.jsonl")
        port = receiver.path
    else:
        port = "" if args.serial in ("none", "") else args.serial
    m = machine()
    m["cpu_probe_s"] = cpu_probe_s()
    ticks = cpu_times()
    try:
        if port:
            link = S.open_link(profile, port, None, model_id(runner.contract, runner.path))
            if receiver is not None and not receiver.wait_for(1):
                raise S.ReceiverError(f"the receiver on {port} never got the HELLO")
        with open(out / "alerts.jsonl", "w") as fh:
            result, _ = S.Session(profile, runner, model_path, source, link, opts).run([fh])
        m["cpu_steal_pct"] = steal_pct(ticks, cpu_times())
        m["cpu_probe_after_s"] = cpu_probe_s()
    finally:
        if link is not None:
            link.flush(2.0)
            link.close()
        if receiver is not None:
            receiver.finish()
    serial = {"port": args.serial, "link": S.link_report(link)}
    if receiver is not None:
        serial.update(receiver.summary())
    command = "edge-ttc " + " ".join(sys.argv[1:]) if not args.reference else (
        "edge-ttc profile --reference" + (f" --only {args.only}" if args.only else "")
        + f"  # case: {profile.name} at {rate:g} Mev/s")
    described = source.describe()
    if source_name:
        described["path"] = source_name
    # The checkpoint's hash alone does not say which export ran: one checkpoint can be
    # exported with or without a symmetry ensemble, at very different costs.
    report = build_report(result, profile=profile.name, model=_shown(model_path),
                          model_sha256=runner.contract.get("checkpoint_sha256"),
                          model_file_sha256=file_sha256(model_path),
                          model_ensemble=runner.contract.get("model_config", {}).get(
                              "ensemble", "none"),
                          source=described, machine=m, command=command, serial=serial)
    write_reports(out, report, result.rows, title=title or f"{profile.name}: {source_spec}")
    return report


def _shown(path) -> str:
    """A model path as a report shows it: relative to the source tree (or else the working
    directory) when inside it, wherever the command ran from (reference reports are committed;
    an absolute path would name one machine's checkout); else the file's name alone."""
    p = Path(path).resolve()
    for root in (Path(__file__).resolve().parents[2], Path.cwd().resolve()):
        try:
            return str(p.relative_to(root))
        except ValueError:
            continue
    return p.name


def _line(r: dict, where) -> str:
    e = r["end_to_end_ms"]
    return (f"{where}: {r['profile']} {r['mode']}: {r['steps']} steps, end to end p50 "
            f"{e['p50']} p99 {e['p99']} max {e['max']} ms (budget {r['budget_ms']:g}), "
            f"misses {r['deadline_misses']} ({r['deadline_miss_pct']} %: {r['late_steps']} "
            f"late, {r['shed_readouts']} shed), {r['events_per_s']:.0f} events/s"
            + _steal_note(r))


def _probe_cell(m: dict) -> str:
    before, after = m.get("cpu_probe_s"), m.get("cpu_probe_after_s")
    if before is None:
        return "–"
    return f"{before:g}" if after is None else f"{before:g} / {after:g}"


HIGH_STEAL_PCT = 5.0  # the shared VM's slow phases measured 20-35 %


def _steal_note(r: dict) -> str:
    from edge_ttc.runtime.realtime import phase_words

    m = r.get("machine", {})
    steal, probe = m.get("cpu_steal_pct"), m.get("cpu_probe_s")
    note = "" if probe is None else f", CPU {phase_words(probe)}"
    if steal is None:
        return note
    high = (" (high: these figures include the hypervisor's delays)"
            if steal >= HIGH_STEAL_PCT else "")
    return f"{note}, CPU steal {steal} %{high}"


def reference(args: argparse.Namespace) -> int:
    """Simulate the reference recordings and profile every reference case, paced, under the
    profiles' own settings (SCHED_FIFO where allowed) and under normal scheduling."""
    import copy

    from edge_ttc.profiles import load_profile
    from edge_ttc.sim import SimConfig, simulate, with_noise, write_recording

    # beside the profiles: the source tree's results/ (an installed share/edge-ttc/results/)
    out = Path(args.out) if args.out else (
        Path(load_profile("dart").source).parent.parent / "results" / "latency")
    args.realtime = True
    todo = [c for c in REFERENCE_CASES if args.only in (None, c[0])]
    kept = {name: _kept_report(out, name) for name in _case_names(set(REFERENCE_CASES) - set(todo))}
    rows = []
    with tempfile.TemporaryDirectory(prefix="edge-ttc-ref-") as tmp:
        recs = {}
        for obj in sorted({c[0] for c in todo}):
            res = simulate(with_noise(SimConfig(object=obj), "default"), REFERENCE_SEED, 0)
            recs[obj] = (write_recording(Path(tmp) / obj, res), res.meta)
        for variant, extra in REFERENCE_VARIANTS:
            for obj, rate in REFERENCE_CASES:
                name = _case_name(obj, rate, variant)
                if name in kept:
                    r = kept[name]
                    rows.append((name, variant, rate, r["source"].get("repeat", 1), r))
                    continue
                folder, meta = recs[obj]
                period = load_profile(obj).filterbank.readout_period_us
                steps = math.ceil(meta["duration_us"] / period)
                repeat = max(1, math.ceil(MIN_STEPS / steps))
                a = copy.copy(args)
                a.overrides = [*args.overrides, *extra]
                r = profile_once(a, obj, str(folder), rate, repeat, out / name,
                                 title=f"{obj}, {rate:g} Mev/s background, paced, x{repeat}, "
                                       f"{variant}",
                                 source_name=f"simulated {obj}, seed {REFERENCE_SEED}, "
                                             "default noise")
                print(_line(r, out / name), flush=True)
                for bulky in ("frames.jsonl", "alerts.jsonl"):  # counted in latency.json
                    (out / name / bulky).unlink(missing_ok=True)
                rows.append((name, variant, rate, repeat, r))
    (out / "README.md").write_text(_index(rows))
    (out / "summary.json").write_text(json.dumps(
        {name: {k: r.get(k) for k in ("budget_ms", "end_to_end_ms", "deadline_misses",
                                      "deadline_miss_pct", "shed_readouts", "late_steps",
                                      "steps", "events_per_s", "workers", "early_readout_us")}
         for name, _, _, _, r in rows}, indent=2) + "\n")
    return 0


def _case_name(obj: str, rate: float, variant: str) -> str:
    return f"{obj}-{rate:g}mev-{variant}"


def _case_names(cases) -> list[str]:
    return [_case_name(obj, rate, variant) for variant, _ in REFERENCE_VARIANTS
            for obj, rate in cases]


def _kept_report(out: Path, name: str) -> dict:
    """A case ``--only`` does not rerun: its report as the folder holds it."""
    from edge_ttc.errors import ConfigError

    path = out / name / "latency.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no report to keep for case {name}; run --reference without "
                          "--only first") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a readable latency report ({exc})") from None


def _index(rows) -> str:
    lines = [
        "# Reference latency reports",
        "",
        "Regenerate all of them (simulated recordings, seed "
        f"{REFERENCE_SEED}, paced at the sensor clock, frames to a pty read by "
        "`edge-ttc listen` in another process):",
        "",
        "```",
        "edge-ttc profile --reference",
        "```",
        "",
        "(`--only dart` or `--only ball` reruns one profile's cases, after its model changed;",
        "the other rows stay as they were, and *started* says when each case ran.)",
        "",
        "Each case runs twice: `default` uses the profile as shipped (its loop threads under",
        "SCHED_FIFO 50 when the process may: root or CAP_SYS_NICE; each report's",
        "`counters.setup.threads` says what the system allowed); `normal` adds",
        "`--set latency.rt_priority=0` (normal scheduling, what an unprivileged process gets).",
        "The machine these ran on is",
        "shared and noisy: figures vary between runs; each report records the machine, its",
        "load average when it started, and the share of CPU time the hypervisor gave to other",
        "guests while it ran (*steal*, from /proc/stat), and the machine's phase: the seconds",
        "a 10 M-step CPython loop took before and after the case (*probe*; this VM runs it in",
        "about 0.3 s when calm and 0.6-0.75 s in its slow phases, with no steal showing).",
        "",
        "| case | started (UTC) | laps | steps | e2e p50 | p95 | p99 | max (ms) | budget | misses "
        "| shed | load | steal % | probe s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, _variant, _rate, repeat, r in rows:
        e = r["end_to_end_ms"]
        load = r.get("machine", {}).get("load_average", ["?"])[0]
        steal = r.get("machine", {}).get("cpu_steal_pct")
        started = r.get("machine", {}).get("started_utc", "–").replace("+00:00", "")
        lines.append(f"| [{name}]({name}/latency.md) | {started} | {repeat} | {r['steps']} | "
                     f"{e['p50']} | "
                     f"{e['p95']} | {e['p99']} | {e['max']} | {r['budget_ms']:g} | "
                     f"{r['deadline_misses']} ({r['deadline_miss_pct']} %) | "
                     f"{r['shed_readouts']} | {load} | {'–' if steal is None else steal} | "
                     f"{_probe_cell(r.get('machine', {}))} |")
    models = {r["profile"]: r for *_, r in rows}
    lines += ["", "Models (checkpoint sha256; the file's, and its ensemble, where recorded):"]
    for name, r in sorted(models.items()):
        extra = "".join(f", {label} `{r[key]}`" for key, label in (
            ("model_file_sha256", "file"), ("model_ensemble", "ensemble")) if key in r)
        lines.append(f"- {name}: `{r.get('model')}` (`{r.get('model_sha256')}`{extra})")
    return "\n".join(lines) + "\n"
