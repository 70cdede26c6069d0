"""`simulate` stopped by a signal: what is complete is listed, a rerun finishes only its own set."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from sim_util import small_cfg

import edge_ttc.sim.recording as R
from edge_ttc.sim import simulate_set


def _stop_after(n: int):
    done: list[int] = []
    return (lambda d, total: done.append(d)), (lambda: len(done) >= n)


def test_a_stopped_set_lists_what_is_complete_and_a_rerun_finishes_it(tmp_path, monkeypatch):
    cfg = small_cfg("dart")
    progress, stop = _stop_after(1)
    part = simulate_set(cfg, 3, 5, tmp_path / "set", progress=progress, stop=stop)
    assert [e["index"] for e in part["recordings"]] == [0]
    index = json.loads((tmp_path / "set" / "index.json").read_text())
    assert index["complete"] is False and index["recordings"] == part["recordings"]
    made, real = [], R._one
    monkeypatch.setattr(R, "_one", lambda job: made.append(job[2]) or real(job))
    whole = simulate_set(cfg, 3, 5, tmp_path / "set")
    assert made == [1, 2] and "complete" not in whole
    assert whole == simulate_set(cfg, 3, 5, tmp_path / "fresh")


def test_a_rerun_resimulates_folders_another_set_overwrote(tmp_path, monkeypatch):
    """A run with another seed killed before it wrote its index leaves the old index naming
    folders that now hold its recordings: those are simulated again, not kept."""
    cfg = small_cfg("dart")
    first = simulate_set(cfg, 2, 5, tmp_path / "set")
    R._one((cfg.to_dict(), 6, 0, str(tmp_path / "set")))  # seed 6's recording 0, no index
    made, real = [], R._one
    monkeypatch.setattr(R, "_one", lambda job: made.append(job[2]) or real(job))
    again = simulate_set(cfg, 2, 5, tmp_path / "set")
    assert made == [0] and again == first
    meta = json.loads((tmp_path / "set" / "dart_00000" / "recording.json").read_text())
    assert meta["seed"] == first["recordings"][0]["seed"]


@pytest.mark.slow
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_simulate_with_workers_stops_on_a_signal_without_a_traceback(tmp_path, sig, code):
    out = tmp_path / "set"
    cmd = [sys.executable, "-m", "edge_ttc.cli", "simulate", "--object", "dart", "--count",
           "40", "--seed", "3", "--out", str(out), "--workers", "2", "--noise", "none",
           *(a for s in ("camera.width=320", "camera.height=240", "camera.fx=266.5",
                         "camera.fy=266.5") for a in ("--set", s))]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and not (out / "dart_00001" / "recording.json").exists():
        time.sleep(0.2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == code, err
    assert "Traceback" not in err and "interrupted" in err
    index = json.loads((out / "index.json").read_text())
    assert index["complete"] is False and 1 <= len(index["recordings"]) < 40
    for e in index["recordings"]:
        assert (out / e["name"] / "recording.json").is_file()
