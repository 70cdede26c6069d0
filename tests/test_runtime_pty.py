"""End to end on a real tty: a simulated dart -> `edge-ttc run --serial <pty>` -> listeners.

The listeners (the C one from firmware_bridge/c and `edge-ttc listen`) read the pty's master
end in their own processes, like the robot's controller on the other end of a USB adapter.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import runtime_util as RU
from bridge_util import Pty
from runtime_util import ALWAYS_ALERT, REPO, read_jsonl

from edge_ttc.events import write_events
from edge_ttc.runtime.sources import FileSource
from firmware_bridge import protocol as proto

SETS = [a for s in ALWAYS_ALERT for a in ("--set", s)]
pytestmark = pytest.mark.usefixtures("no_leftover_listeners")












def _run(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "edge_ttc.cli", "run", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)


def _body(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k not in ("seq", "t_us")}


def _check_alerts(received: list[dict], sent: list[dict]) -> None:
    """ALERT frames == the --alerts records, in order (wire units)."""
    assert len(received) == len(sent) > 10
    for got, want in zip(received, sent, strict=True):
        assert got["tau_100us"] == want["tau_100us"]
        assert (got["r_bin"], got["theta_bin"], got["flags"]) == \
            (want["r_bin"], want["theta_bin"], want["flags"])
        assert abs(got["r_conf"] - want["r_conf"] * 255) <= 0.51
        assert abs(got["theta_conf"] - want["theta_conf"] * 255) <= 0.51
        assert abs(got["impact_x_mm"] - want["impact_x_mm"]) <= 0.51


def test_run_to_listener_over_a_pty(kind, c_listener, dart_recording, dart_model, tmp_path):
    pty = Pty(tmp_path / "ttyEDGE")
    lst = pty.start_listener(kind, c_listener, tmp_path / "frames.jsonl")
    proc = _run("--source", str(dart_recording), "--model", str(dart_model), "--serial",
                str(pty.link), "--alerts", str(tmp_path / "alerts.jsonl"), "--report",
                str(tmp_path / "rep" / "latency.json"), "--set", "serial.status_hz=500", *SETS)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    sent = read_jsonl(tmp_path / "alerts.jsonl")
    rep = json.loads((tmp_path / "rep" / "latency.json").read_text())
    link = rep["serial"]
    n_frames = link["frames_written"]
    lst.wait_lines(n_frames)
    recs, counters = lst.stop()
    pty.unplug()
    assert out == ""  # with --serial the alerts go to the port (and --alerts), not stdout
    assert recs[0]["type"] == "HELLO" and recs[0]["schema_hash"] == proto.SCHEMA_HASH
    assert recs[0]["model_id"] != 0
    alerts = [r for r in recs if r["type"] == "ALERT"]
    statuses = [r for r in recs if r["type"] == "STATUS"]
    _check_alerts(alerts, sent)
    assert len(statuses) >= 1 and statuses[-1]["frames_sent"] <= n_frames
    assert [r["seq"] for r in recs] == list(range(len(recs)))  # nothing lost
    assert counters["frames"] == len(recs) == n_frames and counters["seq_lost"] == 0
    errors = {k: v for k, v in counters.items() if k not in ("type", "bytes", "frames")}
    assert not any(errors.values()), errors  # nothing malformed
    assert link["dropped"] == 0 and counters["bytes"] == link["bytes_written"]
    assert rep["alerts"] == len(sent)


def _long_recording(dart_recording: Path, out: Path, laps: int) -> Path:
    src = FileSource(dart_recording, repeat=laps, align_us=1000)
    parts, t = [], src.t_next()
    while not src.at_end:
        t += 10_000
        while True:
            parts.append(src.next_chunk(t).copy())
            if src.caught_up or src.at_end:
                break
    write_events(out, np.concatenate(parts), 640, 480, format="evt3")
    return out


def test_serial_device_vanishes_mid_run_and_comes_back(kind, c_listener, dart_recording,
                                                       dart_model, tmp_path):
    """Unplug the port during a paced run: the loop goes on, the link reconnects when the
    device returns, and the alerts after that arrive."""
    rec = _long_recording(dart_recording, tmp_path / "long.raw", laps=50)  # 2.5 s
    path = tmp_path / "ttyEDGE"
    pty1 = Pty(path)
    lst1 = pty1.start_listener(kind, c_listener, tmp_path / "f1.jsonl")
    proc = _run("--source", str(rec), "--model", str(dart_model), "--realtime", "--serial",
                str(path), "--alerts", str(tmp_path / "alerts.jsonl"), "--report",
                str(tmp_path / "rep" / "latency.json"), "--set", "serial.reconnect_min_s=0.02",
                "--set", "serial.reconnect_max_s=0.1", *SETS)
    try:
        lst1.wait_lines(10, timeout=60)  # HELLO and alerts are flowing
        pty1.unplug()
        recs1, _ = lst1.stop()  # the device is gone: its master end closes
        time.sleep(0.3)
        pty2 = Pty(path)
        lst2 = pty2.start_listener(kind, c_listener, tmp_path / "f2.jsonl")
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
        lst2.wait_lines(2, timeout=30)
        recs2, counters2 = lst2.stop()
        pty2.unplug()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rep = json.loads((tmp_path / "rep" / "latency.json").read_text())
    link = rep["serial"]
    assert rep["end"] == "end of source" and rep["steps"] > 2000  # the loop went on
    assert link["connects"] == 2 and link["write_errors"] >= 1
    assert recs1[0]["type"] == "HELLO" and recs1[0]["reconnects"] == 0
    assert recs2[0]["type"] == "HELLO" and recs2[0]["reconnects"] == 1
    assert recs2[0]["session"] == recs1[0]["session"]
    after = [r for r in recs2 if r["type"] == "ALERT"]
    assert len(after) > 20  # alerts after reconnection arrive
    sent = read_jsonl(tmp_path / "alerts.jsonl")
    last = {(a["tau_100us"], a["r_bin"], a["theta_bin"], a["flags"]) for a in sent[-200:]}
    assert {(a["tau_100us"], a["r_bin"], a["theta_bin"], a["flags"]) for a in after[-20:]} \
        <= last
    assert counters2["seq_lost"] == 0 and counters2["bad_crc"] == 0


def test_demo_end_to_end(dart_model):
    """`edge-ttc demo`: a simulated shot, frames to a receiver process over a pty, the truth
    and the latency summary. (With the bundled model it needs no --model.)"""
    res = RU.edge_ttc("demo", "--model", str(dart_model), *SETS, timeout=600)
    assert res.returncode == 0, res.stderr
    out = res.stdout
    n_alerts = out.count("robot: ALERT")
    assert "truth: a dart at" in out and "robot: HELLO  schema ok" in out
    # Paced: on a slowed VM the loop sheds stale readouts by design (one CI run got 5 ALERTs
    # where a calm one gets dozens), so the count is checked against the sender's, not a floor.
    assert n_alerts >= 1 and "alerts (sender's record) against the truth" in out
    assert f"'ALERT': {n_alerts}" in out and "0 malformed, 0 lost" in out
    assert "latency (ms, p50/p99)" in out


def test_demo_without_a_model_says_what_is_missing():
    res = RU.edge_ttc("demo", "--set", "model.file=models/absent.onnx")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "models/absent.onnx" in res.stderr and "--model" in res.stderr


def test_demo_with_the_bundled_model():
    """The README's first command, as is."""
    if not (REPO / "profiles" / "models" / "dart.onnx").is_file():
        pytest.skip("no bundled dart model (profiles/models/dart.onnx) in this tree")
    res = RU.edge_ttc("demo", timeout=600)
    assert res.returncode == 0, res.stderr
    assert "profiles/models/dart.onnx" in res.stdout and "robot: HELLO  schema ok" in res.stdout
    assert "0 malformed, 0 lost" in res.stdout and "latency (ms, p50/p99)" in res.stdout
