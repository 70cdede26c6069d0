"""`edge-ttc dataset`: recordings -> an augmented, balanced training dataset (edge_ttc.dataset)."""

from __future__ import annotations

import argparse
import shlex
import sys
import time

from edge_ttc.errors import ConfigError

HELP = "build a training dataset: augmented, balanced filterbank tensors in compressed shards"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", required=True, help="profile name or TOML file (dart, ball)")
    parser.add_argument("--recordings", required=True,
                        help="folder of recordings (edge-ttc simulate --out, or real ones)")
    parser.add_argument("--out", required=True,
                        help="dataset folder; rerun the same command to finish an interrupted "
                             "build")
    parser.add_argument("--augment", type=int, required=True,
                        help="augmented copies per training recording (the original too)")
    parser.add_argument("--seed", type=int, required=True,
                        help="seeds the split, the balancer and every augmentation")
    parser.add_argument("--test-augment", type=int, default=0,
                        help="augmented copies per test recording (default 0)")
    parser.add_argument("--workers", type=int, default=1,
                        help="worker processes, one shard each at a time (default 1); the "
                             "result does not depend on it")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE",
                        help="dataset knob, e.g. dataset.readout_stride=2 or "
                             "dataset.noise_hz=1.0 (repeatable; the section may be left out; "
                             "`--set help` lists them)")


class Bar:
    """A progress bar on stderr: redrawn in place on a terminal, a line per 5 % otherwise."""

    def __init__(self, label: str, stream=None):
        self.label, self.stream = label, stream or sys.stderr
        self.tty = self.stream.isatty()
        self.start = time.perf_counter()
        self.last = -1

    def __call__(self, done: int, total: int, what: str) -> None:
        frac = done / total if total else 1.0
        step = int(frac * 20)
        if not self.tty and step == self.last and done < total:
            return
        self.last = step
        elapsed = time.perf_counter() - self.start
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else 0.0
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        line = (f"{self.label} [{bar}] {done}/{total} examples, {rate:.1f}/s, "
                f"elapsed {elapsed:.0f} s, eta {eta:.0f} s {what}")
        end = "\n" if not self.tty or done >= total else ""
        print(("\r" if self.tty else "") + line, end=end, file=self.stream, flush=True)


def cell_table(cells, title: str) -> str:
    """A 4 x 12 histogram as text: rows R bins, columns θ bins."""
    rows = [f"{title}", "  R\\θ " + " ".join(f"{30 * j:>5d}" for j in range(len(cells[0])))]
    for i, row in enumerate(cells):
        rows.append(f"  {i:>3d}  " + " ".join(f"{v:>5d}" for v in row))
    return "\n".join(rows)


def run(args) -> int:
    from edge_ttc.dataset import DatasetConfig, build_dataset
    from edge_ttc.overrides import help_lines, wants_help

    if wants_help(args.overrides):
        print("\n".join(help_lines(DatasetConfig(), "dataset")))
        return 0
    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    cfg = DatasetConfig(augment=args.augment, test_augment=args.test_augment, seed=args.seed)
    cfg = cfg.with_overrides(args.overrides)
    command = shlex.join(["edge-ttc", *sys.argv[1:]]) if sys.argv[1:] else None
    start = time.perf_counter()
    summary = build_dataset(args.recordings, args.out, args.profile, cfg, workers=args.workers,
                            progress=Bar("dataset"), command=command)
    ex, bal = summary["examples"], summary["balance"]["train"]
    print(cell_table(summary["cells_before"]["train"], "train examples per (R, θ) cell, "
                     "originals only (before balancing):"), file=sys.stderr)
    print(cell_table(summary["cells"]["train"], "after balancing:"), file=sys.stderr)
    print(f"wrote {ex['train']} train / {ex['test']} test examples "
          f"({len(summary['splits']['train'])} / {len(summary['splits']['test'])} recordings) "
          f"to {args.out} in {time.perf_counter() - start:.1f} s; "
          f"{summary['bytes']['per_example'] or 0:.0f} bytes/example on disk; train cells "
          f"{bal['min_ratio']}-{bal['max_ratio']} x their fair share", file=sys.stderr)
    return 0
