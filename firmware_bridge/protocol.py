"""The wire protocol's single source of truth: frame layout, message types, CRC, schema hash.

Everything else is derived from the tables here: the Python codec's struct formats, the C
header (``python -m firmware_bridge.gen_header``), the generated tables in PROTOCOL.md, and the
schema hash a controller compares in HELLO. Change a field here, regenerate, and the tests that
compare the committed header and spec with this module fail until both are regenerated.

Frame on the wire: ``COBS(payload) 0x00``. Payload, little-endian::

    version u8 | type u8 | seq u16 | t_us u32 | body ... | crc16 u16

The CRC is CRC-16/CCITT-FALSE (called CRC-16/IBM-3740 in the reveng catalogue) over every
payload byte before it.
"""

from __future__ import annotations

import enum
import hashlib
import json
import math
from dataclasses import dataclass, fields

PROTOCOL_VERSION = 1

# CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0. binascii.crc_hqx with
# init 0xFFFF computes exactly this (it is the same MSB-first shift register).
CRC_NAME = "CRC-16/CCITT-FALSE"
CRC_POLY = 0x1021
CRC_INIT = 0xFFFF
CRC_XOROUT = 0x0000
CRC_CHECK = 0x29B1  # CRC of b"123456789"

# Bits per byte on an 8N1 UART line: start + 8 data + stop.
UART_BITS_PER_BYTE = 10

# Fixed-point scale of ALERT.tau_100us: one LSB is 100 µs; 0xFFFF means "6.5535 s or more".
TAU_LSB_S = 1e-4

_CTYPES = {
    # code: (struct char, C type, size, min, max)
    "u8": ("B", "uint8_t", 1, 0, 0xFF),
    "u16": ("H", "uint16_t", 2, 0, 0xFFFF),
    "i16": ("h", "int16_t", 2, -0x8000, 0x7FFF),
    "u32": ("I", "uint32_t", 4, 0, 0xFFFFFFFF),
}


@dataclass(frozen=True)
class Field:
    """One little-endian integer field of a payload."""

    name: str
    kind: str  # a key of _CTYPES
    doc: str

    @property
    def struct_char(self) -> str:
        return _CTYPES[self.kind][0]

    @property
    def ctype(self) -> str:
        return _CTYPES[self.kind][1]

    @property
    def size(self) -> int:
        return _CTYPES[self.kind][2]

    @property
    def bounds(self) -> tuple[int, int]:
        return _CTYPES[self.kind][3], _CTYPES[self.kind][4]


@dataclass(frozen=True)
class MessageSpec:
    """A message type: its id, its body fields (after the header) and what it is for."""

    name: str
    type_id: int
    fields: tuple[Field, ...]
    doc: str

    @property
    def body_size(self) -> int:
        return sum(f.size for f in self.fields)

    @property
    def payload_size(self) -> int:
        return HEADER_SIZE + self.body_size + CRC_SIZE

    @property
    def wire_size(self) -> int:
        return cobs_max_len(self.payload_size) + 1  # + the 0x00 delimiter

    @property
    def struct_format(self) -> str:
        """struct format of header + body (the CRC is appended separately)."""
        return "<" + "".join(f.struct_char for f in HEADER + self.fields)


HEADER: tuple[Field, ...] = (
    Field("version", "u8", "protocol version; a receiver drops frames of another version"),
    Field("type", "u8", "message type id"),
    Field("seq", "u16", "wire sequence number, +1 per frame written, wraps at 65536"),
    Field("t_us", "u32", "sender's monotonic clock in µs at send(), wraps every 71.6 min"),
)
HEADER_SIZE = sum(f.size for f in HEADER)


def offsets(fields_: tuple[Field, ...], start: int = 0) -> dict[str, int]:
    """Byte offset of each field, packed with no padding."""
    out, pos = {}, start
    for f in fields_:
        out[f.name] = pos
        pos += f.size
    return out


HEADER_OFFSETS = offsets(HEADER)
CRC_SIZE = 2

HELLO = MessageSpec(
    "HELLO",
    1,
    (
        Field("proto_version", "u8", "protocol version the sender speaks"),
        Field("schema_hash", "u32", "hash of this layout; a receiver refuses other schemas"),
        Field("model_id", "u32", "id of the model/profile the sender runs"),
        Field("session", "u16", "random per sender start; a new value restarts seq tracking"),
        Field("reconnects", "u16", "times the sender reopened the port (saturating)"),
    ),
    "Sent first on every (re)connect and periodically, so a receiver that starts late or "
    "reboots learns whether it can trust what follows.",
)

ALERT = MessageSpec(
    "ALERT",
    2,
    (
        Field("tau_100us", "u16", "time to collision, 100 µs per LSB, saturating at 0xFFFF"),
        Field("r_bin", "u8", "impact radius bin index"),
        Field("theta_bin", "u8", "impact angle bin index"),
        Field("r_conf", "u8", "confidence of r_bin, 0..255 = 0..1"),
        Field("theta_conf", "u8", "confidence of theta_bin, 0..255 = 0..1"),
        Field("impact_x_mm", "i16", "expected impact point x in mm, saturating"),
        Field("impact_y_mm", "i16", "expected impact point y in mm, saturating"),
        Field("flags", "u8", "bit 0 IMMINENT, bit 1 OBJECT_LOST, bit 2 DEGRADED"),
    ),
    "The collision estimate of one time step.",
)

STATUS = MessageSpec(
    "STATUS",
    3,
    (
        Field("uptime_ms", "u32", "ms since the sender started"),
        Field("frames_sent", "u32", "frames written to the port so far"),
        Field("frames_dropped", "u32", "frames the sender's link dropped (port too slow/gone)"),
        Field("deadline_misses", "u32", "steps that missed their deadline"),
        Field("dropped_events", "u32", "sensor events shed to keep up"),
        Field("last_step_us", "u32", "latency of the last step in µs, saturating"),
        Field("model_id", "u32", "id of the model/profile the sender runs"),
    ),
    "Heartbeat: the sender is alive, and how well it keeps up.",
)

MESSAGES: tuple[MessageSpec, ...] = (HELLO, ALERT, STATUS)
BY_TYPE_ID: dict[int, MessageSpec] = {m.type_id: m for m in MESSAGES}

# Receiver error counters, in this order, in both the Python and the C decoder.
COUNTERS: tuple[tuple[str, str], ...] = (
    ("frames", "frames decoded and delivered"),
    ("bad_cobs", "COBS block ran past the end of the frame"),
    ("bad_length", "payload too short, or wrong length for its type"),
    ("bad_crc", "CRC mismatch"),
    ("bad_version", "CRC good but another protocol version"),
    ("unknown_type", "CRC good but a type id this schema does not know"),
    ("overrun", "more bytes than the longest frame before a delimiter"),
    ("peer_mismatch", "HELLO of another schema, or frames after one (refused)"),
    ("seq_lost", "frames missing according to the sequence numbers"),
)

MIN_PAYLOAD = HEADER_SIZE + CRC_SIZE
MAX_PAYLOAD = max(m.payload_size for m in MESSAGES)


def cobs_max_len(n: int) -> int:
    """Longest COBS encoding of n bytes: one code byte per started 254-byte block."""
    return n + 1 + n // 254


MAX_ENCODED = cobs_max_len(MAX_PAYLOAD)  # longest frame between delimiters


def schema_dict() -> dict:
    """Everything a receiver must agree on to read frames right, as plain data."""
    return {
        "version": PROTOCOL_VERSION,
        "crc": [CRC_NAME, CRC_POLY, CRC_INIT, CRC_XOROUT],
        "tau_lsb_s": TAU_LSB_S,
        "header": [[f.name, f.kind] for f in HEADER],
        "messages": [
            [m.name, m.type_id, [[f.name, f.kind] for f in m.fields]] for m in MESSAGES
        ],
    }


def schema_hash() -> int:
    """First 4 bytes (little-endian) of SHA-256 over the canonical JSON of schema_dict()."""
    canon = json.dumps(schema_dict(), sort_keys=True, separators=(",", ":")).encode()
    return int.from_bytes(hashlib.sha256(canon).digest()[:4], "little")


SCHEMA_HASH = schema_hash()


def frame_time_s(spec: MessageSpec, baud: int) -> float:
    """Seconds one frame of this type occupies an 8N1 line."""
    return spec.wire_size * UART_BITS_PER_BYTE / baud


# ---------------------------------------------------------------------------------------------
# Typed messages. Their fields must be the spec's body fields, in order, then seq and t_us
# (the header values a decoded frame carried); _check_classes() enforces that at import.


class AlertFlags(enum.IntFlag):
    IMMINENT = 1
    OBJECT_LOST = 2
    DEGRADED = 4  # sender is behind real time or shedding load


def _clamp(v: int, lo: int, hi: int) -> int:
    return lo if v < lo else hi if v > hi else v


def _conf_u8(p: float) -> int:
    if math.isnan(p):  # no confidence
        return 0
    return _clamp(round(p * 255.0), 0, 255)


def _mm_i16(v: float) -> int:
    if math.isnan(v):
        return 0
    if math.isinf(v):
        return 0x7FFF if v > 0 else -0x8000
    return _clamp(round(v), -0x8000, 0x7FFF)


def tau_to_fixed(tau_s: float) -> int:
    """τ in seconds to 100 µs ticks: negative -> 0, NaN/inf/large -> 0xFFFF (saturated)."""
    if math.isnan(tau_s) or tau_s >= 6.5535:
        return 0xFFFF
    if tau_s <= 0.0:
        return 0
    return min(round(tau_s / TAU_LSB_S), 0xFFFF)


@dataclass(frozen=True, slots=True)
class Hello:
    proto_version: int
    schema_hash: int
    model_id: int = 0
    session: int = 0
    reconnects: int = 0
    seq: int = 0
    t_us: int = 0

    @property
    def matches_schema(self) -> bool:
        return self.proto_version == PROTOCOL_VERSION and self.schema_hash == SCHEMA_HASH


@dataclass(frozen=True, slots=True)
class Alert:
    tau_100us: int
    r_bin: int
    theta_bin: int
    r_conf: int
    theta_conf: int
    impact_x_mm: int
    impact_y_mm: int
    flags: int = 0
    seq: int = 0
    t_us: int = 0

    @property
    def tau_s(self) -> float:
        """τ in seconds (6.5535 means "at least that")."""
        return self.tau_100us * TAU_LSB_S

    @property
    def saturated(self) -> bool:
        return self.tau_100us == 0xFFFF

    @classmethod
    def from_estimate(
        cls,
        tau_s: float,
        r_bin: int,
        theta_bin: int,
        r_prob: float,
        theta_prob: float,
        impact_x_mm: float,
        impact_y_mm: float,
        flags: int = 0,
    ) -> Alert:
        """Quantise an estimate into wire units, saturating instead of failing."""
        return cls(
            tau_to_fixed(tau_s),
            _clamp(int(r_bin), 0, 255),
            _clamp(int(theta_bin), 0, 255),
            _conf_u8(r_prob),
            _conf_u8(theta_prob),
            _mm_i16(impact_x_mm),
            _mm_i16(impact_y_mm),
            int(flags) & 0xFF,
        )


@dataclass(frozen=True, slots=True)
class Status:
    uptime_ms: int
    frames_sent: int
    frames_dropped: int
    deadline_misses: int
    dropped_events: int
    last_step_us: int
    model_id: int = 0
    seq: int = 0
    t_us: int = 0

    @classmethod
    def saturating(cls, **values: int) -> Status:
        """Build a STATUS from counters that may exceed u32 (they saturate)."""
        return cls(**{k: _clamp(int(v), 0, 0xFFFFFFFF) for k, v in values.items()})


Message = Hello | Alert | Status
CLASS_OF: dict[str, type] = {"HELLO": Hello, "ALERT": Alert, "STATUS": Status}
SPEC_OF: dict[type, MessageSpec] = {CLASS_OF[m.name]: m for m in MESSAGES}


def _check_classes() -> None:
    for spec in MESSAGES:
        names = [f.name for f in fields(CLASS_OF[spec.name])]
        want = [f.name for f in spec.fields] + ["seq", "t_us"]
        if names != want:
            raise RuntimeError(f"{spec.name} dataclass fields {names} != spec {want}")
    alert_bits = sum(int(f) for f in AlertFlags)
    if alert_bits > 0xFF:
        raise RuntimeError("AlertFlags no longer fit in the u8 flags field")


_check_classes()
