"""Compose RESULTS.md from the bundled models' eval reports and the ablation JSON.

    python results/make_results.py        # from the repository root

The commands shown for each model, the ablation's and the closing notes come from
``results/commands.json``; every figure comes from ``profiles/models/<profile>.eval.json`` and
the ablation JSON, so RESULTS.md never holds a number typed by hand.
"""

from __future__ import annotations

import json
from pathlib import Path

from edge_ttc.train.ablate import format_summary
from edge_ttc.train.evaluate import format_tables

INTRO = [
    "# Results", "",
    "Held-out evaluation of the bundled default models (`profiles/models/`) on simulated",
    "recordings whose seeds are disjoint from training, with the paper's metrics, the Bayesian",
    "smoother and the classical looming baseline. Every figure below comes from the JSON",
    "report named beside it; the commands reproduce them on this 2-core CPU",
    "(`python results/make_results.py` rewrites this file from those reports).", "",
]


def model_section(profile: str, commands: list[str]) -> list[str]:
    r = json.loads(Path(f"profiles/models/{profile}.eval.json").read_text())
    out = [f"## {profile}", "", "```bash", *commands, "```", "", format_tables(r), "",
           "Checks (from the report's `checks`):", ""]
    for k, v in r["checks"].items():
        out.append(f"- {k}: " + ", ".join(f"{m} {'yes' if ok else '**no**'}"
                                          for m, ok in v.items()))
    out.append("")
    for name, path in (r.get("plots") or {}).items():
        out.append(f"![{profile} {name}](results/{profile}/{Path(path).name})")
    return [*out, ""]


METRICS = {"ttc_median_pct": ("median τ error", " %"), "theta_err_deg": ("θ error", "°"),
           "r_err_mm": ("R error", " mm")}
TIES = {"cnn-baseline": "the CNN's lead over the looming baseline",
        "smoothed-cnn": "the smoother's gain over the raw CNN"}


def open_points(profile: str, r: dict) -> list[str]:
    """What the report's checks and paired intervals leave unmet: a figure that does not beat
    the paper's, and a lead whose 95 % interval still holds zero (a tie, not a win)."""
    out = []
    for key, ok in r["checks"]["beats_paper"].items():
        if not ok:
            name, unit = METRICS[key]
            out.append(f"- {profile}: {name} {r[key]:.2f}{unit} against the paper's "
                       f"{r['paper'][key]:.2f}{unit}")
    for diff, d in r["uncertainty"]["differences"].items():
        pair, key = diff.split(".", 1)
        lo, hi = d["ci95"]
        if lo < 0 <= hi:
            name, unit = METRICS[key]
            out.append(f"- {profile}: {TIES[pair]} in {name} is a tie: {lo:+.2f} to {hi:+.2f}"
                       f"{unit} (95 %, paired bootstrap over recordings; lower in "
                       f"{100 * d['share_lower']:.0f} % of resamples)")
    return out


def main() -> None:
    cmds = json.loads(Path("results/commands.json").read_text())
    out = list(INTRO)
    for profile in ("dart", "ball"):
        out += model_section(profile, cmds[profile])
    ablation = Path(cmds["ablation_json"])
    if ablation.is_file():
        out += ["## Ablations (dart, reduced size)", "", "```bash", *cmds["ablation"], "```", "",
                format_summary(json.loads(ablation.read_text())), ""]
    out += cmds.get("notes", [])
    points = [line for profile in ("dart", "ball") for line in open_points(
        profile, json.loads(Path(f"profiles/models/{profile}.eval.json").read_text()))]
    out += ["", "## What is not met", "", "(from the reports' checks and intervals)", "",
            *(points or ["Nothing: every figure beats the paper's and every lead is clear."])]
    Path("RESULTS.md").write_text("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
