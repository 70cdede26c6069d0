"""MAVLink 2 out: each ALERT as a COLLISION (#247), plus a HEARTBEAT (#0) at ``heartbeat_hz``.

    edge-ttc run --source - --mavlink udpout:127.0.0.1:14550     # to a GCS / MAVProxy / PX4 SITL
    edge-ttc run --source - --mavlink /dev/ttyAMA0,921600         # to the autopilot's TELEM port

The mapping of the fields is in firmware_bridge/PROTOCOL.md ("MAVLink"). pymavlink (the
``[mavlink]`` extra) only packs the messages; the bytes go out the way ``firmware_bridge.link``
sends its frames, so ``send()`` never blocks the loop:

* when the port is open and nothing waits, ``send()`` packs and writes the message to the
  non-blocking descriptor from the caller's thread;
* otherwise it goes into a bounded backlog a writer thread drains; when that is full the oldest
  HEARTBEAT is dropped first, a COLLISION only when no heartbeat is left; every drop is counted;
* MAVLink's sequence number is stamped when a message is written, so a gap at the receiver is
  a message lost on the way, and sender-side drops are in the counters;
* a serial device that vanishes is reopened by the writer thread with exponential backoff. UDP
  (``udpout:``) has no connection: a datagram nobody receives is simply gone.
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import math
import os
import select
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

from edge_ttc.errors import ConfigError
from edge_ttc.profiles import MAVLINK_ACTIONS, MavlinkConfig
from firmware_bridge.protocol import Alert, AlertFlags

THREAT_NONE, THREAT_LOW, THREAT_HIGH = 0, 1, 2  # MAV_COLLISION_THREAT_LEVEL
SRC_MAVLINK = 1  # MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT: "id" is ours, not an ADS-B address
TAU_UNKNOWN = 0xFFFF  # ALERT.tau_100us: far away or unknown


@dataclass(frozen=True)
class Target:
    """Where the messages go: ``kind`` "udp" (host, port) or "serial" (device, baud)."""

    kind: str
    address: str
    number: int

    def describe(self) -> str:
        return f"udpout:{self.address}:{self.number}" if self.kind == "udp" \
            else f"{self.address},{self.number}"


def parse_url(url: str, default_baud: int) -> Target:
    """pymavlink's connection strings for output: ``udpout:HOST:PORT`` or ``DEVICE[,BAUD]``."""
    if url.startswith("udpout:"):
        host, _, port = url[len("udpout:"):].rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"--mavlink {url!r}: expected udpout:HOST:PORT")
        return Target("udp", host, int(port))
    scheme = url.split(":", 1)[0]
    if scheme in ("udp", "udpin", "udpbcast", "tcp", "tcpin"):
        raise ConfigError(f"--mavlink {url!r}: {scheme}: is not supported; use "
                          "udpout:HOST:PORT or a serial DEVICE[,BAUD]")
    device, _, baud = url.partition(",")
    if not device or (baud and not baud.isdigit()) or (baud and int(baud) <= 0):
        raise ConfigError(f"--mavlink {url!r}: expected udpout:HOST:PORT or DEVICE[,BAUD]")
    return Target("serial", device, int(baud) if baud else default_baud)


def _dialect():
    try:
        from pymavlink.dialects.v20 import common
    except ImportError:
        raise ConfigError("--mavlink needs pymavlink: pip install 'edge-ttc[mavlink]'"
                          ) from None
    return common


def collision_fields(msg: Alert, action: str, threat_id: int) -> dict[str, Any]:
    """The COLLISION fields of one ALERT (PROTOCOL.md, "MAVLink")."""
    flags = msg.flags
    if flags & AlertFlags.OBJECT_LOST:
        threat = THREAT_NONE
    elif flags & AlertFlags.IMMINENT:
        threat = THREAT_HIGH
    else:
        threat = THREAT_LOW
    tau = math.inf if msg.tau_100us == TAU_UNKNOWN else msg.tau_100us * 1e-4
    return {"src": SRC_MAVLINK, "id": threat_id, "action": MAVLINK_ACTIONS.index(action),
            "threat_level": threat, "time_to_minimum_delta": tau,
            "altitude_minimum_delta": 0.0,
            "horizontal_minimum_delta": math.hypot(msg.impact_x_mm, msg.impact_y_mm) / 1000.0}


class _UdpPort:
    """An unconnected non-blocking UDP socket: a datagram goes whole or not at all."""

    def __init__(self, host: str, port: int):
        info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        self.sock = socket.socket(info[0], socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.addr = info[4]

    def fileno(self) -> int:
        return self.sock.fileno()

    def write(self, data: bytes) -> int:
        try:
            return self.sock.sendto(data, self.addr)
        except BlockingIOError:
            return 0
        except ConnectionRefusedError:  # an ICMP from an earlier datagram: nobody listens
            return len(data)

    def close(self) -> None:
        self.sock.close()


class _SerialPort:
    """A serial device opened by pyserial, written through its non-blocking descriptor."""

    def __init__(self, device: str, baud: int):
        import serial

        self.port = serial.serial_for_url(device, baudrate=baud, timeout=0, write_timeout=None)
        self.fd = self.port.fileno()
        fcntl.fcntl(self.fd, fcntl.F_SETFL, fcntl.fcntl(self.fd, fcntl.F_GETFL) | os.O_NONBLOCK)

    def fileno(self) -> int:
        return self.fd

    def write(self, data) -> int:
        try:
            return os.write(self.fd, data)
        except (BlockingIOError, InterruptedError):
            return 0

    def close(self) -> None:
        with contextlib.suppress(Exception):  # a vanished device may fail to close
            self.port.close()


def open_port(target: Target):
    return _UdpPort(target.address, target.number) if target.kind == "udp" \
        else _SerialPort(target.address, target.number)


class MavlinkLink:
    """COLLISION per ALERT and a periodic HEARTBEAT; ``send_alert()`` never blocks."""

    def __init__(self, target: Target, cfg: MavlinkConfig, opener=open_port):
        self.target, self.cfg, self._opener = target, cfg, opener
        dialect = _dialect()
        self._d = dialect
        self._mav = dialect.MAVLink(None, srcSystem=cfg.system_id, srcComponent=cfg.component_id)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port = None
        self._queue: collections.deque[tuple[bool, Any]] = collections.deque()
        self._partial: memoryview | None = None
        self._partial_alert = False
        self._threat_id = 1
        self._n = dict.fromkeys(("collisions_written", "heartbeats_written", "bytes_written",
                                 "queue_high_water", "dropped_heartbeats", "dropped_collisions",
                                 "messages_cut", "write_errors", "connects",
                                 "connect_failures"), 0)
        self._last_error = ""
        self.send_ns_max = 0

    # ---- caller side ------------------------------------------------------------------------

    def send_alert(self, msg: Alert) -> None:
        t0 = time.perf_counter_ns()
        with self._lock:
            out = self._d.MAVLink_collision_message(
                **collision_fields(msg, self.cfg.action, self._threat_id))
            if msg.flags & AlertFlags.OBJECT_LOST:
                self._threat_id = self._threat_id % 0xFFFFFFFF + 1  # the next episode's id
            if self._port is not None and self._partial is None and not self._queue:
                self._write(True, out)
            else:
                self._enqueue(True, out)
                self._wake.set()
        dt = time.perf_counter_ns() - t0
        if dt > self.send_ns_max:
            self.send_ns_max = dt

    def start(self, wait_connected_s: float = 2.0) -> MavlinkLink:
        self._thread = threading.Thread(target=self._run, name="edge-ttc-mavlink", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + wait_connected_s
        while time.monotonic() < deadline and self._port is None and self._n["connects"] == 0:
            time.sleep(0.005)
        return self

    def flush(self, timeout_s: float = 1.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self._port is not None and not self._queue and self._partial is None:
                    return True
            self._wake.set()
            time.sleep(0.002)
        return False

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        with self._lock:
            for alert, _ in self._queue:
                self._n["dropped_collisions" if alert else "dropped_heartbeats"] += 1
            self._queue.clear()
            if self._partial is not None:
                self._n["messages_cut"] += 1
                self._partial = None
            port, self._port = self._port, None
        if port is not None:
            port.close()

    def stats(self) -> dict[str, Any]:
        with self._lock:
            n = dict(self._n)
            n.update(connected=self._port is not None, queued=len(self._queue),
                     last_error=self._last_error, send_ns_max=self.send_ns_max,
                     target=self.target.describe(), action=self.cfg.action)
        n["dropped"] = n["dropped_heartbeats"] + n["dropped_collisions"] + n["messages_cut"]
        return n

    # ---- under the lock ---------------------------------------------------------------------

    def _enqueue(self, alert: bool, out) -> None:
        q = self._queue
        if len(q) >= self.cfg.queue_frames:
            victim = next((i for i, (a, _) in enumerate(q) if not a), None)
            if victim is not None:
                del q[victim]
                self._n["dropped_heartbeats"] += 1
            elif not alert:  # all collisions waiting: the new heartbeat is the one to go
                self._n["dropped_heartbeats"] += 1
                return
            else:
                q.popleft()
                self._n["dropped_collisions"] += 1
        q.append((alert, out))
        self._n["queue_high_water"] = max(self._n["queue_high_water"], len(q))

    def _write(self, alert: bool, out) -> str:
        """Pack (stamping the sequence number now) and write; 'done', 'blocked' or 'gone'."""
        data = out.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256  # MAVLink.send() does this; pack() does not
        return self._put(memoryview(data), alert)

    def _put(self, data: memoryview, alert: bool) -> str:
        try:
            n = self._port.write(data)
        except OSError as exc:
            self._lose(exc)
            return "gone"
        self._n["bytes_written"] += n
        if n == len(data):
            self._n["collisions_written" if alert else "heartbeats_written"] += 1
            return "done"
        self._partial = data[n:]  # a datagram is taken whole or not at all (n = 0)
        self._partial_alert = alert
        return "blocked"

    def _lose(self, exc: OSError) -> None:
        self._n["write_errors"] += 1
        self._last_error = f"write {self.target.describe()}: {exc}"
        if self._partial is not None:
            self._n["messages_cut"] += 1
            self._partial = None
        port, self._port = self._port, None
        if port is not None:
            port.close()

    def _heartbeat(self):
        d = self._d
        return d.MAVLink_heartbeat_message(d.MAV_TYPE_ONBOARD_CONTROLLER, d.MAV_AUTOPILOT_INVALID,
                                           0, 0, d.MAV_STATE_ACTIVE, 3)

    def _drain(self) -> str:
        """One message per lock hold; 'idle', 'blocked' or 'gone'."""
        while True:
            with self._lock:
                if self._port is None:
                    return "gone"
                if self._partial is not None:
                    data, self._partial = self._partial, None
                    state = self._put(data, self._partial_alert)
                elif self._queue:
                    alert, out = self._queue.popleft()
                    state = self._write(alert, out)
                else:
                    return "idle"
            if state != "done":
                return state

    # ---- writer thread ----------------------------------------------------------------------

    def _connect(self) -> bool:
        try:
            port = self._opener(self.target)
        except Exception as exc:  # any failure to open is "not there yet": retry later
            with self._lock:
                self._n["connect_failures"] += 1
                self._last_error = f"open {self.target.describe()}: {exc}"
            return False
        with self._lock:
            self._port = port
            self._n["connects"] += 1
            self._enqueue(False, self._heartbeat())  # a receiver learns of us at once
        return True

    def _run(self) -> None:
        cfg = self.cfg
        backoff = cfg.reconnect_min_s
        period = 1.0 / cfg.heartbeat_hz
        next_beat = time.monotonic() + period
        while not self._stop.is_set():
            if self._port is None:
                if not self._connect():
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2, cfg.reconnect_max_s)
                    continue
                backoff = cfg.reconnect_min_s
                next_beat = time.monotonic() + period
            if time.monotonic() >= next_beat:
                next_beat += period
                with self._lock:
                    self._enqueue(False, self._heartbeat())
            self._wake.clear()
            state = self._drain()
            if state == "blocked":
                port = self._port
                with contextlib.suppress(OSError, ValueError, AttributeError):
                    select.select([], [port], [], 0.05)
            elif state == "idle":
                self._wake.wait(max(0.0, next_beat - time.monotonic()))


class Tee:
    """The loop's one link: native frames to the serial link (if any), ALERTs also as
    COLLISION messages."""

    def __init__(self, serial, mav: MavlinkLink):
        self.serial, self.mav = serial, mav

    def send(self, msg):
        if type(msg) is Alert:
            self.mav.send_alert(msg)
        if self.serial is not None and msg is not None:
            return self.serial.send(msg)
        return None

    def status(self, *args):
        return self.serial.status(*args) if self.serial is not None else None


def open_mavlink(url: str, cfg: MavlinkConfig) -> MavlinkLink:
    """A started link to ``url`` (it keeps reconnecting while a serial device is absent)."""
    return MavlinkLink(parse_url(url, cfg.baud), cfg).start()


def with_mavlink(link, mav: MavlinkLink | None):
    """What the loop writes through: ``link`` itself, or a ``Tee`` when MAVLink is on."""
    return link if mav is None else Tee(link, mav)
