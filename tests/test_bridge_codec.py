"""The Python codec: known vectors, round trips, every split, garbage, bit flips, independence."""

from __future__ import annotations

import itertools
import math
import random
import struct

import pytest
from bridge_util import VECTORS, random_message, textbook_crc16, vector_bytes
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge import protocol as proto
from firmware_bridge.codec import (
    FrameDecoder,
    ProtocolError,
    cobs_decode,
    cobs_encode,
    crc16,
    encode,
    hello,
    pack,
)

STREAM = b"".join(vector_bytes(h) for _, h in VECTORS)
EXPECTED = [m for m, _ in VECTORS]


def _good_hello_first() -> bytes:
    # A matching HELLO ahead of a stream, so the decoder's peer check is satisfied.
    return encode(hello(session=1))


def test_crc_variant_and_check_value():
    assert crc16(b"123456789") == 0x29B1 == proto.CRC_CHECK
    assert textbook_crc16(b"123456789") == 0x29B1
    rng = random.Random(7)
    for n in range(64):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert crc16(data) == textbook_crc16(data)


@pytest.mark.parametrize(("msg", "wire"), VECTORS, ids=[f"{type(m).__name__}{i}"
                                                          for i, (m, _) in enumerate(VECTORS)])
def test_known_vectors(msg, wire):
    data = vector_bytes(wire)
    assert encode(msg) == data
    assert FrameDecoder().feed(data) == [msg]


def test_pinned_schema_and_sizes():
    assert proto.SCHEMA_HASH == 0x26346568  # re-derive VECTORS if the layout changes
    assert proto.ALERT.wire_size == 23 <= 24
    assert len(encode(random_message(random.Random(1)))) <= proto.MAX_ENCODED + 1
    assert (proto.HELLO.wire_size, proto.STATUS.wire_size) == (25, 40)


def test_cobs_matches_the_cobs_package():
    rng = random.Random(3)
    lengths = [*range(0, 300), 253, 254, 255, 508, 509, 762, 1000]
    for n in lengths:
        for alphabet in (range(256), range(1, 256), (0, 1, 2)):
            data = bytes(rng.choice(alphabet) for _ in range(n))
            enc = cobs_encode(data)
            assert b"\x00" not in enc
            assert enc == cobs.encode(data), n
            assert cobs_decode(enc) == data == cobs.decode(enc)


def test_ten_thousand_random_round_trips():
    rng = random.Random(20261212)
    msgs = [random_message(rng) for _ in range(10_000)]
    frames = [encode(m) for m in msgs]
    for m, f in zip(msgs[:2000], frames[:2000], strict=True):
        assert FrameDecoder().feed(f) == [m]
    dec = FrameDecoder()
    out = []
    stream = b"".join(frames)
    pos = 0
    while pos < len(stream):  # random chunking: 1..97 bytes at a time
        step = rng.randint(1, 97)
        out += dec.feed(stream[pos : pos + step])
        pos += step
    assert out == msgs
    assert dec.stats.errors == 0 and dec.stats.frames == 10_000


def test_every_frame_split_at_every_byte_boundary():
    for msg, wire in VECTORS:
        data = vector_bytes(wire)
        for k in range(len(data) + 1):
            dec = FrameDecoder()
            assert dec.feed(data[:k]) + dec.feed(data[k:]) == [msg], k
    for k in range(len(STREAM) + 1):
        dec = FrameDecoder()
        assert dec.feed(STREAM[:k]) + dec.feed(STREAM[k:]) == EXPECTED, k
    dec = FrameDecoder()
    assert [m for b in STREAM for m in dec.feed(bytes([b]))] == EXPECTED


def _garbage(rng: random.Random, n: int) -> bytes:
    # Zeros often enough that garbage also looks like short and broken frames.
    return bytes(0 if rng.random() < 0.1 else rng.randrange(1, 256) for _ in range(n))


def test_garbage_between_frames_ended_by_a_delimiter():
    rng = random.Random(11)
    msgs = [random_message(rng) for _ in range(500)]
    parts = [_good_hello_first()]
    for m in msgs:
        parts += [_garbage(rng, rng.randint(0, 80)), b"\x00", encode(m)]
    dec = FrameDecoder()
    out = dec.feed(b"".join(parts))
    assert out[1:] == msgs
    assert dec.stats.errors > 100  # the garbage was seen, counted, and skipped


def test_garbage_glued_to_a_frame_costs_that_frame_only():
    rng = random.Random(12)
    msgs = [random_message(rng) for _ in range(400)]
    parts, want = [_good_hello_first()], []
    for i, m in enumerate(msgs):
        if i % 2:
            parts.append(_garbage(rng, rng.randint(1, 60)).rstrip(b"\x00") or b"\x55")
        else:
            want.append(m)  # no garbage in front: must survive
        parts.append(encode(m))
    dec = FrameDecoder()
    out = dec.feed(b"".join(parts))[1:]
    assert [m for m in out if m in want] == want
    assert all(m in want for m in out)  # nothing invented by the garbage


def test_overlong_frame_is_an_overrun_and_the_next_frame_survives():
    msg = EXPECTED[0]
    dec = FrameDecoder()
    assert dec.feed(b"\x01" * 1000) == []
    assert dec.feed(b"\x01" * 1000 + b"\x00" + encode(msg)) == [msg]
    assert dec.stats.overrun == 1 and dec.stats.frames == 1


def _reframe(payload: bytes) -> bytes:
    return cobs_encode(payload) + b"\x00"


def test_every_single_bit_flip_in_the_payload_is_a_bad_crc():
    for msg, wire in VECTORS:
        payload = cobs.decode(vector_bytes(wire)[:-1])
        for bit in range(len(payload) * 8):
            bad = bytearray(payload)
            bad[bit // 8] ^= 1 << (bit % 8)
            dec = FrameDecoder()
            assert dec.feed(_reframe(bytes(bad))) == [], (msg, bit)
            assert dec.stats.bad_crc == 1


def test_all_double_and_sampled_triple_bit_flips_are_caught():
    payload = cobs.decode(vector_bytes(VECTORS[0][1])[:-1])
    nbits = len(payload) * 8
    rng = random.Random(5)
    triples = [tuple(rng.sample(range(nbits), 3)) for _ in range(3000)]
    for bits in itertools.chain(itertools.combinations(range(nbits), 2), triples):
        bad = bytearray(payload)
        for b in bits:
            bad[b // 8] ^= 1 << (b % 8)
        dec = FrameDecoder()
        assert dec.feed(_reframe(bytes(bad))) == [], bits
        assert dec.stats.bad_crc == 1


def test_every_bit_flip_on_the_wire_delivers_nothing():
    for msg, wire in VECTORS:
        data = vector_bytes(wire)[:-1]  # the delimiter is appended after the flip
        for bit in range(len(data) * 8):
            bad = bytearray(data)
            bad[bit // 8] ^= 1 << (bit % 8)
            dec = FrameDecoder()
            assert dec.feed(bytes(bad) + b"\x00") == [], (msg, bit)
            assert dec.stats.errors >= 1


def test_independent_decode_with_cobs_package_and_textbook_crc():
    # Layouts typed in from PROTOCOL.md's tables, not taken from protocol.py.
    layouts = {
        1: ("<BBHIBIIHH", "proto_version schema_hash model_id session reconnects"),
        2: ("<BBHIHBBBBhhB",
            "tau_100us r_bin theta_bin r_conf theta_conf impact_x_mm impact_y_mm flags"),
        3: ("<BBHIIIIIIII", "uptime_ms frames_sent frames_dropped deadline_misses "
                            "dropped_events last_step_us model_id"),
    }
    rng = random.Random(9)
    for _ in range(2000):
        msg = random_message(rng)
        frame = encode(msg)
        assert frame[-1] == 0 and b"\x00" not in frame[:-1]
        payload = cobs.decode(frame[:-1])
        assert textbook_crc16(payload[:-2]) == int.from_bytes(payload[-2:], "little")
        fmt, names = layouts[payload[1]]
        assert struct.calcsize(fmt) == len(payload) - 2
        version, _type, seq, t_us, *body = struct.unpack(fmt, payload[:-2])
        assert (version, seq, t_us) == (1, msg.seq, msg.t_us)
        assert dict(zip(names.split(), body, strict=True)) == {
            n: getattr(msg, n) for n in names.split()}


def test_crafted_frames_are_counted_by_cause():
    def frame(payload: bytes) -> bytes:
        return _reframe(payload + crc16(payload).to_bytes(2, "little"))

    good = bytes(pack(EXPECTED[0]))
    dec = FrameDecoder()
    stream = (frame(b"\x02" + good[1:]) + frame(b"\x01\x09" + good[2:]) + frame(good[:-1])
              + frame(b"\x01\x02") + b"\x05\x01\x00")
    assert dec.feed(stream) == []
    s = dec.stats
    assert (s.bad_version, s.unknown_type, s.bad_length, s.bad_cobs) == (1, 1, 2, 1)


def test_peer_with_another_schema_is_refused_until_a_good_hello():
    dec = FrameDecoder()
    alert = EXPECTED[0]
    assert dec.feed(encode(alert)) == [alert] and dec.peer_ok is None
    other = proto.Hello(1, proto.SCHEMA_HASH ^ 1, session=5)
    assert dec.feed(encode(other) + encode(alert)) == []
    assert dec.stats.peer_mismatch == 2 and dec.peer_ok is False
    good = hello(session=6)
    assert dec.feed(encode(good) + encode(alert)) == [good, alert]
    assert dec.peer_ok is True


def test_sequence_gaps_are_counted_and_a_new_session_restarts_them():
    dec = FrameDecoder()
    a = EXPECTED[0]
    seqs = [10, 11, 14, 0xFFFF, 0, 1]
    dec.feed(b"".join(encode(a, seq=s) for s in seqs))
    assert dec.stats.seq_lost == 2 + (0xFFFF - 14 - 1)
    dec.feed(encode(hello(session=77), seq=500) + encode(a, seq=501))
    assert dec.stats.seq_lost == 2 + (0xFFFF - 14 - 1)  # the new session is not a gap


def test_encode_rejects_out_of_range_fields_with_a_typed_error():
    with pytest.raises(ProtocolError, match="tau_100us=70000"):
        encode(proto.Alert(70000, 0, 0, 0, 0, 0, 0))
    with pytest.raises(ProtocolError, match="impact_x_mm"):
        encode(proto.Alert(1, 0, 0, 0, 0, 40000, 0))
    with pytest.raises(ProtocolError, match="not a protocol message"):
        encode("ALERT")  # type: ignore[arg-type]


def test_from_estimate_quantises_and_saturates():
    a = proto.Alert.from_estimate(0.01234, 2, 11, 0.5, 1.0, -12.4, 3000.6,
                                  proto.AlertFlags.IMMINENT | proto.AlertFlags.DEGRADED)
    assert (a.tau_100us, a.r_conf, a.theta_conf, a.impact_x_mm, a.impact_y_mm, a.flags) == (
        123, 128, 255, -12, 3001, 5)
    assert math.isclose(a.tau_s, 0.0123)
    assert proto.Alert.from_estimate(-1, 0, 0, 0, 0, 0, 0).tau_100us == 0
    for tau in (6.6, math.inf, math.nan, 1e9):
        assert proto.Alert.from_estimate(tau, 0, 0, 0, 0, 0, 0).saturated
    sat = proto.Alert.from_estimate(0.1, 0, 0, math.nan, 2.0, 1e6, -math.inf)
    assert (sat.r_conf, sat.theta_conf, sat.impact_x_mm, sat.impact_y_mm) == (0, 255, 32767,
                                                                              -32768)
    assert FrameDecoder().feed(encode(sat)) == [sat]


def test_megabyte_of_noise_never_raises():
    rng = random.Random(13)
    noise = bytes(rng.randrange(256) for _ in range(1 << 20))
    mixed = bytearray(noise)
    for i in range(0, len(mixed) - 64, 4096):  # sprinkle real frames, some then corrupted
        f = encode(random_message(rng))
        mixed[i : i + len(f)] = f
        if rng.random() < 0.5:
            mixed[i + rng.randrange(len(f))] ^= 1 << rng.randrange(8)
    dec = FrameDecoder()
    pos = 0
    while pos < len(mixed):
        n = rng.randint(1, 5000)
        dec.feed(bytes(mixed[pos : pos + n]))
        pos += n
    assert dec.stats.errors > 0


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=200), max_size=8))
def test_any_bytes_in_any_chunks_never_raise(chunks):
    dec = FrameDecoder()
    for c in chunks:
        for m in dec.feed(c):
            assert type(m) in proto.SPEC_OF
