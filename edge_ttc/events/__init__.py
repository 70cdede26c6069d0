"""Event data: the one dtype, readers for Prophesee RAW (EVT 2.0/2.1/3.0), DAT and AEDAT4, writers.

Public API::

    EVENT_DTYPE, TRIGGER_DTYPE
    read_events(path, geometry=None) -> np.ndarray            # whole file
    iter_events(path, chunk_events=None, window_us=None, geometry=None)  # bounded memory
    read_triggers(path, geometry=None) -> np.ndarray          # external triggers, TRIGGER_DTYPE
    open_recording(path, geometry=None) -> RecordingInfo      # format, width, height, header
    write_events(path, events, width, height, format="evt3", triggers=None)  # evt3/evt2/evt21
    StreamDecoder(format, width, height)                      # bytes in any pieces -> events

Formats are recognised by content, never by file extension. ``geometry`` is ``(width, height)``
or ``"WxH"`` and is only needed when the file does not state it.
"""

from edge_ttc.errors import EventFormatError, EventFormatWarning
from edge_ttc.events.dtype import EVENT_DTYPE, TRIGGER_DTYPE, empty_events, make_events
from edge_ttc.events.reader import (
    FORMATS,
    EventReader,
    RecordingInfo,
    StreamDecoder,
    events_file,
    iter_events,
    open_recording,
    read_events,
    read_triggers,
)
from edge_ttc.events.writer import write_events

__all__ = [
    "EVENT_DTYPE",
    "FORMATS",
    "TRIGGER_DTYPE",
    "EventFormatError",
    "EventFormatWarning",
    "EventReader",
    "RecordingInfo",
    "StreamDecoder",
    "empty_events",
    "events_file",
    "iter_events",
    "make_events",
    "open_recording",
    "read_events",
    "read_triggers",
    "write_events",
]
