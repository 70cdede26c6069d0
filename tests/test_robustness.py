"""The robustness matrix: its levels are valid simulator settings inside the randomised ranges,
each level is scored against the nominal set of the same flights, sets are reused, and the
command writes its report, table and figure."""

from __future__ import annotations

import json

import pytest
from runtime_util import edge_ttc as cli

from edge_ttc.sim.config import SimConfig, apply_overrides
from edge_ttc.train import robustness as R


@pytest.mark.parametrize("obj", ["dart", "ball"])
def test_every_level_is_a_valid_setting_that_moves_its_factor(obj):
    nominal = SimConfig(object=obj).to_dict()
    for f in R.factors(obj):
        assert f.levels, f.name
        for lv in f.levels:
            cfg = apply_overrides(SimConfig(object=obj), lv.overrides).to_dict()
            assert cfg != nominal, (f.name, lv.label)
            assert not cfg["randomise"]["enabled"]


def test_the_matrix_scores_each_level_against_the_same_flights(tmp_path, dart_model):
    report = R.robustness(dart_model, "dart", tmp_path, count=1, factor_names=["tilt"])
    nominal, (row,) = report["nominal"], report["factors"]
    assert row["name"] == "tilt" and len(row["levels"]) == 1
    lv = row["levels"][0]
    for k in R.METRICS:
        if nominal[k] > 0:
            assert lv["ratio"][k] == pytest.approx(lv[k] / nominal[k])
        else:  # an error of nothing: any error at the level is infinitely worse
            assert lv["ratio"][k] == (float("inf") if lv[k] > 0 else 1.0)
    assert {(f["factor"], f["level"]) for f in report["fails"]} == (
        {("tilt", lv["label"])} if max(lv["ratio"].values()) > R.LIMIT else set())
    idx = json.loads((tmp_path / "sets" / "nominal" / "index.json").read_text())
    assert idx["count"] == 1 and idx["seed"] == report["seed"]
    first = (tmp_path / "sets" / "nominal" / "dart_00000" / "events.raw").stat().st_mtime_ns
    again = R.robustness(dart_model, "dart", tmp_path, count=1, factor_names=["tilt"])
    assert again["nominal"] == nominal  # the kept sets, scored again
    assert (tmp_path / "sets" / "nominal" / "dart_00000" / "events.raw").stat(
        ).st_mtime_ns == first
    with pytest.raises(Exception, match="unknown factor"):
        R.robustness(dart_model, "dart", tmp_path, count=1, factor_names=["tilted"])


def test_the_command_writes_report_table_and_figure(tmp_path, dart_model):
    res = cli("robustness", "--profile", "dart", "--model", str(dart_model), "--out",
              str(tmp_path), "--count", "1", "--factors", "tilt")
    assert res.returncode == 0, res.stderr
    assert "| tilt |" in res.stdout
    for name in ("robustness.json", "robustness.md", "robustness.png"):
        assert (tmp_path / name).stat().st_size > 0
    bad = cli("robustness", "--profile", "dart", "--out", str(tmp_path), "--count", "0")
    assert bad.returncode == 2 and "count" in bad.stderr and "Traceback" not in bad.stderr
