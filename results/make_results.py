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
    Path("RESULTS.md").write_text("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
