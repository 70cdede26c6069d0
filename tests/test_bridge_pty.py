"""A real tty end to end: the link writes a pty, listeners in their own processes read it.

The link opens the pty's slave by path through a symlink, as it would open
/dev/serial/by-id/... for a USB adapter; the listener reads the master end. "Unplugging" is
closing the master and removing the symlink; "plugging back in" is a new pty behind the same
symlink. Listeners run in their own processes: a reader thread in this process would see GIL
delays of 4-60 ms (measured on a 2-core VM).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from bridge_util import Listener, Pty, listener_cmd

from firmware_bridge import protocol as proto
from firmware_bridge.codec import encode, hello
from firmware_bridge.link import LinkConfig, SerialLink

pytestmark = pytest.mark.usefixtures("no_leftover_listeners")








def _alerts(start: int, n: int) -> list[proto.Alert]:
    return [proto.Alert(start + i, i % 4, i % 12, 200, 150, i - 50, 50 - i,
                        int(proto.AlertFlags.IMMINENT) if i % 7 == 0 else 0)
            for i in range(n)]


def _body(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k not in ("seq", "t_us")}


def _record_of(msg: proto.Message) -> dict:
    from firmware_bridge.cli_listen import record

    return _body(record(msg))


def _send_paced(link: SerialLink, msgs: list[proto.Message]) -> None:
    for i, m in enumerate(msgs):
        link.send(m)
        if i % 20 == 19:
            time.sleep(0.002)  # roughly 10 kHz: well within what a pty reader keeps up with


def test_link_to_listener_all_frames_accounted(kind, c_listener, tmp_path):
    pty = Pty(tmp_path / "ttyEDGE")
    lst = pty.start_listener(kind, c_listener, tmp_path / "out.jsonl")
    link = SerialLink(LinkConfig(str(pty.link), hello_interval_s=0, queue_frames=4096))
    try:
        assert link.start(wait_connected_s=5.0)
        lst.wait_lines(1)  # the HELLO: the listener is up
        msgs: list[proto.Message] = []
        for i in range(60):
            msgs += _alerts(i * 10, 9)
            msgs.append(proto.Status(i, i, 0, 0, 0, 100 + i, 7))
        _send_paced(link, msgs)
        assert link.flush(10.0)
        lst.wait_lines(1 + len(msgs))
        recs, counters = lst.stop()
    finally:
        link.close()
        pty.unplug()
    st = link.stats
    assert recs[0]["type"] == "HELLO" and recs[0]["schema_hash"] == proto.SCHEMA_HASH
    got = recs[1:]
    # Every frame sent is either received or counted as dropped; here none may be dropped.
    assert len(got) + st.dropped == len(msgs) and st.dropped == 0
    assert [_body(r) for r in got] == [_record_of(m) for m in msgs]
    assert [r["seq"] for r in recs] == list(range(len(recs)))
    t = [r["t_us"] for r in got]
    assert t == sorted(t)
    assert counters["frames"] == len(recs) and counters["seq_lost"] == 0
    assert sum(v for k, v in counters.items() if k not in ("type", "bytes", "frames")) == 0
    assert counters["bytes"] == st.bytes_written


def test_device_vanishes_and_comes_back(kind, c_listener, tmp_path):
    path = tmp_path / "ttyEDGE"
    pty1 = Pty(path)
    lst1 = pty1.start_listener(kind, c_listener, tmp_path / "out1.jsonl")
    cfg = LinkConfig(str(path), hello_interval_s=0, reconnect_min_s=0.02, reconnect_max_s=0.1)
    link = SerialLink(cfg)
    before, during, after = _alerts(0, 50), _alerts(1000, 30), _alerts(2000, 20)
    try:
        assert link.start(wait_connected_s=5.0)
        _send_paced(link, before)
        assert link.flush(10.0)
        lst1.wait_lines(1 + len(before))

        # Unplug: the reader's end goes away and the device node with it.
        pty1.unplug()
        recs1, counters1 = lst1.stop()
        results = [link.send(m) for m in during]  # must not raise; nowhere to write
        deadline = time.monotonic() + 5.0
        while link.stats.connected and time.monotonic() < deadline:
            time.sleep(0.01)
        st_out = link.stats
        assert not st_out.connected and st_out.write_errors >= 1
        time.sleep(0.2)  # a few reconnect attempts against a missing device
        assert link.stats.connect_failures >= 1

        # Plug back in: a new tty behind the same name.
        pty2 = Pty(path)
        lst2 = pty2.start_listener(kind, c_listener, tmp_path / "out2.jsonl")
        assert link.start(wait_connected_s=5.0)
        assert link.flush(10.0)
        _send_paced(link, after)
        assert link.flush(10.0)
        lst2.wait_lines(1 + len(during) + len(after))
        recs2, counters2 = lst2.stop()
        pty2.unplug()
    finally:
        link.close()
    st = link.stats
    assert all(r.name in ("QUEUED", "DROPPED") for r in results)
    assert recs1[0]["type"] == "HELLO" and recs1[0]["reconnects"] == 0
    assert recs2[0]["type"] == "HELLO" and recs2[0]["reconnects"] == 1
    assert recs1[0]["session"] == recs2[0]["session"]
    assert st.connects == 2 and st.dropped == 0
    got = [_body(r) for r in recs1[1:] + recs2[1:]]
    assert got == [_record_of(m) for m in before + during + after]
    seqs = [r["seq"] for r in recs1 + recs2]
    assert seqs == list(range(len(seqs)))  # nothing lost in flight across the unplug
    assert counters1["seq_lost"] == counters2["seq_lost"] == 0
    assert counters2["frames"] == 1 + len(during) + len(after)


def _wait_open(pid: int, path: str, timeout: float = 20.0) -> None:
    """Until process pid holds path open (bytes written before that could be flushed)."""
    deadline = time.monotonic() + timeout
    fd_dir = Path(f"/proc/{pid}/fd")
    while time.monotonic() < deadline:
        try:
            if any(os.readlink(p) == path for p in fd_dir.iterdir()):
                return
        except OSError:
            pass  # an fd closed while we looked
        time.sleep(0.01)
    raise AssertionError(f"listener {pid} never opened {path}")


def test_listeners_open_a_tty_by_path(kind, c_listener, tmp_path):
    """The other direction: the listener opens the slave by path (its termios set-up)."""
    master, slave = os.openpty()
    path = os.ttyname(slave)
    msgs = [hello(session=9), *_alerts(0, 5), proto.Status(1, 2, 3, 4, 5, 6, 7)]
    cmd = listener_cmd(kind, c_listener, path)
    cmd += ["--baud", "2000000"]
    lst = Listener(cmd, tmp_path / "out.jsonl")
    try:
        _wait_open(lst.proc.pid, path)
        time.sleep(0.2)  # pyserial flushes the tty's input just after opening it
        os.write(master, b"\x00" + b"".join(encode(m, seq=i) for i, m in enumerate(msgs)))
        lst.wait_lines(len(msgs))
        recs, counters = lst.stop()
    finally:
        os.close(slave)
        os.close(master)
    assert [_body(r) for r in recs] == [_record_of(m) for m in msgs]
    assert counters["frames"] == len(msgs) and counters["bad_crc"] == 0
