"""The serial link the real-time loop writes through: ``send(msg)`` never blocks.

How a frame leaves:

* ``send()`` packs the message (validating it) and, when the port is connected and nothing is
  waiting, writes it straight to the non-blocking file descriptor from the caller's thread. This
  is the common case; it wakes no thread, so no GIL hand-off delays the frame or the caller.
* If the OS takes only part of it, or the port is busy or gone, the frame goes into a bounded
  backlog that a writer thread drains as the port becomes writable. When the backlog is full the
  oldest heartbeat (STATUS, periodic HELLO) is dropped first, alerts only when no heartbeat is
  left to drop; every drop is counted.
* Sequence numbers are stamped when a frame is actually written, so on the wire they run without
  gaps: a gap a receiver sees is a frame lost on the line, and sender-side drops are reported in
  the counters (and in STATUS.frames_dropped).
* When a write fails with a device error (USB unplugged) the port is closed and the writer
  thread reopens it with exponential backoff; the first thing on a new connection is a 0x00
  (ends any half frame at the receiver) and a HELLO. No port error ever reaches the caller.

Ports that pyserial opens from a URL without a POSIX descriptor (``loop://``, ``socket://``)
are written only by the writer thread, so ``send()`` stays non-blocking for them too.

Timing for the runtime: ``link.last_send_ns`` is what the last ``send()`` cost (pack, encode,
write or enqueue), ``link.stats.send_ns_max`` the worst so far; ``edge-ttc bench serial``
measures the distribution on a pty.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import enum
import fcntl
import os
import random
import select
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

from firmware_bridge import codec
from firmware_bridge import protocol as proto
from firmware_bridge.errors import LinkConfigError


@dataclass(frozen=True)
class LinkConfig:
    """Serial link settings (a profile's [serial] table maps onto these names)."""

    port: str  # a device path (/dev/ttyUSB0) or a pyserial URL (loop://, socket://host:port)
    baud: int = 921600
    queue_frames: int = 64  # backlog bound; at 1 kHz alerts this is 64 ms of outage
    reconnect_min_s: float = 0.05
    reconnect_max_s: float = 2.0
    hello_interval_s: float = 1.0  # periodic HELLO for receivers that start late; 0 = off
    model_id: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.port, str) or not self.port:
            raise LinkConfigError(
                f"serial port must be a non-empty string, got {self.port!r}")
        if not isinstance(self.baud, int) or self.baud <= 0:
            raise LinkConfigError(f"serial baud must be a positive integer, got {self.baud!r}")
        if not isinstance(self.queue_frames, int) or self.queue_frames < 1:
            raise LinkConfigError(
                f"queue_frames must be an integer >= 1, got {self.queue_frames!r}")
        if not 0 < self.reconnect_min_s <= self.reconnect_max_s:
            raise LinkConfigError("need 0 < reconnect_min_s <= reconnect_max_s")
        if self.hello_interval_s < 0:
            raise LinkConfigError("hello_interval_s must be >= 0")
        if not isinstance(self.model_id, int) or not 0 <= self.model_id <= 0xFFFFFFFF:
            raise LinkConfigError(f"model_id must be a u32, got {self.model_id!r}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> LinkConfig:
        """Build from a mapping (a TOML table); unknown keys are an error, not ignored."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise LinkConfigError(
                f"unknown serial setting(s) {unknown}; known: {sorted(known)}")
        if "port" not in values:
            raise LinkConfigError("serial settings need a 'port'")
        return cls(**values)

    def with_overrides(self, **overrides: Any) -> LinkConfig:
        known = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise LinkConfigError(
                f"unknown serial setting(s) {unknown}; known: {sorted(known)}")
        return replace(self, **overrides)


class Sent(enum.IntEnum):
    """What send() did with a frame."""

    WRITTEN = 0  # whole frame handed to the OS from the caller's thread
    QUEUED = 1  # in the backlog (or partly written); the writer thread finishes it
    DROPPED = 2  # a heartbeat that found the backlog full of alerts


@dataclass(frozen=True)
class LinkStats:
    connected: bool
    frames_written: int
    alerts_written: int
    bytes_written: int
    queued: int
    queue_high_water: int
    dropped_heartbeats: int
    dropped_alerts: int
    frames_cut: int  # partly written when the port vanished (the receiver sees a seq gap)
    write_errors: int
    connects: int
    connect_failures: int
    last_error: str
    send_ns_last: int
    send_ns_max: int

    @property
    def dropped(self) -> int:
        return self.dropped_heartbeats + self.dropped_alerts + self.frames_cut

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)} | {"dropped": self.dropped}


_GONE = (OSError,)  # pyserial's SerialException subclasses IOError (= OSError)


def open_serial(cfg: LinkConfig) -> Any:
    """Open the port with pyserial (SerialLink makes a POSIX descriptor non-blocking on
    connect, whichever opener made it)."""
    import serial  # pyserial; imported here so the codec works without it

    return serial.serial_for_url(cfg.port, baudrate=cfg.baud, timeout=0, write_timeout=None)


def _make_nonblocking(fd: int | None) -> int | None:
    if fd is not None:
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) | os.O_NONBLOCK)
    return fd


def _posix_fd(port: Any) -> int | None:
    try:
        from serial.serialposix import Serial as PosixSerial
    except ImportError:  # pragma: no cover - non-POSIX platform
        return None
    return port.fd if isinstance(port, PosixSerial) and isinstance(port.fd, int) else None


class SerialLink:
    """Non-blocking, self-reconnecting frame writer. ``send()`` from one real-time thread."""

    def __init__(self, config: LinkConfig, opener: Callable[[LinkConfig], Any] = open_serial):
        self.config = config
        self._opener = opener
        self._lock = threading.Lock()
        self._wake = threading.Event()  # work for the writer thread
        self._stop = threading.Event()  # close() only: ends backoff waits early
        self._closing = False
        self._thread: threading.Thread | None = None
        self._t0_ns = time.perf_counter_ns()
        self._session = random.randrange(1, 0x10000)
        # Guarded by _lock:
        self._port: Any = None
        self._fd: int | None = None
        self._dead: list[Any] = []  # ports to close in the writer thread
        # Backlog of (is_alert, message, t_us): encoded when written, with the seq of then.
        self._queue: collections.deque[tuple[bool, proto.Message, int]] = collections.deque()
        self._partial: memoryview | None = None
        self._partial_alert = False
        self._hello_due = False
        self._seq = 0
        self._n = dict.fromkeys(
            ("frames_written", "alerts_written", "bytes_written", "queue_high_water",
             "dropped_heartbeats", "dropped_alerts", "frames_cut", "write_errors",
             "connects", "connect_failures"), 0)
        self._last_error = ""
        self.last_send_ns = 0  # time the last send() took: pack + encode + write (or enqueue)
        self._send_ns_max = 0

    # ---- caller side ------------------------------------------------------------------------

    def send(self, msg: proto.Message) -> Sent:
        """Hand a frame to the port without blocking. Raises only ProtocolError (a bad message)."""
        t0 = time.perf_counter_ns()
        t_us = (t0 - self._t0_ns) // 1000
        alert = type(msg) is proto.Alert
        with self._lock:
            if self._fd is not None and self._partial is None and not self._queue \
                    and not self._hello_due:
                result = self._write_direct(msg, t_us, alert)
            else:
                codec.pack(msg)  # reject a bad message here, not later in the writer thread
                result = self._enqueue(alert, msg, t_us)
        if result is not Sent.WRITTEN:
            self._wake.set()
        dt = time.perf_counter_ns() - t0
        self.last_send_ns = dt
        if dt > self._send_ns_max:
            self._send_ns_max = dt
        return result

    def status(self, deadline_misses: int = 0, dropped_events: int = 0,
               last_step_us: int = 0) -> proto.Status:
        """A STATUS carrying this link's uptime and frame counters plus the caller's figures."""
        n = self._n
        return proto.Status.saturating(
            uptime_ms=(time.perf_counter_ns() - self._t0_ns) // 1_000_000,
            frames_sent=n["frames_written"],
            frames_dropped=n["dropped_heartbeats"] + n["dropped_alerts"] + n["frames_cut"],
            deadline_misses=deadline_misses,
            dropped_events=dropped_events,
            last_step_us=last_step_us,
            model_id=self.config.model_id,
        )

    @property
    def stats(self) -> LinkStats:
        with self._lock:
            return LinkStats(
                connected=self._port is not None, queued=len(self._queue),
                last_error=self._last_error, send_ns_last=self.last_send_ns,
                send_ns_max=self._send_ns_max, **self._n)

    def _write_direct(self, msg: proto.Message, t_us: int, alert: bool) -> Sent:
        frame = codec.encode(msg, self._seq, t_us)
        try:
            n = write_holding_gil(self._fd, frame)  # type: ignore[arg-type]
        except BlockingIOError:
            n = 0
        except _GONE as exc:
            self._lose_port(exc)
            return self._enqueue(alert, msg, t_us)
        if n == 0:
            return self._enqueue(alert, msg, t_us)
        self._seq = (self._seq + 1) & 0xFFFF
        if n == len(frame):
            self._count_written(frame, alert)
            return Sent.WRITTEN
        self._partial, self._partial_alert = memoryview(frame)[n:], alert
        self._n["bytes_written"] += n
        return Sent.QUEUED

    def _enqueue(self, alert: bool, msg: proto.Message, t_us: int) -> Sent:
        q = self._queue
        if len(q) >= self.config.queue_frames:
            for i, (is_alert, _, _) in enumerate(q):
                if not is_alert:
                    del q[i]
                    self._n["dropped_heartbeats"] += 1
                    break
            else:
                if not alert:
                    self._n["dropped_heartbeats"] += 1
                    return Sent.DROPPED
                q.popleft()
                self._n["dropped_alerts"] += 1
        q.append((alert, msg, t_us))
        if len(q) > self._n["queue_high_water"]:
            self._n["queue_high_water"] = len(q)
        return Sent.QUEUED

    def _count_written(self, frame: bytes | memoryview, alert: bool) -> None:
        self._n["frames_written"] += 1
        self._n["bytes_written"] += len(frame)
        if alert:
            self._n["alerts_written"] += 1

    def _lose_port(self, exc: BaseException) -> None:
        """Under the lock: forget a port that failed; the writer thread closes and reopens."""
        if self._port is not None:
            self._dead.append(self._port)
        self._port, self._fd = None, None
        if self._partial is not None:
            self._n["frames_cut"] += 1
            self._partial = None
        self._hello_due = False
        self._n["write_errors"] += 1
        self._last_error = f"write failed: {exc}"
        self._wake.set()

    # ---- lifecycle --------------------------------------------------------------------------

    def start(self, wait_connected_s: float = 0.0) -> bool:
        """Start the writer thread; optionally wait for the first connection. True if connected."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="edge-ttc-link", daemon=True)
            self._thread.start()
        deadline = time.monotonic() + wait_connected_s
        while True:
            with self._lock:
                if self._port is not None:
                    return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    def flush(self, timeout_s: float = 1.0) -> bool:
        """Wait until the backlog is on the wire (tests, shutdown). True if it emptied."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self._port is not None and not self._queue and self._partial is None \
                        and not self._hello_due:
                    return True
            self._wake.set()
            time.sleep(0.002)
        return False

    def close(self, flush_s: float = 0.0) -> None:
        """Stop the writer thread and close the port; frames still queued count as dropped."""
        if flush_s > 0 and self._thread is not None:
            self.flush(flush_s)
        self._closing = True
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._lock:
            ports = [*self._dead, self._port]
            self._dead, self._port, self._fd = [], None, None
            for alert, _, _ in self._queue:
                self._n["dropped_alerts" if alert else "dropped_heartbeats"] += 1
            self._queue.clear()
            if self._partial is not None:
                self._n["frames_cut"] += 1
                self._partial = None
        for port in ports:
            _close_quietly(port)

    def __enter__(self) -> SerialLink:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- writer thread ----------------------------------------------------------------------

    def _run(self) -> None:
        cfg = self.config
        backoff = cfg.reconnect_min_s
        written_at_connect: int | None = None  # frames_written when this connection opened
        next_hello = time.monotonic() + cfg.hello_interval_s
        while not self._closing:
            self._close_dead()
            if self._port is None:
                if written_at_connect is not None:  # a connection was just lost
                    # Reset the backoff only if the lost connection carried frames: a port
                    # that opens but fails every write must not be reopened in a tight loop.
                    worked = self._n["frames_written"] > written_at_connect
                    backoff = cfg.reconnect_min_s if worked else \
                        min(backoff * 2, cfg.reconnect_max_s)
                    written_at_connect = None
                    self._stop.wait(backoff)
                    continue
                if not self._connect():
                    self._stop.wait(backoff)  # send() cannot cut this short, only close()
                    backoff = min(backoff * 2, cfg.reconnect_max_s)
                    continue
                written_at_connect = self._n["frames_written"]
            if cfg.hello_interval_s and time.monotonic() >= next_hello:
                next_hello = time.monotonic() + cfg.hello_interval_s
                with self._lock:
                    self._enqueue(False, self._hello(), self._now_us())
            self._wake.clear()
            state = self._drain()
            if state == "blocked":
                self._wait_writable()
            elif state == "idle":
                timeout = max(0.0, next_hello - time.monotonic()) if cfg.hello_interval_s \
                    else None
                self._wake.wait(timeout)

    def _now_us(self) -> int:
        return (time.perf_counter_ns() - self._t0_ns) // 1000

    def _hello(self) -> proto.Hello:
        return codec.hello(self.config.model_id, self._session, max(0, self._n["connects"] - 1))

    def _connect(self) -> bool:
        try:
            port = self._opener(self.config)
            # Whatever the opener did: the direct write holds the GIL, so it must never block.
            fd = _make_nonblocking(_posix_fd(port))
        except Exception as exc:  # any failure to open is "not there yet": retry later
            with self._lock:
                self._n["connect_failures"] += 1
                self._last_error = f"open {self.config.port}: {exc}"
            return False
        with self._lock:
            self._port, self._fd = port, fd
            self._hello_due = True
            self._n["connects"] += 1
        return True

    def _next_frame(self) -> tuple[bytes, bool] | None:
        """Under the lock: the next frame to put on the wire, HELLO first after a connect."""
        if self._hello_due:
            self._hello_due = False
            msg, alert, t_us, lead = self._hello(), False, self._now_us(), b"\x00"
        elif self._queue:
            alert, msg, t_us = self._queue.popleft()
            lead = b""
        else:
            return None
        frame = codec.encode(msg, self._seq, t_us)
        self._seq = (self._seq + 1) & 0xFFFF
        return lead + frame, alert

    def _drain(self) -> str:
        if self._fd is None:
            return self._drain_blocking()
        while True:
            # One write per lock hold, so send() never waits behind a long backlog.
            with self._lock:
                state = self._drain_step()
            if state != "more":
                return state

    def _drain_step(self) -> str:
        """Under the lock: write (part of) one frame. 'more', 'blocked', 'idle' or 'gone'."""
        if self._fd is None:
            return "gone"
        if self._partial is None:
            nxt = self._next_frame()
            if nxt is None:
                return "idle"
            self._partial, self._partial_alert = memoryview(nxt[0]), nxt[1]
        try:
            n = _write_nb(self._fd, self._partial)
        except _GONE as exc:
            self._lose_port(exc)
            return "gone"
        if n < len(self._partial):
            self._n["bytes_written"] += n
            self._partial = self._partial[n:]
            return "blocked"
        self._count_written(self._partial, self._partial_alert)
        self._partial = None
        return "more"

    def _drain_blocking(self) -> str:
        """Ports without a descriptor: only this thread writes them, outside the lock."""
        while True:
            with self._lock:
                port = self._port
                nxt = self._next_frame() if port is not None else None
            if nxt is None:
                return "idle" if port is not None else "gone"
            try:
                port.write(nxt[0])
            except _GONE as exc:
                with self._lock:
                    self._n["frames_cut"] += 1
                    self._lose_port(exc)
                return "gone"
            with self._lock:
                self._count_written(nxt[0], nxt[1])

    def _wait_writable(self) -> None:
        fd = self._fd
        if fd is None:
            return
        with contextlib.suppress(OSError, ValueError):  # closed under us: next drain notices
            select.select([], [fd], [], 0.05)

    def _close_dead(self) -> None:
        with self._lock:
            dead, self._dead = self._dead, []
        for port in dead:
            _close_quietly(port)


def _libc_write():
    """libc's write(2) called through ctypes.PyDLL, which keeps the GIL (None off POSIX)."""
    try:
        libc = ctypes.PyDLL(None, use_errno=True)
        fn = libc.write
    except (OSError, AttributeError):  # pragma: no cover - not a POSIX C library
        return None
    fn.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_size_t)
    fn.restype = ctypes.c_ssize_t
    return fn


_LIBC_WRITE = _libc_write()


def write_holding_gil(fd: int, frame: bytes) -> int:
    """``os.write`` of one small frame to a non-blocking descriptor, without dropping the GIL.

    os.write releases the GIL around the system call, and taking it back waits for whatever
    Python the loop's other thread is running: inside the real-time loop a 30-byte pty write
    took 19 µs median and 64 µs p99 that way, against 5 and 14 µs for the call itself. A
    non-blocking write of a few bytes cannot stall, so holding the GIL through it is the
    cheaper side. Raises OSError as os.write does (BlockingIOError for a full buffer).
    """
    if _LIBC_WRITE is None:  # pragma: no cover
        return os.write(fd, frame)
    n = _LIBC_WRITE(fd, frame, len(frame))
    if n < 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))
    return n


def _write_nb(fd: int, data: memoryview) -> int:
    try:
        return os.write(fd, data)
    except BlockingIOError:
        return 0
    except InterruptedError:
        return 0


def _close_quietly(port: Any) -> None:
    if port is None:
        return
    with contextlib.suppress(Exception):  # a vanished device may fail to close; it is gone
        port.close()


__all__ = ["LinkConfig", "LinkStats", "Sent", "SerialLink", "open_serial"]
