"""Putting a run together: profile, model, source, serial link, loop, alert output, receivers.

Shared by ``edge-ttc run``, ``edge-ttc profile`` and ``edge-ttc demo``. Everything that can
fail (a missing model, a model whose contract does not fit, an unreadable source) fails here,
before the loop starts.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from edge_ttc.errors import EdgeTTCError
from edge_ttc.profiles import Profile, load_profile, model_file, parse_overrides


class ReceiverError(EdgeTTCError):
    """The receiver process on a pseudo-terminal did not start or did not get the frames."""


def load(profile: str, overrides: list[str] | None = None) -> Profile:
    return load_profile(profile, parse_overrides(overrides or []))


def open_model(profile: Profile, model: str | None = None):
    """(ModelRunner, path): the contract is checked against the profile here, so a model that
    does not fit is refused before anything runs."""
    from edge_ttc.runtime.model import ModelRunner

    path = model_file(profile, model)
    return ModelRunner(path, profile, threads=profile.model.threads), path


def open_link(profile: Profile, port: str, baud: int | None, model_id: int,
              wait_s: float = 2.0):
    """A started ``SerialLink`` on ``port`` (it keeps reconnecting if the port is absent)."""
    from firmware_bridge.link import LinkConfig, SerialLink

    s = profile.serial
    cfg = LinkConfig(port, baud or s.baud, queue_frames=s.queue_frames,
                     reconnect_min_s=s.reconnect_min_s, reconnect_max_s=s.reconnect_max_s,
                     hello_interval_s=s.hello_interval_s, model_id=model_id)
    link = SerialLink(cfg)
    link.start(wait_connected_s=wait_s)
    return link


class AlertWriter:
    """Drains the loop's alert log as JSON lines (outside the per-step loop: the main thread
    calls ``drain`` every few tens of ms)."""

    def __init__(self, log, streams: list[IO[str]]):
        self.log, self.streams, self.done = log, streams, 0

    def drain(self) -> None:
        n = self.log.n
        if n == self.done:
            return
        for rec in self.log.records(self.done, n):
            line = json.dumps(rec) + "\n"
            for s in self.streams:
                s.write(line)
        for s in self.streams:
            s.flush()
        self.done = n


def listener_command(kind: str = "python") -> list[str]:
    """A receiver reading frames from its stdin (`edge-ttc listen --serial - --json`)."""
    if kind == "python":
        return [sys.executable, "-m", "edge_ttc.cli", "listen", "--serial", "-", "--json"]
    return [kind, "--json", "-"]  # the C listener, firmware_bridge/c


class PtyReceiver:
    """A pseudo-terminal with a receiver process on its master end (the robot side).

    The loop's link opens ``path`` (the slave) like a USB serial device. Our own slave
    descriptor stays open until ``finish()`` so the receiver sees the line end only then.
    """

    def __init__(self, cmd: list[str], out: str | os.PathLike | None = None,
                 capture: bool = True, env=None):
        """``out``: where the receiver's JSON lines are (its stdout, when ``capture``; else
        the receiver writes that file itself and its stdout is ours)."""
        self.master, self.slave = os.openpty()
        self.path = os.ttyname(self.slave)
        self.out = Path(out) if out else None
        self._fh = open(self.out, "wb") if self.out and capture else None  # noqa: SIM115
        self.proc = subprocess.Popen(cmd, stdin=self.master, stdout=self._fh, env=env)
        os.close(self.master)

    def lines(self) -> list[dict]:
        if self.out is None or not self.out.exists():
            return []
        out = []
        for text in self.out.read_text().splitlines():
            try:
                out.append(json.loads(text))
            except json.JSONDecodeError:
                continue
        return out

    def wait_for(self, n: int, timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(self.lines()) >= n:
                return True
            if self.proc.poll() is not None:
                return False
            time.sleep(0.02)
        return False

    def finish(self, timeout: float = 20.0) -> int:
        """Hang up our end and wait for the receiver to print its counters and exit."""
        if self.slave >= 0:
            os.close(self.slave)
            self.slave = -1
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            rc = self.proc.wait(5)
        if self._fh:
            self._fh.close()
        return rc

    def summary(self) -> dict:
        """What the receiver got: frames per type and its decoder counters."""
        lines = self.lines()
        counters = next((x for x in reversed(lines) if x.get("type") == "COUNTERS"), {})
        by_type: dict[str, int] = {}
        for x in lines:
            if x.get("type") != "COUNTERS":
                by_type[x["type"]] = by_type.get(x["type"], 0) + 1
        return {"received": by_type, "receiver_counters": counters}


class LinkWatch:
    """Says on stderr that the serial link is down: at the first failed connect, then every
    ``every_s`` while it lasts, with what was dropped so far (the main thread polls it)."""

    def __init__(self, link, every_s: float = 5.0, stream: IO[str] | None = None):
        self.link, self.every_s = link, every_s
        self.stream = stream if stream is not None else sys.stderr
        self._next = 0.0
        self.warnings = 0

    def poll(self) -> None:
        st = self.link.stats
        if st.connected:
            self._next = 0.0  # a later outage is said again at once
            return
        now = time.monotonic()
        if not st.connect_failures or now < self._next:
            return
        self._next = now + self.every_s
        self.warnings += 1
        print(f"edge-ttc run: warning: serial {self.link.config.port}: not connected "
              f"({st.last_error or 'no port'}); {st.frames_written} frame(s) delivered, "
              f"{st.dropped + st.queued} dropped or waiting; retrying", file=self.stream,
              flush=True)


@dataclass
class Session:
    """A prepared run: call ``run()`` once."""

    profile: Profile
    runner: object
    model_path: Path
    source: object
    link: object | None
    options: object
    # The serial link whose outages are said on stderr, where ``link`` is more than it (a
    # MAVLink tee); None: ``link`` itself.
    watched: object | None = None

    def run(self, alert_streams: list[IO[str]] | None = None):
        from edge_ttc.runtime.loop import Loop

        loop = Loop(self.profile, self.runner, self.source, self.link, self.options)
        writer = AlertWriter(loop.alerts, alert_streams or [])
        serial = self.watched if self.watched is not None else self.link
        watch = LinkWatch(serial) if hasattr(serial, "stats") else None

        def idle() -> None:
            writer.drain()
            if watch is not None:
                watch.poll()
        try:
            result = loop.run(on_idle=idle)
        finally:
            self.source.close()
        writer.drain()
        return result, loop


def link_report(link) -> dict:
    return link.stats.as_dict() if link is not None else {}
