"""The evaluation's figures (matplotlib, written as PNG files).

- ``tau_pred_vs_true.png``: predicted against true τ, the paper's correlation figure;
- ``error_by_interval.png``: τ, θ and R errors per τ interval (CNN, smoothed, baseline);
- ``confusion_theta.png`` / ``confusion_r.png``: row-normalised confusion matrices;
- ``posterior_<recording>.png``: the smoother's posterior over one recording's readouts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

COLOURS = {"CNN": "tab:blue", "CNN + smoother": "tab:orange", "baseline": "tab:gray"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_plots(scored, report: dict[str, Any], profile, folder: Path) -> dict[str, str]:
    folder.mkdir(parents=True, exist_ok=True)
    decision = report.get("decision", "argmax")
    out = {
        "tau_pred_vs_true": _tau_scatter(scored, report, folder / "tau_pred_vs_true.png"),
        "error_by_interval": _interval_bars(report, folder / "error_by_interval.png"),
        "confusion_theta": _confusion(scored, "theta", decision, folder / "confusion_theta.png"),
        "confusion_r": _confusion(scored, "r", decision, folder / "confusion_r.png"),
    }
    pick = max(scored, key=lambda s: s.t_us.size)  # the longest flight shows the most
    out["posterior"] = _posterior(pick, decision, folder / f"posterior_{pick.name}.png")
    return {k: str(v) for k, v in out.items()}


def _tau_scatter(scored, report, path: Path) -> Path:
    plt = _plt()
    tau = np.concatenate([s.tau for s in scored]) * 1000
    hat = np.concatenate([s.tau_hat for s in scored]) * 1000
    base = np.concatenate([s.base.tau_s for s in scored]) * 1000
    fig, ax = plt.subplots(figsize=(5.5, 5))
    top = float(tau.max()) * 1.15
    ok = np.isfinite(base)
    ax.scatter(tau[ok], np.clip(base[ok], -0.1 * top, 1.5 * top), s=4, alpha=0.25,
               color="tab:gray",
               label=f"looming baseline ({report['baseline']['ttc_median_pct']:.1f} %)")
    ax.scatter(tau, hat, s=4, alpha=0.5, color="tab:blue",
               label=f"CNN (median error {report['ttc_median_pct']:.1f} %)")
    ax.plot([0, top], [0, top], color="black", lw=1, label="ideal")
    ax.set_xlim(0, top)
    ax.set_ylim(-0.1 * top, 1.5 * top)
    ax.set_xlabel("true τ (ms)")
    ax.set_ylabel("predicted τ (ms)")
    ax.set_title(f"{report['profile']}: time to collision, {report['n_recordings']} recordings")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _interval_bars(report, path: Path) -> Path:
    plt = _plt()
    rows = {"CNN": report["by_ttc_interval"], "CNN + smoother": report["smoothed"][
        "by_ttc_interval"], "baseline": report["baseline"]["by_ttc_interval"]}
    labels = [r["interval"] for r in report["by_ttc_interval"]]
    panels = (("ttc_median_pct", "median τ error (%)"), ("theta_err_deg", "θ error (°)"),
              ("r_err_mm", "R error (mm)"))
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    x = np.arange(len(labels))
    for ax, (key, title) in zip(axes, panels, strict=True):
        series = [(n, r) for n, r in rows.items() if key in r[0]] if labels else []
        width = 0.8 / max(len(series), 1)
        for i, (name, r) in enumerate(series):
            ax.bar(x + (i - (len(series) - 1) / 2) * width, [v[key] for v in r], width,
                   label=name, color=COLOURS[name])
        ref = report["paper"].get(key)
        if ref is not None:
            ax.axhline(ref, color="black", ls="--", lw=1, label="paper (all τ)")
        ax.set_xticks(x, labels)
        ax.set_xlabel("τ interval")
        ax.set_title(title)
    axes[1].legend(fontsize=8)  # the θ panel has all three series
    fig.suptitle(f"{report['profile']}: errors per time-to-collision interval")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _confusion(scored, which: str, decision: str, path: Path) -> Path:
    from edge_ttc.train.evaluate import bins_of

    plt = _plt()
    true = np.concatenate([getattr(s, which) for s in scored])
    p_attr, post_attr = ("p_theta", "post_theta") if which == "theta" else ("p_r", "post_r")
    n = getattr(scored[0], p_attr).shape[1]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    for ax, attr, title in ((axes[0], p_attr, "CNN"), (axes[1], post_attr, "CNN + smoother")):
        pred = bins_of(np.concatenate([getattr(s, attr) for s in scored]), attr, decision)
        m = np.zeros((n, n))
        np.add.at(m, (true, pred), 1)
        m = m / np.maximum(m.sum(1, keepdims=True), 1)
        im = ax.imshow(m, cmap="Blues", vmin=0, vmax=1)
        ax.set_xlabel(f"predicted {which} bin")
        ax.set_ylabel(f"true {which} bin")
        ax.set_title(f"{title}: {which} (row-normalised)")
        ax.set_xticks(range(n))
        ax.set_yticks(range(n))
    fig.colorbar(im, ax=axes, shrink=0.8)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _posterior(s, decision: str, path: Path) -> Path:
    from edge_ttc.train.evaluate import bins_of

    plt = _plt()
    tau_ms = s.tau * 1000
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, post, raw, true, name in ((axes[0], s.post_theta, "p_theta", s.theta, "θ bin"),
                                      (axes[1], s.post_r, "p_r", s.r, "R bin")):
        extent = (tau_ms[0], tau_ms[-1], -0.5, post.shape[1] - 0.5)
        ax.imshow(post.T, aspect="auto", origin="lower", extent=extent, cmap="viridis",
                  vmin=0, vmax=1, interpolation="nearest")
        ax.plot(tau_ms, bins_of(getattr(s, raw), raw, decision), ".", color="white", ms=3,
                label=f"network ({decision.replace('_', '-')})")
        ax.plot(tau_ms, true, "-", color="red", lw=1.5, label="truth")
        ax.set_ylabel(name)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{s.name}: smoother posterior over time (colour = probability)")
    axes[1].set_xlabel("time to collision τ (ms); time runs to the right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
