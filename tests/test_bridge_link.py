"""SerialLink: configuration, the drop policy on a full port, thread-only ports, failing ports."""

from __future__ import annotations

import contextlib
import os
import random
import time

import pytest
import serial

from firmware_bridge import protocol as proto
from firmware_bridge.codec import FrameDecoder, ProtocolError
from firmware_bridge.errors import LinkConfigError
from firmware_bridge.link import LinkConfig, Sent, SerialLink


def _alert(i: int) -> proto.Alert:
    return proto.Alert(i, 1, 2, 3, 4, 5, 6, 0)


def _status(i: int) -> proto.Status:
    return proto.Status(i, 0, 0, 0, 0, 0, 0)


def _ident(msg: proto.Message) -> tuple[str, int]:
    return ("A", msg.tau_100us) if isinstance(msg, proto.Alert) else ("H", msg.uptime_ms)


def test_config_rejects_unknown_keys_and_bad_values():
    cfg = LinkConfig.from_mapping({"port": "/dev/ttyUSB0", "baud": 2_000_000})
    assert cfg.baud == 2_000_000 and cfg.queue_frames == 64
    with pytest.raises(LinkConfigError, match=r"unknown serial setting.*'bauds'"):
        LinkConfig.from_mapping({"port": "/dev/ttyUSB0", "bauds": 9600})
    with pytest.raises(LinkConfigError, match="need a 'port'"):
        LinkConfig.from_mapping({"baud": 9600})
    with pytest.raises(LinkConfigError, match="unknown"):
        cfg.with_overrides(queue=3)
    for bad in ({"baud": 0}, {"queue_frames": 0}, {"reconnect_min_s": 3.0},
                {"hello_interval_s": -1}, {"model_id": -1}):
        with pytest.raises(LinkConfigError):
            cfg.with_overrides(**bad)


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    yield master, os.ttyname(slave)
    os.close(slave)
    os.close(master)


def _drain_master(master: int, link: SerialLink, timeout: float = 10.0) -> bytes:
    """Read what the link wrote until its backlog is empty (this test is the other end)."""
    os.set_blocking(master, False)
    data = bytearray()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            chunk = os.read(master, 65536)
        except BlockingIOError:
            chunk = b""
        data += chunk
        if not chunk:
            st = link.stats
            if st.queued == 0 and link.flush(0.05):
                with contextlib.suppress(BlockingIOError):
                    data += os.read(master, 65536)
                return bytes(data)
    raise AssertionError("link did not drain")


def test_full_port_drops_oldest_heartbeats_first_then_oldest_alerts(pty_pair):
    master, path = pty_pair
    cap = 8
    link = SerialLink(LinkConfig(path, queue_frames=cap, hello_interval_s=0))
    assert link.start(wait_connected_s=5.0)
    assert link.flush(2.0)
    # Nobody reads the master: fill the pty until the link has to queue.
    n = 0
    while link.stats.queued == 0:
        link.send(_status(n))
        n += 1
        assert n < 200_000, "pty never filled"
    model = [("H", n - 1)]  # the frame that found the port full
    base = link.stats
    rng = random.Random(1)
    results = []
    for i in range(60):
        alert = rng.random() < 0.6
        msg = _alert(1000 + i) if alert else _status(1000 + i)
        results.append(link.send(msg))
        item = _ident(msg)
        if len(model) >= cap:
            hb = [k for k, (kind, _) in enumerate(model) if kind == "H"]
            if hb:
                del model[hb[0]]
            elif not alert:
                continue
            else:
                model.pop(0)
        model.append(item)
    st = link.stats
    assert Sent.WRITTEN not in results and st.queued == cap
    dropped_h = st.dropped_heartbeats - base.dropped_heartbeats
    dropped_a = st.dropped_alerts - base.dropped_alerts
    assert dropped_h > 0 and dropped_a > 0  # the pattern exercised both rules
    assert dropped_h + dropped_a == 60 + 1 - cap
    assert results.count(Sent.DROPPED) <= dropped_h
    assert all(dt < 0.05e9 for dt in (st.send_ns_max,))  # a full port never held send() up
    # Let the port drain: exactly the model's survivors come out, in order, after the rest.
    out = FrameDecoder().feed(_drain_master(master, link))
    link.close()
    assert [_ident(m) for m in out[-cap:]] == model
    seqs = [m.seq for m in out]
    assert seqs == list(range(len(seqs)))  # written frames are numbered without gaps
    assert link.stats.frames_written == len(out)


def test_thread_only_port_from_a_url():
    ser = serial.serial_for_url("loop://", timeout=0.5)
    # The burst is larger than the default backlog and the writer thread may not run until
    # it ends (GIL), so give it room: dropping is tested above.
    link = SerialLink(LinkConfig("loop://", hello_interval_s=0, queue_frames=256),
                      opener=lambda cfg: ser)
    assert link.start(wait_connected_s=5.0)
    results = [link.send(_alert(i)) for i in range(100)]
    assert set(results) == {Sent.QUEUED}  # send() never writes a non-fd port itself
    assert link.flush(5.0)
    out = FrameDecoder().feed(ser.read(ser.in_waiting))
    link.close()
    assert isinstance(out[0], proto.Hello) and out[0].matches_schema
    assert [m.tau_100us for m in out[1:]] == list(range(100))
    assert [m.seq for m in out] == list(range(101))
    assert link.stats.dropped == 0


def test_periodic_hello_and_status_from_the_link():
    ser = serial.serial_for_url("loop://", timeout=0.5)
    link = SerialLink(LinkConfig("loop://", hello_interval_s=0.05, model_id=42),
                      opener=lambda cfg: ser)
    link.start(wait_connected_s=5.0)
    time.sleep(0.4)
    link.send(link.status(deadline_misses=3, dropped_events=7, last_step_us=900))
    assert link.flush(5.0)
    out = FrameDecoder().feed(ser.read(ser.in_waiting))
    link.close()
    hellos = [m for m in out if isinstance(m, proto.Hello)]
    assert len(hellos) >= 3 and {h.model_id for h in hellos} == {42}
    assert len({h.session for h in hellos}) == 1
    (status,) = [m for m in out if isinstance(m, proto.Status)]
    assert (status.deadline_misses, status.dropped_events, status.last_step_us,
            status.model_id) == (3, 7, 900, 42)
    # frames_sent is read when the STATUS is built; a periodic HELLO may slip in before it.
    assert out.index(status) - 1 <= status.frames_sent <= out.index(status)
    assert status.uptime_ms >= 400


class _FlakyPort:
    """A port that fails every write, like a USB adapter mid-unplug."""

    def __init__(self) -> None:
        self.writes = 0

    def write(self, data: bytes) -> int:
        self.writes += 1
        raise serial.SerialException("write failed: [Errno 5] Input/output error")

    def close(self) -> None:
        pass


def test_no_port_error_reaches_the_caller_and_reopens_back_off():
    opened = []

    def opener(cfg):
        opened.append(time.monotonic())
        if len(opened) % 2:
            return _FlakyPort()
        raise serial.SerialException(2, "could not open port: No such file or directory")

    link = SerialLink(LinkConfig("/dev/ttyEDGE", hello_interval_s=0, reconnect_min_s=0.02,
                                 reconnect_max_s=0.16, queue_frames=16), opener=opener)
    link.start()
    t_end = time.monotonic() + 1.0
    results = []
    while time.monotonic() < t_end:
        results.append(link.send(_alert(len(results) % 60000)))
        time.sleep(0.001)
    st = link.stats
    link.close()
    assert st.write_errors >= 2 and st.connect_failures >= 2
    assert st.queued <= 16 and st.dropped_alerts > 0
    gaps = [b - a for a, b in zip(opened[1::2], opened[2::2], strict=False)]
    assert len(opened) < 40, "reconnects must back off, not spin"
    assert max(gaps) > 0.05
    with pytest.raises(ProtocolError):  # a bad message is the only thing send() raises
        link.send(proto.Alert(-1, 0, 0, 0, 0, 0, 0))


def test_port_missing_at_start_then_appearing(tmp_path):
    link_path = tmp_path / "ttyEDGE"
    link = SerialLink(LinkConfig(str(link_path), hello_interval_s=0, reconnect_min_s=0.02,
                                 reconnect_max_s=0.05))
    assert not link.start(wait_connected_s=0.1)
    assert [link.send(_alert(i)) for i in range(5)] == [Sent.QUEUED] * 5
    master, slave = os.openpty()
    try:
        os.symlink(os.ttyname(slave), link_path)
        assert link.start(wait_connected_s=5.0)
        out = FrameDecoder().feed(_drain_master(master, link))
        assert isinstance(out[0], proto.Hello)
        assert [m.tau_100us for m in out[1:]] == [0, 1, 2, 3, 4]
        assert link.stats.connect_failures >= 1
    finally:
        link.close()
        os.close(slave)
        os.close(master)


def test_frames_left_at_close_are_counted_as_dropped():
    link = SerialLink(LinkConfig("/nonexistent/ttyEDGE", hello_interval_s=0, queue_frames=8,
                                 reconnect_min_s=0.01, reconnect_max_s=0.02))
    link.start()
    for i in range(5):
        link.send(_alert(i))
    link.send(_status(0))
    link.close()
    st = link.stats
    assert (st.dropped_alerts, st.dropped_heartbeats, st.queued) == (5, 1, 0)


def test_write_holding_gil_behaves_as_os_write():
    """The loop's direct write: same bytes, same count, BlockingIOError on a full
    non-blocking pipe, OSError (EBADF) on a closed descriptor, like os.write."""
    import errno
    import fcntl

    from firmware_bridge.link import write_holding_gil

    r, w = os.pipe()
    try:
        assert write_holding_gil(w, b"\x00ab\x00c") == 5
        assert os.read(r, 16) == b"\x00ab\x00c"
        fcntl.fcntl(w, fcntl.F_SETFL, fcntl.fcntl(w, fcntl.F_GETFL) | os.O_NONBLOCK)
        with pytest.raises(BlockingIOError):
            while True:
                write_holding_gil(w, bytes(4096))
    finally:
        os.close(r)
        os.close(w)
    with pytest.raises(OSError) as exc:
        write_holding_gil(w, b"x")
    assert exc.value.errno == errno.EBADF
