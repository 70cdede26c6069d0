"""Encode + write time per ALERT on a pty, against raw os.write and pyserial; prints JSON.

    edge-ttc bench serial [--count 3000] [--rate 1000] [--out FILE] [--json]

Every writer writes the same pty's slave; a reader in another process drains the master (a
reader thread here would compete for the GIL) and reports the bytes it got, so every frame is
accounted for. Ticks are paced at --rate per second like the real-time loop (0: back to back);
each tick times every writer once, in rotating order, so all of them see the same load.
Figures, in µs per frame:
  encode_only   codec.encode() of an ALERT: pack, CRC, COBS (no I/O), back to back and paced
  os_write      os.write() of a pre-encoded frame: the OS floor (never blocks when paced)
  pyserial      serial.Serial.write() of a pre-encoded frame (blocking pyserial default)
  link_send     SerialLink.send(): pack + encode + non-blocking write, what the runtime calls
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
import tty
from collections.abc import Callable

import serial

from firmware_bridge import protocol as proto
from firmware_bridge.codec import encode
from firmware_bridge.link import LinkConfig, Sent, SerialLink

DRAIN = """
import os, sys
n = 0
while True:
    try:
        b = os.read(0, 65536)
    except OSError:
        break
    if not b:
        break
    n += len(b)
print(n)
"""


def _alerts(n: int) -> list[proto.Alert]:
    # Varying fields, so no cache or constant folding flatters the encoder.
    return [proto.Alert.from_estimate(0.0005 * (i % 900), i % 4, i % 12, (i % 97) / 96,
                                      (i % 89) / 88, (i % 300) - 150, 150 - (i % 300),
                                      int(i % 50 == 0)) for i in range(n)]


def _summary(ns: list[int]) -> dict[str, float]:
    s = sorted(ns)
    q = statistics.quantiles(s, n=100, method="inclusive")
    return {"median_us": round(statistics.median(s) / 1e3, 2), "p99_us": round(q[98] / 1e3, 2),
            "max_us": round(s[-1] / 1e3, 2), "n": len(s)}


def _interleaved(fns: dict[str, Callable[[int], object]], n: int, rate: float
                 ) -> dict[str, list[int]]:
    """Time every fn once per tick, in a rotating order: all see the same machine load, and
    each takes its turn at being first after the sleep (caches cold)."""
    names = list(fns)
    out = {k: [0] * n for k in names}
    period = 1.0 / rate if rate > 0 else 0.0
    next_t = time.perf_counter()
    for i in range(n):
        if period:
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        r = i % len(names)
        for name in names[r:] + names[:r]:
            fn = fns[name]
            t0 = time.perf_counter_ns()
            fn(i)
            out[name][i] = time.perf_counter_ns() - t0
    return out


def measure(count: int, rate: float) -> dict:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    tty.setraw(slave)  # as pyserial and the link do: no ONLCR turning 0x0A into 0x0D 0x0A
    reader = subprocess.Popen([sys.executable, "-c", DRAIN], stdin=master, stdout=subprocess.PIPE)
    os.close(master)
    alerts = _alerts(count)
    frames = [encode(a, seq=i) for i, a in enumerate(alerts)]

    fd = os.open(path, os.O_WRONLY | os.O_NOCTTY)  # blocking, so --rate 0 cannot fail it
    ser = serial.Serial(path, 921600)
    link = SerialLink(LinkConfig(path, hello_interval_s=0))
    if not link.start(wait_connected_s=5.0):
        raise SystemExit(f"link could not open {path}")
    link.flush(2.0)
    outcomes = {s.name: 0 for s in Sent}
    internal: list[int] = []

    def send(i: int) -> None:
        outcomes[link.send(alerts[i]).name] += 1
        internal.append(link.last_send_ns)

    burst = _interleaved({"encode_only": lambda i: encode(alerts[i], seq=i)}, count, 0)
    t = _interleaved({
        "encode_only_paced": lambda i: encode(alerts[i], seq=i),
        "os_write": lambda i: os.write(fd, frames[i]),
        "pyserial_write": lambda i: ser.write(frames[i]),
        "link_send": send,
    }, count, rate)
    link.flush(5.0)
    link.close()
    ser.close()
    os.close(fd)
    stats = link.stats
    written = 2 * sum(len(f) for f in frames) + stats.bytes_written
    os.close(slave)
    got = int(reader.communicate(timeout=30)[0])

    med_raw = statistics.median(t["os_write"])
    return {
        "benchmark": "serial",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "loadavg_1min": round(os.getloadavg()[0], 2)},
        "count": count, "rate_hz": rate, "alert_wire_bytes": len(frames[0]),
        "encode_only": _summary(burst["encode_only"]),
        **{k: _summary(v) for k, v in t.items()},
        "link_send_internal": _summary(internal),
        "ratio_link_send_to_os_write_median": round(statistics.median(t["link_send"]) / med_raw,
                                                    2),
        "ratio_pyserial_to_os_write_median": round(
            statistics.median(t["pyserial_write"]) / med_raw, 2),
        "link_outcomes": outcomes,
        "link_dropped": stats.dropped,
        "bytes_written": written, "bytes_read_by_other_process": got,
        "all_bytes_accounted": got == written,
    }


HELP = "encode + write time per ALERT on a pty, against raw os.write and pyserial"


def configure(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--count", type=int, default=3000, help="ALERTs per writer")
    ap.add_argument("--rate", type=float, default=1000.0, help="sends per second; 0 = unpaced")
    ap.add_argument("--out", help="also write the JSON here")


def run(args: argparse.Namespace) -> dict:
    """``edge-ttc bench serial``: :func:`measure` with the command line's figures."""
    report = measure(args.count, args.rate)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(json.dumps(report, indent=2) + "\n")
    return report


# `python -m firmware_bridge.bench`: the robot side's computer has firmware_bridge, not edge-ttc
if __name__ == "__main__":
    _ap = argparse.ArgumentParser(description=HELP)
    configure(_ap)
    print(json.dumps(run(_ap.parse_args()), indent=2))
