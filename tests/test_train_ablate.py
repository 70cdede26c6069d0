"""Ablations: the variant profiles, the summary's ratios, and a reduced end-to-end run."""

from __future__ import annotations

import json

import pytest

from edge_ttc.profiles import load_profile
from edge_ttc.train import ablate as A


def test_no_filterbank_is_two_channels_of_477us_counts_with_a_matching_scale(tmp_path):
    dart = load_profile("dart")
    p = A.variant_profile(dart, "no_filterbank")
    assert p.filterbank.representation == "bins477" and p.filterbank.n_channels == 2
    # the reference burst (96 events in a 4x4 cell over one 1 ms readout) puts 45.8 events in a
    # bin: q = 255
    assert p.filterbank.scale[0] == pytest.approx(255 / (96 * 0.477), rel=1e-3)
    assert A.bins_scale(load_profile("ball")) == pytest.approx(255 / (96 * 0.159), rel=1e-3)
    paper = load_profile("dart", {"filterbank.downscale": 2, "filterbank.crop": [40, 0, 240, 240]})
    assert A.bins_scale(paper) == pytest.approx(255 / (24 * 0.477), rel=1e-3)
    assert A.variant_profile(dart, "full") is dart
    assert A.variant_profile(dart, "no_augmentation") is dart
    with pytest.raises(A.AblationError):
        A.variant_profile(dart, "no_cnn")


def test_profile_toml_reads_back_to_the_same_profile(tmp_path):
    for variant in ("full", "no_filterbank"):
        p = A.variant_profile(load_profile("dart"), variant)
        f = tmp_path / f"{variant}.toml"
        f.write_text(A.profile_toml(p))
        back = load_profile(f)
        assert back.to_dict() == p.to_dict()


def test_summary_ratios_and_directions():
    results = {"full": {"r_err_mm": 10.0, "theta_err_deg": 20.0, "ttc_median_pct": 5.0},
               "no_filterbank": {"r_err_mm": 20.0, "theta_err_deg": 30.0, "ttc_median_pct": 4.0}}
    plan = A.AblationPlan(load_profile("dart"), "tr", "te", "out", 2)
    s = A.summarise(results, plan)
    assert s["ratios_vs_full"]["no_filterbank"] == pytest.approx(
        {"r_err_mm": 2.0, "theta_err_deg": 1.5, "ttc_median_pct": 0.8})
    assert s["same_direction_as_paper"]["no_filterbank"] == {
        "r_err_mm": True, "theta_err_deg": True, "ttc_median_pct": False}
    assert s["paper_ratios"]["no_augmentation"]["ttc_median_pct"] == 30.0
    assert "| no_filterbank | 2.00× / 2× |" in A.format_summary({**s, "variants": {
        k: {**v, "n_readouts": 1} for k, v in results.items()}})


@pytest.mark.slow
def test_reduced_ablation_end_to_end(tmp_path, capsys):
    pytest.importorskip("torch", reason="torch is in the [train] extra")
    import train_util as U

    from edge_ttc.cli import main as cli

    out = tmp_path / "abl"
    args = ["ablate", "--profile", "dart", "--recordings", str(U.recordings("dart")),
            "--test", str(U.heldout_recordings("dart")), "--out", str(out), "--augment", "1",
            "--quick", "--set", "epochs=2", "--dataset-arg=--set",
            "--dataset-arg=readout_stride=3"]
    assert cli(args) == 0
    printed = capsys.readouterr().out
    assert "ratio vs full" in printed
    s = json.loads((out / "ablation.json").read_text())
    assert set(s["variants"]) == set(A.VARIANTS)
    assert set(s["ratios_vs_full"]) == {"no_filterbank", "no_augmentation"}
    for v in A.VARIANTS:
        rep = json.loads((out / v / "eval.json").read_text())
        assert rep["n_readouts"] == s["variants"][v]["n_readouts"] > 0
    nofb = json.loads((out / "no_filterbank" / "data" / "summary.json").read_text())
    assert nofb["profile"]["filterbank"]["representation"] == "bins477"
    noaug = json.loads((out / "no_augmentation" / "data" / "summary.json").read_text())
    full = json.loads((out / "full" / "data" / "summary.json").read_text())
    assert noaug["examples"]["train"] < full["examples"]["train"]
    # equal steps: fewer examples, more epochs; and no training-time symmetries
    logs = {v: json.loads((out / v / "model.metrics.json").read_text())
            for v in ("full", "no_augmentation")}
    assert logs["no_augmentation"]["train_config"]["epochs"] > logs["full"]["train_config"][
        "epochs"]
    assert logs["no_augmentation"]["train_config"]["symmetry"] == "none"
    # a second run reuses everything it finds
    assert cli(args) == 0
    assert "exists, kept" in capsys.readouterr().err
