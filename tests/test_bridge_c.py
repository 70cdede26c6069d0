"""The C decoder, compiled here with every C compiler present, against the Python codec.

Both decoders get the same byte streams; their frames and counters must be identical.
"""

from __future__ import annotations

import os
import random
import subprocess

import pytest
from bridge_util import (
    C_DIR,
    CFLAGS,
    VECTORS,
    build_listener,
    compilers,
    cxx_for,
    python_view,
    random_message,
    run_c,
    san_env,
    sanitizer_works,
    vector_bytes,
)

from edge_ttc.cli import main as _cli_main  # noqa: F401  (the CLI must import cleanly)
from firmware_bridge import protocol as proto
from firmware_bridge.cli_listen import record
from firmware_bridge.codec import cobs_encode, crc16, encode, hello, pack

CCS = compilers()
NO_CC = "no C compiler (clang, gcc or cc) on PATH: the C decoder cannot be built here"


@pytest.fixture(scope="module", params=CCS or [None], ids=lambda c: c or "none")
def cc(request):
    if request.param is None:
        pytest.skip(NO_CC)
    return request.param


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("bridge_c")


@pytest.fixture(scope="module")
def listener(cc, build_dir):
    return build_listener(cc, build_dir)


def _scale() -> float:
    return float(os.environ.get("EDGE_TTC_SLOW_SCALE", "1"))


def _crafted(payload: bytes) -> bytes:
    return cobs_encode(payload + crc16(payload).to_bytes(2, "little")) + b"\x00"


def hostile_stream(seed: int, n_frames: int = 3000) -> bytes:
    """Frames of every kind the decoders must reject or accept, with noise between them."""
    rng = random.Random(seed)
    good = bytes(pack(proto.Alert(5, 1, 1, 1, 1, 1, 1, 0)))
    out = bytearray(encode(hello(session=1)))
    for _ in range(n_frames):
        r = rng.random()
        if r < 0.55:
            out += encode(random_message(rng, good_hello=rng.random() < 0.9))
        elif r < 0.62:
            out += _crafted(bytes([rng.randrange(2, 256)]) + good[1:])  # bad version
        elif r < 0.67:
            out += _crafted(b"\x01" + bytes([rng.randrange(4, 256)]) + good[2:])  # unknown type
        elif r < 0.72:
            out += _crafted(good[: rng.randrange(0, len(good))])  # short / wrong length
        elif r < 0.80:
            f = bytearray(encode(random_message(rng)))
            f[rng.randrange(len(f) - 1)] ^= 1 << rng.randrange(8)  # bit flip on the wire
            out += f
        elif r < 0.85:
            out += bytes(rng.randrange(1, 256) for _ in range(rng.randrange(40, 700)))  # overrun
        elif r < 0.90:
            f = encode(random_message(rng))
            out += f[: rng.randrange(1, len(f))]  # truncated, glued to what follows
        else:
            out += bytes(0 if rng.random() < 0.1 else rng.randrange(256)
                         for _ in range(rng.randrange(1, 80)))
    return bytes(out)


def test_known_vectors_through_c(listener):
    stream = b"".join(vector_bytes(h) for _, h in VECTORS)
    recs, counters = run_c(listener, stream)
    assert recs == [record(m) for m, _ in VECTORS]
    assert (recs, counters) == python_view(stream)


def test_random_round_trips_through_c(listener):
    rng = random.Random(4)
    msgs = [random_message(rng) for _ in range(10_000)]
    stream = b"".join(encode(m) for m in msgs)
    recs, counters = run_c(listener, stream)
    assert recs == [record(m) for m in msgs]
    assert counters["frames"] == 10_000 and counters["bytes"] == len(stream)


def test_hostile_stream_same_frames_and_counters_as_python(listener):
    stream = hostile_stream(seed=21)
    c_view, py_view = run_c(listener, stream), python_view(stream)
    assert c_view == py_view
    counters = c_view[1]
    for name, _ in proto.COUNTERS:  # every path of both decoders was exercised
        assert counters[name] > 0, name


def test_sanitized_build_on_random_garbage(cc, build_dir):
    why = sanitizer_works(cc, build_dir)
    if why:
        pytest.skip(why)
    exe = build_listener(cc, build_dir, sanitize=True)
    rng = random.Random(22)
    n = max(100_000, int(200_000 * _scale()))
    garbage = bytes(rng.randrange(256) for _ in range(n))
    zeroish = bytes(0 if rng.random() < 0.05 else rng.randrange(256) for _ in range(n))
    stream = garbage + zeroish + hostile_stream(seed=23)
    assert len(garbage) >= 100_000
    assert run_c(exe, stream, env=san_env()) == python_view(stream)


API_TEST = r"""
#include <stdio.h>
#include <string.h>
#include "edge_ttc_link.h"
#define CHECK(c) \
    do { if (!(c)) { printf("FAIL %s:%d %s\n", __FILE__, __LINE__, #c); return 1; } } while (0)
int main(void) {
    static uint8_t buf[ETL_MAX_PAYLOAD];
    static uint8_t small[ETL_MAX_PAYLOAD - 1];
    etl_decoder d;
    etl_msg m;
    const uint8_t check[] = "123456789";
    const uint8_t frame[] = {VECTOR};
    size_t i;
    int frames = 0;
    CHECK(etl_decoder_init(&d, small, sizeof small) == -1);
    CHECK(etl_decoder_init(&d, NULL, sizeof buf) == -1);
    CHECK(etl_decoder_init(NULL, buf, sizeof buf) == -1);
    CHECK(etl_decoder_init(&d, buf, sizeof buf) == 0);
    CHECK(etl_crc16(check, 9) == ETL_CRC_CHECK);
    for (i = 0; i < sizeof frame; i++) {
        etl_result r = etl_feed(&d, frame[i], &m);
        CHECK(r == (i + 1 == sizeof frame ? ETL_FRAME : ETL_NONE));
        frames += r == ETL_FRAME;
    }
    CHECK(frames == 1 && m.h.type == ETL_TYPE_ALERT && m.u.alert.tau_100us == 123);
    CHECK(m.u.alert.impact_x_mm == -5 && d.peer == ETL_PEER_UNKNOWN);
    for (i = 0; i < 100; i++) {
        CHECK(etl_feed(&d, 0x01, &m) == (i == ETL_MAX_ENCODED ? ETL_ERR_OVERRUN : ETL_NONE));
    }
    CHECK(etl_feed(&d, 0x00, &m) == ETL_NONE && d.counters.overrun == 1);
    etl_feed(&d, 0x07, &m);
    etl_decoder_reset(&d);
    for (i = 0; i < sizeof frame; i++) etl_feed(&d, frame[i], &m);
    CHECK(d.counters.frames == 2 && d.counters.bad_cobs == 0);
    CHECK(strcmp(etl_result_name(ETL_ERR_CRC), "bad_crc") == 0);
    printf("OK\n");
    return 0;
}
"""


def test_c_api_init_crc_overrun_reset(cc, build_dir):
    vec = ", ".join(f"0x{b:02x}" for b in vector_bytes(VECTORS[0][1]))
    src = build_dir / f"api_test_{cc}.c"
    src.write_text(API_TEST.replace("{VECTOR}", "{" + vec + "}"))
    exe = build_dir / f"api_test_{cc}"
    subprocess.run([cc, *CFLAGS, f"-I{C_DIR}", "-o", str(exe), str(src),
                    str(C_DIR / "edge_ttc_link.c")], check=True)
    res = subprocess.run([str(exe)], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == "OK", res.stdout


ARDUINO_SHIM = r"""
// Just enough of Arduino.h to run the sketch on the host: Serial reads stdin, pins print.
#include <cstdio>
#include <cstdint>
#define HIGH 1
#define LOW 0
#define OUTPUT 1
static unsigned long fake_ms = 0;
unsigned long millis() { return fake_ms; }
void pinMode(int, int) {}
static int pins[64];
void digitalWrite(int pin, int v) {
    if (pins[pin] != v) { std::printf("t=%lu pin%d=%d\n", fake_ms, pin, v); }
    pins[pin] = v;
}
struct FakeSerial {
    int pending = -2;
    void begin(long) {}
    int available() { if (pending == -2) pending = std::getchar(); return pending >= 0; }
    int read() { int c = pending; pending = -2; return c; }
} Serial;
"""

SKETCH_MAIN = r"""
#include "alert_controller.ino"
int main() {
    setup();
    for (int i = 0; i < 400; i++) { loop(); fake_ms += 1; }
    return 0;
}
"""


def test_example_sketch_acts_on_alert_only_after_a_good_hello(cc, build_dir):
    cxx = cxx_for(cc)
    if cxx is None:
        pytest.skip(f"no C++ compiler beside {cc} to build the Arduino sketch on the host")
    shim, main = build_dir / "Arduino.h", build_dir / "sketch_main.cpp"
    shim.write_text(ARDUINO_SHIM)
    main.write_text(SKETCH_MAIN)
    sketch = C_DIR.parent / "examples" / "alert_controller" / "alert_controller.ino"
    obj = build_dir / f"etl_{cc}.o"
    exe = build_dir / f"sketch_{cc}"
    subprocess.run([cc, *CFLAGS, "-c", "-o", str(obj), str(C_DIR / "edge_ttc_link.c")],
                   check=True)
    subprocess.run([cxx, "-std=c++11", "-Wall", "-Wextra", "-Werror", f"-I{C_DIR}",
                    f"-I{sketch.parent}", "-include", str(shim), str(main), str(obj),
                    "-o", str(exe)], check=True)

    imminent = proto.Alert(250, 2, 5, 200, 200, 10, -20, int(proto.AlertFlags.IMMINENT))
    far = proto.Alert(5000, 2, 5, 200, 200, 10, -20, 0)

    def pins(stream: bytes) -> str:
        return subprocess.run([str(exe)], input=stream, capture_output=True,
                              check=True).stdout.decode()

    assert "pin13=1" not in pins(encode(imminent))  # no HELLO yet: do not act
    bad = proto.Hello(1, proto.SCHEMA_HASH ^ 0xFF, session=3)
    assert "pin13=1" not in pins(encode(bad) + encode(imminent))  # another schema: refuse
    out = pins(encode(hello(session=3)) + encode(far) + encode(imminent))
    assert "pin12=1" in out and "pin13=1" in out and "pin13=0" in out  # braces, then releases
