"""Live sources: a RAW file still being written (--follow), EVT 2.1 on a stream, DV network
streams and cameras (dv-processing). The alerts of a live run equal the file replay's.

The live runs use one worker and a huge budget so that nothing is shed on a loaded test
machine: shedding is the live loop's right, and it would make the comparison meaningless.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from live_util import GrowingFile, free_port
from runtime_util import ALWAYS_ALERT, REPO, read_jsonl

from edge_ttc.events import read_events, write_events
from edge_ttc.runtime.live import FollowSource
from edge_ttc.runtime.sources import SourceError, StreamSource

SETS = [a for s in ALWAYS_ALERT for a in ("--set", s)]
LOSSLESS = ["--workers", "1", "--set", "latency.budget_us=10000000",
            "--set", "latency.rt_priority=0"]  # never SCHED_FIFO on a shared test machine
BUNDLED = REPO / "profiles" / "models" / "dart.onnx"


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    if BUNDLED.is_file():
        return BUNDLED
    import runtime_util

    return runtime_util.exported_model(tmp_path_factory, "dart")


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "edge_ttc.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO, **kw)


def _replay(recording: Path, model: Path, out: Path) -> list[dict]:
    p = _cli("run", "--source", str(recording), "--model", str(model), "--alerts", str(out),
             "--quiet", *SETS)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    alerts = read_jsonl(out)
    assert len(alerts) > 10
    return alerts


def _drain(src) -> np.ndarray:
    parts, t = [], src.t_next()
    while t is not None and not src.at_end:
        t += 1000
        parts.append(src.next_chunk(t).copy())
    return np.concatenate(parts)


# ---- units ---------------------------------------------------------------------------------


@pytest.mark.parametrize("endianness", ["little", "legacy"])
def test_stream_source_reads_evt21_in_either_word_order(dart_recording, tmp_path, endianness):
    ev = read_events(dart_recording / "events.raw")
    path = tmp_path / "e21.raw"
    write_events(path, ev, 640, 480, format="evt21")
    data = path.read_bytes()
    end = data.index(b"% end\n") + len(b"% end\n")
    head, body = data[:end], data[end:]
    if endianness == "legacy":  # OpenEB's older order: the two 32-bit halves swapped
        head = head.replace(b"% endianness little", b"% endianness legacy")
        body = np.frombuffer(body, "<u4").reshape(-1, 2)[:, ::-1].tobytes()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the writer: the stream in small odd pieces
        os.close(r)
        stream = head + body
        for i in range(0, len(stream), 999):
            os.write(w, stream[i:i + 999])
        os._exit(0)
    os.close(w)
    try:
        src = StreamSource(r, read_bytes=1000)
        assert src.format == "evt21"
        got = _drain(src)
    finally:
        os.close(r)
        os.waitpid(pid, 0)
    assert np.array_equal(got, ev)


def test_follow_source_waits_for_the_file_and_ends_when_idle(dart_recording, tmp_path):
    data = (dart_recording / "events.raw").read_bytes()
    path = tmp_path / "growing.raw"
    writer = GrowingFile(path, data, chunk=3001, delay_s=0.5)
    writer.start()
    src = FollowSource(path, idle_s=2.0)  # the file appears 0.5 s later
    got = _drain(src)
    writer.join(30)
    assert src.at_end and src.idle_end and src.describe()["kind"] == "follow"
    assert np.array_equal(got, read_events(dart_recording / "events.raw"))
    src.close()


def test_follow_source_refuses_a_file_that_never_appears(tmp_path):
    with pytest.raises(SourceError, match=r"waited 0\.2 s"):
        FollowSource(tmp_path / "never.raw", idle_s=0.2)


# ---- --follow end to end -------------------------------------------------------------------


def test_run_follow_on_a_growing_raw_file_equals_the_file_replay(dart_recording, model,
                                                                  tmp_path):
    ref = _replay(dart_recording, model, tmp_path / "ref.jsonl")
    path = tmp_path / "growing.raw"
    writer = GrowingFile(path, (dart_recording / "events.raw").read_bytes(), chunk=4096)
    writer.start()
    p = _cli("run", "--source", str(path), "--follow", "--idle-seconds", "10", "--model",
             str(model), "--alerts", str(tmp_path / "live.jsonl"), "--report",
             str(tmp_path / "rep" / "latency.json"), "--quiet", *LOSSLESS, *SETS)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    assert writer.done.is_set()
    rep = json.loads((tmp_path / "rep" / "latency.json").read_text())
    assert rep["mode"] == "live" and rep["end"] == "end of source"
    assert rep["source"]["kind"] == "follow" and rep["shed_readouts"] == 0
    assert read_jsonl(tmp_path / "live.jsonl") == ref


def test_run_follow_ends_on_sigint(dart_recording, model, tmp_path):
    path = tmp_path / "rec.raw"
    path.write_bytes((dart_recording / "events.raw").read_bytes())
    alerts = tmp_path / "a.jsonl"
    # SIGINT's default back on: a parent started in the background (nohup, `&`) ignores it,
    # and Python then never installs its ^C handler in the child.
    p = _cli("run", "--source", str(path), "--follow", "--idle-seconds", "600", "--model",
             str(model), "--alerts", str(alerts), "--quiet", *LOSSLESS, *SETS,
             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 300
        while not (alerts.is_file() and alerts.read_text().count("\n") > 10):
            assert p.poll() is None and time.monotonic() < deadline, p.stderr.read()
            time.sleep(0.1)
        time.sleep(0.5)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=300)  # well before the 600 s idle timeout
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err  # ^C ends the run with what it did, and says so
    assert "(live, interrupted)" in err


# ---- DV network streams and cameras (dv-processing, the [live] extra) ----------------------


@pytest.fixture(scope="module")
def dv():
    return pytest.importorskip("dv_processing", reason="the [live] extra (dv-processing)")


def _serve(port: int, raw: Path, stop_after: int = 0) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(REPO / "tests" / "live_util.py"), str(port),
                             str(raw), str(stop_after)], stdout=subprocess.PIPE, text=True,
                            cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})


def _wait_listening(server: subprocess.Popen) -> None:
    """Until the server listens (a probe connection would count as its client)."""
    line = server.stdout.readline()
    assert line.strip() == "listening", f"the DV server did not start: {line!r}"


def test_dv_network_stream_to_a_listener_equals_the_file_replay(dv, dart_recording, model,
                                                                tmp_path):
    from bridge_util import Pty

    ref = _replay(dart_recording, model, tmp_path / "ref.jsonl")
    port = free_port()
    server = _serve(port, dart_recording / "events.raw")
    pty = Pty(tmp_path / "ttyEDGE")
    lst = pty.start_listener("python", None, tmp_path / "frames.jsonl")
    try:
        _wait_listening(server)
        p = _cli("run", "--source", f"tcp://127.0.0.1:{port}", "--model", str(model),
                 "--serial", str(pty.link), "--alerts", str(tmp_path / "live.jsonl"),
                 "--report", str(tmp_path / "rep" / "latency.json"), "--idle-seconds", "10",
                 *LOSSLESS, *SETS)
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        server.wait(60)
        rep = json.loads((tmp_path / "rep" / "latency.json").read_text())
        lst.wait_lines(rep["serial"]["frames_written"])
        recs, counters = lst.stop()
    finally:
        for proc in (server,):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        pty.unplug()
    assert rep["source"]["kind"] == "dv-network" and rep["end"] == "end of source"
    assert rep["counters"]["source"]["end"] == "no events for 10 s"  # all of it, then idle
    live = read_jsonl(tmp_path / "live.jsonl")
    assert live == ref
    received = [r for r in recs if r["type"] == "ALERT"]
    assert [(r["tau_100us"], r["r_bin"], r["theta_bin"], r["flags"]) for r in received] == \
        [(a["tau_100us"], a["r_bin"], a["theta_bin"], a["flags"]) for a in ref]
    assert counters["seq_lost"] == 0 and counters["bad_crc"] == 0


def test_dv_stream_closed_mid_run_ends_cleanly(dv, dart_recording, model, tmp_path):
    """The server goes away (killed) while the run waits for more: the run ends at once, as
    at the end of a file, not after the 600 s idle rule."""
    port = free_port()
    n_all = len(read_events(dart_recording / "events.raw"))
    server = _serve(port, dart_recording / "events.raw", stop_after=n_all // 2)
    alerts = tmp_path / "a.jsonl"
    p = None
    try:
        _wait_listening(server)
        p = _cli("run", "--source", f"tcp://127.0.0.1:{port}", "--model", str(model),
                 "--alerts", str(alerts), "--idle-seconds", "600", "--quiet", *LOSSLESS,
                 *SETS)
        deadline = time.monotonic() + 300
        while not (alerts.is_file() and alerts.read_text().strip()):
            assert p.poll() is None and time.monotonic() < deadline, p.stderr.read()
            time.sleep(0.1)
        server.kill()
        _, err = p.communicate(timeout=300)
    finally:
        for proc in (server, p):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert p.returncode == 0, err
    assert "(live, end of source)" in err
    assert read_jsonl(alerts)  # what came before the server went away


def test_nothing_listening_and_no_camera_are_one_line_errors(dv, model):
    port = free_port()
    p = _cli("run", "--source", f"tcp://127.0.0.1:{port}", "--model", str(model), "--quiet")
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert f"tcp://127.0.0.1:{port}: cannot connect" in err
    if dv.io.camera.discover():
        pytest.skip("an iniVation camera is plugged in here: its absence cannot be shown")
    p = _cli("run", "--source", "inivation", "--model", str(model), "--quiet")
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "no iniVation camera found" in err
