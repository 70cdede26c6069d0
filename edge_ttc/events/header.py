"""Prophesee ``%`` text headers (RAW EVT 2.0/2.1/3.0 and DAT) and geometry resolution.

A header is a run of lines that start with ``%``; it ends at the first byte that is not ``%``
or after ``% end``. Geometry comes from ``% format …;width=W;height=H`` or ``% geometry WxH``,
else from the camera plug-in name, else from the caller; never a silent guess.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from edge_ttc.errors import EventFormatError

MAX_HEADER_BYTES = 1 << 20  # a real header is a few hundred bytes; more means "not a header"

# Sensor generation -> resolution, from the plug-in names Prophesee's HAL writes.
_PLUGIN_GEOMETRY = (
    (re.compile(r"gen4|imx636|imx646|gen41", re.I), (1280, 720)),
    (re.compile(r"gen3|atis|gen31", re.I), (640, 480)),
    (re.compile(r"imx8|genx320|gen4_?0?320", re.I), (320, 320)),
)


@dataclass(frozen=True)
class PropheseeHeader:
    """The parsed ``%`` header: raw key/value pairs in file order, and where the body starts."""

    fields: tuple[tuple[str, str], ...]
    body_offset: int
    lines: tuple[str, ...] = field(default=())

    def get(self, key: str) -> str | None:
        for k, v in self.fields:
            if k.lower() == key.lower():
                return v
        return None

    def as_dict(self) -> dict[str, str]:
        return {k: v for k, v in self.fields}


def parse_header(data: bytes, path: str) -> PropheseeHeader:
    """Parse the ``%`` lines at the start of ``data`` (the first bytes of the file)."""
    pos = 0
    fields: list[tuple[str, str]] = []
    lines: list[str] = []
    while pos < len(data) and data[pos : pos + 1] == b"%":
        end = data.find(b"\n", pos)
        if end < 0:
            if len(data) >= MAX_HEADER_BYTES:
                raise EventFormatError(f"{path}: header line longer than {MAX_HEADER_BYTES} bytes")
            raise EventFormatError(f"{path}: file ends inside its header (no body)")
        line = data[pos:end].decode("latin-1").rstrip("\r")
        pos = end + 1
        lines.append(line)
        text = line[1:].strip()
        if text.lower() == "end":
            break
        key, _, value = text.partition(" ")
        if key:
            fields.append((key, value.strip()))
    return PropheseeHeader(tuple(fields), pos, tuple(lines))


def parse_geometry_text(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)``; raises EventFormatError on anything else."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) <= 0 or int(m.group(2)) <= 0:
        raise EventFormatError(f"bad geometry {text!r}: expected WIDTHxHEIGHT, e.g. 640x480")
    return int(m.group(1)), int(m.group(2))


def header_geometry(header: PropheseeHeader) -> tuple[int, int] | None:
    """The sensor geometry the header states or implies, or None."""
    if header.get("format"):
        opts = _format_options(header)
        if "width" in opts and "height" in opts:
            return int(opts["width"]), int(opts["height"])
    geo = header.get("geometry")
    if geo:
        return parse_geometry_text(geo)
    width, height = header.get("Width"), header.get("Height")
    if width and height and width.isdigit() and height.isdigit():
        return int(width), int(height)
    plugin = header.get("plugin_name") or header.get("camera_integrator_name") or ""
    for pattern, geometry in _PLUGIN_GEOMETRY:
        if plugin and pattern.search(plugin):
            return geometry
    return None


def header_evt_version(header: PropheseeHeader) -> str | None:
    """``"evt3"``/``"evt2"``/``"evt21"`` from ``% evt 3.0`` or ``% format EVT3;…``, else None."""
    fmt = header.get("format")
    if fmt:
        name = fmt.split(";")[0].strip().upper()
        if name in ("EVT3", "EVT3.0"):
            return "evt3"
        if name in ("EVT2", "EVT2.0"):
            return "evt2"
        if name in ("EVT21", "EVT2.1"):
            return "evt21"
    evt = header.get("evt")
    if evt:
        if evt.startswith("3"):
            return "evt3"
        if evt.startswith("2.1"):
            return "evt21"
        if evt.startswith("2"):
            return "evt2"
    return None


def _format_options(header: PropheseeHeader) -> dict[str, str]:
    fmt = header.get("format") or ""
    return dict(p.split("=", 1) for p in fmt.split(";")[1:] if "=" in p)


def header_endianness(header: PropheseeHeader, path: str) -> str:
    """EVT 2.1 word order: ``"little"`` (the default, what sensors send) or ``"legacy"`` (the
    32-bit halves swapped), from ``% format EVT21;endianness=…`` or ``% endianness …``."""
    value = _format_options(header).get("endianness") or header.get("endianness") or "little"
    value = value.strip().lower()
    if value not in ("little", "legacy"):
        raise EventFormatError(f"{path}: EVT 2.1 endianness {value!r} is not supported "
                               "(little, legacy are)")
    return value
