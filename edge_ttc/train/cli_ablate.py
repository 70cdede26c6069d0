"""`edge-ttc ablate`: train and score the full model, no filterbank, no augmentation; print the
ratios next to the paper's.

    edge-ttc ablate --profile dart --recordings train/ --test test/ --out ablation/ --augment 6
"""

from __future__ import annotations

import argparse

HELP = "ablations: full vs no filterbank (477 us bins) vs no augmentation, ratios vs the paper"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", required=True, help="profile name or TOML")
    parser.add_argument("--recordings", required=True,
                        help="recordings the datasets are built from (edge-ttc dataset splits "
                             "them by recording; its test part is not used here)")
    parser.add_argument("--test", required=True,
                        help="held-out recordings every variant is scored on")
    parser.add_argument("--out", required=True, help="folder: one sub-folder per variant, "
                                                      "ablation.json")
    parser.add_argument("--augment", type=int, required=True,
                        help="augmented variants per training recording (full, no_filterbank)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="dataset worker processes")
    parser.add_argument("--preset", help="training preset (default: the profile's)")
    parser.add_argument("--quick", action="store_true", help="the CI training preset")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE",
                        help="training override, as for edge-ttc train")
    parser.add_argument("--variants", default=",".join(("full", "no_filterbank",
                                                        "no_augmentation")),
                        help="comma-separated subset of full,no_filterbank,no_augmentation")
    parser.add_argument("--full-model", help="an already trained checkpoint to score as 'full' "
                                             "(instead of training one)")
    parser.add_argument("--equal-epochs", action="store_true",
                        help="train no_augmentation for as many epochs as full (default: as "
                             "many optimizer steps)")
    parser.add_argument("--dataset-arg", dest="dataset_args", action="append", default=[],
                        metavar="ARG", help="extra argument passed to edge-ttc dataset "
                                            "(repeatable)")


def run(args) -> int:
    from pathlib import Path

    from edge_ttc.errors import ConfigError
    from edge_ttc.profiles import load_profile
    from edge_ttc.train.ablate import AblationPlan, format_summary, run_ablation
    from edge_ttc.train.config import preset

    variants = tuple(v.strip() for v in args.variants.split(",") if v.strip())
    if args.augment < 1:
        raise ConfigError(f"--augment must be >= 1 (the full model is augmented), got "
                          f"{args.augment}")
    name = "quick" if args.quick else args.preset
    if name:
        preset(name)  # a bad name fails before any work starts
    plan = AblationPlan(
        profile=load_profile(args.profile), train_recordings=Path(args.recordings),
        test_recordings=Path(args.test), out=Path(args.out), augment=args.augment,
        seed=args.seed, preset=name, overrides=tuple(args.overrides), variants=variants,
        workers=args.workers, full_model=Path(args.full_model) if args.full_model else None,
        dataset_args=tuple(args.dataset_args), equal_steps=not args.equal_epochs)
    summary = run_ablation(plan)
    print(format_summary(summary))
    print(f"ablate: wrote {Path(args.out) / 'ablation.json'}")
    return 0
