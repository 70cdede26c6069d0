"""`edge-ttc train`: a dataset folder -> a checkpoint (best epoch on held-out training recordings).

    edge-ttc train --profile dart --data DATA --out dart.pt
    torchrun --standalone --nproc_per_node 2 -m edge_ttc.cli train --data DATA --out dart.pt
"""

from __future__ import annotations

import argparse
import sys

HELP = "train the network on a dataset folder (MSE(tau) + CE(R) + CE(theta), Adam), resumable"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder (edge-ttc dataset)")
    parser.add_argument("--out", required=True, help="checkpoint to write (the best epoch)")
    parser.add_argument("--profile", help="profile name or TOML; must match the dataset's "
                                          "(default: the dataset's own)")
    parser.add_argument("--preset", help="training preset: dart, ball or quick (default: the "
                                         "profile's name)")
    parser.add_argument("--quick", action="store_true", help="the CI preset (same as "
                                                             "--preset quick)")
    parser.add_argument("--config", help="a JSON or TOML file of training settings over the "
                                         "preset")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE",
                        help="override one setting, e.g. train.lr=3e-4 or model.hidden=96 "
                             "(repeatable; train.* may be written without its section)")
    parser.add_argument("--epochs", type=int, help="number of epochs (overrides the preset)")
    parser.add_argument("--seed", type=int, help="seed of every random choice")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"),
                        help="where to train (default cpu)")
    parser.add_argument("--resume", action="store_true",
                        help="continue from <out>.last.pt (same data and settings)")
    parser.add_argument("--show-config", action="store_true",
                        help="print the resolved settings as JSON and exit")


def resolve_config(args, profile_name: str):
    from edge_ttc.errors import ConfigError
    from edge_ttc.train.config import (
        TrainConfig,
        apply_overrides,
        default_preset,
        load_config_file,
        preset,
    )

    if args.quick and args.preset and args.preset != "quick":
        raise ConfigError(f"--quick conflicts with --preset {args.preset}")
    name = "quick" if args.quick else (args.preset or default_preset(profile_name))
    cfg = preset(name)
    if args.config:
        merged = {**cfg.to_dict(), **load_config_file(args.config)}
        cfg = TrainConfig.from_dict(merged, args.config)
    items = list(args.overrides)
    if args.epochs is not None:
        items.append(f"train.epochs={args.epochs}")
    if args.seed is not None:
        items.append(f"train.seed={args.seed}")
    return name, apply_overrides(cfg, items) if items else cfg


def run(args) -> int:
    import json
    from pathlib import Path

    from edge_ttc.dataset import open_dataset
    from edge_ttc.profiles import load_profile

    if not (Path(args.data) / "summary.json").is_file():
        from edge_ttc.train.loop import TrainError

        raise TrainError(f"{args.data}: not a dataset folder (no summary.json)")
    profile = load_profile(args.profile) if args.profile else open_dataset(args.data).profile
    name, cfg = resolve_config(args, profile.name)
    if args.show_config:
        print(json.dumps({"preset": name, **cfg.to_dict()}, indent=2))
        return 0
    from edge_ttc.train.loop import train

    result = train(args.data, args.out, args.profile, cfg, device=args.device,
                   resume=args.resume, command=["edge-ttc", *sys.argv[1:]])
    if result.history and result.history[0].get("val_loss") is not None:
        best = result.history[result.best_epoch - 1]
        print(f"train: best epoch {result.best_epoch}: val tau {best['val_ttc_median_pct']:.2f} "
              f"%, theta {best['val_theta_err_deg']:.2f} deg, R {best['val_r_err_mm']:.2f} mm "
              f"-> {result.out}", file=sys.stderr)
    return 0
