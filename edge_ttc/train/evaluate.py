"""Evaluation on recordings (not on prepared tensors): the paper's metrics, tables and plots.

For each recording folder: events -> ``filterbank.render`` (the runtime's kernel) -> labels
(``edge_ttc.labels``) -> the model (a torch checkpoint, or ONNX through the runtime's
``ModelRunner``) -> metrics over every readout from the object's first events to the impact;
the Bayesian smoother (``runtime.smoother.smooth_sequence``, reset per recording) over the same
readouts; and the classical looming baseline (``train.baseline``) over the same readouts.
Bins are read from the softmaxes and posteriors by the profile's ``[smoother] decision``
(``edge_ttc.decision``; the runtime reads its alerts' bins the same way); the report keeps the
most-probable-bin figures beside them under ``argmax``.

The report's top-level keys ``ttc_median_pct``, ``theta_err_deg``, ``r_err_mm``,
``by_ttc_interval``, ``smoothed``, ``n_readouts``, ``n_recordings`` and ``baseline`` are a
contract other tools read.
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
from edge_ttc.decision import decide, r_cost, theta_cost
from edge_ttc.errors import EdgeTTCError
from edge_ttc.train import baseline as B
from edge_ttc.train.metrics import (
    PAPER_SMOOTHER_REDUCTION,
    by_interval,
    core_metrics,
    intervals_for,
    paper_targets,
    windows_for,
)

REPORT_FORMAT = "edge-ttc eval report 1"
METRIC_KEYS = ("ttc_median_pct", "theta_err_deg", "r_err_mm")


class EvalError(EdgeTTCError):
    """Evaluation cannot run: no recordings, a model that does not fit the profile, etc."""


# -- models ----------------------------------------------------------------------------------
class TorchPredictor:
    """A checkpoint, run by torch on (N, C, H, W) uint8 batches."""

    kind = "torch"

    def __init__(self, path: str | os.PathLike, batch: int = 64, threads: int = 0,
                 ensemble: str | None = None):
        import torch

        from edge_ttc.profiles import profile_from_dict
        from edge_ttc.train.checkpoint import load_checkpoint

        if threads:
            torch.set_num_threads(threads)
        self.ckpt = load_checkpoint(path)
        self.profile = profile_from_dict(self.ckpt.profile, where=str(path))
        self.net = self.ckpt.model.ensembled(ensemble, self.profile)
        self.ensemble = self.net.config.ensemble
        self.path, self.sha256, self.batch = str(path), self.ckpt.sha256, batch
        self.dataset_hash = self.ckpt.meta.get("dataset_hash")

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import torch

        outs = []
        for s in range(0, len(x), self.batch):
            xb = torch.from_numpy(np.ascontiguousarray(x[s:s + self.batch]))
            outs.append([o.numpy() for o in self.net.predict(xb)])
        return tuple(np.concatenate([o[i] for o in outs]) for i in range(3))  # type: ignore


class OnnxPredictor:
    """An exported model through the runtime's ``ModelRunner`` (its ``.batch.onnx`` twin when
    there is one: the same graph with a dynamic batch, checked by export to agree)."""

    kind = "onnx"

    def __init__(self, path: str | os.PathLike, profile, batch: int = 64, threads: int = 1):
        from edge_ttc.runtime.model import ModelRunner
        from edge_ttc.train.checkpoint import file_sha256

        p = Path(path)
        twin = p.with_name(p.stem + ".batch.onnx")
        use = twin if twin.is_file() and not p.name.endswith(".batch.onnx") else p
        self.runner = ModelRunner(use, profile, threads=threads)
        self.profile = profile
        self.path, self.sha256, self.batch = str(p), file_sha256(p), batch
        self.dataset_hash = self.runner.contract.get("dataset_hash")
        self.ensemble = self.runner.contract.get("model_config", {}).get("ensemble", "none")
        self.step = batch if self.runner.batch_dynamic else 1

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from edge_ttc.filterbank import chw_to_patch4

        outs = []
        for s in range(0, len(x), self.step):
            xb = x[s:s + self.step]
            if self.runner.layout == "patch4":
                xb = chw_to_patch4(xb)
            outs.append(self.runner.run(np.ascontiguousarray(xb)))
        return tuple(np.concatenate([o[i] for o in outs]) for i in range(3))  # type: ignore


def contract_profile(path: str | os.PathLike):
    """The profile an ONNX model's contract was exported for (used when --profile is absent)."""
    from edge_ttc.profiles import profile_from_dict
    from edge_ttc.runtime.model import open_session, read_contract

    c = read_contract(open_session(path), str(path))
    return profile_from_dict({"name": c["profile"], "sensor": c["sensor"],
                              "filterbank": c["filterbank"]}, where=str(path))


def open_model(model: str | os.PathLike | None, profile_arg, batch: int = 64,
               ensemble: str | None = None):
    """(predictor, profile): the model, and the profile it is checked against. ``ensemble``
    sets a checkpoint's inference ensemble (ModelConfig.ensemble); an exported model has its
    own in its graph, so there it may only restate it."""
    predict, profile = _open_model(model, profile_arg, batch, ensemble)
    if ensemble and predict.ensemble != ensemble:
        raise EvalError(f"{predict.path}: the exported graph averages over "
                        f"{predict.ensemble!r}, not {ensemble!r}; an ONNX model's ensemble is "
                        f"fixed at export (edge-ttc export CKPT --ensemble {ensemble})")
    return predict, profile


def _open_model(model, profile_arg, batch: int, ensemble: str | None):
    from edge_ttc.profiles import load_profile, model_file

    if model is None and profile_arg is None:
        raise EvalError("without --model, --profile names the bundled model to use")
    path = model_file(None if model is not None else load_profile(profile_arg), model)
    if path.suffix == ".onnx":
        profile = load_profile(profile_arg) if profile_arg else contract_profile(path)
        return OnnxPredictor(path, profile, batch), profile
    pred = TorchPredictor(path, batch, ensemble=ensemble)
    if profile_arg is None:
        return pred, pred.profile
    profile = load_profile(profile_arg)
    _check_profile(pred.profile, profile, path)
    return pred, profile


def _check_profile(model_profile, profile, path: Path) -> None:
    from edge_ttc.runtime.contract import expected_part, profile_part

    a = profile_part(model_profile)
    b = expected_part(a, profile)  # a profile derived for another camera: its geometry aside
    for key in a:
        if a[key] != b[key]:
            raise EvalError(f"{path}: trained for profile {model_profile.name!r}, whose "
                            f"{key!r} differs from profile {profile.name!r}'s")


# -- one recording ---------------------------------------------------------------------------
@dataclass
class Scored:
    """Every scored readout of one recording, with the truth and all three estimators."""

    name: str
    t_us: np.ndarray
    tau: np.ndarray
    r: np.ndarray
    theta: np.ndarray
    tau_hat: np.ndarray
    p_r: np.ndarray
    p_theta: np.ndarray
    post_r: np.ndarray
    post_theta: np.ndarray
    base: B.BaselineTrack | None  # None: scored without the baseline
    in_view: np.ndarray
    tau_fused: np.ndarray  # the smoother's τ track after each readout (runtime.smoother)


def list_recordings(folder) -> list[Path]:
    """A recording folder (or a file in one), a folder of them (sorted by name), or a list of
    these."""
    if isinstance(folder, list | tuple):
        return [r for f in folder for r in list_recordings(f)]
    from edge_ttc.sim.recording import recording_folder

    root = Path(folder)
    if root.is_file() or not root.exists():
        return [recording_folder(root)]  # a file inside a recording folder, or the reason not
    if (root / "recording.json").is_file():
        return [root]
    recs = sorted(p for p in root.iterdir() if (p / "recording.json").is_file())
    if not recs:
        raise EvalError(f"{root}: no recordings (folders with recording.json) inside")
    return recs


def score_recording(rec: Path, profile, predict, smoother_cfg,
                    baseline_cfg: B.BaselineConfig | None = None, timing=None,
                    baseline: bool = True) -> Scored:
    """One recording's readouts through the model, the smoother and (``baseline``) the
    looming baseline, with their labels."""
    from edge_ttc.events import read_events
    from edge_ttc.filterbank import render
    from edge_ttc.labels import crop_region, labels_at, load_truth, readout_times
    from edge_ttc.runtime.smoother import fuse_tau, smooth_sequence

    timing = timing if timing is not None else {}
    t0 = time.perf_counter()
    truth = load_truth(rec)
    times = readout_times(truth, profile)
    if times.size == 0:
        raise EvalError(f"{rec}: no readout between the object's first events and the impact")
    events = read_events(rec / "events.raw")
    _check_events(events, rec / "events.raw", profile.filterbank.readout_period_us)
    t_us, x = render(events, profile, start_us=int(times[0]), end_us=int(times[-1]))
    keep = np.isin(t_us, times)
    t_us, x = t_us[keep], x[keep]
    lab = labels_at(truth, t_us, profile)
    t1 = time.perf_counter()
    tau_hat, p_r, p_theta = predict(x)
    t2 = time.perf_counter()
    resets = np.zeros(t_us.size, bool)
    resets[0] = True
    post_r, post_theta = smooth_sequence(p_r, p_theta, smoother_cfg, resets)
    tau_hat = np.asarray(tau_hat, np.float64)
    tau_fused = fuse_tau(tau_hat, t_us, smoother_cfg, resets)
    meta = truth.meta
    base = B.track(events, t_us, meta["camera"], float(meta["object"]["diameter_m"]),
                   profile.filterbank.readout_period_us, baseline_cfg,
                   region=crop_region(profile)) if baseline else None
    t3 = time.perf_counter()
    for key, dt in (("render_s", t1 - t0), ("model_s", t2 - t1), ("baseline_s", t3 - t2)):
        timing[key] = timing.get(key, 0.0) + dt
    return Scored(rec.name, t_us, lab["tau_s"], lab["r_bin"], lab["theta_bin"],
                  tau_hat, p_r, p_theta, post_r, post_theta, base, lab["in_view"], tau_fused)


def _check_events(events: np.ndarray, path: Path, period_us: int) -> None:
    """Refuse a recording evaluation cannot score: no events, or a clock that steps back by
    more than a readout period (a sensor's few late µs are fine; the labels are in sensor
    time, so a damaged clock would score the wrong readouts)."""
    if events.size == 0:
        raise EvalError(f"{path}: no events (a header alone): nothing to score")
    back = np.diff(events["t"])
    i = int(np.argmin(back)) if back.size else 0
    if back.size and back[i] < -period_us:
        raise EvalError(f"{path}: timestamps go back {-int(back[i])} us at event {i + 1}: "
                        "a damaged clock; evaluation needs the sensor's own time")


# -- the report ------------------------------------------------------------------------------
def _cat(scored: list[Scored], attr: str) -> np.ndarray:
    return np.concatenate([getattr(s, attr) for s in scored])


def bins_of(p: np.ndarray, attr: str, decision: str) -> np.ndarray:
    """The bins read from distributions ``p`` of field ``attr`` (p_r, post_theta, ...)."""
    return decide(p, r_cost() if attr.endswith("_r") else theta_cost(), decision)


def _bins(scored: list[Scored], attr: str, decision: str) -> np.ndarray:
    return bins_of(_cat(scored, attr), attr, decision)


def _metrics(tau, tau_hat, r, r_hat, th, th_hat, intervals, mask=None) -> dict[str, Any]:
    def block(m):
        return core_metrics(tau[m], None if tau_hat is None else tau_hat[m], r[m], r_hat[m],
                            th[m], th_hat[m])

    mask = np.ones(tau.size, bool) if mask is None else mask
    out = block(mask)
    out["by_ttc_interval"] = by_interval(tau, intervals, lambda m: block(m & mask))
    return out


def _at(picks, attr: str, decision: str) -> np.ndarray:
    """The bins read at each pick's readout (none for no picks)."""
    if not picks:
        return np.zeros(0, np.int64)
    return bins_of(np.stack([getattr(s, attr)[k] for s, k in picks]), attr, decision)


def _through(picks, attr: str, decision: str | None = None) -> np.ndarray:
    """Over every readout up to each pick's: the bins read from ``attr``, or with no
    ``decision`` the field itself (the true bins)."""
    parts = [getattr(s, attr)[:k + 1] for s, k in picks]
    if decision is not None:
        parts = [bins_of(q, attr, decision) for q in parts]
    return np.concatenate(parts or [np.zeros(0, np.int64)]).astype(np.int64)


def smoothed_windows(scored: list[Scored], windows_ms,
                     decision: str = "min_risk") -> list[dict[str, Any]]:
    """Posterior after integrating T_start → τ = w (one estimate per recording and window),
    next to the raw network output at that same readout and the raw outputs' mean error over
    the window (what a reader without the smoother would have seen meanwhile)."""
    rows = []
    for w in windows_ms:
        picks = []
        for s in scored:
            idx = np.flatnonzero(s.tau >= w / 1000.0)
            if idx.size:
                picks.append((s, int(idx[-1])))
        r = np.array([s.r[k] for s, k in picks], np.int64)
        th = np.array([s.theta[k] for s, k in picks], np.int64)
        one = np.ones(r.size)
        sm = core_metrics(one, None, r, _at(picks, "post_r", decision), th,
                          _at(picks, "post_theta", decision))
        raw = core_metrics(one, None, r, _at(picks, "p_r", decision), th,
                           _at(picks, "p_theta", decision))
        wr, wth = _through(picks, "r"), _through(picks, "theta")
        mean = core_metrics(np.ones(wr.size), None, wr, _through(picks, "p_r", decision), wth,
                            _through(picks, "p_theta", decision))
        rows.append({"window": f"T_start-{w:g}ms", "end_ms": w, "n_recordings": len(picks),
                     "theta_err_deg": sm["theta_err_deg"], "r_err_mm": sm["r_err_mm"],
                     "theta_err_paper": sm["theta_err_paper"], "r_err_paper": sm["r_err_paper"],
                     "raw_theta_err_deg": raw["theta_err_deg"], "raw_r_err_mm": raw["r_err_mm"],
                     "raw_window_mean_theta_err_deg": mean["theta_err_deg"],
                     "raw_window_mean_r_err_mm": mean["r_err_mm"]})
    return rows


def build_report(scored: list[Scored], profile, smoother_cfg) -> dict[str, Any]:
    tau, r, th = _cat(scored, "tau"), _cat(scored, "r"), _cat(scored, "theta")
    tau_hat = _cat(scored, "tau_hat")
    decision = smoother_cfg.decision
    r_hat, th_hat = _bins(scored, "p_r", decision), _bins(scored, "p_theta", decision)
    sr_hat, sth_hat = _bins(scored, "post_r", decision), _bins(scored, "post_theta", decision)
    intervals = intervals_for(profile.name, float(tau.max()))
    windows = windows_for(profile.name, intervals)

    cnn = _metrics(tau, tau_hat, r, r_hat, th, th_hat, intervals)
    tau_fused = _cat(scored, "tau_fused")
    smoothed = _metrics(tau, tau_fused, r, sr_hat, th, sth_hat, intervals)
    smoothed["tau_filter"] = smoother_cfg.tau_filter
    smoothed["windows"] = smoothed_windows(scored, windows, decision)
    smoothed["config"] = _plain_cfg(smoother_cfg)
    smoothed["description"] = ("posterior_t ∝ ((1−ε)·posterior_{t−1} + ε·uniform) · p_t^β, "
                               "reset at each recording's first readout; 'windows' integrate "
                               "from T_start to τ = end_ms (the estimate at that readout)")
    w = smoothed["windows"]
    if len(w) >= 2 and w[0]["n_recordings"] and w[-1]["n_recordings"]:
        smoothed["reduction_longest_vs_shortest"] = {
            k: _reduction(w[0][k], w[-1][k]) for k in ("theta_err_deg", "r_err_mm")}
        smoothed["paper_reduction"] = dict(PAPER_SMOOTHER_REDUCTION)

    bt = [s.base for s in scored]
    b_tau, b_r, b_th = (np.concatenate(v) for v in zip(*(B.fill_missing(t) for t in bt),
                                                        strict=True))
    valid = np.concatenate([t.valid for t in bt])
    base = _metrics(tau, b_tau, r, b_r, th, b_th, intervals)
    base.update({
        "method": "events inside the network's crop; convex hull of density-filtered events "
                  "-> effective diameter d, "
                  "tau = (1/d)/(-d(1/d)/dt) over a line fit, impact point from the hull "
                  "centroid in metres (Z = f*D/d with the object's diameter D) extrapolated to "
                  "the impact time; no estimate yet counts as tau=0, R bin 0, theta bin 0",
        "coverage": float(valid.mean()) if valid.size else 0.0,
        "valid_only": core_metrics(tau[valid], b_tau[valid], r[valid], b_r[valid], th[valid],
                                   b_th[valid]),
        "cnn_on_same_readouts": core_metrics(tau[valid], tau_hat[valid], r[valid],
                                             r_hat[valid], th[valid], th_hat[valid]),
    })

    paper = paper_targets(profile.name)
    report: dict[str, Any] = {
        "format": REPORT_FORMAT,
        "profile": profile.name,
        "n_recordings": len(scored),
        "n_readouts": int(tau.size),
        **{k: cnn[k] for k in ("ttc_median_pct", "theta_err_deg", "r_err_mm",
                               "theta_err_paper", "r_err_paper")},
        "by_ttc_interval": cnn["by_ttc_interval"],
        "smoothed": smoothed,
        "baseline": base,
        "decision": decision,
        "argmax": _argmax_block(scored, tau, r, th),
        "uncertainty": _uncertainty(scored, (tau, r, th), (tau_hat, r_hat, th_hat),
                                    (tau_fused, sr_hat, sth_hat), (b_tau, b_r, b_th)),
        "paper": paper,
        "checks": {
            "beats_paper": {k: bool(cnn[k] < paper[k]) for k in METRIC_KEYS},
            "smoothed_better_than_raw": {
                k: bool(smoothed[k] < cnn[k]) for k in METRIC_KEYS},
            "cnn_better_than_baseline": {k: bool(cnn[k] < base[k]) for k in METRIC_KEYS},
        },
        "in_view_only": _in_view_block(_cat(scored, "in_view"), (tau, r, th),
                                       (tau_hat, r_hat, th_hat), (b_tau, b_r, b_th)),
        "per_recording": [_per_recording(s, decision) for s in scored],
    }
    return report


def _in_view_block(in_view: np.ndarray, truth, cnn, base) -> dict[str, Any]:
    """The CNN's metrics over the readouts whose object overlaps the crop (``labels.in_view``),
    the baseline's beside them: the others hold only the filterbank's trace of an object that
    has left the field (a ball landing off-axis leaves it, mostly in its last 100 ms)."""
    tau, r, th = truth

    def on(est, m):
        return core_metrics(tau[m], est[0][m], r[m], est[1][m], th[m], est[2][m])

    return {**on(cnn, in_view), "baseline": on(base, in_view), "outside": on(cnn, ~in_view)}


def _reduction(short: float, long: float) -> float:
    return float(1.0 - long / short) if short > 0 else float("nan")


def _plain_cfg(cfg) -> dict:
    import dataclasses

    return dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else dict(cfg or {})


def _uncertainty(scored: list[Scored], truth, cnn, smoothed, base) -> dict[str, Any]:
    """Bootstrap intervals of the headline figures and of the differences the checks read."""
    from edge_ttc.train.uncertainty import bootstrap

    tau, r, th = truth
    tc, rc = theta_cost(), r_cost()

    def errors(name, est):
        t_hat, r_hat, th_hat = est
        out = {f"{name}.theta_err_deg": tc[th_hat, th], f"{name}.r_err_mm": rc[r_hat, r]}
        if t_hat is not None:
            out[f"{name}.ttc_median_pct"] = 100.0 * np.abs(t_hat - tau) / tau
        return out

    errs = {**errors("cnn", cnn), **errors("baseline", base),
            **errors("smoothed", smoothed)}
    pairs = {f"cnn-baseline.{k}": (f"cnn.{k}", f"baseline.{k}") for k in METRIC_KEYS}
    pairs.update({f"smoothed-cnn.{k}": (f"smoothed.{k}", f"cnn.{k}") for k in METRIC_KEYS})
    return bootstrap(errs, [s.t_us.size for s in scored], pairs)


def _argmax_block(scored: list[Scored], tau, r, th) -> dict[str, Any]:
    """The raw and smoothed θ and R errors read as the most probable bins, for comparison."""
    keys = ("theta_err_deg", "r_err_mm")
    raw = core_metrics(tau, None, r, _bins(scored, "p_r", "argmax"), th,
                       _bins(scored, "p_theta", "argmax"))
    sm = core_metrics(tau, None, r, _bins(scored, "post_r", "argmax"), th,
                      _bins(scored, "post_theta", "argmax"))
    return {**{k: raw[k] for k in keys}, "smoothed": {k: sm[k] for k in keys}}


def _per_recording(s: Scored, decision: str) -> dict[str, Any]:
    m = core_metrics(s.tau, s.tau_hat, s.r, bins_of(s.p_r, "p_r", decision), s.theta,
                     bins_of(s.p_theta, "p_theta", decision))
    return {"name": s.name, "n_readouts": int(s.t_us.size), "r_bin": int(s.r[0]),
            "theta_bin": int(s.theta[0]), "flight_ms": float(s.tau[0] * 1000.0),
            **{k: m[k] for k in ("ttc_median_pct", "theta_err_deg", "r_err_mm")},
            "smoothed_final": {"r_bin": int(bins_of(s.post_r[-1], "post_r", decision)),
                               "theta_bin": int(bins_of(s.post_theta[-1], "post_theta",
                                                        decision))}}


# The grid ``fit_smoother`` searches: forgetting ε and likelihood power β (temperature).
FIT_FORGETTING = (0.0, 0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
FIT_POWER = (0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
# ... and for the τ track: the measurement's relative std and the track's drift (s/√s)
FIT_TAU_REL_STD = (0.05, 0.1, 0.2, 0.3, 0.5)
FIT_TAU_PROCESS = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0)


def refuse_tau(scored: list[Scored], cfg) -> None:
    """Recompute every recording's τ track with another smoother configuration."""
    from edge_ttc.runtime.smoother import fuse_tau

    for s in scored:
        resets = np.zeros(s.t_us.size, bool)
        resets[0] = True
        s.tau_fused = fuse_tau(s.tau_hat, s.t_us, cfg, resets)


def fit_tau(scored: list[Scored], base_cfg) -> dict[str, Any]:
    """Grid search of the τ track's (rel_std, process) for the lowest median τ error over
    every readout; the filter is switched on only if it beats each readout's own τ there.
    Leaves the scored tracks as the chosen setting makes them."""
    import dataclasses

    tau, raw = _cat(scored, "tau"), _cat(scored, "tau_hat")
    raw_pct = float(np.median(100.0 * np.abs(raw - tau) / tau))
    rows = []
    for rel in FIT_TAU_REL_STD:
        for q in FIT_TAU_PROCESS:
            cfg = dataclasses.replace(base_cfg, tau_rel_std=rel, tau_process=q)
            refuse_tau(scored, cfg)
            fused = _cat(scored, "tau_fused")
            rows.append({"tau_rel_std": rel, "tau_process": q,
                         "ttc_median_pct": float(np.median(100.0 * np.abs(fused - tau) / tau))})
    best = min(rows, key=lambda row: row["ttc_median_pct"])
    on = best["ttc_median_pct"] < raw_pct
    cfg = dataclasses.replace(base_cfg, tau_rel_std=best["tau_rel_std"],
                              tau_process=best["tau_process"],
                              tau_filter="kalman" if on else "none")
    refuse_tau(scored, cfg)
    return {"best": {k: getattr(cfg, k) for k in ("tau_filter", "tau_rel_std", "tau_process")},
            "raw_ttc_median_pct": raw_pct, "grid": rows}


def with_smoother_overrides(cfg, items: list[str]):
    """``["smoother.forgetting=0.2", "likelihood_power=0.5"]`` over a SmootherConfig, read as
    every ``--set`` is (edge_ttc.overrides); SmootherConfig checks the values."""
    from edge_ttc.overrides import apply

    return apply(cfg, items, "smoother")


def resmooth(scored: list[Scored], cfg) -> None:
    """Recompute every recording's posteriors with another smoother configuration."""
    from edge_ttc.runtime.smoother import smooth_sequence

    for s in scored:
        resets = np.zeros(s.t_us.size, bool)
        resets[0] = True
        s.post_r, s.post_theta = smooth_sequence(s.p_r, s.p_theta, cfg, resets)


def fit_smoother(scored: list[Scored], profile, base_cfg) -> dict[str, Any]:
    """Grid search of (forgetting, likelihood_power) for the lowest smoothed error over every
    readout (θ and R, each in units of the paper's figure). Meant for development recordings,
    never the test set; the scored posteriors are left as the best setting makes them.

    Only settings under which the profile's alert policy can fire take part: a smoother whose
    posterior can never reach ``[alerts] min_confidence`` (plus its hysteresis) for R and θ
    would silence every alert however good the network (``reachable_confidence``)."""
    import dataclasses

    from edge_ttc.runtime.smoother import reachable_confidence

    ref = paper_targets(profile.name)
    need = profile.alerts.min_confidence + profile.alerts.confidence_hysteresis
    n_r, n_theta = scored[0].p_r.shape[1], scored[0].p_theta.shape[1]
    r, th = _cat(scored, "r"), _cat(scored, "theta")
    rows = []
    for eps in FIT_FORGETTING:
        for beta in FIT_POWER:
            cfg = dataclasses.replace(base_cfg, forgetting=eps, likelihood_power=beta)
            reach = min(reachable_confidence(cfg, n_r), reachable_confidence(cfg, n_theta))
            if reach < need:
                rows.append({"forgetting": eps, "likelihood_power": beta,
                             "reachable_confidence": reach, "alerts_possible": False})
                continue
            resmooth(scored, cfg)
            m = core_metrics(r, None, r, _bins(scored, "post_r", cfg.decision), th,
                             _bins(scored, "post_theta", cfg.decision))
            rows.append({"forgetting": eps, "likelihood_power": beta,
                         "reachable_confidence": reach, "alerts_possible": True,
                         "theta_err_deg": m["theta_err_deg"], "r_err_mm": m["r_err_mm"],
                         "score": m["theta_err_deg"] / ref["theta_err_deg"]
                         + m["r_err_mm"] / ref["r_err_mm"]})
    usable = [row for row in rows if row["alerts_possible"]]
    if not usable:
        raise EvalError(f"profile {profile.name!r}: [alerts] min_confidence + "
                        f"confidence_hysteresis = {need:g}, which no smoother setting of the "
                        "grid can reach; lower them")
    # Equal errors (settings that read the same bins): take the surest, the alerts' case.
    best = min(usable, key=lambda row: (round(row["score"], 9), -row["reachable_confidence"]))
    cfg = dataclasses.replace(base_cfg, forgetting=best["forgetting"],
                              likelihood_power=best["likelihood_power"])
    resmooth(scored, cfg)
    tau_fit = fit_tau(scored, cfg)
    cfg = dataclasses.replace(cfg, **tau_fit["best"])
    return {"best": dataclasses.asdict(cfg), "grid": rows, "tau": tau_fit,
            "raw": {k: core_metrics(r, None, r, _bins(scored, "p_r", cfg.decision), th,
                                    _bins(scored, "p_theta", cfg.decision))[k]
                    for k in ("theta_err_deg", "r_err_mm")}}


def evaluate(model: str | os.PathLike | None, recordings: str | os.PathLike, profile=None,
             plots: str | os.PathLike | None = None, batch: int = 64,
             baseline_cfg: B.BaselineConfig | None = None, log: TextIO | None = None,
             smoother_cfg=None, smoother_overrides: list[str] | None = None,
             fit: bool = False, ensemble: str | None = None) -> dict[str, Any]:
    """Score ``model`` (a checkpoint, an .onnx file, or None for the profile's bundled model) on
    every recording under ``recordings``; return the report (and write plots). The smoother is
    the profile's ``[smoother]`` unless overridden; ``fit`` searches it (development data)."""
    log = log or sys.stderr
    predict, prof = open_model(model, profile, batch, ensemble)
    smoother_cfg = with_smoother_overrides(smoother_cfg or prof.smoother,
                                           smoother_overrides or [])
    recs = list_recordings(recordings)
    timing: dict[str, float] = {}
    scored = []
    t0 = time.perf_counter()
    tty = getattr(log, "isatty", lambda: False)()
    for i, rec in enumerate(recs):
        scored.append(score_recording(rec, prof, predict, smoother_cfg, baseline_cfg, timing))
        _progress(log, tty, i + 1, len(recs), rec.name)
    if tty:
        print(file=log)
    fitted = None
    if fit:
        fitted = fit_smoother(scored, prof, smoother_cfg)
        smoother_cfg = with_smoother_overrides(
            smoother_cfg, [f"{k}={v}" for k, v in fitted["best"].items()])
    report = build_report(scored, prof, smoother_cfg)
    if fitted:
        report["smoother_fit"] = fitted
    report.update({
        "model": str(predict.path), "model_kind": predict.kind, "model_sha256": predict.sha256,
        "model_ensemble": predict.ensemble,
        "training_dataset_hash": predict.dataset_hash, "recordings": str(recordings),
        "timing_s": {**{k: round(v, 3) for k, v in timing.items()},
                     "total_s": round(time.perf_counter() - t0, 3)},
    })
    if plots:
        from edge_ttc.train.plots import write_plots

        report["plots"] = write_plots(scored, report, prof, Path(plots))
    return report


def _progress(log: TextIO, tty: bool, done: int, total: int, name: str) -> None:
    """One line rewritten in place on a terminal; in a log file, a line per tenth of the set
    (a carriage return per recording there made one line of thousands)."""
    if tty:
        print(f"\reval [{done}/{total}] {name}", end="", file=log, flush=True)
    elif done == total or done % max(1, total // 10) == 0:
        print(f"eval [{done}/{total}] {name}", file=log, flush=True)


def write_report(report: dict[str, Any], path: str | os.PathLike) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_json(p, report, allow_nan=True)


def _fused_tau(smoothed: dict) -> str:
    """The smoothed row's τ: the τ track's (reports older than it have none)."""
    value = smoothed.get("ttc_median_pct")
    return "–" if value is None else f"{value:.2f}"


def format_tables(report: dict[str, Any]) -> str:
    """The report's headline tables as Markdown (what RESULTS.md shows)."""
    paper = report["paper"]
    b, sm = report["baseline"], report["smoothed"]
    lines = [
        f"profile {report['profile']}: {report['n_recordings']} recordings, "
        f"{report['n_readouts']} readouts",
        "",
        "| estimator | median τ error % | θ error ° | R error mm |",
        "|---|---|---|---|",
        f"| paper (test) | {paper['ttc_median_pct']:.2f} | {paper['theta_err_deg']:.2f} | "
        f"{paper['r_err_mm']:.2f} |",
        f"| CNN | {report['ttc_median_pct']:.2f} | {report['theta_err_deg']:.2f} | "
        f"{report['r_err_mm']:.2f} |",
        f"| CNN + smoother | {_fused_tau(sm)} | {sm['theta_err_deg']:.2f} "
        f"| {sm['r_err_mm']:.2f} |",
        f"| looming baseline | {b['ttc_median_pct']:.2f} | {b['theta_err_deg']:.2f} | "
        f"{b['r_err_mm']:.2f} |",
        *_interval_rows(report.get("uncertainty")),
        "",
        "| τ interval | readouts | CNN τ % | CNN θ ° | CNN R mm | smoothed τ % | smoothed θ ° "
        "| smoothed R mm | baseline τ % | baseline θ ° | baseline R mm |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c, s, bb in zip(report["by_ttc_interval"], sm["by_ttc_interval"],
                        b["by_ttc_interval"], strict=True):
        lines.append(f"| {c['interval']} | {c['n']} | {c['ttc_median_pct']:.2f} | "
                     f"{c['theta_err_deg']:.2f} | {c['r_err_mm']:.2f} | {_fused_tau(s)} | "
                     f"{s['theta_err_deg']:.2f} | {s['r_err_mm']:.2f} | "
                     f"{bb['ttc_median_pct']:.2f} | {bb['theta_err_deg']:.2f} | "
                     f"{bb['r_err_mm']:.2f} |")
    lines += ["", "| smoother window | recordings | θ ° raw, window mean | θ ° raw at end | "
                  "θ ° smoothed | R mm raw, window mean | R mm raw at end | R mm smoothed |",
              "|---|---|---|---|---|---|---|---|"]
    for w in sm["windows"]:
        lines.append(f"| {w['window']} | {w['n_recordings']} | "
                     f"{w['raw_window_mean_theta_err_deg']:.2f} | {w['raw_theta_err_deg']:.2f} | "
                     f"{w['theta_err_deg']:.2f} | {w['raw_window_mean_r_err_mm']:.2f} | "
                     f"{w['raw_r_err_mm']:.2f} | {w['r_err_mm']:.2f} |")
    cfg = sm["config"]
    lines += ["", f"smoother: forgetting {cfg.get('forgetting')}, likelihood power "
                  f"{cfg.get('likelihood_power')}, floor {cfg.get('floor')}; τ track "
                  f"(Kalman, exact τ(t) = T − t dynamic): relative std "
                  f"{cfg.get('tau_rel_std')}, drift {cfg.get('tau_process')} s/√s, the alerts "
                  f"read {'it' if cfg.get('tau_filter') == 'kalman' else 'the raw τ'}"]
    iv = report.get("in_view_only") or {}
    if iv.get("n") and "outside" in iv:
        ivb = iv["baseline"]
        out_tau, out_th, out_r = (_value_or_dash(iv["outside"], k) for k in METRIC_KEYS)
        lines += ["", f"object inside the crop: {iv['n']} of {report['n_readouts']} readouts, "
                      f"CNN τ {iv['ttc_median_pct']:.2f} %, θ {iv['theta_err_deg']:.2f}°, R "
                      f"{iv['r_err_mm']:.2f} mm (baseline {ivb['ttc_median_pct']:.2f} %, "
                      f"{ivb['theta_err_deg']:.2f}°, {ivb['r_err_mm']:.2f} mm); outside it, "
                      f"the filterbank's trace only: CNN τ {out_tau} %, θ {out_th}°, R {out_r} mm"]
    am = report.get("argmax")
    if am and report.get("decision") == "min_risk":
        lines += ["", f"bins read by least expected cost (`{report['decision']}`); read as the "
                      f"most probable bins instead: CNN θ {am['theta_err_deg']:.2f}°, R "
                      f"{am['r_err_mm']:.2f} mm; smoothed θ {am['smoothed']['theta_err_deg']:.2f}°,"
                      f" R {am['smoothed']['r_err_mm']:.2f} mm"]
    return "\n".join(lines)


def _value_or_dash(block: dict[str, Any], key: str) -> str:
    return f"{block[key]:.2f}" if block.get("n") else "–"


def _interval_rows(u: dict[str, Any] | None) -> list[str]:
    """The bootstrap's 95 % intervals under the headline table (older reports have none)."""
    if not u:
        return []
    ci, diff = u["ci95"], u["differences"]

    def cell(key):
        lo, hi = ci.get(key, (float("nan"),) * 2)
        return f"{lo:.2f}–{hi:.2f}"

    def dcell(key):
        d = diff[key]
        return f"{d['ci95'][0]:+.2f} to {d['ci95'][1]:+.2f} ({d['share_lower']:.0%})"

    rows = [f"| CNN, 95 % interval | {cell('cnn.ttc_median_pct')} | {cell('cnn.theta_err_deg')} "
            f"| {cell('cnn.r_err_mm')} |",
            f"| CNN − baseline, 95 % interval (share of resamples where the CNN is lower) | "
            f"{dcell('cnn-baseline.ttc_median_pct')} | {dcell('cnn-baseline.theta_err_deg')} | "
            f"{dcell('cnn-baseline.r_err_mm')} |",
            f"| smoothed − CNN, likewise | – | {dcell('smoothed-cnn.theta_err_deg')} | "
            f"{dcell('smoothed-cnn.r_err_mm')} |"]
    return [*rows, "", f"intervals: {u['method']}, over {u['n_recordings']} recordings"]


def evaluate_recordings(model, recordings, profile=None, batch: int = 64) -> dict[str, Any]:
    """The report without plots or progress output (for other tools: export's int8 check)."""
    import io

    return evaluate(model, recordings, profile, batch=batch, log=io.StringIO())
