"""Frame codec: CRC-16/CCITT-FALSE, COBS, ``encode(msg)`` and the streaming ``FrameDecoder``.

Everything about the layout comes from ``protocol``. The decoder mirrors the C decoder in
``c/edge_ttc_link.c`` check for check and counter for counter; the tests feed both the same
streams and compare.
"""

from __future__ import annotations

import struct
from binascii import crc_hqx
from dataclasses import dataclass, fields
from operator import attrgetter

from firmware_bridge import protocol as proto
from firmware_bridge.errors import BridgeError


class ProtocolError(BridgeError, ValueError):
    """A message cannot be encoded: a field out of range for its wire type, or not a message."""


class CobsError(ValueError):
    """A byte string is not a valid COBS encoding."""


def crc16(data: bytes | bytearray | memoryview, crc: int = proto.CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE (check value 0x29B1)."""
    return crc_hqx(data, crc)


def cobs_encode(data: bytes | bytearray | memoryview) -> bytes:
    """COBS-encode (no trailing delimiter). Output has no 0x00 byte."""
    out = bytearray()
    chunks = bytes(data).split(b"\x00")
    last = len(chunks) - 1
    for k, chunk in enumerate(chunks):
        # A zero-free run of 254 or more needs 0xFF blocks, which carry no implied zero.
        while len(chunk) >= 254:
            out.append(0xFF)
            out += chunk[:254]
            chunk = chunk[254:]
            if k == last and not chunk:
                return bytes(out)  # textbook COBS: no empty block after a final 0xFF block
        out.append(len(chunk) + 1)
        out += chunk
    return bytes(out)


def cobs_decode(data: bytes | bytearray | memoryview) -> bytes:
    """Decode one COBS frame (without its delimiter); CobsError if malformed."""
    out = bytearray()
    n = len(data)
    i = 0
    while i < n:
        code = data[i]
        if code == 0:
            raise CobsError(f"zero byte at offset {i}")
        end = i + code
        if end > n:
            raise CobsError(f"block at offset {i} runs past the end ({end} > {n})")
        out += data[i + 1 : end]
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


_CRC = struct.Struct("<H")


@dataclass(frozen=True)
class _Codec:
    spec: proto.MessageSpec
    cls: type
    packer: struct.Struct
    getter: attrgetter


def _build_codecs() -> tuple[dict[type, _Codec], dict[int, _Codec]]:
    by_cls: dict[type, _Codec] = {}
    for spec in proto.MESSAGES:
        cls = proto.CLASS_OF[spec.name]
        names = [f.name for f in spec.fields]
        by_cls[cls] = _Codec(spec, cls, struct.Struct(spec.struct_format), attrgetter(*names))
    return by_cls, {c.spec.type_id: c for c in by_cls.values()}


_BY_CLASS, _BY_TYPE = _build_codecs()


def pack(msg: proto.Message, seq: int | None = None, t_us: int | None = None) -> bytes:
    """Header + body of a frame, unframed: validates every field against its wire type."""
    codec = _BY_CLASS.get(type(msg))
    if codec is None:
        raise ProtocolError(f"not a protocol message: {type(msg).__name__}")
    s = (msg.seq if seq is None else seq) & 0xFFFF
    t = (msg.t_us if t_us is None else t_us) & 0xFFFFFFFF
    try:
        return codec.packer.pack(proto.PROTOCOL_VERSION, codec.spec.type_id, s, t,
                                 *codec.getter(msg))
    except struct.error as exc:
        why = _out_of_range(msg, codec.spec)
        raise ProtocolError(f"{codec.spec.name}: {why} ({exc})") from None


def finish(raw: bytes) -> bytes:
    """Packed header + body -> wire frame: append the CRC, COBS-encode, add the delimiter."""
    payload = raw + _CRC.pack(crc_hqx(raw, proto.CRC_INIT))
    if len(payload) >= 254:
        return cobs_encode(payload) + b"\x00"
    # Every payload of this protocol is this short: no 0xFF blocks, one code per zero.
    out = bytearray()
    for chunk in payload.split(b"\x00"):
        out.append(len(chunk) + 1)
        out += chunk
    out.append(0)
    return bytes(out)


def encode(msg: proto.Message, seq: int | None = None, t_us: int | None = None) -> bytes:
    """One frame: COBS(payload + CRC) + 0x00. seq/t_us default to the message's own (wrapped)."""
    return finish(pack(msg, seq, t_us))


def _out_of_range(msg: proto.Message, spec: proto.MessageSpec) -> str:
    bad = []
    for f in spec.fields:
        v = getattr(msg, f.name)
        lo, hi = f.bounds
        if not isinstance(v, int) or not lo <= v <= hi:
            bad.append(f"{f.name}={v!r} not an integer in [{lo}, {hi}]")
    return "; ".join(bad) or "field out of range"


def hello(model_id: int = 0, session: int = 0, reconnects: int = 0) -> proto.Hello:
    """The HELLO this build of the protocol sends."""
    return proto.Hello(
        proto.PROTOCOL_VERSION, proto.SCHEMA_HASH, model_id, session, min(reconnects, 0xFFFF)
    )


@dataclass(slots=True)
class DecoderStats:
    """Receiver counters; the same names and meaning as the C decoder's etl_counters."""

    frames: int = 0
    bad_cobs: int = 0
    bad_length: int = 0
    bad_crc: int = 0
    bad_version: int = 0
    unknown_type: int = 0
    overrun: int = 0
    peer_mismatch: int = 0
    seq_lost: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def errors(self) -> int:
        return sum(v for k, v in self.as_dict().items() if k not in ("frames", "seq_lost"))


if [f.name for f in fields(DecoderStats)] != [name for name, _ in proto.COUNTERS]:
    raise RuntimeError("DecoderStats fields drifted from protocol.COUNTERS")


class FrameDecoder:
    """Streaming decoder: ``feed(bytes) -> list[message]``. Never raises on line noise.

    It resynchronises on the next 0x00 after any error, counts every rejected frame by cause,
    refuses frames from a peer whose HELLO announced another schema, and counts sequence gaps.
    """

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._pending = bytearray()
        self._discarding = False  # inside an overlong frame, waiting for its delimiter
        self.peer: proto.Hello | None = None  # last HELLO seen
        self.peer_ok: bool | None = None  # None until a HELLO arrives
        self._last_seq: int | None = None
        self._session: int | None = None  # session of the last good HELLO

    def feed(self, data: bytes | bytearray | memoryview) -> list[proto.Message]:
        out: list[proto.Message] = []
        if not data:
            return out
        self._pending += data
        parts = self._pending.split(b"\x00")
        tail = parts.pop()  # bytes after the last delimiter: an unfinished frame
        for i, seg in enumerate(parts):
            if i == 0 and self._discarding:
                self._discarding = False  # the end of the overlong frame
                continue
            if len(seg) > proto.MAX_ENCODED:
                self.stats.overrun += 1
                continue
            if seg:
                msg = self._frame(seg)
                if msg is not None:
                    out.append(msg)
        self._pending = bytearray(tail)
        if len(self._pending) > proto.MAX_ENCODED:
            if not self._discarding:
                self.stats.overrun += 1
            self._discarding = True
            self._pending.clear()
        return out

    def _frame(self, seg: bytes | bytearray) -> proto.Message | None:
        st = self.stats
        try:
            payload = cobs_decode(seg)
        except CobsError:
            st.bad_cobs += 1
            return None
        n = len(payload)
        if n < proto.MIN_PAYLOAD:
            st.bad_length += 1
            return None
        if crc_hqx(payload[:-2], proto.CRC_INIT) != payload[-2] | payload[-1] << 8:
            st.bad_crc += 1
            return None
        if payload[0] != proto.PROTOCOL_VERSION:
            st.bad_version += 1
            return None
        codec = _BY_TYPE.get(payload[1])
        if codec is None:
            st.unknown_type += 1
            return None
        if n != codec.spec.payload_size:
            st.bad_length += 1
            return None
        _ver, _typ, seq, t_us, *body = codec.packer.unpack_from(payload)
        msg = codec.cls(*body, seq, t_us)
        if not self._accept_peer(msg):
            st.peer_mismatch += 1
            return None
        self._track_seq(msg, seq)
        st.frames += 1
        return msg

    def _accept_peer(self, msg: proto.Message) -> bool:
        if isinstance(msg, proto.Hello):
            if not msg.matches_schema:
                self.peer, self.peer_ok = msg, False
                return False
            if self.peer_ok is not True or self._session != msg.session:
                self._last_seq = None  # a new sender session restarts its sequence numbers
            self.peer, self.peer_ok, self._session = msg, True, msg.session
        return self.peer_ok is not False

    def _track_seq(self, msg: proto.Message, seq: int) -> None:
        if self._last_seq is not None:
            self.stats.seq_lost += (seq - self._last_seq - 1) & 0xFFFF
        self._last_seq = seq


def decode_all(data: bytes) -> list[proto.Message]:
    """Decode a complete byte string (tests, captures)."""
    return FrameDecoder().feed(data)
