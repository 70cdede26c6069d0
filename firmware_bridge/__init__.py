"""The wire protocol to the robot controller: spec, codec, serial link, C decoder.

``protocol`` is the single source of truth for the frame layout; ``codec`` encodes and decodes
frames; ``link`` is the non-blocking serial link the runtime writes through; ``gen_header``
derives ``c/edge_ttc_link.h`` and the tables of ``PROTOCOL.md`` from ``protocol``.
"""

from firmware_bridge.codec import (
    DecoderStats,
    FrameDecoder,
    ProtocolError,
    cobs_decode,
    cobs_encode,
    crc16,
    encode,
)
from firmware_bridge.protocol import (
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    Alert,
    AlertFlags,
    Hello,
    Message,
    Status,
)

__all__ = [
    "PROTOCOL_VERSION",
    "SCHEMA_HASH",
    "Alert",
    "AlertFlags",
    "DecoderStats",
    "FrameDecoder",
    "Hello",
    "Message",
    "ProtocolError",
    "Status",
    "cobs_decode",
    "cobs_encode",
    "crc16",
    "encode",
]
