"""Write every document's figures from the report files: RESULTS.md, docs/benchmarks.md, and
the README's accuracy and latency tables (between its GENERATED markers).

    python results/make_results.py           # from the repository root: rewrite all three
    python results/make_results.py --check   # exit 1 if any of them is stale

Sources, each written by a command: ``results/<profile>/eval.json`` (``edge-ttc eval``),
``profiles/checkpoints/<profile>.metrics.json`` (``edge-ttc train``),
``results/latency/<case>/latency.json`` (``edge-ttc profile --reference``), the ablation JSON
(``edge-ttc ablate``) and ``results/commands.json`` (the commands shown beside them). No
document holds a number typed by hand.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # runs from a checkout without the package installed
    sys.path.insert(0, str(ROOT))
PROFILES = ("dart", "ball")
REPORTS = ROOT / "results" / "latency"

INTRO = [
    "# Results", "",
    "Held-out evaluation of the bundled default models (`profiles/models/`) on simulated",
    "recordings whose seeds are disjoint from training, with the paper's metrics, the Bayesian",
    "smoother and the classical looming baseline. Every figure below comes from the JSON",
    "report named beside it; the commands reproduce them on this 2-core CPU",
    "(`python results/make_results.py` rewrites this file from those reports).", "",
]


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def _eval_path(profile: str) -> Path:
    return ROOT / "results" / profile / "eval.json"


def _eval(profile: str) -> dict:
    return _json(_eval_path(profile))


def _training(profile: str) -> dict | None:
    path = ROOT / "profiles" / "checkpoints" / f"{profile}.metrics.json"
    return _json(path) if path.is_file() else None


def _stage1(profile: str) -> dict | None:
    """The training log of the checkpoint a warm start continued from, where it is kept."""
    path = ROOT / "profiles" / "checkpoints" / f"{profile}.stage1.metrics.json"
    return _json(path) if path.is_file() else None


def _minutes(t: dict) -> float:
    return t["epochs"][-1]["elapsed_s"] / 60


def trained_words(profile: str, t: dict) -> str:
    """``20 epochs in 44 min`` or, for a warm start, both stages."""
    first = _stage1(profile) if t["train_config"].get("init_from") else None
    if first is None:
        return f"{len(t['epochs'])} epochs in {_minutes(t):.0f} min"
    return (f"{len(first['epochs'])} + {len(t['epochs'])} epochs in {_minutes(first):.0f} + "
            f"{_minutes(t):.0f} min (nominal recordings, then randomised and nominal ones)")


# ---- RESULTS.md ------------------------------------------------------------------------------

def model_section(profile: str, commands: list[str]) -> list[str]:
    from edge_ttc.train.evaluate import format_tables

    r = _eval(profile)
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


def results_md() -> str:
    from edge_ttc.train.ablate import format_summary

    cmds = _json(ROOT / "results" / "commands.json")
    out = list(INTRO)
    for profile in PROFILES:
        out += model_section(profile, cmds[profile])
    ablation = ROOT / cmds["ablation_json"]
    if ablation.is_file():
        out += ["## Ablations (dart, reduced size)", "", "```bash", *cmds["ablation"], "```", "",
                format_summary(_json(ablation)), ""]
    for profile in PROFILES:
        out += robustness_section(profile, cmds.get("robustness", {}).get(profile, []))
    out += cmds.get("notes", [])
    points = [line for profile in PROFILES for line in open_points(profile, _eval(profile))]
    points += [line for profile in PROFILES for line in robustness_fails(profile)]
    out += ["", "## What is not met", "", "(from the reports' checks and intervals)", "",
            *(points or ["Nothing: every figure beats the paper's and every lead is clear."])]
    return "\n".join(out) + "\n"


ROBUSTNESS = ROOT / "results" / "robustness"


def _robustness(profile: str, which: str) -> dict | None:
    path = ROBUSTNESS / f"{profile}_{which}.json"
    return _json(path) if path.is_file() else None


def robustness_section(profile: str, commands: list[str]) -> list[str]:
    """The robustness matrix of the bundled model before and after retraining, side by side
    (``edge-ttc robustness`` reports under results/robustness/)."""
    before, after = _robustness(profile, "before"), _robustness(profile, "after")
    if after is None:
        return []
    def cell(rep, factor, label, key):
        if rep is None:
            return "–"
        row = next(f for f in rep["factors"] if f["name"] == factor)
        return f"{next(lv for lv in row['levels'] if lv['label'] == label)[key]:.2f}"

    n_b, n_a = (before or after)["nominal"], after["nominal"]
    out = [f"## Robustness: {profile}", "", "```bash", *commands, "```", "",
           f"{after['count']} recordings per level (set seed {after['seed']}), one factor "
           "moved at a time from the nominal sensor over the same flights; ratio = the level's "
           f"error over the nominal set's, flagged above {after['limit']}×. Before: the "
           "previous bundled model; after: the bundled model.", "",
           "| factor | level | τ % before / after | θ ° before / after | R mm before / after "
           "| worst ratio after |", "|---|---|---|---|---|---|",
           f"| nominal | | {n_b['ttc_median_pct']:.2f} / {n_a['ttc_median_pct']:.2f} | "
           f"{n_b['theta_err_deg']:.2f} / {n_a['theta_err_deg']:.2f} | "
           f"{n_b['r_err_mm']:.2f} / {n_a['r_err_mm']:.2f} | |"]
    for row in after["factors"]:
        for lv in row["levels"]:
            worst = max(lv["ratio"].values())
            mark = f"**{worst:.2f}**" if worst > after["limit"] else f"{worst:.2f}"
            trio = " | ".join(f"{cell(before, row['name'], lv['label'], k)} / {lv[k]:.2f}"
                              for k in ("ttc_median_pct", "theta_err_deg", "r_err_mm"))
            out.append(f"| {row['name']} | {lv['label']} | {trio} | {mark} |")
    out += ["", f"![{profile} robustness](results/robustness/{profile}_after.png)", ""]
    return out


def robustness_fails(profile: str) -> list[str]:
    after = _robustness(profile, "after")
    if after is None:
        return []
    out = []
    for f in after["fails"]:
        name, unit = METRICS[f["metric"]]
        out.append(f"- {profile}: {name} at {f['factor']} = {f['level']}: {f['error']:.2f}{unit}, "
                   f"{f['ratio']:.2f}× the nominal {f['nominal']:.2f}{unit} (robustness matrix)")
    return out


# ---- where a figure comes from ---------------------------------------------------------------

def file_date(path: Path) -> str:
    """The day a report was written: its last commit, or its modification time while it differs
    from the committed one (a report just regenerated)."""
    rel = path.relative_to(ROOT)
    try:
        dirty = subprocess.run(["git", "status", "--porcelain", "--", str(rel)], cwd=ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
        # --follow with A/M only: a report's day is when it was written, not when it moved
        day = subprocess.run(["git", "log", "-1", "--follow", "--diff-filter=AM", "--format=%cs",
                              "--", str(rel)], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        dirty, day = "no git", ""
    if dirty or not day:
        return dt.datetime.fromtimestamp(path.stat().st_mtime, dt.UTC).date().isoformat()
    return day


def latency_cases() -> list[tuple[str, dict]]:
    """(case, latency.json) in the order of the reports' index."""
    order = list(_json(REPORTS / "summary.json"))
    return [(case, _json(REPORTS / case / "latency.json")) for case in order]


def case_words(case: str, rep: dict) -> str:
    rate = rep["source"].get("background_mev_s")
    words = f"{rep['profile']}, {rate:g} Mev/s"
    return words + (", `normal`" if case.endswith("-normal") else "")


def _ms(x: float) -> str:
    return f"{x:.2f}"


def _para(text: str) -> list[str]:
    return textwrap.wrap(text, 96, break_on_hyphens=False)


# ---- the README's two tables ------------------------------------------------------------------

def accuracy_block() -> list[str]:
    reps = {p: _eval(p) for p in PROFILES}
    logs = {p: _training(p) for p in PROFILES}
    rows = ["| profile | estimator | median τ error % | θ error ° | R error mm |",
            "|---|---|---|---|---|"]
    for p, r in reps.items():
        pa, sm, bl = r["paper"], r["smoothed"], r["baseline"]
        rows += [
            f"| {p} | paper | {pa['ttc_median_pct']:.2f} | {pa['theta_err_deg']:.2f} | "
            f"{pa['r_err_mm']:.2f} |",
            f"| {p} | CNN / + smoother | {r['ttc_median_pct']:.2f}{_smoothed_tau(sm)} | "
            f"{r['theta_err_deg']:.2f} / {sm['theta_err_deg']:.2f} | "
            f"{r['r_err_mm']:.2f} / {sm['r_err_mm']:.2f} |",
            f"| {p} | looming baseline | {bl['ttc_median_pct']:.2f} | "
            f"{bl['theta_err_deg']:.2f} | {bl['r_err_mm']:.2f} |",
        ]
    sets = ", ".join(f"{r['n_recordings']} {p} recordings" for p, r in reps.items())
    dates = ", ".join(f"`results/{p}/eval.json` of {file_date(_eval_path(p))}"
                      for p in PROFILES)
    trained = "; ".join(f"{p} {trained_words(p, t)}" for p, t in logs.items() if t)
    device = sorted({f"{t['device'].upper()} (torch {t['torch']})" for t in logs.values() if t})
    return [*_para(
        f"The bundled models on held-out simulated recordings ({sets}; seeds disjoint from "
        f"training). Reports: {dates}; trained on {', '.join(device) or 'unrecorded'}: "
        f"{trained}. The figures depend on the models and recordings, not on the machine that "
        "scores them. Regenerate: the commands in [RESULTS.md](RESULTS.md) (full tables, "
        "intervals, plots), then `python results/make_results.py`."), "", *rows]


def _smoothed_tau(smoothed: dict) -> str:
    """`` / 14.25`` where the alerts read the smoother's τ track (``tau_filter`` on), else
    nothing: a track the profile leaves off is reported in RESULTS.md only."""
    if smoothed.get("tau_filter") != "kalman":
        return ""
    return f" / {smoothed['ttc_median_pct']:.2f}"


def latency_block() -> list[str]:
    cases = latency_cases()
    rows = ["| case | end to end p50 / p99 / max (ms) | budget | deadline misses | "
            "shed readouts | ALERTs |", "|---|---|---|---|---|---|"]
    for case, r in cases:
        e = r["end_to_end_ms"]
        rows.append(f"| {case_words(case, r)} | {_ms(e['p50'])} / {_ms(e['p99'])} / "
                    f"{_ms(e['max'])} | {r['budget_ms']:g} ms | {r['deadline_misses']} "
                    f"({r['deadline_miss_pct']:.2f} %) | {r['shed_readouts']} | {r['alerts']} |")
    machines = sorted({f"{r['machine']['cpu_model']}, {r['machine']['cpus_usable']} CPUs"
                       for _, r in cases})
    started = sorted(r["machine"]["started_utc"][:16].replace("T", " ") for _, r in cases)
    first, last = started[0], started[-1]
    when = f"{first}–{last[11:]}" if first[:10] == last[:10] else f"{first} to {last}"
    steal = [r["machine"].get("cpu_steal_pct", 0) for _, r in cases]
    probes = [p for _, r in cases for p in (r["machine"].get("cpu_probe_s"),
                                             r["machine"].get("cpu_probe_after_s")) if p]
    phase = (f"; CPU probe (a 10 M-step CPython loop, about 0.3 s calm, 0.6-0.75 s slow) "
             f"{min(probes):.2f}–{max(probes):.2f} s" if probes else
             "; no CPU probe recorded")
    return [*_para(
        "`edge-ttc profile --reference`: simulated shots paced at the sensor clock with "
        "uniform background events, frames to a pty read by `edge-ttc listen` in another "
        f"process; run {when} UTC on {' / '.join(machines)}, a shared VM (hypervisor steal "
        f"{min(steal):g}–{max(steal):g} %{phase}). `normal`: `--set latency.rt_priority=0`. "
        "Every case: [results/latency/](results/latency/README.md); stage by stage: "
        "[docs/benchmarks.md](docs/benchmarks.md)."), "", *rows]


def splice(text: str, name: str, lines: list[str], where: str) -> str:
    begin = f"<!-- BEGIN GENERATED {name}: python results/make_results.py -->"
    end = f"<!-- END GENERATED {name} -->"
    if begin not in text or end not in text:
        raise SystemExit(f"{where}: no {begin!r} ... {end!r} markers")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + begin + "\n" + "\n".join(lines) + "\n" + end + tail


def readme_md() -> str:
    path = ROOT / "README.md"
    text = splice(path.read_text(), "accuracy", accuracy_block(), "README.md")
    return splice(text, "latency", latency_block(), "README.md")


# ---- profiles/models/README.md: what each bundled model is -----------------------------------

def _contract(profile: str) -> dict:
    import onnxruntime as ort

    path = ROOT / "profiles" / "models" / f"{profile}.onnx"
    meta = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).get_modelmeta()
    return json.loads(meta.custom_metadata_map["edge_ttc.contract"])


def model_facts_block() -> list[str]:
    from edge_ttc.profiles import load_profile

    rows = {"": [], "input": [], "network": [], "inference": [], "checkpoint": [],
            "training": [], "training data": [], "smoother": [], "evaluation": []}
    for p in PROFILES:
        c, t, sm = _contract(p), _training(p), load_profile(p).smoother
        mc, inp = c["model_config"], c["input"]
        rows[""].append(f"`{p}.onnx`")
        rows["input"].append(f"uint8 {inp['layout']} {'×'.join(map(str, inp['shape'][1:]))}")
        rows["network"].append(
            f"stem {mc['stem_channels']} (integer, \\|q\\| ≤ {mc['stem_qmax']}), widths "
            f"{mc['widths']}, coordinate maps {mc['coord_channels']}, keypoints "
            f"{mc['keypoints']}, τ {mc['tau_output']} × {mc['tau_scale_s']} s")
        rows["inference"].append(f"ensemble `{mc.get('ensemble', 'none')}`, opset {c['opset']}")
        rows["checkpoint"].append(f"`profiles/checkpoints/{p}.pt` "
                                  f"(sha256 `{c['checkpoint_sha256'][:12]}…`)")
        rows["training"].append(
            f"`{' '.join(t['command'])}`: "
            f"{len(t['epochs'])} epochs, best {t['best_epoch']}, {_minutes(t):.1f} min"
            + (f" (warm start; in all {trained_words(p, t)})"
               if t["train_config"].get("init_from") else "") if t else "no log")
        rows["training data"].append(
            f"{t['examples']['train']} examples (`{t['data']}`, hash `{c['dataset_hash'][:12]}…`)"
            if t else f"hash `{c['dataset_hash'][:12]}…`")
        track = (f"τ Kalman track (relative std {sm.tau_rel_std:g}, drift {sm.tau_process:g})"
                 if sm.tau_filter == "kalman" else "raw τ")
        rows["smoother"].append(f"forgetting {sm.forgetting:g}, likelihood power "
                                f"{sm.likelihood_power:g}, `{sm.decision}`, {track} "
                                f"(`profiles/{p}.toml`)")
        rows["evaluation"].append(f"[`results/{p}/eval.json`](../../results/{p}/eval.json)")
    out = ["| | " + " | ".join(rows[""]) + " |", "|---|" + "---|" * len(PROFILES)]
    out += [f"| {name} | " + " | ".join(v) + " |" for name, v in rows.items() if name]
    return out


def models_readme_md() -> str:
    path = ROOT / "profiles" / "models" / "README.md"
    return splice(path.read_text(), "models", model_facts_block(), str(path.relative_to(ROOT)))


# ---- docs/benchmarks.md -----------------------------------------------------------------------

def _latency_section(case: str, r: dict) -> list[str]:
    m, e, src = r["machine"], r["end_to_end_ms"], r["source"]
    versions = ", ".join(f"{k} {v}" for k, v in m.get("versions", {}).items())
    threads = r.get("counters", {}).get("setup", {}).get("threads", {})
    sched = "; ".join(f"{name}: " + ", ".join(f"{k} {v}" for k, v in s.items())
                      for name, s in threads.items()) or "not recorded"
    from edge_ttc.runtime.report import STAGE_ORDER, STAGE_WORDS

    recv = ", ".join(f"{k} {v}" for k, v in r.get("serial", {}).get("received", {}).items())
    out = [
        f"### {case_words(case, r)}", "",
        "```", r["command"], "```", "",
        f"- started {m['started_utc']} on {m['hostname']}: {m['cpu_model']}, "
        f"{m['cpus_usable']} of {m['cpus']} CPUs usable, load average {m['load_average']}, "
        f"hypervisor steal {m.get('cpu_steal_pct', 'not recorded')} %; Python {m['python']}, "
        f"{versions}",
        f"- model `{r['model']}` (checkpoint sha256 `{r['model_sha256'][:16]}…`); source "
        f"{src['path']} "
        f"× {src.get('repeat', 1)} + {src.get('background_mev_s', 0):g} Mev/s background; "
        f"mode {r['mode']}, workers {r['workers']}, early readout {r['early_readout_us']} µs",
        f"- thread set-up: {sched}",
        f"- {r['steps']} steps: {r['deadline_misses']} deadline misses "
        f"({r['deadline_miss_pct']} %: {r['late_steps']} late, {r['shed_readouts']} shed); "
        f"{r['alerts']} ALERTs; {r['events_per_s']:,.0f} events/s; the receiver decoded "
        f"{recv or 'nothing'}",
        "",
        "| stage | p50 | p95 | p99 | max (ms) | what |", "|---|---|---|---|---|---|",
    ]
    stages = r["stages"]
    for name in [*STAGE_ORDER, *(k for k in stages if k not in STAGE_ORDER)]:
        if name in stages:
            s = stages[name]
            out.append(f"| {name} | {s['p50']:.3f} | {s['p95']:.3f} | {s['p99']:.3f} | "
                       f"{s['max']:.3f} | {STAGE_WORDS.get(name, '')} |")
    out.append(f"| **end to end** | {e['p50']:.3f} | {e['p95']:.3f} | {e['p99']:.3f} | "
               f"{e['max']:.3f} | events complete → frame written |")
    return [*out, ""]


def _model_section(profile: str, commands: list[str]) -> list[str]:
    path = _eval_path(profile)
    r, t = _eval(profile), _training(profile)
    out = [
        f"### {profile}", "",
        f"- report `{path.relative_to(ROOT)}` ({file_date(path)}): model `{r['model']}` "
        f"(file sha256 `{r['model_sha256'][:16]}…`), {r['n_recordings']} recordings, "
        f"{r['n_readouts']} readouts, training data hash `{r['training_dataset_hash'][:16]}…`",
    ]
    if t:
        best = t["epochs"][t["best_epoch"] - 1]
        out.append(
            f"- training log `profiles/checkpoints/{profile}.metrics.json`: "
            f"{len(t['epochs'])} epochs in {t['epochs'][-1]['elapsed_s'] / 60:.1f} min "
            f"(stopped by the {t['train_config']['max_minutes']:g}-minute cap: "
            f"{'yes' if t['stopped_at_max_minutes'] else 'no'}), best epoch {t['best_epoch']} "
            f"(validation τ {best['val_ttc_median_pct']:.2f} %, "
            f"θ {best['val_theta_err_deg']:.2f}°, R {best['val_r_err_mm']:.2f} mm), "
            f"{t['examples']['train']} training examples, "
            f"{t['device']} × {t['world_size']}, torch {t['torch']}")
    return [*out, "", "```bash", *commands, "```", ""]


def benchmarks_md() -> str:
    cmds = _json(ROOT / "results" / "commands.json")
    out = [
        "# Benchmarks", "",
        "<!-- Generated by python results/make_results.py from the report files; do not edit. -->",
        "",
        "Every figure here is read from a report file, which names the command that wrote it.",
        "Rerun the command, then `python results/make_results.py`. The history of earlier runs",
        "is in [CHANGELOG.md](../CHANGELOG.md).", "",
        "## Latency of the real-time loop", "",
        "`edge-ttc profile --reference` (`--only dart|ball` reruns one profile's cases). Each",
        "case is a simulated recording replayed at the sensor clock with uniform background",
        "events added, frames written to a pty that `edge-ttc listen` reads in another process.",
        "End to end runs from the moment a step's events are complete to the moment its frame is",
        "written. A shared VM's figures move with its load and the hypervisor's steal, which",
        "each report records.", "",
    ]
    for case, r in latency_cases():
        out += _latency_section(case, r)
    out += ["## Accuracy of the bundled models", "",
            "Tables by τ interval and smoother window, 95 % intervals and plots: "
            "[RESULTS.md](../RESULTS.md). Where each model's figures come from:", ""]
    for profile in PROFILES:
        out += _model_section(profile, cmds[profile])
    return "\n".join(out).rstrip("\n") + "\n"


# ---- main -------------------------------------------------------------------------------------

def documents() -> dict[Path, str]:
    return {ROOT / "RESULTS.md": results_md(), ROOT / "README.md": readme_md(),
            ROOT / "docs" / "benchmarks.md": benchmarks_md(),
            ROOT / "profiles" / "models" / "README.md": models_readme_md()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if a document differs from the reports")
    args = parser.parse_args(argv)
    stale = []
    for path, text in documents().items():
        if path.is_file() and path.read_text() == text:
            continue
        stale.append(path.relative_to(ROOT))
        if not args.check:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
    if args.check and stale:
        print(f"stale: {', '.join(map(str, stale))} (run python results/make_results.py)",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
