"""A simulated rig session goes through the normal commands unchanged: assembled recordings ->
`edge-ttc dataset` -> `edge-ttc train` -> `edge-ttc eval` (slow: it trains, briefly)."""

from __future__ import annotations

import json
import shutil
import warnings

import pytest
from rig_util import FAST

from edge_ttc.cli import COMMANDS, main
from edge_ttc.rig.errors import RigWarning


@pytest.mark.slow
def test_assembled_session_builds_a_dataset_trains_and_evaluates(tmp_path):
    missing = [c for c in ("dataset", "train", "eval") if c not in COMMANDS]
    if missing:
        pytest.skip(f"edge-ttc {', '.join(missing)} not registered yet")
    pytest.importorskip("torch")
    pytest.importorskip("cv2")
    from edge_ttc.rig.session import assemble_session
    from edge_ttc.rig.simrig import RigSimConfig, simulate_session

    sess, rec, data = tmp_path / "session", tmp_path / "recordings", tmp_path / "data"
    simulate_session(RigSimConfig(object="ball", shots=4, seed=21, **FAST), sess)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RigWarning)
        report = assemble_session(sess / "session.json", rec)
    assert len(report["shots"]) == 4 and not report["failed"]
    assert main(["dataset", "--profile", "ball", "--recordings", str(rec), "--out", str(data),
                 "--augment", "1", "--seed", "0", "--set", "readout_stride=8"]) == 0
    summary = json.loads((data / "summary.json").read_text())
    assert len(summary["splits"]["train"]) == 3 and len(summary["splits"]["test"]) == 1
    assert summary["examples"]["train"] > 0 and summary["examples"]["test"] > 0
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "ball.pt"), "--quick",
                 "--epochs", "1"]) == 0
    test_dir = tmp_path / "test"
    test_dir.mkdir()
    for name in summary["splits"]["test"]:
        shutil.copytree(rec / name, test_dir / name)
    assert main(["eval", "--model", str(tmp_path / "ball.pt"), "--recordings", str(test_dir),
                 "--report", str(tmp_path / "eval.json"), "--quiet"]) == 0
    ev = json.loads((tmp_path / "eval.json").read_text())
    assert ev["n_recordings"] == 1 and ev["n_readouts"] > 0
    assert ev["training_dataset_hash"]  # the checkpoint knows the dataset it came from
