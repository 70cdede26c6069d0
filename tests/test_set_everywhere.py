"""``--set SECTION.KEY=VALUE`` is one syntax: simulate, dataset, train, run and profile each take
a setting spelled that way (and it takes effect), and each refuses a badly typed value and an
unknown key with the same one-line message and exit status 2, before doing any work."""

from __future__ import annotations

import json

import pytest
import train_util as U

from edge_ttc.cli import main

# Per command: a valid setting (it must show in what the command writes) and an integer key to
# give a non-integer.
SMALL_SIM = ("camera.width=320", "camera.height=240", "camera.fx=266.5", "camera.fy=266.5")


def _sets(*items: str) -> list[str]:
    return [a for item in items for a in ("--set", item)]


def _refused(capsys, argv: list[str], message: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err, err


def _refuses_bad_values(capsys, argv: list[str], int_key: str) -> None:
    _refused(capsys, [*argv, *_sets(f"{int_key}=1.5")], f"--set {int_key}=1.5: expected an "
                                                          "integer")
    _refused(capsys, [*argv, *_sets("nosuch.key=1")], "--set nosuch.key: unknown key")
    _refused(capsys, [*argv, *_sets("nosuch.key")], "expected SECTION.KEY=VALUE")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("set_everywhere") / "data"
    argv = ["dataset", "--profile", "dart", "--recordings", str(U.recordings()), "--out",
            str(out), "--augment", "0", "--seed", "1"]
    assert main([*argv, *_sets("dataset.readout_stride=4", "dataset.density=false")]) == 0
    return argv, out


def test_simulate(tmp_path, capsys):
    argv = ["simulate", "--object", "dart", "--count", "1", "--seed", "2", "--noise", "none",
            "--out", str(tmp_path / "sims"), *_sets(*SMALL_SIM)]
    _refuses_bad_values(capsys, argv, "camera.width")
    _refused(capsys, [*argv, *_sets("dvs.random_initial_ref=yes")], "expected true or false")
    assert main([*argv, *_sets("dvs.threshold_on=0.3", "dvs.random_initial_ref=false")]) == 0
    meta = json.loads((tmp_path / "sims" / "dart_00000" / "recording.json").read_text())
    assert meta["config"]["dvs"]["threshold_on"] == 0.3
    assert meta["config"]["dvs"]["random_initial_ref"] is False


def test_dataset(dataset, capsys):
    argv, out = dataset
    config = json.loads((out / "summary.json").read_text())["config"]
    assert config["readout_stride"] == 4 and config["density"] is False
    _refuses_bad_values(capsys, argv, "dataset.readout_stride")
    _refused(capsys, [*argv, *_sets("dataset.density=no")], "expected true or false")


def test_train(dataset, tmp_path, capsys):
    _, data = dataset
    argv = ["train", "--data", str(data), "--out", str(tmp_path / "m.pt"), "--quick"]
    _refuses_bad_values(capsys, argv, "train.epochs")
    assert main([*argv, *_sets("train.epochs=1", "train.max_minutes=0.5",
                               "model.hidden=24")]) == 0
    log = json.loads((tmp_path / "m.metrics.json").read_text())
    assert log["train_config"]["epochs"] == 1 and log["train_config"]["max_minutes"] == 0.5
    assert log["train_config"]["model"]["hidden"] == 24 and len(log["epochs"]) == 1


@pytest.mark.parametrize("command", ["run", "profile"])
def test_run_and_profile(command, dart_recording, tmp_path, capsys):
    out = tmp_path / "report"
    argv = [command, "--source", str(dart_recording), "--profile", "dart"]
    argv += ["--quiet", "--report", str(out / "report.json")] if command == "run" else [
        "--out", str(out), "--serial", "none"]
    _refuses_bad_values(capsys, argv, "latency.budget_us")
    _refused(capsys, [*argv, *_sets("readout_period_us=2000")],
             "--set readout_period_us: name the section: filterbank.readout_period_us")
    assert main([*argv, *_sets("latency.budget_us=2500")]) == 0
    report = json.loads((out / "latency.json").read_text())
    assert report["budget_ms"] == 2.5
