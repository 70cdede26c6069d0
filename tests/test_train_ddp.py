"""Distributed data parallel on CPU (gloo): 2 processes under torchrun learn like 1 process.

Each rank takes half of the global batch from its own shards, so the two runs see the same
examples per epoch in other groupings: the loss curves are not equal, but they have the same
shape (both fall, epoch by epoch, to nearby values).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch", reason="torch is in the [train] extra")

import train_util as U

from edge_ttc.train.loop import side_paths


def _torchrun() -> list[str]:
    exe = Path(sys.executable).with_name("torchrun")
    if exe.is_file():
        return [str(exe)]
    found = shutil.which("torchrun")
    if not found:
        pytest.skip("torchrun is not installed next to this Python")
    return [found]


def _losses(ckpt: Path) -> list[float]:
    log = json.loads(side_paths(ckpt)["json"].read_text())
    return [e["train_loss"] for e in log["epochs"]], log


@pytest.mark.slow
def test_two_gloo_processes_give_the_loss_curve_of_one(tmp_path):
    data = U.dataset("dart")
    args = ["train", "--data", str(data), "--quick", "--set", "epochs=3", "--set",
            "max_minutes=0"]
    one, two = tmp_path / "one.pt", tmp_path / "two.pt"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-m", "edge_ttc.cli", *args, "--out", str(one)],
                   check=True, env=env, capture_output=True, timeout=600)
    done = subprocess.run([*_torchrun(), "--standalone", "--nproc_per_node", "2", "-m",
                           "edge_ttc.cli", *args, "--out", str(two)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    a, log_a = _losses(one)
    b, log_b = _losses(two)
    assert log_a["world_size"] == 1 and log_b["world_size"] == 2
    assert log_b["train_config"]["batch_size"] == log_a["train_config"]["batch_size"]
    # every epoch saw the whole training part once, in both runs
    assert log_b["epochs"][0]["train_examples"] >= log_a["epochs"][0]["train_examples"]
    for curve in (a, b):
        assert curve[-1] < 0.85 * curve[0], curve  # both learn
    for x, y in zip(a, b, strict=True):
        assert abs(x - y) / x < 0.15, (a, b)  # epoch by epoch, close
    assert (a[1] - a[0]) * (b[1] - b[0]) > 0 and (a[2] - a[1]) * (b[2] - b[1]) > 0, (a, b)
