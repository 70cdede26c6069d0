"""MAVLink out (`edge-ttc run --mavlink URL`): COLLISION per ALERT, HEARTBEAT at 1 Hz.

The receiving end is pymavlink's own parser, and every frame's checksum is also recomputed
here from the MAVLink 2 definition (X.25 over the frame plus the message's CRC_EXTRA), so a
wrong CRC_EXTRA on either side would fail.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from runtime_util import ALWAYS_ALERT, REPO, read_jsonl

from edge_ttc.errors import ConfigError
from edge_ttc.profiles import MavlinkConfig
from firmware_bridge.protocol import Alert

mavlink2 = pytest.importorskip("pymavlink.dialects.v20.common",
                               reason="MAVLink out needs the [mavlink] extra (pymavlink)")
from edge_ttc.runtime import mavlink as M  # noqa: E402 - after the skip

SETS = [a for s in ALWAYS_ALERT for a in ("--set", s)]
CRC_EXTRA = {0: 50, 247: 81}  # HEARTBEAT, COLLISION (message_definitions/v1.0/common.xml)
BUNDLED = REPO / "profiles" / "models" / "dart.onnx"


def x25(data: bytes) -> int:
    """CRC-16/MCRF4XX as MAVLink defines it, byte by byte."""
    crc = 0xFFFF
    for b in data:
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def split_frames(buf: bytes) -> tuple[list[bytes], int]:
    """MAVLink 2 frames in a byte stream (unsigned), and the bytes outside any frame."""
    out, junk, i = [], 0, 0
    while i < len(buf):
        if buf[i] != 0xFD:
            junk += 1
            i += 1
            continue
        end = i + 12 + buf[i + 1]
        if end > len(buf):
            junk += len(buf) - i
            break
        out.append(buf[i:end])
        i = end
    return out, junk


def check_crc(frame: bytes) -> int:
    """The frame's message id, after checking its checksum with the known CRC_EXTRA."""
    assert frame[0] == 0xFD and frame[2] == 0  # MAVLink 2, unsigned
    n = frame[1]
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    want = x25(frame[1:10 + n] + bytes([CRC_EXTRA[msgid]]))
    assert frame[10 + n] | frame[11 + n] << 8 == want
    return msgid


def decode(frames: list[bytes]) -> list:
    """pymavlink's parser on the same bytes (it checks the CRC with its own CRC_EXTRA)."""
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    msgs = []
    for f in frames:
        msgs.extend(mav.parse_buffer(f) or [])
    assert not [m for m in msgs if m.get_type() == "BAD_DATA"]
    return msgs


class UdpReceiver:
    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.datagrams: list[tuple[float, bytes]] = []
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            self.datagrams.append((time.monotonic(), data))

    def wait(self, pred, timeout=60.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred(self.datagrams):
                return True
            time.sleep(0.02)
        return False

    def stop(self):
        self._stop = True
        self.thread.join(2)
        self.sock.close()


def _alert(tau_100us=123, flags=0, x=300, y=-400):
    return Alert(tau_100us, 1, 2, 200, 100, x, y, flags)


# ---- units ---------------------------------------------------------------------------------


def test_urls():
    assert M.parse_url("udpout:127.0.0.1:14550", 57600) == M.Target("udp", "127.0.0.1", 14550)
    assert M.parse_url("/dev/ttyUSB0,921600", 57600) == M.Target("serial", "/dev/ttyUSB0",
                                                                 921600)
    assert M.parse_url("/dev/ttyAMA0", 57600).number == 57600
    for bad in ("udpout:127.0.0.1", "udpout::14550", "udpin:0.0.0.0:14550", "tcp:x:5760",
                "/dev/ttyUSB0,fast", ",57600"):
        with pytest.raises(ConfigError, match="--mavlink"):
            M.parse_url(bad, 57600)


def test_field_mapping():
    f = M.collision_fields(_alert(150, 0, 300, -400), "hover", 7)
    assert f["time_to_minimum_delta"] == pytest.approx(0.015)
    assert f["horizontal_minimum_delta"] == pytest.approx(0.5)
    assert (f["threat_level"], f["action"], f["id"], f["src"]) == (1, 6, 7, 1)
    assert M.collision_fields(_alert(flags=1), "report", 1)["threat_level"] == 2  # IMMINENT
    lost = M.collision_fields(_alert(flags=2 | 4), "report", 1)
    assert lost["threat_level"] == 0 and lost["action"] == 1
    assert math.isinf(M.collision_fields(_alert(0xFFFF), "none", 1)["time_to_minimum_delta"])
    with pytest.raises(ConfigError, match="action"):
        MavlinkConfig(action="flee")


def test_heartbeat_at_one_hz_and_collisions_over_udp():
    rx = UdpReceiver()
    link = M.MavlinkLink(M.Target("udp", "127.0.0.1", rx.port), MavlinkConfig()).start()
    try:
        for k in range(50):
            link.send_alert(_alert(100 + k, 2 if k == 24 else 0))
        assert rx.wait(lambda d: sum(x[1][7] == 0 for x in d) >= 3, timeout=30)
    finally:
        link.close()
        rx.stop()
    frames = [d for _, d in rx.datagrams]
    ids = [check_crc(f) for f in frames]
    msgs = decode(frames)
    col = [m for m in msgs if m.get_type() == "COLLISION"]
    beats = [t for (t, d), i in zip(rx.datagrams, ids, strict=True) if i == 0]
    assert [round(m.time_to_minimum_delta * 1e4) for m in col] == list(range(100, 150))
    assert {m.id for m in col[:25]} == {1} and {m.id for m in col[25:]} == {2}  # per episode
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 196 for m in msgs)
    seqs = [m.get_seq() for m in msgs]
    assert seqs == [k % 256 for k in range(len(msgs))]  # stamped when written: no gaps
    hb = next(m for m in msgs if m.get_type() == "HEARTBEAT")
    assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER and hb.mavlink_version == 3
    assert beats[2] - beats[0] >= 1.9  # 1 Hz (a loaded machine can only make it slower)
    s = link.stats()
    assert s["collisions_written"] == 50 and s["dropped"] == 0


def test_send_never_blocks_on_a_stalled_port_and_drops_heartbeats_first():
    """A pty nobody reads fills up: send_alert() returns every time, the backlog stays
    bounded, heartbeats go before collisions, and every drop is counted."""
    master, slave = os.openpty()
    path = os.ttyname(slave)
    cfg = MavlinkConfig(queue_frames=8, heartbeat_hz=50.0)
    link = M.MavlinkLink(M.Target("serial", path, 115200), cfg).start()
    try:
        for k in range(20000):
            link.send_alert(_alert(k % 60000))
        time.sleep(0.2)  # the writer thread adds heartbeats to a full backlog
        s = link.stats()
    finally:
        link.close()
        os.close(master)
        os.close(slave)
    assert s["queue_high_water"] <= 8 and s["dropped_collisions"] > 0
    assert s["dropped_heartbeats"] >= 1 and s["collisions_written"] > 0
    assert s["collisions_written"] + s["dropped_collisions"] + s["queued"] <= 20000


def test_absent_serial_device_is_retried_not_fatal(tmp_path):
    link = M.MavlinkLink(M.Target("serial", str(tmp_path / "ttyNONE"), 57600),
                         MavlinkConfig(reconnect_max_s=0.05)).start(wait_connected_s=0.3)
    try:
        link.send_alert(_alert())
        s = link.stats()
    finally:
        link.close()
    assert not s["connected"] and s["connect_failures"] >= 1 and "ttyNONE" in s["last_error"]
    assert s["queued"] == 1 and link.stats()["dropped_collisions"] == 1  # dropped at close


# ---- end to end ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    """The bundled dart model, or a small exported one where the tree has none."""
    if BUNDLED.is_file():
        return BUNDLED
    import runtime_util

    return runtime_util.exported_model(tmp_path_factory, "dart")


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "edge_ttc.cli", "run", *args],
                          capture_output=True, text=True, timeout=600, cwd=REPO)


def _check_against_alerts(msgs: list, alerts: list[dict]) -> None:
    col = [m for m in msgs if m.get_type() == "COLLISION"]
    assert len(col) == len(alerts) > 10
    for m, a in zip(col, alerts, strict=True):
        assert round(m.time_to_minimum_delta * 1e4) == a["tau_100us"]
        hyp = math.hypot(round(a["impact_x_mm"]), round(a["impact_y_mm"])) / 1000
        assert m.horizontal_minimum_delta == pytest.approx(hyp, abs=2e-3)
        assert m.threat_level == (0 if a["flags"] & 2 else 2 if a["flags"] & 1 else 1)
        assert m.action == 1  # the profile's default, "report"
    assert any(m.get_type() == "HEARTBEAT" for m in msgs)


def test_run_sends_collisions_over_udp(dart_recording, model, tmp_path):
    rx = UdpReceiver()
    try:
        res = _run(["--source", str(dart_recording), "--model", str(model), "--mavlink",
                    f"udpout:127.0.0.1:{rx.port}", "--alerts", str(tmp_path / "a.jsonl"),
                    "--report", str(tmp_path / "rep" / "latency.json"), "--quiet", *SETS])
        assert res.returncode == 0, res.stderr
        alerts = read_jsonl(tmp_path / "a.jsonl")
        assert rx.wait(lambda d: sum(x[1][7] == 247 for x in d) >= len(alerts), timeout=10)
    finally:
        rx.stop()
    frames = [d for _, d in rx.datagrams]
    for f in frames:
        check_crc(f)
    _check_against_alerts(decode(frames), alerts)
    import json

    rep = json.loads((tmp_path / "rep" / "latency.json").read_text())
    assert rep["mavlink"]["collisions_written"] == len(alerts)
    assert rep["mavlink"]["dropped"] == 0


def test_run_sends_collisions_over_a_pty(dart_recording, model, tmp_path):
    master, slave = os.openpty()
    path = os.ttyname(slave)
    got = bytearray()
    stop = threading.Event()

    def reader():
        import select

        while not stop.is_set():
            r, _, _ = select.select([master], [], [], 0.05)
            if r:
                try:
                    got.extend(os.read(master, 65536))
                except OSError:
                    return

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    try:
        res = _run(["--source", str(dart_recording), "--model", str(model), "--mavlink",
                    f"{path},115200", "--alerts", str(tmp_path / "a.jsonl"), "--quiet", *SETS])
        assert res.returncode == 0, res.stderr
        time.sleep(0.3)
    finally:
        stop.set()
        th.join(2)
        os.close(master)
        os.close(slave)
    frames, junk = split_frames(bytes(got))
    assert junk == 0
    for f in frames:
        check_crc(f)
    _check_against_alerts(decode(frames), read_jsonl(tmp_path / "a.jsonl"))


def test_bad_mavlink_url_is_one_line_exit_2(dart_recording, model):
    res = _run(["--source", str(dart_recording), "--model", str(model), "--mavlink",
                "tcp:1.2.3.4:5760"])
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "--mavlink 'tcp:1.2.3.4:5760'" in res.stderr and len(res.stderr.splitlines()) == 1
