"""`edge-ttc robustness`: a model's errors with one sensor or scene factor moved at a time."""

from __future__ import annotations

import argparse
import sys

HELP = ("the robustness matrix: held-out sets simulated at each level of each randomised "
        "factor, one at a time from the nominal sensor, scored; JSON report and figure")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", required=True, help="profile name or TOML (dart, ball)")
    parser.add_argument("--model", help="checkpoint (.pt) or ONNX model (default: the "
                                        "profile's bundled model)")
    parser.add_argument("--out", required=True,
                        help="folder: robustness.json, robustness.png, robustness.md and the "
                             "simulated sets (sets/, reused by later runs with the same "
                             "--count and --seed)")
    parser.add_argument("--count", type=int, default=40,
                        help="recordings per level (default 40)")
    parser.add_argument("--seed", type=int, default=91000,
                        help="set seed of every level (default 91000, disjoint from the "
                             "training, development and held-out seeds of RESULTS.md)")
    parser.add_argument("--factors", default="",
                        help="comma-separated factor names (default: all; `--factors help` "
                             "lists them)")
    parser.add_argument("--workers", type=int, default=1,
                        help="simulation worker processes (default 1)")


def run(args) -> int:
    from pathlib import Path

    from edge_ttc.errors import ConfigError
    from edge_ttc.train import robustness as R

    if args.factors.strip() == "help":
        for f in R.factors("dart"):
            print(f"{f.name}: {f.what}; levels {', '.join(lv.label for lv in f.levels)} "
                  f"(nominal {f.nominal})")
        return 0
    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    names = [n.strip() for n in args.factors.split(",") if n.strip()]
    report = R.robustness(args.model, args.profile, out, args.count, args.seed, names,
                          args.workers)
    R.write_report(report, out / "robustness.json")
    table = R.format_table(report)
    (out / "robustness.md").write_text(table + "\n")
    R.write_figure(report, out / "robustness.png")
    print(table)
    fails = {(f["factor"], f["level"]) for f in report["fails"]}
    print(f"robustness: {len(fails)} of {sum(len(r['levels']) for r in report['factors'])} "
          f"levels above {R.LIMIT}x nominal on some metric; wrote {out / 'robustness.json'}",
          file=sys.stderr)
    return 0
