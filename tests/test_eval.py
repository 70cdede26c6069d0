"""Evaluation on recordings: the report's contract, the scoring plumbing (an oracle scores zero,
a model off by one bin scores one bin), the smoother, ONNX = torch, plots, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("torch", reason="torch is in the [train] extra")

import train_util as U

from edge_ttc.cli import main as cli
from edge_ttc.errors import ConfigError
from edge_ttc.labels import labels_at, load_truth, readout_times
from edge_ttc.profiles import load_profile
from edge_ttc.runtime.smoother import smooth_sequence
from edge_ttc.train import evaluate as E

CONTRACT = ("ttc_median_pct", "theta_err_deg", "r_err_mm", "by_ttc_interval", "smoothed",
            "n_readouts", "n_recordings", "baseline")


@pytest.fixture(scope="module")
def report():
    return E.evaluate(U.quick_model("dart"), U.heldout_recordings("dart"), "dart",
                      log=_Null())


def _oracle(rec, profile, theta_shift=0, tau_scale=1.0):
    lab = labels_at(rec, readout_times(load_truth(rec), profile), profile)

    def predict(x):
        n = len(x)
        assert n == lab["tau_s"].size
        p_r = np.eye(4, dtype=np.float32)[lab["r_bin"]]
        p_t = np.eye(12, dtype=np.float32)[(lab["theta_bin"] + theta_shift) % 12]
        return lab["tau_s"] * tau_scale, p_r, p_t

    return predict


def test_report_holds_the_contract_keys_and_is_json(report, tmp_path):
    for key in CONTRACT:
        assert key in report, key
    assert report["n_recordings"] == 2
    assert report["n_readouts"] == sum(r["n_readouts"] for r in report["per_recording"])
    assert [r["interval"] for r in report["by_ttc_interval"]] == [
        "40-30ms", "30-20ms", "20-10ms", "10-0ms"]
    assert sum(r["n"] for r in report["by_ttc_interval"]) <= report["n_readouts"]
    sm = report["smoothed"]
    assert [w["window"] for w in sm["windows"]] == ["T_start-30ms", "T_start-20ms",
                                                    "T_start-10ms"]
    assert {"theta_err_deg", "r_err_mm", "by_ttc_interval", "config"} <= set(sm)
    base = report["baseline"]
    assert {"ttc_median_pct", "theta_err_deg", "r_err_mm", "by_ttc_interval",
            "coverage"} <= set(base)
    for key in ("theta_err_paper", "r_err_paper"):
        assert np.isfinite(report[key])
    assert set(report["checks"]) == {"beats_paper", "smoothed_better_than_raw",
                                     "cnn_better_than_baseline"}
    u = report["uncertainty"]
    assert u["n_recordings"] == 2 and "cnn-baseline.theta_err_deg" in u["differences"]
    for key in ("ttc_median_pct", "theta_err_deg", "r_err_mm"):
        lo, hi = u["ci95"][f"cnn.{key}"]
        assert lo <= report[key] <= hi
    E.write_report(report, tmp_path / "r.json")
    back = json.loads((tmp_path / "r.json").read_text())
    assert back["n_readouts"] == report["n_readouts"]
    assert "| CNN |" in E.format_tables(report)


def test_every_readout_from_the_first_events_to_the_impact_is_scored(report):
    profile = load_profile("dart")
    for rec, row in zip(E.list_recordings(U.heldout_recordings("dart")),
                        report["per_recording"], strict=True):
        truth = load_truth(rec)
        times = readout_times(truth, profile)
        assert row["n_readouts"] == times.size
        assert times[0] > truth.t_first_event_us and times[-1] < truth.impact.t_us


def test_an_oracle_scores_zero_and_one_bin_off_scores_one_bin():
    profile = load_profile("dart")
    rec = E.list_recordings(U.heldout_recordings("dart"))[0]
    s = E.score_recording(rec, profile, _oracle(rec, profile), profile.smoother)
    rep = E.build_report([s], profile, profile.smoother)
    assert rep["ttc_median_pct"] == 0 and rep["theta_err_deg"] == 0 and rep["r_err_mm"] == 0
    assert rep["smoothed"]["theta_err_deg"] == 0
    s = E.score_recording(rec, profile, _oracle(rec, profile, theta_shift=1, tau_scale=1.2),
                          profile.smoother)
    rep = E.build_report([s], profile, profile.smoother)
    assert rep["theta_err_deg"] == pytest.approx(30.0)
    assert rep["theta_err_paper"] == pytest.approx(30.0 * np.mean(
        (((s.theta + 1) % 12) - s.theta) ** 2))
    assert rep["ttc_median_pct"] == pytest.approx(20.0)
    post_r, post_t = smooth_sequence(s.p_r, s.p_theta, profile.smoother,
                                     np.r_[True, np.zeros(s.t_us.size - 1, bool)])
    assert np.array_equal(post_t, s.post_theta) and np.array_equal(post_r, s.post_r)


def test_smoother_overrides_and_the_fit_on_development_recordings():
    profile = load_profile("dart")
    cfg = E.with_smoother_overrides(profile.smoother, ["forgetting=0.3",
                                                      "smoother.likelihood_power=0.5"])
    assert (cfg.forgetting, cfg.likelihood_power) == (0.3, 0.5)
    with pytest.raises(ConfigError, match="--set forget: unknown key"):
        E.with_smoother_overrides(profile.smoother, ["forget=1"])
    # a network that flickers to the neighbouring θ bin on every third readout: smoothing
    # with memory fixes what no memory cannot
    rec = E.list_recordings(U.heldout_recordings("dart"))[0]
    lab = labels_at(rec, readout_times(load_truth(rec), profile), profile)
    n = lab["tau_s"].size
    flicker = (lab["theta_bin"] + (np.arange(n) % 3 == 0)) % 12
    p_t = np.full((n, 12), 0.02, np.float32)
    p_t[np.arange(n), lab["theta_bin"]] = 0.45
    p_t[np.arange(n), flicker] = 0.5
    p_r = np.eye(4, dtype=np.float32)[lab["r_bin"]]
    s = E.score_recording(rec, profile, lambda x: (lab["tau_s"], p_r, p_t), profile.smoother)
    fit = E.fit_smoother([s], profile, profile.smoother)
    assert fit["raw"]["theta_err_deg"] == pytest.approx(30.0 * np.mean(np.arange(n) % 3 == 0))
    usable = [r for r in fit["grid"] if r["alerts_possible"]]
    best = min(usable, key=lambda r: r["score"])
    assert best["theta_err_deg"] < fit["raw"]["theta_err_deg"] and best["forgetting"] < 1.0
    assert fit["best"]["forgetting"] == best["forgetting"]
    # settings that would silence the alert policy are not candidates, however they score
    need = profile.alerts.min_confidence + profile.alerts.confidence_hysteresis
    assert 0 < len(usable) < len(fit["grid"])
    assert all(r["reachable_confidence"] >= need for r in usable)
    assert {(r["forgetting"], r["likelihood_power"]) for r in fit["grid"]
            if not r["alerts_possible"]} >= {(0.75, 0.1), (1.0, 0.1)}


def test_a_fit_no_setting_can_alert_under_is_a_clear_error():
    import dataclasses

    profile = load_profile("dart")
    strict = dataclasses.replace(profile, alerts=dataclasses.replace(
        profile.alerts, min_confidence=0.99, confidence_hysteresis=0.05))
    rec = E.list_recordings(U.heldout_recordings("dart"))[0]
    lab = labels_at(rec, readout_times(load_truth(rec), profile), profile)
    n = lab["tau_s"].size
    p_t = np.eye(12, dtype=np.float32)[lab["theta_bin"]]
    p_r = np.eye(4, dtype=np.float32)[lab["r_bin"]]
    s = E.score_recording(rec, profile, lambda x: (lab["tau_s"], p_r, p_t), profile.smoother)
    assert n and s.p_theta.shape == (n, 12)
    with pytest.raises(E.EvalError, match=r"min_confidence .* 1\.04, which no smoother"):
        E.fit_smoother([s], strict, profile.smoother)


@pytest.mark.parametrize("name", ["dart", "ball"])
def test_the_profiles_smoother_lets_the_alerts_fire(name):
    """Forgetting, tempering and floor bound the posterior; the shipped [smoother] must let
    a confident network pass [alerts] min_confidence for R and θ (0.75 / 0.1 stopped θ at
    0.27 and silenced every alert)."""
    from edge_ttc.runtime.smoother import reachable_confidence

    p = load_profile(name)
    need = p.alerts.min_confidence + p.alerts.confidence_hysteresis
    assert reachable_confidence(p.smoother, 12) >= need
    assert reachable_confidence(p.smoother, 4) >= need


def test_onnx_scores_equal_the_checkpoints_to_three_significant_digits(report, tmp_path):
    pytest.importorskip("onnx", reason="export needs onnx")
    onnx_path = tmp_path / "quick.onnx"
    assert cli(["export", str(U.quick_model("dart")), "-o", str(onnx_path)]) == 0
    rep = E.evaluate(onnx_path, U.heldout_recordings("dart"), "dart", log=_Null())
    assert rep["model_kind"] == "onnx" and rep["n_readouts"] == report["n_readouts"]
    for key in ("ttc_median_pct", "theta_err_deg", "r_err_mm"):
        assert float(f"{rep[key]:.3g}") == float(f"{report[key]:.3g}"), key
        assert float(f"{rep['smoothed'].get(key, 0):.3g}") == float(
            f"{report['smoothed'].get(key, 0):.3g}")


def test_a_checkpoints_ensemble_at_eval_equals_the_one_exported(report, tmp_path, capsys):
    """`eval --ensemble` on a checkpoint scores what `export --ensemble` builds into the graph;
    an exported model cannot be given another one."""
    pytest.importorskip("onnx", reason="export needs onnx")
    ckpt, recs = U.quick_model("dart"), U.heldout_recordings("dart")
    onnx_path = tmp_path / "flip.onnx"
    assert cli(["export", str(ckpt), "-o", str(onnx_path), "--ensemble", "flip_x"]) == 0
    torch_rep = E.evaluate(ckpt, recs, "dart", log=_Null(), ensemble="flip_x")
    onnx_rep = E.evaluate(onnx_path, recs, "dart", log=_Null())
    assert torch_rep["model_ensemble"] == onnx_rep["model_ensemble"] == "flip_x"
    assert report["model_ensemble"] == "none"
    for key in ("ttc_median_pct", "theta_err_deg", "r_err_mm"):
        assert float(f"{torch_rep[key]:.3g}") == float(f"{onnx_rep[key]:.3g}"), key
    assert cli(["eval", "--model", str(onnx_path), "--recordings", str(recs), "--ensemble",
                "d4", "--report", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert "fixed at export" in err and "Traceback" not in err


def test_cli_writes_report_and_plots(tmp_path, capsys):
    out, figs = tmp_path / "eval.json", tmp_path / "figs"
    assert cli(["eval", "--model", str(U.quick_model("dart")), "--recordings",
                str(U.heldout_recordings("dart")), "--report", str(out), "--plots",
                str(figs)]) == 0
    assert "| looming baseline |" in capsys.readouterr().out
    rep = json.loads(out.read_text())
    assert rep["profile"] == "dart" and set(CONTRACT) <= set(rep)
    for name in ("tau_pred_vs_true", "error_by_interval", "confusion_theta", "confusion_r",
                 "posterior"):
        png = rep["plots"][name]
        with open(png, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n", name


def test_cli_refuses_a_model_for_another_profile(tmp_path, capsys):
    assert cli(["eval", "--model", str(U.quick_model("dart")), "--recordings",
                str(U.heldout_recordings("dart")), "--profile", "ball", "--report",
                str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert "differs" in err and "Traceback" not in err
    assert cli(["eval", "--model", str(tmp_path / "none.pt"), "--recordings", str(tmp_path),
                "--report", str(tmp_path / "x.json")]) == 2
    assert "no such model" in capsys.readouterr().err


class _Null:
    def write(self, s):
        return len(s)

    def flush(self):
        pass


def test_bins_are_read_by_the_profiles_decision_and_the_argmax_figures_are_kept(report):
    import dataclasses

    assert report["decision"] == load_profile("dart").smoother.decision == "min_risk"
    assert {"theta_err_deg", "r_err_mm", "smoothed"} <= set(report["argmax"])
    profile = load_profile("dart")
    predict, _ = E.open_model(U.quick_model("dart"), "dart")
    scored = [E.score_recording(rec, profile, predict, profile.smoother)
              for rec in E.list_recordings(U.heldout_recordings("dart"))]
    cfg = E.with_smoother_overrides(profile.smoother, ["decision=argmax"])
    assert cfg == dataclasses.replace(profile.smoother, decision="argmax")
    by_argmax = E.build_report(scored, profile, cfg)
    assert by_argmax["decision"] == "argmax"
    for key in ("theta_err_deg", "r_err_mm"):
        assert by_argmax[key] == report["argmax"][key] == by_argmax["argmax"][key]
        assert by_argmax["smoothed"][key] == report["argmax"]["smoothed"][key]
    with pytest.raises(ConfigError, match="decision must be one of"):
        E.with_smoother_overrides(profile.smoother, ["decision=mode"])


def test_a_window_no_recording_reaches_is_empty_not_an_error():
    profile = load_profile("dart")
    predict, _ = E.open_model(U.quick_model("dart"), "dart")
    scored = [E.score_recording(rec, profile, predict, profile.smoother)
              for rec in E.list_recordings(U.heldout_recordings("dart"))]
    far, near = E.smoothed_windows(scored, (10_000.0, 10.0))
    assert far["n_recordings"] == 0 and np.isnan(far["theta_err_deg"])
    assert near["n_recordings"] == len(scored) and np.isfinite(near["theta_err_deg"])


def test_the_in_view_split_partitions_the_readouts_and_is_tabled(report):
    """``in_view_only`` (object overlapping the crop) and its ``outside`` complement cover every
    readout once; the tables print both, with the baseline on the same readouts."""
    iv = report["in_view_only"]
    assert iv["n"] + iv["outside"]["n"] == report["n_readouts"]
    assert iv["baseline"]["n"] == iv["n"] > 0
    text = E.format_tables(report)
    assert f"object inside the crop: {iv['n']} of {report['n_readouts']} readouts" in text


def test_progress_is_rewritten_on_a_terminal_and_a_line_per_tenth_in_a_log():
    import io

    log = io.StringIO()
    for i in range(1, 26):
        E._progress(log, False, i, 25, f"rec{i}")
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) == 13 and lines[-1] == "eval [25/25] rec25"
    term = io.StringIO()
    E._progress(term, True, 3, 25, "rec3")
    assert term.getvalue() == "\reval [3/25] rec3"
