"""Writers for the live-source tests: a RAW file that grows, a DV network stream.

Run as a script, this module is a DV network server streaming a recording to one client:

    python tests/live_util.py PORT events.raw STOP_AFTER_EVENTS

With STOP_AFTER_EVENTS > 0 it sends that many events and waits to be killed (a camera server
that goes away mid-stream, the client still connected; dv-processing's reader drops what it
had not handed out yet when that happens); with 0 it sends them all and waits for the client
to hang up. It exits through os._exit (dv-processing's NetworkWriter destructor waits on
the interpreter lock while a client is connected, so it is never run).
"""

from __future__ import annotations

import os
import socket
import sys
import threading
import time
from pathlib import Path


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class GrowingFile(threading.Thread):
    """Appends ``data`` to ``path`` in ``chunk`` byte pieces every ``pause_s`` (the file is
    created only at the first piece, as a recorder would)."""

    def __init__(self, path: Path, data: bytes, chunk: int = 4096, pause_s: float = 0.005,
                 delay_s: float = 0.3):
        super().__init__(daemon=True)
        self.path, self.data, self.chunk = path, data, chunk
        self.pause_s, self.delay_s = pause_s, delay_s
        self.done = threading.Event()

    def run(self) -> None:
        time.sleep(self.delay_s)
        with open(self.path, "ab") as fh:
            for i in range(0, len(self.data), self.chunk):
                fh.write(self.data[i:i + self.chunk])
                fh.flush()
                time.sleep(self.pause_s)
        self.done.set()


def serve(port: int, raw: Path, stop_after: int) -> None:
    import dv_processing as dv
    import numpy as np

    from edge_ttc.events import read_events

    ev = read_events(raw)[:stop_after] if stop_after > 0 else read_events(raw)
    stream = dv.io.Stream.EventStream(0, "events", "edge-ttc-test", (640, 480))
    writer = dv.io.NetworkWriter("127.0.0.1", port, stream)
    print("listening", flush=True)
    deadline = time.monotonic() + 300
    while writer.getClientCount() < 1:
        if time.monotonic() > deadline:
            os._exit(3)
        time.sleep(0.01)
    ms = ev["t"] // 1000
    cuts = np.flatnonzero(np.diff(ms)) + 1  # one packet per millisecond of events
    for part in np.split(ev, cuts):
        store = dv.EventStore()
        for t, x, y, p in zip(part["t"].tolist(), part["x"].tolist(), part["y"].tolist(),
                              part["p"].tolist(), strict=True):
            store.push_back(t, x, y, bool(p))
        writer.writeEvents(store)
    while writer.getQueuedPacketCount() > 0:
        time.sleep(0.01)
    if stop_after > 0:  # the test kills this process mid-stream, the client connected
        time.sleep(3600)
    while writer.getClientCount() > 0 and time.monotonic() < deadline:
        time.sleep(0.05)  # the whole stream: until the client has it and hangs up
    os._exit(0)


if __name__ == "__main__":
    serve(int(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]))
