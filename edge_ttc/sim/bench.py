"""Simulator speed on one core: seconds per dart shot and per ball drop, events produced per
second, against the targets (dart <= 1 s, ball <= 3 s) so 1 000 recordings take minutes.

Prints one JSON object. The baseline measured in the same run is the same simulation with the
far-pixel skipping off (every pixel of each sub-step's region visited), so the figures also say
what that optimisation buys. Writing events.raw is timed separately (write_s), as the simulate
command does it too.

    edge-ttc bench sim [--count 10] [--seed 1] [--baseline-count 3] [--json]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

TARGET_S = {"dart": 1.0, "ball": 3.0}


def _one_core() -> None:
    # numba kernels here are serial; pinning keeps numpy/BLAS threads off the other core too
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})


def _bench(obj: str, count: int, seed: int, baseline_count: int) -> dict:
    from edge_ttc.sim import SimConfig, simulate, write_recording

    cfg = SimConfig(object=obj)
    simulate(cfg, seed + 1000, 0)  # compile / load the numba cache outside the timing
    times, events, sensor_us = [], [], []
    write_s = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(count):
            t0 = time.perf_counter()
            res = simulate(cfg, seed, i)
            t1 = time.perf_counter()
            write_recording(Path(tmp) / f"r{i}", res)
            write_s.append(time.perf_counter() - t1)
            times.append(t1 - t0)
            events.append(int(res.events.size))
            sensor_us.append(res.meta["duration_us"])
    base = []
    for i in range(min(baseline_count, count)):
        t0 = time.perf_counter()
        simulate(cfg, seed, i, skip=False)
        base.append(time.perf_counter() - t0)
    mean = statistics.fmean(times)
    out = {
        "recordings": count,
        "seconds_per_recording_mean": round(mean, 4),
        "seconds_per_recording_median": round(statistics.median(times), 4),
        "seconds_per_recording_max": round(max(times), 4),
        "write_seconds_per_recording_mean": round(statistics.fmean(write_s), 4),
        "events_per_recording_mean": round(statistics.fmean(events)),
        "events_per_second_produced": round(sum(events) / sum(times)),
        "sensor_time_per_recording_ms": round(statistics.fmean(sensor_us) / 1000, 2),
        "target_seconds": TARGET_S[obj],
        "meets_target": mean <= TARGET_S[obj],
        "hours_for_1000_recordings_one_core": round(1000 * (mean + statistics.fmean(write_s))
                                                    / 3600, 3),
    }
    if base:
        same = times[: len(base)]
        out["baseline_no_skip_seconds_mean"] = round(statistics.fmean(base), 4)
        out["speedup_vs_baseline"] = round(sum(base) / sum(same), 2)
    return out


HELP = "simulator speed on one core: seconds per dart shot and ball drop, against the targets"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--count", type=int, default=10, help="recordings per object")
    parser.add_argument("--seed", type=int, default=1, help="set seed (default 1)")
    parser.add_argument("--baseline-count", type=int, default=3,
                        help="recordings per object for the baseline (far-pixel skipping off)")


def run(args: argparse.Namespace) -> dict:
    _one_core()
    return {
        "cpu": platform.processor() or platform.machine(),
        "cores_used": 1,
        "dart": _bench("dart", args.count, args.seed, args.baseline_count),
        "ball": _bench("ball", args.count, args.seed, args.baseline_count),
    }
