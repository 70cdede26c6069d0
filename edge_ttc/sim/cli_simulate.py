"""`edge-ttc simulate`: a set of simulated ball drops or dart shots, one folder each."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time

from edge_ttc.errors import ConfigError

HELP = "simulate ball drops or dart shots as DVS recordings with exact ground truth"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--object", choices=("ball", "dart"), required=True,
                        help="what to simulate: ball drops or dart shots")
    parser.add_argument("--count", type=int, required=True, help="recordings to simulate")
    parser.add_argument("--seed", type=int, required=True,
                        help="set seed: recording i gets a seed derived from (seed, i)")
    parser.add_argument("--out", required=True,
                        help="output folder (one sub-folder each); the recordings it already "
                             "holds from the same set (same seed and settings) are kept, so "
                             "a set grows with a larger --count")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--noise", choices=("none", "default", "high"), default="default",
                        help="background activity and hot pixels preset (default: default)")
    parser.add_argument("--randomise", action="store_true",
                        help="draw each recording's sensor, lighting, scene, optics and tilt "
                             "from the [randomise] ranges (randomise.* keys; docs/simulator.md); "
                             "every drawn value is written to its recording.json")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE",
                        help="override a simulator knob, e.g. dvs.threshold_on=0.3 "
                             "(repeatable; `--set help` lists every key with its default; "
                             "the meaning of each is in edge_ttc/sim/config.py)")


def _progress(start: float):
    tty = sys.stderr.isatty()

    def report(done: int, total: int) -> None:
        elapsed = time.perf_counter() - start
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else 0.0
        width = 30
        bar = "#" * int(width * done / total) + "-" * (width - int(width * done / total))
        line = (f"simulate [{bar}] {done}/{total} recordings, {rate:.2f}/s, "
                f"elapsed {elapsed:.0f} s, eta {eta:.0f} s")
        if tty:
            print("\r" + line, end="\n" if done == total else "", file=sys.stderr, flush=True)
        elif done == total or done % max(total // 20, 1) == 0:
            print(line, file=sys.stderr, flush=True)

    return report


def run(args) -> int:
    from edge_ttc.overrides import help_lines, wants_help
    from edge_ttc.sim.config import ROOT, SimConfig, apply_overrides, with_noise
    from edge_ttc.sim.recording import simulate_set

    if wants_help(args.overrides):
        # every knob with the value this --object and --noise would use
        print("\n".join(help_lines(with_noise(SimConfig(object=args.object), args.noise), ROOT)))
        return 0
    if args.count < 1:
        raise ConfigError(f"--count must be >= 1, got {args.count}")
    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    cfg = with_noise(SimConfig(object=args.object), args.noise)
    cfg = apply_overrides(cfg, (["randomise.enabled=true"] if args.randomise else [])
                          + list(args.overrides))
    if cfg.object != args.object:
        raise ConfigError("--set sim.object=... conflicts with --object; use --object")
    start = time.perf_counter()
    signals: list[int] = []
    with _stop_on_signals(signals):
        index = simulate_set(cfg, args.count, args.seed, args.out, workers=args.workers,
                             progress=_progress(start), stop=lambda: bool(signals))
    n_ev = sum(r["events"] for r in index["recordings"])
    n = len(index["recordings"])
    if signals:
        print(f"edge-ttc simulate: interrupted: {n} of {args.count} recordings complete in "
              f"{args.out} (listed in its index.json); the same command finishes the set",
              file=sys.stderr)
        return 128 + signals[0]
    print(f"wrote {args.count} {args.object} recordings ({n_ev} events) to {args.out} "
          f"in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return 0


@contextlib.contextmanager
def _stop_on_signals(signals: list[int]):
    """SIGINT and SIGTERM only note themselves in ``signals``: the set stops between
    recordings (an exception raised inside a numba kernel surfaced as a SystemError)."""
    def note(signum, frame) -> None:
        signals.append(signum)
    old = {s: signal.signal(s, note) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
