"""The wire protocol to the robot controller: spec, codec, serial link, C decoder.

``protocol`` is the single source of truth for the frame layout; ``codec`` encodes and decodes
frames; ``link`` is the non-blocking serial link the runtime writes through; ``gen_header``
derives ``c/edge_ttc_link.h`` and the tables of ``PROTOCOL.md`` from ``protocol``.

A library of its own (docs/design.md §4): it imports nothing from edge_ttc and needs only the
standard library and pyserial, so the robot side can run it from a copy of this folder
(``python -m firmware_bridge --serial PORT`` prints the frames arriving on a port).

The names below are loaded on first use, so importing one submodule (``firmware_bridge.errors``
for the CLI's error handling, say) does not build the codec's tables.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from firmware_bridge.codec import (
        DecoderStats,
        FrameDecoder,
        ProtocolError,
        cobs_decode,
        cobs_encode,
        crc16,
        encode,
    )
    from firmware_bridge.errors import BridgeError, LinkConfigError
    from firmware_bridge.protocol import (
        PROTOCOL_VERSION,
        SCHEMA_HASH,
        Alert,
        AlertFlags,
        Hello,
        Message,
        Status,
    )

_HOME = {
    "BridgeError": "errors",
    "LinkConfigError": "errors",
    "DecoderStats": "codec",
    "FrameDecoder": "codec",
    "ProtocolError": "codec",
    "cobs_decode": "codec",
    "cobs_encode": "codec",
    "crc16": "codec",
    "encode": "codec",
    "PROTOCOL_VERSION": "protocol",
    "SCHEMA_HASH": "protocol",
    "Alert": "protocol",
    "AlertFlags": "protocol",
    "Hello": "protocol",
    "Message": "protocol",
    "Status": "protocol",
}

__all__ = [
    "PROTOCOL_VERSION",
    "SCHEMA_HASH",
    "Alert",
    "AlertFlags",
    "BridgeError",
    "DecoderStats",
    "FrameDecoder",
    "Hello",
    "LinkConfigError",
    "Message",
    "ProtocolError",
    "Status",
    "cobs_decode",
    "cobs_encode",
    "crc16",
    "encode",
]


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module 'firmware_bridge' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"firmware_bridge.{home}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
