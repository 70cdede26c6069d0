"""Dataset building on the dart reference configuration: augmented examples per second, bytes on
disk per example, and the peak memory (RSS) while building.

The reference is the paper's dart set: 36 shots, 80/20 by recording (29 / 7), about 6 000
training and 2 910 test examples. Here: 36 simulated shots (default noise), ``--augment 4`` (29 x
5 variants x ~38.5 readouts: ~5 600) and ``--test-augment 9`` (7 x 10 x ~40: ~2 850).
``--fraction f`` builds only
that share of the shards (chosen evenly over both splits) and extrapolates the time to the
whole set; the JSON says which figures are measured and which are extrapolated.

Baseline, measured in the same run: the same recordings with no augmentation (each example
rendered from the original events and compressed), so ``augmented_vs_plain`` says what the
augmentation (split, parallax move, density correction) costs per example.

    edge-ttc bench dataset [--fraction 1.0] [--workers 1] [--recordings DIR] [--keep DIR]
        [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import platform
import resource
import tempfile
import threading
import time
from pathlib import Path

REF_AUGMENT, REF_TEST_AUGMENT = 4, 9


class PeakRSS:
    """Samples this process's resident set (and its children's, summed) every 50 ms."""

    def __init__(self):
        self.peak_self = self.peak_tree = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def _run(self):
        import os

        me = os.getpid()
        while not self._stop.is_set():
            own = _rss(me)
            tree = own + sum(_rss(c) for c in _children(me))
            self.peak_self, self.peak_tree = max(self.peak_self, own), max(self.peak_tree, tree)
            self._stop.wait(0.05)


def _rss(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _simulate(out: Path, seed: int) -> Path:
    from edge_ttc.sim import SimConfig, simulate_set

    simulate_set(SimConfig(object="dart"), 36, seed, out)
    return out


def _build(recordings: Path, out: Path, cfg, fraction: float, workers: int) -> dict:
    """Build ``fraction`` of the shards of the plan (all when 1.0); timings and sizes."""
    from edge_ttc import dataset as D
    from edge_ttc.profiles import load_profile

    profile = load_profile("dart")
    plan = D.make_plan(recordings, profile, cfg)
    D._adopt_plan(out, plan)
    jobs = [(s, k) for s in D.SPLITS for k in range(len(plan["shards"][s]))]
    if fraction < 1.0:
        step = 1.0 / fraction
        jobs = [jobs[int(i * step)] for i in range(max(1, math.floor(len(jobs) * fraction)))]
    total = {s: sum(v["n_examples"] for v in plan["variants"][s]) for s in D.SPLITS}
    aug = {s: sum(v["n_examples"] for v in plan["variants"][s] if v["variant"] != "orig")
           for s in D.SPLITS}
    t0 = time.perf_counter()
    D._run_jobs(out, plan, jobs, workers, None)
    seconds = time.perf_counter() - t0
    infos = [json.loads((out / "shards" / f"{D.shard_name(s, k)}.json").read_text())
             for s, k in jobs]
    n = sum(i["n"] for i in infos)
    size = sum(i["bytes"] for i in infos)
    built_aug = 0
    for s, k in jobs:
        built_aug += sum(plan["variants"][s][i]["n_examples"] for i in plan["shards"][s][k]
                         if plan["variants"][s][i]["variant"] != "orig")
    return {"examples_planned": total, "augmented_planned": aug, "shards_built": len(jobs),
            "shards_planned": sum(len(plan["shards"][s]) for s in D.SPLITS),
            "examples_built": n, "augmented_built": built_aug, "seconds": seconds,
            "bytes": size}


HELP = "dataset building on the dart reference: examples per second, bytes each, peak memory"


def configure(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--fraction", type=float, default=1.0,
                    help="share of the shards to build; the rest is extrapolated (default 1)")
    ap.add_argument("--workers", type=int, default=1, help="dataset worker processes")
    ap.add_argument("--recordings", type=Path, help="36 dart recordings (default: simulate)")
    ap.add_argument("--keep", type=Path, help="build here and keep it (default: a temp dir)")
    ap.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")


def run(args: argparse.Namespace) -> dict:
    from edge_ttc.dataset import DatasetConfig
    from edge_ttc.errors import ConfigError

    if not 0 < args.fraction <= 1:
        raise ConfigError(f"--fraction must be in (0, 1], got {args.fraction}")

    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        t0 = time.perf_counter()
        recs = args.recordings or _simulate(Path(tmp) / "recordings", 100 + args.seed)
        sim_s = time.perf_counter() - t0
        ref = DatasetConfig(augment=REF_AUGMENT, test_augment=REF_TEST_AUGMENT, seed=args.seed)
        plain = DatasetConfig(augment=0, test_augment=0, seed=args.seed)
        base = _build(recs, root / "plain", plain, args.fraction, args.workers)
        with PeakRSS() as rss:
            b = _build(recs, root / "reference", ref, args.fraction, args.workers)
        planned = sum(b["examples_planned"].values())
        rate = b["examples_built"] / b["seconds"]
        base_rate = base["examples_built"] / base["seconds"]
        out = {
            "benchmark": "dataset build, dart reference configuration",
            "machine": {"python": platform.python_version(), "cpus": _cpus(),
                        "workers": args.workers},
            "config": {"recordings": 36, "augment": REF_AUGMENT,
                       "test_augment": REF_TEST_AUGMENT,
                       "fraction_built": args.fraction, "simulate_s": round(sim_s, 1)},
            "examples_planned": b["examples_planned"],
            "examples_built": b["examples_built"],
            "augmented_examples_built": b["augmented_built"],
            "measured": {
                "examples_per_s": round(rate, 2),
                "augmented_share": round(b["augmented_built"] / b["examples_built"], 3),
                "bytes_per_example": round(b["bytes"] / b["examples_built"]),
                "peak_rss_mb_main": round(rss.peak_self / 2**20, 1),
                "peak_rss_mb_with_workers": round(rss.peak_tree / 2**20, 1),
                "peak_rss_mb_getrusage": round(_maxrss_mb(), 1),
                "build_s": round(b["seconds"], 1),
            },
            "baseline_plain": {
                "examples_per_s": round(base_rate, 2),
                "bytes_per_example": round(base["bytes"] / base["examples_built"]),
                "examples_built": base["examples_built"],
            },
            "augmented_vs_plain_speed": round(rate / base_rate, 3),
        }
        if args.fraction < 1.0:
            out["extrapolated_full_reference"] = {
                "build_s": round(planned / rate, 1),
                "disk_mb": round(planned * b["bytes"] / b["examples_built"] / 2**20, 1),
                "note": f"measured on {b['shards_built']}/{b['shards_planned']} shards, "
                        "scaled by examples",
            }
        else:
            out["full_reference"] = {"build_s": round(b["seconds"], 1),
                                     "disk_mb": round(b["bytes"] / 2**20, 1)}
    return out


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def _maxrss_mb() -> float:
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(self_kb, child_kb) / 1024

