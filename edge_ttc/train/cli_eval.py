"""`edge-ttc eval`: score a model on recordings with the paper's metrics, tables and plots.

    edge-ttc eval --model dart.pt --recordings test/ --profile dart --report eval.json --plots figs/
"""

from __future__ import annotations

import argparse

from edge_ttc.train.config import ENSEMBLES

HELP = "score a model (checkpoint or ONNX) on recordings: paper metrics, smoother, baseline"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", help="checkpoint (.pt) or ONNX model (default: the profile's "
                                        "bundled model)")
    parser.add_argument("--recordings", required=True,
                        help="a recording folder (or its events.raw), or a folder of them")
    parser.add_argument("--profile", help="profile name or TOML (default: the model's own)")
    parser.add_argument("--report", required=True, help="JSON report to write")
    parser.add_argument("--plots", help="folder for the figures (PNG)")
    parser.add_argument("--batch", type=int, default=64, help="readouts per model call")
    parser.add_argument("--smoother", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override the profile's [smoother], e.g. smoother.forgetting=0.2 "
                             "(repeatable; read as --set is; the section may be left out)")
    parser.add_argument("--fit-smoother", action="store_true",
                        help="grid-search the smoother's forgetting and likelihood power on "
                             "these recordings and report with the best (development "
                             "recordings only: never fit on the test set)")
    parser.add_argument("--ensemble", choices=ENSEMBLES,
                        help="a checkpoint's inference averaged over this symmetry group, as "
                             "`edge-ttc export --ensemble` builds it into the graph (default: "
                             "the checkpoint's model.ensemble; an ONNX model has its own)")
    parser.add_argument("--quiet", action="store_true", help="do not print the tables")


def run(args) -> int:
    import sys

    from edge_ttc.errors import ConfigError
    from edge_ttc.train.evaluate import evaluate, format_tables, write_report

    if args.batch < 1:
        raise ConfigError(f"--batch must be >= 1, got {args.batch}")
    from edge_ttc.errors import check_output_file

    check_output_file(args.report, "--report", make_parents=True)  # before the scoring
    report = evaluate(args.model, args.recordings, args.profile, plots=args.plots,
                      batch=args.batch, smoother_overrides=args.smoother,
                      fit=args.fit_smoother, ensemble=args.ensemble)
    write_report(report, args.report)
    if not args.quiet:
        print(format_tables(report))
        if "smoother_fit" in report:
            best = report["smoother_fit"]["best"]
            print(f"best smoother on these recordings: forgetting {best['forgetting']}, "
                  f"likelihood_power {best['likelihood_power']}; tau_filter "
                  f"{best['tau_filter']} (tau_rel_std {best['tau_rel_std']}, tau_process "
                  f"{best['tau_process']})")
    print(f"eval: wrote {args.report}", file=sys.stderr)
    return 0
