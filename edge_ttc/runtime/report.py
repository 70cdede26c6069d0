"""Latency reports: ``latency.json`` (figures), ``latency.md`` (a table), ``latency.png`` (plots).

All latencies are in ms. ``end_to_end_ms`` runs from the moment a step's events are complete
to the moment its frame is written (``timing`` says exactly what "complete" means per mode);
``deadline_misses`` counts the steps over the budget plus the shed readouts.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from edge_ttc.runtime import timing as T

STAGE_ORDER = ("source", "ingest", "early_readout", "tail", "readout", "queue", "inference",
               "smoother", "send")
STAGE_WORDS = {
    "source": "decode + added background",
    "ingest": "filterbank ingest",
    "early_readout": "readout before the boundary (off the critical path)",
    "tail": "events complete → readout starts (wake-up, last events ingested)",
    "readout": "readout after the boundary (late blocks / full)",
    "queue": "hand-off to the inference thread",
    "inference": "onnxruntime",
    "smoother": "smoother + alert policy",
    "send": "encode + non-blocking write",
}


def build_report(result, **meta) -> dict:
    """latency.json's document: the loop's summary, its counters and the caller's metadata."""
    s = dict(result.summary)
    report = {
        "budget_ms": s.pop("budget_ms"),
        "end_to_end_ms": s.pop("end_to_end_ms"),
        "stages": s.pop("stages"),
        "deadline_misses": s.pop("deadline_misses"),
        "shed_readouts": s.pop("shed_readouts"),
        "steps": s.pop("steps"),
        "events_per_s": s.pop("events_per_s"),
        "realtime": s.pop("realtime"),
    }
    report.update(s)
    report.update(meta)
    report["counters"] = result.counters
    return report


def write_reports(out_dir: str | os.PathLike, report: dict, rows: np.ndarray,
                  title: str = "") -> list[Path]:
    """latency.json, latency.md, steps.npz and (with matplotlib) latency.png in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "latency.json", out / "latency.md"]
    paths[0].write_text(json.dumps(report, indent=2, default=_plain) + "\n")
    np.savez_compressed(out / "steps.npz", **step_columns(rows))
    paths.append(out / "steps.npz")
    png = out / "latency.png"
    made = plot(rows, report, png, title)
    paths[1].write_text(markdown(report, title, png.name if made else None))
    if made:
        paths.append(png)
    return paths


def step_columns(rows: np.ndarray) -> dict[str, np.ndarray]:
    """The per-step table in named columns (steps.npz): boundary, end to end (NaN when
    shed), lag (events complete -> the ingest thread reached the boundary, shed steps too),
    stage durations (ms), in-crop events, and the flags as booleans."""
    f = rows[:, T.FLAGS]
    done = (f & T.DONE) != 0
    e2e = np.where(done, (rows[:, T.DONE_NS] - rows[:, T.COMPLETE_NS]) / 1e6, np.nan)
    lag = (rows[:, T.DUE_NS] - rows[:, T.COMPLETE_NS]) / 1e6  # how late b was reached
    out = {"t_us": rows[:, T.T_US], "end_to_end_ms": e2e, "lag_ms": lag,
           "events": rows[:, T.EVENTS],
           "done": done, "shed": (f & T.SHED) != 0, "late": (f & T.LATE) != 0,
           "alert": (f & T.ALERT) != 0, "present": (f & T.PRESENT) != 0,
           "early": (f & T.EARLY) != 0}
    for name, col in (("source_ms", T.SOURCE_NS), ("ingest_ms", T.INGEST_NS),
                      ("readout_ms", T.READOUT_NS), ("inference_ms", T.INFERENCE_NS),
                      ("smoother_ms", T.SMOOTHER_NS), ("send_ms", T.SEND_NS)):
        out[name] = rows[:, col] / 1e6
    return out


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _f(v) -> str:
    return "–" if v is None else f"{v:.3f}"


def markdown(r: dict, title: str = "", png: str | None = None) -> str:
    e = r["end_to_end_ms"]
    lines = [f"# Latency: {title or r.get('profile', '')}", ""]
    if r.get("command"):
        lines += ["```", r["command"], "```", ""]
    src = r.get("source", {})
    lines += [
        f"- profile **{r.get('profile')}**, model `{r.get('model', '?')}`"
        + (f" (ensemble {r['model_ensemble']})" if r.get("model_ensemble", "none") != "none"
           else "") + ", "
        f"mode **{r.get('mode')}** (workers {r.get('workers')}, early readout "
        f"{r.get('early_readout_us')} µs), source `{src.get('path', src.get('name', '?'))}`"
        + (f" + {src['background_mev_s']:g} Mev/s background" if src.get("background_mev_s")
           else "") + (f", repeat {src['repeat']}" if src.get("repeat", 1) > 1 else ""),
        f"- **end to end p50 {_f(e['p50'])} / p95 {_f(e['p95'])} / p99 {_f(e['p99'])} / "
        f"max {_f(e['max'])} ms** against a budget of {r['budget_ms']:g} ms",
        f"- steps {r['steps']}: deadline misses {r['deadline_misses']} "
        f"({r.get('deadline_miss_pct', 0):.3f} %) = {r.get('late_steps', 0)} late + "
        f"{r['shed_readouts']} shed readouts",
        f"- {r.get('events', 0)} events in the crop, {r['events_per_s']} events/s through the "
        f"source, real-time factor {r.get('realtime_factor')}, alerts {r.get('alerts', 0)}",
    ]
    m = r.get("machine", {})
    if m:
        lines.append(f"- machine: {m.get('cpu_model', '?')}, {m.get('cpus_usable', m.get('cpus'))}"
                     f" usable CPUs, load average at start {m.get('load_average')}"
                     + (f", started {m['started_utc']}" if m.get("started_utc") else "")
                     + (f", CPU time stolen by the hypervisor during the run "
                        f"{m['cpu_steal_pct']} %" if m.get("cpu_steal_pct") is not None else "")
                     + (f", CPU probe (10 M-step CPython loop) {m['cpu_probe_s']} s before and "
                        f"{m.get('cpu_probe_after_s', '?')} s after" if m.get("cpu_probe_s")
                        is not None else ""))
    ser = r.get("serial")
    if ser:
        lines.append(f"- serial: {json.dumps(ser, default=_plain)}")
    lines += ["", "| stage | p50 | p95 | p99 | max | what |", "|---|---|---|---|---|---|"]
    for name in STAGE_ORDER:
        st = r["stages"].get(name)
        if st and st.get("n"):
            lines.append(f"| {name} | {_f(st['p50'])} | {_f(st['p95'])} | {_f(st['p99'])} | "
                         f"{_f(st['max'])} | {STAGE_WORDS[name]} |")
    lines.append(f"| **end to end** | {_f(e['p50'])} | {_f(e['p95'])} | {_f(e['p99'])} | "
                 f"{_f(e['max'])} | events complete → frame written |")
    lines += ["", "All times in ms."]
    lines += _slowest_lines(r.get("slowest_steps"))
    if png:
        lines += ["", f"![stage histograms and end-to-end latency over time]({png})"]
    return "\n".join(lines) + "\n"


def _slowest_lines(w: dict | None) -> list[str]:
    """The slowest steps part by part (timing.slowest_steps), with the medians to compare."""
    if not w or not w.get("steps"):
        return []
    parts = [*T.PARTS, "other"]
    late = w.get("late_by_cause") or {}
    lines = ["", "## Slowest steps", "",
             "Each step's end to end cut into its parts; *cause* is the part that grew most "
             "over its median. Late steps by cause: "
             + (", ".join(f"{k} {v}" for k, v in late.items()) if late else "none") + ".", "",
             "| sensor ms | end to end | " + " | ".join(parts) + " | alert | cause |",
             "|---" * (len(parts) + 4) + "|"]
    med = w["median_ms"]
    lines.append("| *median* | | " + " | ".join(_f(med[p]) for p in parts) + " | | |")
    for s in w["steps"]:
        lines.append(f"| {s['t_us'] / 1000:.0f} | {_f(s['end_to_end_ms'])} | "
                     + " | ".join(_f(s[f'{p}_ms']) for p in parts)
                     + f" | {'yes' if s['alert'] else ''} | {s['cause']} |")
    return lines


def plot(rows: np.ndarray, r: dict, path: Path, title: str = "") -> bool:
    """Histograms per stage and the end-to-end latency over time; False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    done = rows[(rows[:, T.FLAGS] & T.DONE) != 0]
    cols = {"source": T.SOURCE_NS, "ingest": T.INGEST_NS, "readout": T.READOUT_NS,
            "inference": T.INFERENCE_NS, "smoother": T.SMOOTHER_NS, "send": T.SEND_NS}
    fig = plt.figure(figsize=(12, 7))
    grid = fig.add_gridspec(2, len(cols) + 1, height_ratios=[1, 1.2])
    for i, (name, col) in enumerate(cols.items()):
        ax = fig.add_subplot(grid[0, i])
        v = done[:, col] / 1e6
        if v.size:
            ax.hist(v, bins=40, color="tab:blue")
            ax.set_yscale("log")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("ms", fontsize=8)
        ax.tick_params(labelsize=7)
    ax = fig.add_subplot(grid[0, len(cols)])
    e2e = (done[:, T.DONE_NS] - done[:, T.COMPLETE_NS]) / 1e6
    if e2e.size:
        ax.hist(e2e, bins=40, color="tab:red")
        ax.set_yscale("log")
        ax.axvline(r["budget_ms"], color="k", ls="--", lw=1)
    ax.set_title("end to end", fontsize=9)
    ax.set_xlabel("ms", fontsize=8)
    ax.tick_params(labelsize=7)
    ax = fig.add_subplot(grid[1, :])
    t0 = rows[0, T.T_US] if rows.size else 0
    ax.plot((done[:, T.T_US] - t0) / 1e3, e2e, ".", ms=2, color="tab:red", label="end to end")
    shed = rows[(rows[:, T.FLAGS] & T.SHED) != 0]
    if shed.size:
        ax.plot((shed[:, T.T_US] - t0) / 1e3, np.full(shed.shape[0], r["budget_ms"]), "|",
                color="tab:orange", label=f"shed readouts ({shed.shape[0]})")
    ax.axhline(r["budget_ms"], color="k", ls="--", lw=1, label="budget")
    ax.set_xlabel("sensor time (ms)")
    ax.set_ylabel("end to end (ms)")
    ax.set_yscale("log")
    ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(title or f"{r.get('profile')} {r.get('mode')}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True
