"""Live event sources beside files and stdin: a RAW file still being written, DV streams.

- ``FollowSource`` (``--source FILE --follow``): a RAW file (EVT 3.0, 2.0, 2.1) that another
  program is still writing, e.g. OpenEB's ``metavision_viewer -o rec.raw`` recording a
  Prophesee camera. It is read to its current end, then polled for growth; the stream ends
  after ``--idle-seconds`` without new bytes, on ^C / SIGTERM, or at ``--max-seconds``.
- ``DvSource``: iniVation's dv-processing (the ``[live]`` extra, imported only here and only
  when asked): ``--source tcp://HOST:PORT`` reads a DV network event stream
  (``dv.io.NetworkReader``; DV's "Network TCP server" output or a ``dv.io.NetworkWriter``),
  ``--source inivation`` the first iniVation camera on USB (``dv.io.camera``: DVXplorer,
  DAVIS), ``inivation:SERIAL`` a given one. A stream that closes, or a camera unplugged, ends
  the run like the end of a file; ``--idle-seconds`` without events ends it too, so it never
  hangs.

All of them stamp each block with its arrival (``arrival_ns``), which the live loop measures
staleness and end to end latency from, as it does for stdin.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from edge_ttc.events import EVENT_DTYPE
from edge_ttc.runtime.sources import (
    FLOOR_NONE,
    BlockSource,
    SourceError,
    StreamSource,
    is_live_spec,
)

_EMPTY = np.zeros(0, EVENT_DTYPE)
POLL_S = 0.002  # how often a quiet file or stream is looked at again
DEFAULT_IDLE_S = 5.0


class FollowSource(StreamSource):
    """A RAW file read as it grows (see the module doc)."""

    def __init__(self, path: str | os.PathLike, geometry=None, idle_s: float = DEFAULT_IDLE_S,
                 default_geometry=None, read_bytes: int = 1 << 16):
        if idle_s <= 0:
            raise SourceError(f"--idle-seconds must be > 0, got {idle_s}")
        self.path, self.idle_s = Path(path), float(idle_s)
        self._stopping = False
        self.idle_end = False
        fd = self._open()
        super().__init__(fd, geometry, read_bytes=read_bytes, name=str(self.path),
                         default_geometry=default_geometry)

    def _open(self) -> int:
        """The file's descriptor; a file not there yet is waited for up to ``idle_s``."""
        deadline = time.monotonic() + self.idle_s
        while True:
            try:
                return os.open(self.path, os.O_RDONLY)
            except FileNotFoundError:
                if time.monotonic() >= deadline:
                    raise SourceError(f"{self.path}: no such file (waited {self.idle_s:g} s "
                                      "for it to appear)") from None
                time.sleep(POLL_S * 10)
            except OSError as exc:
                raise SourceError(f"{self.path}: cannot open: {exc.strerror}") from None

    def _read(self) -> bytes:
        quiet_since = None
        while True:
            data = super()._read()
            if data:
                return data
            if self._stopping:
                return b""
            now = time.monotonic()
            if quiet_since is None:
                quiet_since = now
            elif now - quiet_since >= self.idle_s:
                self.idle_end = True
                return b""
            time.sleep(POLL_S)

    def describe(self) -> dict:
        d = super().describe()
        d.update(kind="follow", path=str(self.path), idle_s=self.idle_s)
        return d

    def stop(self) -> None:
        """End at the current end of the file (^C, SIGTERM): the next read returns nothing."""
        self._stopping = True

    def close(self) -> None:
        self._stopping = True
        if self.at_end and self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def _dv():
    try:
        import dv_processing
    except ImportError as exc:
        raise SourceError(f"--source tcp:// and inivation need dv-processing "
                          f"(pip install 'edge-ttc[live]'): {exc}") from None
    return dv_processing


def open_dv_reader(spec: str):
    """(reader, description) for ``tcp://HOST:PORT``, ``inivation`` or ``inivation:SERIAL``."""
    dv = _dv()
    if spec.startswith("tcp://"):
        host, _, port = spec[len("tcp://"):].rpartition(":")
        if not host or not port.isdigit():
            raise SourceError(f"--source {spec!r}: expected tcp://HOST:PORT")
        try:
            reader = dv.io.NetworkReader(host, int(port))
        except Exception as exc:  # dv raises RuntimeError subclasses with the socket's reason
            reason = str(exc).split(" [", 1)[0]  # the rest is boost's source location
            raise SourceError(f"{spec}: cannot connect: {reason}") from None
        return reader, {"kind": "dv-network", "address": spec}
    serial = spec.partition(":")[2]
    found = dv.io.camera.discover()
    if not found:
        raise SourceError("--source inivation: no iniVation camera found on USB (is it "
                          "plugged in, and may this user open it? see iniVation's udev rules)")
    try:
        cam = dv.io.camera.open(serial) if serial else dv.io.camera.open()
    except Exception as exc:
        raise SourceError(f"--source {spec}: cannot open the camera: {exc}") from None
    return cam, {"kind": "dv-camera", "camera": str(cam.getCameraName())}


def _as_events(batch) -> np.ndarray:
    arr = batch.numpy()
    out = np.empty(arr.shape[0], EVENT_DTYPE)
    out["t"] = arr["timestamp"]
    out["x"] = arr["x"]
    out["y"] = arr["y"]
    out["p"] = arr["polarity"]
    return out


class DvSource(BlockSource):
    """Events from a dv-processing reader (a network stream or a camera) as they arrive."""

    live = True

    def __init__(self, reader, about: dict, idle_s: float = DEFAULT_IDLE_S):
        if idle_s <= 0:
            raise SourceError(f"--idle-seconds must be > 0, got {idle_s}")
        self.reader, self.about, self.idle_s = reader, about, float(idle_s)
        self.floor_us = FLOOR_NONE  # next_chunk stops at an event before this (a jump back)
        res = reader.getEventResolution()
        if res is None:
            raise SourceError(f"{about.get('address') or about.get('camera')}: the stream "
                              "carries no events")
        self.width, self.height = int(res[0]), int(res[1])
        self.format = "dv"
        self._blk, self._pos = _EMPTY, 0
        self.arrival_ns = time.perf_counter_ns()
        self.at_end = self.caught_up = False
        self._stopping = False
        self._t_first: int | None = None
        self.events_read = 0
        self.counters: dict[str, int | str] = {"batches": 0}

    @property
    def t_first_us(self) -> int | None:
        return self._t_first

    def describe(self) -> dict:
        return {**self.about, "format": self.format, "geometry": [self.width, self.height],
                "idle_s": self.idle_s}

    def _next_batch(self):
        """The next batch, or None when the stream ended (closed, unplugged, idle, stopped)."""
        quiet_since = time.monotonic()
        while not self._stopping:
            try:
                batch = self.reader.getNextEventBatch()
                # what arrived before the stream closed is still delivered
                running = batch is not None or self.reader.isRunning()
            except Exception as exc:  # a socket closed under the reader
                self.counters["end"] = f"stream error: {exc}"
                return None
            if batch is not None and batch.size():
                return batch
            if not running:
                self.counters["end"] = "stream closed"
                return None
            if time.monotonic() - quiet_since >= self.idle_s:
                self.counters["end"] = f"no events for {self.idle_s:g} s"
                return None
            time.sleep(POLL_S)
        self.counters["end"] = "stopped"
        return None

    def _fill(self) -> bool:
        batch = self._next_batch()
        if batch is None:
            self.at_end = True
            return False
        self.arrival_ns = time.perf_counter_ns()
        ev = _as_events(batch)
        if self._t_first is None:
            self._t_first = int(ev["t"][0])
        self._blk, self._pos = ev, 0
        self.events_read += ev.shape[0]
        self.counters["batches"] += 1
        return True

    def stop(self) -> None:
        self._stopping = True

    def close(self) -> None:
        self._stopping = True


def open_live(spec: str, profile, *, geometry=None, follow: bool = False,
              idle_s: float = DEFAULT_IDLE_S):
    """A live source for ``--source``: a DV spec, or a file with ``--follow``."""
    if is_live_spec(spec):
        reader, about = open_dv_reader(spec)
        return DvSource(reader, about, idle_s)
    if follow:
        from edge_ttc.runtime.sources import recording_file

        return FollowSource(recording_file(spec), geometry, idle_s,
                            default_geometry=(profile.sensor.width, profile.sensor.height))
    raise SourceError(f"--source {spec!r} is not a live source")
