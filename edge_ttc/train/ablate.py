"""Ablations (paper §IV-C): what the filterbank and the augmentation are worth.

Three variants, each with its own dataset, model and evaluation on the same test recordings:

    full             the profile as it is, augmented training set
    no_filterbank    the memoryless 2-channel representation (OFF/ON counts of the last 477 µs
                     before each readout, ``filterbank.representation = "bins477"``), augmented
    no_augmentation  the profile's filterbank, the training recordings as they are (--augment 0,
                     and no training-time symmetries either)

Everything else (recordings, split seed, training preset) is the same; without augmentation
the training set is several times smaller, so that variant trains for as many optimizer steps
as the full model (more epochs), not for as many epochs (``equal_steps``). Each step skips
when its output already exists, so an interrupted ablation resumes, and ``full`` can reuse an
already trained default model (``full_model``). The summary holds every metric, the ratios
variant / full, and the paper's ratios next to them.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from edge_ttc import atomic
from edge_ttc.errors import EdgeTTCError
from edge_ttc.train.metrics import PAPER_ABLATION_RATIOS

VARIANTS = ("full", "no_filterbank", "no_augmentation")
RATIO_KEYS = ("r_err_mm", "theta_err_deg", "ttc_median_pct")
BINS_US = 477
MAX_EPOCHS = 400  # bound on the no-augmentation run's epochs under equal_steps


class AblationError(EdgeTTCError):
    """An ablation step failed (its dataset, training or evaluation)."""


@dataclass(frozen=True)
class AblationPlan:
    profile: Any  # edge_ttc.profiles.Profile
    train_recordings: Path
    test_recordings: Path
    out: Path
    augment: int
    seed: int = 0
    preset: str | None = None
    overrides: tuple[str, ...] = ()
    variants: tuple[str, ...] = VARIANTS
    workers: int = 1
    full_model: Path | None = None
    dataset_args: tuple[str, ...] = field(default_factory=tuple)
    equal_steps: bool = True  # no_augmentation trains as many steps as full, not as many epochs


def bins_scale(profile) -> float:
    """uint8 scale of the 477 µs counts: the reference burst (n events over one readout period,
    ``reference_burst_events``) puts n·477/period events in a bin, which maps to 255, as the
    filter channels' scales do."""
    from edge_ttc.filterbank.quantise import reference_burst_events

    fb = profile.filterbank
    per_bin = reference_burst_events(fb.downscale) * BINS_US / fb.readout_period_us
    return float(f"{255.0 / per_bin:.4g}")


def variant_profile(profile, variant: str):
    from edge_ttc.profiles import load_profile

    if variant not in VARIANTS:
        raise AblationError(f"unknown ablation variant {variant!r}; known: {list(VARIANTS)}")
    if variant != "no_filterbank":
        return profile
    s = bins_scale(profile)
    return load_profile(profile, {"filterbank.representation": "bins477",
                                  "filterbank.scale": [s, s]})


def profile_toml(profile) -> str:
    """A TOML file of a profile (what ``load_profile`` reads back to the same Profile)."""
    d = profile.to_dict()
    lines = [f"{k} = {json.dumps(d[k])}" for k in ("name", "description") if k in d]
    for section, table in d.items():
        if not isinstance(table, dict):
            continue
        lines += ["", f"[{section}]"]
        lines += [f"{k} = {json.dumps(v)}" for k, v in table.items() if v is not None]
    return "\n".join(lines) + "\n"


def _dataset(plan: AblationPlan, variant: str, profile_file: Path, data: Path,
             log: TextIO) -> None:
    if (data / "summary.json").is_file():
        print(f"ablate: {variant}: dataset {data} exists, kept", file=log)
        return
    augment = 0 if variant == "no_augmentation" else plan.augment
    cmd = [sys.executable, "-m", "edge_ttc.cli", "dataset", "--profile", str(profile_file),
           "--recordings", str(plan.train_recordings), "--out", str(data),
           "--augment", str(augment), "--seed", str(plan.seed),
           "--workers", str(plan.workers), *plan.dataset_args]
    print(f"ablate: {variant}: {' '.join(cmd[2:])}", file=log, flush=True)
    try:
        log.fileno()
        done = subprocess.run(cmd, stdout=log, stderr=log, check=False)
    except (AttributeError, OSError, ValueError):  # a log without a file descriptor
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        log.write(done.stdout + done.stderr)
    if done.returncode != 0:
        raise AblationError(f"{variant}: building the dataset failed (exit {done.returncode})")


def _train_examples(data: Path) -> int:
    return int(json.loads((data / "summary.json").read_text())["examples"]["train"])


def _train(plan: AblationPlan, variant: str, data: Path, ckpt: Path, log: TextIO,
           steps_like: Path | None = None) -> None:
    from edge_ttc.train.config import apply_overrides, default_preset, preset
    from edge_ttc.train.loop import is_complete, train

    if is_complete(ckpt):
        print(f"ablate: {variant}: model {ckpt} exists, kept", file=log)
        return
    cfg = preset(plan.preset or default_preset(plan.profile.name))
    if plan.overrides:
        cfg = apply_overrides(cfg, list(plan.overrides))
    if variant == "no_augmentation":  # no event-level copies and no training-time symmetries
        cfg = dataclasses.replace(cfg, symmetry="none")
        if steps_like is not None:  # as many optimizer steps as the full model had
            scale = _train_examples(steps_like) / max(_train_examples(data), 1)
            epochs = min(max(round(cfg.epochs * scale), cfg.epochs), MAX_EPOCHS)
            print(f"ablate: {variant}: {epochs} epochs, the full model's steps on "
                  f"{scale:.1f}x fewer examples", file=log)
            cfg = dataclasses.replace(cfg, epochs=epochs)
    print(f"ablate: {variant}: training {ckpt}", file=log, flush=True)
    train(data, ckpt, None, cfg, resume=True, log=log,
          command=["edge-ttc", "ablate", variant])


def _evaluate(plan: AblationPlan, variant: str, ckpt: Path, report: Path,
              log: TextIO) -> dict[str, Any]:
    from edge_ttc.train.evaluate import evaluate, write_report

    if report.is_file():
        return json.loads(report.read_text())
    print(f"ablate: {variant}: scoring {ckpt} on {plan.test_recordings}", file=log, flush=True)
    rep = evaluate(ckpt, plan.test_recordings, None, plots=report.parent / "plots", log=log)
    write_report(rep, report)
    return rep


def run_ablation(plan: AblationPlan, log: TextIO | None = None) -> dict[str, Any]:
    log = log or sys.stderr
    plan.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    for variant in plan.variants:
        folder = plan.out / variant
        folder.mkdir(exist_ok=True)
        prof = variant_profile(plan.profile, variant)
        profile_file = folder / "profile.toml"
        profile_file.write_text(profile_toml(prof))
        ckpt = folder / "model.pt"
        if variant == "full" and plan.full_model:
            ckpt = plan.full_model
        else:
            data = folder / "data"
            _dataset(plan, variant, profile_file, data, log)
            like = plan.out / "full" / "data"
            if variant == "no_augmentation" and plan.equal_steps:
                if not (like / "summary.json").is_file():  # full not built here: count its data
                    like.parent.mkdir(exist_ok=True)
                    full_profile = like.parent / "profile.toml"
                    full_profile.write_text(profile_toml(plan.profile))
                    _dataset(plan, "full", full_profile, like, log)
                _train(plan, variant, data, ckpt, log, steps_like=like)
            else:
                _train(plan, variant, data, ckpt, log)
        rep = _evaluate(plan, variant, ckpt, folder / "eval.json", log)
        results[variant] = {"model": str(ckpt), "report": str(folder / "eval.json"),
                            **{k: rep[k] for k in RATIO_KEYS},
                            "smoothed": {k: rep["smoothed"][k]
                                         for k in ("theta_err_deg", "r_err_mm")},
                            "n_readouts": rep["n_readouts"],
                            "n_recordings": rep["n_recordings"]}
    summary = summarise(results, plan)
    _write_json(plan.out / "ablation.json", summary)
    return summary


def summarise(results: dict[str, dict[str, Any]], plan: AblationPlan) -> dict[str, Any]:
    ratios: dict[str, dict[str, float]] = {}
    full = results.get("full")
    if full:
        for v, r in results.items():
            if v == "full":
                continue
            ratios[v] = {k: (r[k] / full[k] if full[k] > 0 else float("inf"))
                         for k in RATIO_KEYS}
    return {
        "format": "edge-ttc ablation 1",
        "profile": plan.profile.name,
        "train_recordings": str(plan.train_recordings),
        "test_recordings": str(plan.test_recordings),
        "augment": plan.augment, "seed": plan.seed, "preset": plan.preset,
        "overrides": list(plan.overrides),
        "variants": results,
        "ratios_vs_full": ratios,
        "paper_ratios": PAPER_ABLATION_RATIOS,
        "same_direction_as_paper": {v: {k: bool(x > 1.0) for k, x in r.items()}
                                    for v, r in ratios.items()},
    }


def format_summary(summary: dict[str, Any]) -> str:
    lines = ["| variant | median τ error % | θ error ° | R error mm |", "|---|---|---|---|"]
    for v, r in summary["variants"].items():
        lines.append(f"| {v} | {r['ttc_median_pct']:.2f} | {r['theta_err_deg']:.2f} | "
                     f"{r['r_err_mm']:.2f} |")
    lines += ["", "| ratio vs full | R (ours / paper) | θ (ours / paper) | τ (ours / paper) |",
              "|---|---|---|---|"]
    for v, r in summary["ratios_vs_full"].items():
        p = summary["paper_ratios"][v]
        lines.append(f"| {v} | {r['r_err_mm']:.2f}× / {p['r_err_mm']:g}× | "
                     f"{r['theta_err_deg']:.2f}× / {p['theta_err_deg']:g}× | "
                     f"{r['ttc_median_pct']:.2f}× / {p['ttc_median_pct']:g}× |")
    return "\n".join(lines)


def _write_json(path: Path, obj: Any) -> None:
    atomic.write_json(path, obj)
