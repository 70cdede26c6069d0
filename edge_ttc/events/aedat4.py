"""iniVation AEDAT 4.0, read through the ``aedat`` package (the format's own Rust decoder).

Only the polarity-event stream is decoded; frames and IMU packets are skipped. DV trigger
packets become trigger edges: ``id`` is DV's trigger source code, ``value`` is 0 for the falling
edge sources (2, 9) and 1 otherwise.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator

import numpy as np

from edge_ttc.errors import EventFormatError, EventFormatWarning
from edge_ttc.events.dtype import EVENT_DTYPE, TRIGGER_DTYPE

_FALLING_SOURCES = (2, 9)


def _to_events(packet: np.ndarray, width: int, height: int, counters: dict[str, int]):
    inside = (packet["x"] < width) & (packet["y"] < height)
    if not inside.all():
        counters["out_of_geometry"] = counters.get("out_of_geometry", 0) + int((~inside).sum())
        packet = packet[inside]
    ev = np.empty(packet.size, EVENT_DTYPE)
    ev["t"] = packet["t"]
    ev["x"] = packet["x"]
    ev["y"] = packet["y"]
    ev["p"] = packet["on"]
    return ev


def _to_triggers(packet: np.ndarray) -> np.ndarray:
    tr = np.empty(packet.size, TRIGGER_DTYPE)
    tr["t"] = packet["t"]
    tr["id"] = packet["source"]
    tr["value"] = ~np.isin(packet["source"], _FALLING_SOURCES)
    return tr


def iter_aedat4(info, counters: dict[str, int],
                set_triggers: Callable[[np.ndarray], None]) -> Iterator[np.ndarray]:
    """Yield one event array per AEDAT4 event packet; report triggers when done."""
    import aedat

    counters.update(out_of_geometry=0, corrupt_words=0, truncated_bytes=0)
    triggers: list[np.ndarray] = []
    try:
        decoder = aedat.Decoder(info.path)
    except Exception as exc:
        raise EventFormatError(f"{info.path}: bad AEDAT4 file: {exc}") from exc
    packets = iter(decoder)
    while True:
        try:
            packet = next(packets)
        except StopIteration:
            break
        except Exception as exc:  # a cut or corrupt packet: keep what came before it
            counters["truncated_bytes"] = 1
            warnings.warn(
                f"{info.path}: truncated or corrupt AEDAT4 packet ({exc}); "
                "every complete packet was decoded",
                EventFormatWarning,
                stacklevel=2,
            )
            break
        if "events" in packet:
            ev = _to_events(packet["events"], info.width, info.height, counters)
            if ev.size:
                yield ev
        elif "triggers" in packet:
            triggers.append(_to_triggers(packet["triggers"]))
    set_triggers(np.concatenate(triggers) if triggers else np.empty(0, TRIGGER_DTYPE))
    if counters["out_of_geometry"]:
        warnings.warn(
            f"{info.path}: dropped {counters['out_of_geometry']} event(s) outside the geometry",
            EventFormatWarning,
            stacklevel=2,
        )
