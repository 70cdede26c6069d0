"""The robustness matrix: a model's errors with one sensor or scene factor moved at a time.

    report = robustness("profiles/models/dart.onnx", "dart", "out/robust", count=40)

For each factor the simulator randomises (``sim.config.RandomiseConfig``), held-out sets are
simulated at its levels — the end of its randomised range away from the nominal sensor (both
ends where both are harder), and a middle level where the range spans decades — with every
other knob nominal, and the model is scored on each. The recordings of one
set seed are the same flights at every level (the scene stream does not depend on sensor
knobs), so each level's errors differ from the nominal set's by the factor alone. The report
gives every level's median τ error, θ and R errors and their ratio to the nominal set's; a
level is flagged when a ratio exceeds ``LIMIT``. Sets are kept under ``OUT/sets`` and reused:
another model is scored on the same recordings without simulating them again.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from edge_ttc import atomic
from edge_ttc.errors import ConfigError
from edge_ttc.sim.config import RandomiseConfig, SimConfig, apply_overrides

REPORT_FORMAT = "edge-ttc robustness report 1"
LIMIT = 1.25  # a level fails when an error is more than this times the nominal set's
METRICS = ("ttc_median_pct", "theta_err_deg", "r_err_mm")


@dataclass(frozen=True)
class Level:
    label: str
    overrides: tuple[str, ...]  # simulator --set items


@dataclass(frozen=True)
class Factor:
    name: str
    what: str
    nominal: str  # the nominal setting, as the figure labels it
    levels: tuple[Level, ...]


def _lv(label: str, **items: float | bool | str) -> Level:
    return Level(label, tuple(f"{k.replace('__', '.')}={v}" for k, v in items.items()))


def factors(obj: str, r: RandomiseConfig | None = None) -> list[Factor]:
    """The factors and their levels, from the randomised ranges ``r`` (the defaults)."""
    r = r or RandomiseConfig()
    nom = SimConfig(object=obj)
    cam, dvs = nom.camera, nom.dvs
    size = (("ball__diameter_m", nom.ball.diameter_m),) if obj == "ball" else (
        ("dart__diameter_m", nom.dart.diameter_m), ("dart__length_m", nom.dart.length_m),
        ("dart__tip_length_m", nom.dart.tip_length_m))
    mid_bw = (r.cutoff_hz_min * r.cutoff_hz_max) ** 0.5

    def lit(value: float) -> Level:
        return _lv(f"{value:g} lx", scene__lux_min=value, scene__lux_max=value)

    def scaled(label: str, s: float) -> Level:
        return _lv(label, **{k: v * s for k, v in size})

    def contrast(label: str, obj_refl: float, bg: float) -> Level:
        return _lv(label, scene__object_reflectance_min=obj_refl,
                   scene__object_reflectance_max=obj_refl, scene__background_min=bg,
                   scene__background_max=bg)

    return [
        Factor("threshold_on", "ON contrast threshold (log units)", f"{dvs.threshold_on:g}",
               (_lv(f"{r.threshold_min:g}", dvs__threshold_on=r.threshold_min),
                _lv(f"{r.threshold_max:g}", dvs__threshold_on=r.threshold_max))),
        Factor("threshold_off", "OFF contrast threshold (log units)", f"{dvs.threshold_off:g}",
               (_lv(f"{r.threshold_min:g}", dvs__threshold_off=r.threshold_min),
                _lv(f"{r.threshold_max:g}", dvs__threshold_off=r.threshold_max))),
        Factor("mismatch", "threshold mismatch (std, log units)", f"{dvs.threshold_sigma:g}",
               (_lv(f"{r.mismatch_max:g}", dvs__threshold_sigma=r.mismatch_max),)),
        Factor("refractory", "refractory period (µs)", f"{dvs.refractory_us:g}",
               (_lv(f"{r.refractory_us_max:g}", dvs__refractory_us=r.refractory_us_max),)),
        Factor("bandwidth", "photoreceptor bandwidth in bright light (Hz), falling with "
               f"intensity to {r.cutoff_min_fraction:g} of it", "unlimited",
               tuple(_lv(f"{hz:.0f} Hz", dvs__cutoff_hz=hz,
                         dvs__cutoff_min_fraction=r.cutoff_min_fraction)
                     for hz in (r.cutoff_hz_min, mid_bw, r.cutoff_hz_max))),
        Factor("leak", "leak events (Hz per pixel)", "0",
               (_lv(f"{r.leak_rate_hz_max:g}", dvs__leak_rate_hz=r.leak_rate_hz_max),)),
        Factor("background_activity", "background activity at the reference light (Hz/px)",
               f"{dvs.ba_rate_hz:g}",
               (_lv(f"{r.ba_rate_hz_max:g}", dvs__ba_rate_hz=r.ba_rate_hz_max),)),
        Factor("hot_pixels", "hot pixels (share of the sensor, rate)",
               f"{dvs.hot_pixel_fraction:g} at {dvs.hot_pixel_rate_hz:g} Hz",
               (_lv(f"{r.hot_pixel_fraction_max:g} at {r.hot_pixel_rate_hz_max:g} Hz",
                    dvs__hot_pixel_fraction=r.hot_pixel_fraction_max,
                    dvs__hot_pixel_rate_hz=r.hot_pixel_rate_hz_max),)),
        Factor("timestamp_jitter", "timestamp jitter (std, µs)", "0",
               (_lv(f"{r.timestamp_jitter_us_max:g}",
                    dvs__timestamp_jitter_us=r.timestamp_jitter_us_max),)),
        Factor("readout_limit", "readout rate limit (Mev/s; 1 ms queue)", "unlimited",
               (_lv(f"{r.readout_rate_mev_s_min:g}",
                    dvs__readout_rate_mev_s=r.readout_rate_mev_s_min),
                _lv("10", dvs__readout_rate_mev_s=10.0))),
        Factor("flicker", f"mains flicker on {r.flicker_area_max:g} of the view (depth)", "none",
               (_lv(f"{r.flicker_depth_max:g}", scene__flicker_depth=r.flicker_depth_max,
                    scene__flicker_area=r.flicker_area_max),)),
        Factor("illumination", "scene illumination (lux)",
               f"{nom.scene.lux_min:g}-{nom.scene.lux_max:g} lx",
               (lit(r.lux_min), lit(100.0), lit(r.lux_max))),
        Factor("object_size", "object size (times nominal)", "1",
               (scaled(f"{r.size_scale_min:g}", r.size_scale_min),
                scaled(f"{r.size_scale_max:g}", r.size_scale_max))),
        Factor("contrast", "object and background reflectance", "random",
               (contrast("dark on bright", 0.05, 0.8), contrast("bright on dark", 0.9, 0.08),
                contrast("low contrast", 0.3, round(0.3 * np.exp(r.contrast_min), 4)))),
        Factor("texture", "background texture and clutter", "nominal texture",
               (_lv("strong, cluttered", scene__texture_contrast=r.texture_contrast_max,
                    scene__clutter_count=r.clutter_max),)),
        Factor("distractor", "an unrelated object crossing behind the flight", "none",
               (_lv("crossing", distractor__enabled=True, distractor__diameter_m=0.15,
                    distractor__length_m=0.4, distractor__depth_m=r.distractor_depth_m_min,
                    distractor__speed_mps=r.distractor_speed_mps_max,
                    distractor__reflectance=0.05),)),
        Factor("focal_length", "focal length (times nominal)", "1",
               tuple(_lv(f"{s:g}", camera__fx=cam.fx * s, camera__fy=cam.fy * s)
                     for s in (r.focal_scale_min, r.focal_scale_max))),
        Factor("principal_point", "principal point offset (px)", "centred",
               (_lv(f"+{r.principal_offset_px:g}, -{r.principal_offset_px:g}",
                    camera__cx=cam.cx_px + r.principal_offset_px,
                    camera__cy=cam.cy_px - r.principal_offset_px),)),
        Factor("distortion", "radial distortion k1", "0",
               (_lv(f"{r.k1_min:g}", camera__k1=r.k1_min),
                _lv(f"{r.k1_max:g}", camera__k1=r.k1_max))),
        Factor("tilt", "camera tilted from the throw's axis (deg)", "0",
               (_lv(f"{r.tilt_deg_max:g}", scene__tilt_deg=r.tilt_deg_max,
                    scene__tilt_axis_deg=45.0),)),
    ]


def select(all_factors: list[Factor], names: list[str] | None) -> list[Factor]:
    if not names:
        return all_factors
    known = {f.name: f for f in all_factors}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ConfigError(f"unknown factor(s) {', '.join(unknown)}; known: {', '.join(known)}")
    return [known[n] for n in names]


def _set_dir(out: Path, factor: str | None, level: Level | None) -> Path:
    if factor is None:
        return out / "sets" / "nominal"
    slug = "".join(c if c.isalnum() else "_" for c in level.label).strip("_")
    return out / "sets" / factor / slug


def simulate_sets(obj: str, plan: list[Factor], out: Path, count: int, seed: int,
                  workers: int, log: TextIO) -> dict[tuple[str | None, str | None], Path]:
    """Every set of the matrix (kept ones reused); returns their folders."""
    from edge_ttc.sim.recording import simulate_set

    jobs: list[tuple[str | None, Level | None]] = [(None, None)]
    jobs += [(f.name, lv) for f in plan for lv in f.levels]
    folders = {}
    for i, (name, lv) in enumerate(jobs):
        cfg = SimConfig(object=obj)
        if lv is not None:
            cfg = apply_overrides(cfg, lv.overrides)
        folder = _set_dir(out, name, lv)
        t0 = time.perf_counter()
        simulate_set(cfg, count, seed, folder, workers=workers)
        print(f"robustness: set {i + 1}/{len(jobs)} {name or 'nominal'}"
              f"{' ' + lv.label if lv else ''} ({time.perf_counter() - t0:.0f} s)", file=log,
              flush=True)
        folders[name, lv.label if lv else None] = folder
    return folders


def score_set(folder: Path, predict, profile) -> dict[str, Any]:
    """The raw and smoothed errors of the model on one set (no looming baseline)."""
    from edge_ttc.train.evaluate import _bins, _cat, list_recordings, score_recording
    from edge_ttc.train.metrics import core_metrics

    scored = [score_recording(rec, profile, predict, profile.smoother, baseline=False)
              for rec in list_recordings(folder)]
    tau, r, th = _cat(scored, "tau"), _cat(scored, "r"), _cat(scored, "theta")
    d = profile.smoother.decision
    raw = core_metrics(tau, _cat(scored, "tau_hat"), r, _bins(scored, "p_r", d), th,
                       _bins(scored, "p_theta", d))
    smoothed = core_metrics(tau, _cat(scored, "tau_fused"), r, _bins(scored, "post_r", d), th,
                            _bins(scored, "post_theta", d))
    pick = lambda m: {k: float(m[k]) for k in METRICS}  # noqa: E731
    return {"n_recordings": len(scored), "n_readouts": int(tau.size), **pick(raw),
            "smoothed": pick(smoothed)}


def robustness(model: str | os.PathLike | None, profile_name: str, out: str | os.PathLike,
               count: int = 40, seed: int = 91000, factor_names: list[str] | None = None,
               workers: int = 1, log: TextIO | None = None) -> dict[str, Any]:
    """Simulate (or reuse) the matrix's sets, score the model on each; returns the report."""
    from edge_ttc.train.evaluate import open_model

    log = log or sys.stderr
    if count < 1:
        raise ConfigError(f"--count must be >= 1, got {count}")
    predict, profile = open_model(model, profile_name)
    obj = "ball" if profile.name.startswith("ball") else "dart"
    plan = select(factors(obj), factor_names)
    out = Path(out)
    folders = simulate_sets(obj, plan, out, count, seed, workers, log)
    t0 = time.perf_counter()
    nominal = score_set(folders[None, None], predict, profile)
    rows = []
    for f in plan:
        levels = []
        for lv in f.levels:
            m = score_set(folders[f.name, lv.label], predict, profile)
            m["ratio"] = {k: _ratio(m[k], nominal[k]) for k in METRICS}
            m["smoothed"]["ratio"] = {k: _ratio(m["smoothed"][k], nominal["smoothed"][k])
                                      for k in METRICS}
            levels.append({"label": lv.label, "overrides": list(lv.overrides), **m})
        rows.append({"name": f.name, "what": f.what, "nominal": f.nominal, "levels": levels})
        print(f"robustness: scored {f.name}", file=log, flush=True)
    fails = [{"factor": row["name"], "level": lv["label"], "metric": k,
              "error": lv[k], "nominal": nominal[k], "ratio": lv["ratio"][k]}
             for row in rows for lv in row["levels"] for k in METRICS
             if lv["ratio"][k] > LIMIT]
    return {
        "format": REPORT_FORMAT, "profile": profile.name, "object": obj,
        "model": str(predict.path), "model_sha256": predict.sha256,
        "model_ensemble": predict.ensemble, "count": count, "seed": seed, "limit": LIMIT,
        "description": "one factor at a time from the nominal sensor; every set holds the "
                       "same flights (set seed, indices 0..count-1); ratio = level error / "
                       "nominal error",
        "nominal": nominal, "factors": rows, "fails": fails,
        "score_s": round(time.perf_counter() - t0, 1),
    }


def _ratio(value: float, ref: float) -> float:
    return float(value / ref) if ref > 0 else float("inf") if value > 0 else 1.0


def write_figure(report: dict[str, Any], path: str | os.PathLike) -> Path:
    """Error ratio against factor level, one panel per factor, nominal marked at 1."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = report["factors"]
    ncol = 5
    nrow = max(1, -(-len(rows) // ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.5 * nrow), squeeze=False,
                             sharey=True)
    names = {"ttc_median_pct": "τ", "theta_err_deg": "θ", "r_err_mm": "R"}
    top = max([LIMIT * 1.2] + [min(lv["ratio"][k], 4.0) * 1.05 for row in rows
                               for lv in row["levels"] for k in METRICS])
    for ax, row in zip(axes.ravel(), rows, strict=False):
        labels = [f"{row['nominal']} (nominal)"] + [lv["label"] for lv in row["levels"]]
        x = np.arange(len(labels))
        for k, marker in zip(METRICS, "os^", strict=True):
            y = [1.0] + [min(lv["ratio"][k], 4.0) for lv in row["levels"]]
            ax.plot(x, y, marker=marker, label=names[k])
        ax.plot([0], [1.0], "k*", markersize=12)
        ax.axhline(1.0, color="k", lw=0.6)
        ax.axhline(LIMIT, color="r", lw=0.8, ls="--")
        ax.set_title(row["name"], fontsize=9)
        ax.set_xticks(x, labels, fontsize=6, rotation=20)
        ax.set_ylim(0, top)
    for ax in axes.ravel()[len(rows):]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7)
    axes[0, 0].set_ylabel("error / nominal")
    fig.suptitle(f"{report['profile']}: error against factor level ({report['count']} "
                 f"recordings per level; dashed: {LIMIT}x nominal)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(report: dict[str, Any], path: str | os.PathLike) -> Path:
    path = Path(path)
    return atomic.write_json(path, report)


def format_table(report: dict[str, Any]) -> str:
    """The matrix as Markdown: every level's errors and ratios (what RESULTS.md shows)."""
    n = report["nominal"]
    lines = [f"profile {report['profile']}: {report['count']} recordings per level "
             f"(set seed {report['seed']}); nominal τ {n['ttc_median_pct']:.2f} %, "
             f"θ {n['theta_err_deg']:.2f}°, R {n['r_err_mm']:.2f} mm",
             "", "| factor | level | τ % | θ ° | R mm | worst ratio |", "|---|---|---|---|---|---|"]
    for row in report["factors"]:
        for lv in row["levels"]:
            worst = max(lv["ratio"].values())
            mark = f"**{worst:.2f}**" if worst > report["limit"] else f"{worst:.2f}"
            lines.append(f"| {row['name']} | {lv['label']} | {lv['ttc_median_pct']:.2f} | "
                         f"{lv['theta_err_deg']:.2f} | {lv['r_err_mm']:.2f} | {mark} |")
    return "\n".join(lines)


__all__ = ["LIMIT", "Factor", "Level", "factors", "format_table", "robustness", "write_figure",
           "write_report"]
