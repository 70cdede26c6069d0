"""Shared helpers of the firmware_bridge tests: vectors, random messages, C builds, listeners."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import ClassVar

from firmware_bridge import gen_header
from firmware_bridge import protocol as proto
from firmware_bridge.cli_listen import record

REPO = Path(__file__).resolve().parents[1]
C_DIR = gen_header.HERE / "c"
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion", "-Wshadow"]
SANFLAGS = ["-O1", "-g", "-fno-omit-frame-pointer", "-fsanitize=address,undefined",
            "-fno-sanitize-recover=all"]

# Known vectors, worked by hand from PROTOCOL.md's layout tables (the first one is the worked
# example there, block by block). The HELLO vector pins SCHEMA_HASH 0x26346568 (bytes
# 68 65 34 26): changing the layout changes it, and these vectors must then be re-derived.
VECTORS: list[tuple[proto.Message, str]] = [
    (proto.Alert(123, 1, 2, 200, 100, -5, 7, 1, seq=3, t_us=99),
     "04 01 02 03 02 63 01 01 02 7b 08 01 02 c8 64 fb ff 07 04 01 fa 4c 00"),
    (proto.Hello(1, 0x26346568, 0x0A0B0C0D, 0x1234, 0, seq=0, t_us=0),
     "03 01 01 01 01 01 01 01 0c 01 68 65 34 26 0d 0c 0b 0a 34 12 01 03 d4 ea 00"),
    (proto.Status(60000, 1000, 2, 3, 0, 950, 0x0A0B0C0D, seq=0xFFFF, t_us=0xFFFFFFFF),
     "0b 01 03 ff ff ff ff ff ff 60 ea 01 03 e8 03 01 02 02 01 01 02 03 01 01 01 01 01 01 03 "
     "b6 03 01 07 0d 0c 0b 0a fb e6 00"),
    (proto.Alert(0xFFFF, 3, 11, 255, 0, -32768, 32767, 7, seq=0x0100, t_us=0x01020304),
     "03 01 02 0b 01 04 03 02 01 ff ff 03 0b ff 01 07 80 ff 7f 07 f5 5a 00"),
]


def vector_bytes(hexstr: str) -> bytes:
    return bytes.fromhex(hexstr)


def random_message(rng: random.Random, good_hello: bool = True) -> proto.Message:
    spec = rng.choice(proto.MESSAGES)
    values = {}
    for f in spec.fields:
        lo, hi = f.bounds
        # Edges are where packing bugs live: pick them often.
        values[f.name] = rng.choice([lo, hi, 0, rng.randint(lo, hi), rng.randint(lo, hi)])
    if spec is proto.HELLO and good_hello:
        values["proto_version"] = proto.PROTOCOL_VERSION
        values["schema_hash"] = proto.SCHEMA_HASH
    cls = proto.CLASS_OF[spec.name]
    return cls(**values, seq=rng.randint(0, 0xFFFF), t_us=rng.randint(0, 0xFFFFFFFF))


def textbook_crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE straight from its definition: MSB first, poly 0x1021, init 0xFFFF."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def compilers() -> list[str]:
    """clang and gcc when both exist (both are tested), else whichever C compiler there is."""
    found = [c for c in ("clang", "gcc") if shutil.which(c)]
    if not found and shutil.which("cc"):
        found = ["cc"]
    return found


def cxx_for(cc: str) -> str | None:
    name = {"clang": "clang++", "gcc": "g++"}.get(cc, "c++")
    return shutil.which(name)


def build_listener(cc: str, out_dir: Path, sanitize: bool = False) -> Path:
    exe = out_dir / f"edge-ttc-listen-{cc}{'-san' if sanitize else ''}"
    flags = CFLAGS + (SANFLAGS if sanitize else ["-O2"])
    cmd = [cc, *flags, "-o", str(exe), str(C_DIR / "listen.c"), str(C_DIR / "edge_ttc_link.c")]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed:\n{res.stderr}")
    return exe


def sanitizer_works(cc: str, out_dir: Path) -> str | None:
    """None if cc can build and run an ASan/UBSan program here, else why not."""
    src = out_dir / "probe.c"
    src.write_text("int main(void) { return 0; }\n")
    exe = out_dir / f"probe-{cc}"
    res = subprocess.run([cc, *SANFLAGS, "-o", str(exe), str(src)], capture_output=True, text=True)
    if res.returncode != 0:
        return f"{cc} cannot link -fsanitize=address,undefined here: {res.stderr.strip()[:200]}"
    run = subprocess.run([str(exe)], capture_output=True, text=True, env=san_env())
    if run.returncode != 0:
        return f"ASan programs do not run here: {run.stderr.strip()[:200]}"
    return None


def san_env() -> dict[str, str]:
    env = dict(os.environ)
    env["ASAN_OPTIONS"] = "abort_on_error=0:halt_on_error=1:exitcode=99"
    env["UBSAN_OPTIONS"] = "halt_on_error=1:print_stacktrace=1:exitcode=98"
    return env


def run_c(exe: Path, data: bytes, env: dict[str, str] | None = None) -> tuple[list[dict], dict]:
    res = subprocess.run([str(exe), "--json", "-"], input=data, capture_output=True, env=env,
                         timeout=120)
    assert res.returncode == 0, f"{exe.name} exit {res.returncode}: {res.stderr.decode()[-2000:]}"
    return split_counters([json.loads(line) for line in res.stdout.decode().splitlines()])


def split_counters(lines: list[dict]) -> tuple[list[dict], dict]:
    assert lines and lines[-1]["type"] == "COUNTERS", f"no COUNTERS line at the end: {lines[-3:]}"
    return lines[:-1], lines[-1]


def python_view(data: bytes) -> tuple[list[dict], dict]:
    """What the Python decoder makes of a stream, in the listeners' JSON shape."""
    from firmware_bridge.codec import FrameDecoder

    dec = FrameDecoder()
    recs = [record(m) for m in dec.feed(data)]
    return recs, {"type": "COUNTERS", "bytes": len(data), **dec.stats.as_dict()}


def listener_cmd(kind: str, c_exe: Path | None, port: str) -> list[str]:
    if kind == "c":
        assert c_exe is not None
        return [str(c_exe), "--json", port]
    return [sys.executable, "-m", "edge_ttc.cli", "listen", "--serial", port, "--json"]


class Listener:
    """A listener in its own process (a reader thread here would see GIL delays of 4-60 ms)."""

    live: ClassVar[list[Listener]] = []  # killed by kill_leftovers() if a test fails half way

    def __init__(self, cmd: list[str], out: Path, stdin: int | None = None):
        self.out = out
        self._fh = open(out, "wb")  # noqa: SIM115 - lives as long as the process
        self.proc = subprocess.Popen(cmd, stdin=stdin, stdout=self._fh, stderr=subprocess.PIPE,
                                     cwd=REPO)
        Listener.live.append(self)

    @classmethod
    def kill_leftovers(cls) -> None:
        for lst in cls.live:
            if lst.proc.poll() is None:
                lst.proc.kill()
                lst.proc.wait()
        cls.live.clear()

    def lines(self) -> list[dict]:
        text = self.out.read_text() if self.out.exists() else ""
        return [json.loads(x) for x in text.splitlines() if x.strip()]

    def wait_lines(self, n: int, timeout: float = 20.0) -> list[dict]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self.lines()
            if len(got) >= n:
                return got
            if self.proc.poll() is not None:
                break
            time.sleep(0.01)
        err = self.proc.stderr.read().decode() if self.proc.poll() is not None else ""
        raise AssertionError(f"listener gave {len(self.lines())} lines, wanted {n}; {err}")

    def stop(self, timeout: float = 10.0) -> tuple[list[dict], dict]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError("listener did not stop on SIGTERM") from None
        self._fh.close()
        self.proc.stderr.close()
        assert self.proc.returncode == 0, f"listener exit {self.proc.returncode}"
        return split_counters(self.lines())


class Pty:
    """A pty whose slave is reachable at a stable symlink, like /dev/serial/by-id/... for a USB
    adapter. "Unplugging" removes the link and closes our slave end; a new ``Pty`` behind the
    same link is "plugging back in"."""

    def __init__(self, link: Path):
        self.master, self.slave = os.openpty()
        tmp = link.with_suffix(".new")
        tmp.unlink(missing_ok=True)
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, link)
        self.link = link

    def start_listener(self, kind: str, c_exe: Path | None, out: Path) -> Listener:
        lst = Listener(listener_cmd(kind, c_exe, "-"), out, stdin=self.master)
        os.close(self.master)  # the listener now holds the only master: its exit is a hang-up
        self.master = -1
        return lst

    def unplug(self) -> None:
        self.link.unlink(missing_ok=True)
        if self.slave >= 0:  # ours; the link still holds its own until it notices
            os.close(self.slave)
            self.slave = -1
