"""`edge-ttc listen`: the robot-side monitor. Decoded frames as lines, counters on exit.

Also ``python -m firmware_bridge`` (``main``), where edge-ttc is not installed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from dataclasses import fields
from typing import Any, BinaryIO, TextIO

from firmware_bridge.errors import BridgeError

HELP = "print the frames arriving on a serial port (the controller's view of the alert line)"


class ListenError(BridgeError):
    """The port cannot be opened or read."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--serial", required=True, metavar="PORT",
                        help="device path, pyserial URL, or - for raw bytes on stdin")
    parser.add_argument("--baud", type=int, default=921600, help="line rate (default 921600)")
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    parser.add_argument("--count", type=int, default=0, metavar="N",
                        help="stop after N frames (default: run until EOF, device loss, ^C)")
    parser.add_argument("--duration", type=float, default=0.0, metavar="S",
                        help="stop after S seconds")


class _StopListeningError(Exception):
    pass


def _on_term(signum: int, frame: object) -> None:
    raise _StopListeningError


def record(msg: Any) -> dict[str, Any]:
    """A message as the flat dict both listeners print: type, seq, t_us, then its fields."""
    from firmware_bridge import protocol as proto

    out: dict[str, Any] = {"type": proto.SPEC_OF[type(msg)].name, "seq": msg.seq, "t_us": msg.t_us}
    out |= {f.name: getattr(msg, f.name) for f in fields(msg) if f.name not in ("seq", "t_us")}
    return out


def _text(rec: dict[str, Any]) -> str:
    from firmware_bridge import protocol as proto

    parts = [rec["type"]] + [f"{k}={v}" for k, v in rec.items() if k != "type"]
    if rec["type"] == "ALERT":
        tau = "sat" if rec["tau_100us"] == 0xFFFF else f"{rec['tau_100us'] / 10:.1f}ms"
        flags = proto.AlertFlags(rec["flags"] & 7)
        parts.append(f"(tau={tau} flags={flags.name or '-'})")
    return " ".join(parts)


def _emit(rec: dict[str, Any], as_json: bool, out: TextIO) -> None:
    out.write((json.dumps(rec) if as_json else _text(rec)) + "\n")
    out.flush()


class _Reader:
    """Bytes from stdin or a pyserial port, with a short timeout so stop conditions are seen."""

    def __init__(self, port: str, baud: int):
        self.stdin: BinaryIO | None = None
        self.ser: Any = None
        if port == "-":
            self.stdin = sys.stdin.buffer
            return
        import serial

        try:
            self.ser = serial.serial_for_url(port, baudrate=baud, timeout=0.1)
        except (serial.SerialException, ValueError) as exc:
            raise ListenError(f"cannot open {port}: {exc}") from None

    def read(self) -> bytes | None:
        """Some bytes, b"" on timeout, None at EOF or when the device went away."""
        if self.stdin is not None:
            try:
                data = os.read(self.stdin.fileno(), 4096)
            except OSError:  # EIO: the other end of a pty is gone
                return None
            return data or None
        try:
            return self.ser.read(max(1, self.ser.in_waiting))
        except OSError:  # SerialException: device unplugged
            return None

    def close(self) -> None:
        if self.ser is not None:
            self.ser.close()


def run(args: argparse.Namespace) -> int:
    from firmware_bridge.codec import FrameDecoder

    out = sys.stdout
    dec = FrameDecoder()
    reader = _Reader(args.serial, args.baud)
    nbytes = frames = 0
    deadline = time.monotonic() + args.duration if args.duration > 0 else None
    old = signal.signal(signal.SIGTERM, _on_term)
    try:
        while not (args.count and frames >= args.count):
            if deadline is not None and time.monotonic() >= deadline:
                break
            data = reader.read()
            if data is None:
                break
            nbytes += len(data)
            for msg in dec.feed(data):
                _emit(record(msg), args.json, out)
                frames += 1
                if args.count and frames >= args.count:
                    break
    except (_StopListeningError, KeyboardInterrupt):
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        reader.close()
        counters = {"type": "COUNTERS", "bytes": nbytes, **dec.stats.as_dict()}
        if args.json:
            out.write(json.dumps(counters) + "\n")
        else:
            out.write(" ".join(["COUNTERS"] + [f"{k}={v}" for k, v in counters.items()
                                               if k != "type"]) + "\n")
        out.flush()
    return 0


def main(argv: list[str] | None = None) -> int:
    """The listener as a program of its own: a bad port is one line on stderr, exit status 2."""
    parser = argparse.ArgumentParser(prog="python -m firmware_bridge", description=HELP)
    configure(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except BridgeError as exc:
        print(f"firmware_bridge: error: {exc}", file=sys.stderr)
        return 2
