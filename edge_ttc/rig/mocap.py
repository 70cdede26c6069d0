"""Motion-capture exports: VICON Nexus, OptiTrack Motive and generic CSV, as the systems write them.

``read_mocap(path, fmt)`` returns a ``MocapData``: frame times on the mocap clock, every marker's
positions in metres (NaN where the system lost it), and analog channels (VICON "Devices", e.g.
the IR sync LED's drive voltage at the analog rate). Nothing is filled or resampled on reading:
``marker_track`` does that, within stated limits, and says what it did.

VICON Nexus CSV: sections (``Devices``, ``Trajectories``, ...), each ``name``, ``rate``, a row
of subject/device names, ``Frame,Sub Frame,X,Y,Z,...``, a units row (``mm``), then data rows;
missing samples are empty cells, a blank row ends the section. OptiTrack Motive CSV (format
1.2x): a key/value metadata row (``Length Units``, ``Export Frame Rate``), then ``Type``,
``Name``, ``ID``, data-type (``Position``/``Rotation``) and ``Frame,Time (Seconds),X,Y,Z`` rows.
Generic CSV: one header row, a time column (``t_s``, ``t_ms``, ``t_us`` or ``time`` with
``time_unit``), marker columns ``<name>_x, <name>_y, <name>_z`` (``units`` required unless the
column names carry one, ``ball_x_mm``), any other numeric column is an analog channel.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edge_ttc.rig.errors import MocapError, RigWarning

FORMATS = ("vicon", "optitrack", "generic")
LENGTH_UNITS = {"mm": 1e-3, "millimeters": 1e-3, "millimetres": 1e-3, "cm": 1e-2,
                "centimeters": 1e-2, "centimetres": 1e-2, "m": 1.0, "meters": 1.0, "metres": 1.0}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
VICON_SECTIONS = ("Devices", "Joints", "Model Outputs", "Segments", "Trajectories")
MAX_COORD_M = 50.0  # no lab volume is larger: a coordinate beyond this is a unit error
MAX_SPEED_MPS = 150.0  # nothing the rig tracks moves faster (darts: 23 m/s)


@dataclass(frozen=True)
class AnalogChannel:
    name: str  # "<device>/<channel>"
    t_s: np.ndarray
    values: np.ndarray
    unit: str


@dataclass(frozen=True)
class MocapData:
    """One capture: frames on the mocap clock, markers in metres (NaN: not seen)."""

    source: str
    format: str
    rate_hz: float
    frames: np.ndarray
    t_s: np.ndarray
    markers: dict[str, np.ndarray]
    stated_units: dict[str, str] = field(default_factory=dict)
    analog: dict[str, AnalogChannel] = field(default_factory=dict)

    def marker_names(self) -> list[str]:
        return list(self.markers)

    def marker(self, name: str) -> np.ndarray:
        return self.markers[self.resolve_marker(name)]

    def resolve_marker(self, name: str) -> str:
        return _resolve(name, list(self.markers), "marker", self.source)

    def channel(self, name: str) -> AnalogChannel:
        return self.analog[_resolve(name, list(self.analog), "analog channel", self.source)]


def _resolve(name: str, names: list[str], what: str, source: str) -> str:
    """Exact name, else a unique case-insensitive match of the whole name or of its last part
    (``Ball`` finds ``Ball:Ball``, ``IR`` finds ``Sync Box/IR``)."""
    if name in names:
        return name
    low = name.lower()
    hits = [n for n in names if n.lower() == low]
    if not hits:
        hits = [n for n in names if re.split(r"[:/]", n)[-1].lower() == low
                or re.split(r"[:/]", n)[0].lower() == low]
    if len(hits) == 1:
        return hits[0]
    listed = ", ".join(names) if names else "none"
    if len(hits) > 1:
        raise MocapError(f"{source}: {what} {name!r} is ambiguous: {', '.join(hits)}")
    raise MocapError(f"{source}: no {what} {name!r}; the file has: {listed}")


# -- reading -----------------------------------------------------------------------------------
def read_mocap(path: str | os.PathLike, fmt: str, units: str | None = None,
               time_unit: str | None = None) -> MocapData:
    """Read a motion-capture CSV export. ``units`` (mm, cm, m) is needed where the file does not
    state its length unit, and must agree with it where it does."""
    path = Path(path)
    if fmt not in FORMATS:
        raise MocapError(f"unknown mocap format {fmt!r}; one of {', '.join(FORMATS)}")
    if not path.is_file():
        raise MocapError(f"{path}: no such mocap file")
    if units is not None and units.lower() not in LENGTH_UNITS:
        raise MocapError(f"unknown length unit {units!r}; one of mm, cm, m")
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise MocapError(f"{path}: unreadable CSV: {exc}") from None
    reader = {"vicon": _read_vicon, "optitrack": _read_optitrack, "generic": _read_generic}[fmt]
    data = reader(rows, str(path), units, time_unit)
    check_plausible(data)
    return data


def _cells(row: list[str], n: int) -> list[str]:
    return [c.strip() for c in row] + [""] * max(0, n - len(row))


def _numbers(rows: list[list[str]], n_cols: int, source: str, first_line: int) -> np.ndarray:
    out = np.full((len(rows), n_cols), np.nan)
    for i, row in enumerate(rows):
        cells = _cells(row, n_cols)[:n_cols]
        for j, c in enumerate(cells):
            if c == "" or c.lower() == "nan":
                continue
            try:
                out[i, j] = float(c)
            except ValueError:
                raise MocapError(f"{source}: line {first_line + i}: not a number: {c!r}") from None
    return out


def _unit_scale(stated: str, given: str | None, source: str, what: str) -> tuple[float, str]:
    s = stated.strip().lower()
    g = given.lower() if given else None
    if s and s not in LENGTH_UNITS:
        raise MocapError(f"{source}: {what} has unit {stated!r}, not a length unit (mm, cm, m)")
    if s and g and LENGTH_UNITS[s] != LENGTH_UNITS[g]:
        raise MocapError(f"{source}: {what} is in {stated!r} by the file but --units says "
                         f"{given!r}; "
                         "remove --units or fix the export")
    unit = s or g
    if not unit:
        raise MocapError(f"{source}: {what} states no length unit; pass --units mm|cm|m")
    return LENGTH_UNITS[unit], unit


def _vicon_sections(rows: list[list[str]], source: str) -> dict[str, tuple[int, int]]:
    """Section name -> (index of its name row, index after its last data row)."""
    starts = [i for i, r in enumerate(rows) if r and r[0].strip() in VICON_SECTIONS
              and i + 1 < len(rows) and rows[i + 1] and _is_number(rows[i + 1][0])]
    if not starts:
        raise MocapError(f"{source}: not a VICON CSV export (no 'Trajectories' or 'Devices' "
                         "section with its rate row)")
    out = {}
    for k, s in enumerate(starts):
        end = starts[k + 1] if k + 1 < len(starts) else len(rows)
        stop = s + 5
        while stop < end and any(c.strip() for c in rows[stop]):
            stop += 1
        out[rows[s][0].strip()] = (s, stop)
    return out


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _read_vicon(rows, source, units, _time_unit) -> MocapData:
    sections = _vicon_sections(rows, source)
    if "Trajectories" not in sections:
        raise MocapError(f"{source}: VICON export has no 'Trajectories' section (export the "
                         "marker trajectories)")
    s, stop = sections["Trajectories"]
    rate = float(rows[s + 1][0])
    names, fields, unit_row = rows[s + 2], rows[s + 3], rows[s + 4]
    n_cols = max(len(names), len(fields), len(unit_row))
    names, fields = _cells(names, n_cols), _cells(fields, n_cols)
    unit_row = _cells(unit_row, n_cols)
    if fields[:2] != ["Frame", "Sub Frame"]:
        raise MocapError(f"{source}: line {s + 4}: expected 'Frame,Sub Frame,...', "
                         f"got {','.join(fields[:3])!r}")
    data = _numbers(rows[s + 5:stop], n_cols, source, s + 6)
    frames = data[:, 0]
    if data.shape[0] < 2 or np.any(np.isnan(frames)) or np.any(np.diff(frames) <= 0):
        raise MocapError(f"{source}: Trajectories frame numbers missing or not increasing")
    markers, stated = {}, {}
    col = 2
    current = ""
    while col < n_cols:
        if names[col]:
            current = names[col]
        if fields[col] == "X" and col + 2 < n_cols and fields[col + 1:col + 3] == ["Y", "Z"]:
            scale, unit = _unit_scale(unit_row[col], units, source, f"marker {current!r}")
            markers[current] = data[:, col:col + 3] * scale
            stated[current] = unit
            col += 3
        else:
            col += 1  # derivatives (X', X'') or other outputs
    t = (frames - 1) / rate
    analog = _vicon_devices(rows, sections, rate, source)
    return MocapData(source, "vicon", rate, frames.astype(np.int64), t, markers, stated, analog)


def _vicon_devices(rows, sections, frame_rate, source) -> dict[str, AnalogChannel]:
    if "Devices" not in sections:
        return {}
    s, stop = sections["Devices"]
    rate = float(rows[s + 1][0])
    names, fields, unit_row = rows[s + 2], rows[s + 3], rows[s + 4]
    n_cols = max(len(names), len(fields), len(unit_row))
    names, fields = _cells(names, n_cols), _cells(fields, n_cols)
    unit_row = _cells(unit_row, n_cols)
    data = _numbers(rows[s + 5:stop], n_cols, source, s + 6)
    if data.shape[0] == 0:
        return {}
    t = (data[:, 0] - 1) / frame_rate + data[:, 1] / rate
    out, device = {}, ""
    for col in range(2, n_cols):
        device = names[col] or device
        if not fields[col]:
            continue
        name = f"{device}/{fields[col]}" if device else fields[col]
        out[name] = AnalogChannel(name, t, data[:, col], unit_row[col])
    return out


def _read_optitrack(rows, source, units, _time_unit) -> MocapData:
    if not rows or not rows[0] or rows[0][0].strip() != "Format Version":
        raise MocapError(f"{source}: not an OptiTrack Motive CSV (first row is not "
                         "'Format Version,...')")
    head = [c.strip() for c in rows[0]]
    meta = dict(zip(head[0::2], head[1::2], strict=False))
    try:
        i_frame = next(i for i, r in enumerate(rows) if r and r[0].strip() == "Frame")
    except StopIteration:
        raise MocapError(f"{source}: no 'Frame,Time (Seconds),...' row") from None
    labelled = {r[1].strip(): r for r in rows[1:i_frame] if len(r) > 1 and r[1].strip()}
    for key in ("Type", "Name"):
        if key not in labelled:
            raise MocapError(f"{source}: OptiTrack header has no {key!r} row")
    comp = rows[i_frame]
    kind_row = rows[i_frame - 1]
    n_cols = max(len(comp), len(kind_row), len(labelled["Name"]))
    types, names = _cells(labelled["Type"], n_cols), _cells(labelled["Name"], n_cols)
    kinds, comp = _cells(kind_row, n_cols), _cells(comp, n_cols)
    stated = meta.get("Length Units", "")
    scale, unit = _unit_scale(stated, units, source, "the take ('Length Units')")
    data = _numbers([r for r in rows[i_frame + 1:] if any(c.strip() for c in r)], n_cols, source,
                    i_frame + 2)
    frames, t = data[:, 0], data[:, 1]
    if data.shape[0] < 2 or np.any(np.isnan(t)) or np.any(np.diff(t) <= 0):
        raise MocapError(f"{source}: OptiTrack times missing or not increasing")
    rate = float(meta.get("Export Frame Rate") or 1.0 / np.median(np.diff(t)))
    markers, units_of = {}, {}
    for col in range(2, n_cols - 2):
        if (types[col] in ("Marker", "Rigid Body Marker", "Rigid Body")
                and kinds[col] == "Position" and comp[col:col + 3] == ["X", "Y", "Z"]
                and names[col] == names[col + 2]):
            markers[names[col]] = data[:, col:col + 3] * scale
            units_of[names[col]] = unit
    return MocapData(source, "optitrack", rate, frames.astype(np.int64), t, markers, units_of, {})


_MARKER_COL = re.compile(r"^(?P<name>.+?)[ _.:](?P<axis>[xyz])(?:[ _]?\(?(?P<unit>mm|cm|m)\)?)?$",
                         re.IGNORECASE)
_TIME_COL = re.compile(r"^(?:t|time|timestamp)(?:[ _]?\(?(?P<unit>s|ms|us)\)?)?$", re.IGNORECASE)


def _read_generic(rows, source, units, time_unit) -> MocapData:
    if not rows:
        raise MocapError(f"{source}: empty CSV")
    header = [c.strip() for c in rows[0]]
    i_time = next((i for i, h in enumerate(header) if _TIME_COL.match(h)), None)
    if i_time is None:
        raise MocapError(f"{source}: no time column (t_s, t_ms, t_us or time) in the header "
                         f"{','.join(header)!r}")
    tu = _TIME_COL.match(header[i_time]).group("unit") or time_unit
    if tu is None:
        raise MocapError(f"{source}: time column {header[i_time]!r} states no unit; pass "
                         "--time-unit s|ms|us")
    if time_unit and TIME_UNITS[time_unit] != TIME_UNITS[tu.lower()]:
        raise MocapError(f"{source}: time column {header[i_time]!r} is in {tu} but "
                         f"--time-unit says {time_unit}")
    data = _numbers([r for r in rows[1:] if any(c.strip() for c in r)], len(header), source, 2)
    t = data[:, i_time] * TIME_UNITS[tu.lower()]
    if t.size < 2 or np.any(np.isnan(t)) or np.any(np.diff(t) <= 0):
        raise MocapError(f"{source}: times missing or not increasing")
    groups: dict[str, dict[str, int]] = {}
    col_units: dict[str, str] = {}
    used = {i_time}
    for i, h in enumerate(header):
        m = _MARKER_COL.match(h)
        if i in used or not m:
            continue
        groups.setdefault(m.group("name"), {})[m.group("axis").lower()] = i
        if m.group("unit"):
            col_units[m.group("name")] = m.group("unit").lower()
    markers, stated = {}, {}
    for name, axes in groups.items():
        if set(axes) != {"x", "y", "z"}:
            continue
        scale, unit = _unit_scale(col_units.get(name, ""), units, source, f"marker {name!r}")
        markers[name] = data[:, [axes["x"], axes["y"], axes["z"]]] * scale
        stated[name] = unit
        used.update(axes.values())
    analog = {header[i]: AnalogChannel(header[i], t, data[:, i], "")
              for i in range(len(header)) if i not in used and header[i]}
    rate = 1.0 / float(np.median(np.diff(t)))
    frames = np.arange(t.size, dtype=np.int64)
    return MocapData(source, "generic", rate, frames, t, markers, stated, analog)


def check_plausible(data: MocapData) -> None:
    """Refuse markers whose coordinates or speeds no lab can produce: a unit error."""
    for name, pos in data.markers.items():
        ok = ~np.isnan(pos).any(axis=1)
        if not ok.any():
            continue
        unit = data.stated_units.get(name, "?")
        big = float(np.nanmax(np.abs(pos)))
        if big > MAX_COORD_M:
            raise MocapError(f"{data.source}: marker {name!r} reaches {big:.0f} m from the origin "
                             f"when read as {unit}: wrong units? (fix the export or --units)")
        idx = np.nonzero(ok)[0]
        step = np.diff(idx)
        adjacent = step == 1
        if adjacent.any():
            d = np.linalg.norm(np.diff(pos[idx], axis=0), axis=1)[adjacent]
            dt = np.diff(data.t_s[idx])[adjacent]
            v = float(np.percentile(d / dt, 99))
            if v > MAX_SPEED_MPS:
                raise MocapError(f"{data.source}: marker {name!r} moves at {v:.0f} m/s when read "
                                 f"as {unit}: wrong units or a swapped marker label?")


# -- tracks: gaps, rigid bodies, resampling ----------------------------------------------------
@dataclass(frozen=True)
class Gap:
    marker: str
    first_frame: int
    last_frame: int
    t0_s: float
    t1_s: float
    filled: bool
    duration_s: float  # the time no sample covers: missing frames times the frame period

    def describe(self) -> str:
        state = "filled" if self.filled else "NOT filled"
        return (f"marker {self.marker!r}: {self.duration_s * 1e3:.1f} ms gap, frames "
                f"{self.first_frame}-{self.last_frame} "
                f"(mocap t {self.t0_s:.4f}-{self.t1_s:.4f} s), "
                f"{state}")


def find_gaps(t: np.ndarray, pos: np.ndarray, frames: np.ndarray, name: str,
              max_gap_s: float) -> list[Gap]:
    """Interior runs of missing samples; ``filled`` says whether each is short enough."""
    bad = np.isnan(pos).any(axis=1)
    ok = np.nonzero(~bad)[0]
    if ok.size == 0:
        return []
    gaps = []
    dt = float(np.median(np.diff(t)))
    for a, b in itertools.pairwise(ok):
        if b - a > 1:
            duration = t[b] - t[a] - dt  # the time no sample covered
            gaps.append(Gap(name, int(frames[a + 1]), int(frames[b - 1]), float(t[a + 1]),
                            float(t[b - 1]), duration <= max_gap_s + 1e-9, float(duration)))
    return gaps


def fill_gaps(t: np.ndarray, pos: np.ndarray, gaps: list[Gap], frames: np.ndarray) -> np.ndarray:
    """A copy of ``pos`` with the ``filled`` gaps interpolated by a quadratic through up to three
    valid samples on each side (linear when a side has only one)."""
    out = pos.copy()
    ok = ~np.isnan(pos).any(axis=1)
    frame_index = {int(f): i for i, f in enumerate(frames)}
    for g in gaps:
        if not g.filled:
            continue
        i0, i1 = frame_index[g.first_frame], frame_index[g.last_frame]
        left = np.nonzero(ok[:i0])[0][-3:]
        right = i1 + 1 + np.nonzero(ok[i1 + 1:])[0][:3]
        idx = np.concatenate([left, right])
        deg = 2 if idx.size >= 4 else 1
        tc = t[idx] - t[i0]
        coef = np.polyfit(tc, pos[idx], deg)
        tq = t[i0:i1 + 1] - t[i0]
        out[i0:i1 + 1] = np.stack([np.polyval(coef[:, k], tq) for k in range(3)], axis=1)
    return out


@dataclass(frozen=True)
class Track:
    """A point's positions on the mocap clock, gaps within limits filled; NaN elsewhere."""

    name: str
    t_s: np.ndarray
    pos: np.ndarray  # (n, 3) metres, mocap frame
    frames: np.ndarray
    gaps: list[Gap]

    def valid(self) -> np.ndarray:
        return ~np.isnan(self.pos).any(axis=1)


def marker_track(data: MocapData, names: list[str], max_gap_s: float = 0.010) -> Track:
    """The track of one marker, or of the centroid of several (a rigid body's markers).

    With several markers the centroid is kept through frames where some are missing: each
    marker's mean offset from the centroid (over frames where all are seen) is removed from the
    markers that are seen. Gaps up to ``max_gap_s`` are filled and reported as warnings.
    """
    if not names:
        raise MocapError(f"{data.source}: no marker named (--marker NAME)")
    resolved = [data.resolve_marker(n) for n in names]
    tracks, gaps = [], []
    for name in resolved:
        raw = data.markers[name]
        if np.isnan(raw).all():
            raise MocapError(f"{data.source}: marker {name!r} is never seen (all cells empty)")
        g = find_gaps(data.t_s, raw, data.frames, name, max_gap_s)
        tracks.append(fill_gaps(data.t_s, raw, g, data.frames))
        gaps += g
    for g in gaps:
        warnings.warn(f"{data.source}: {g.describe()}", RigWarning, stacklevel=2)
    if len(tracks) == 1:
        return Track(resolved[0], data.t_s, tracks[0], data.frames, gaps)
    stack = np.stack(tracks)  # (m, n, 3)
    all_seen = ~np.isnan(stack).any(axis=(0, 2))
    if not all_seen.any():
        raise MocapError(f"{data.source}: markers {', '.join(resolved)} are never all seen in "
                         "one frame; cannot relate them")
    centre = stack[:, all_seen].mean(axis=0)
    offsets = np.array([(s[all_seen] - centre).mean(axis=0) for s in stack])
    est = stack - offsets[:, None, :]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        pos = np.nanmean(est, axis=0)
    return Track("+".join(resolved), data.t_s, pos, data.frames, gaps)


def loess(t_src: np.ndarray, y_src: np.ndarray, t_out: np.ndarray, bandwidth_s: float
          ) -> np.ndarray:
    """Local quadratic regression with tricube weights: smooth, continuous, exact on quadratics.

    ``y_src`` (n, k) must have no NaN; outputs with fewer than three samples inside the
    bandwidth are NaN (no extrapolation here).
    """
    n = t_src.size
    lo = np.searchsorted(t_src, t_out - bandwidth_s, side="right")
    hi = np.searchsorted(t_src, t_out + bandwidth_s, side="left")
    width = int(np.max(hi - lo)) if t_out.size else 0
    out = np.full((t_out.size, y_src.shape[1]), np.nan)
    if width < 3:
        return out
    idx = lo[:, None] + np.arange(width)[None, :]
    inside = idx < hi[:, None]
    idx = np.minimum(idx, n - 1)
    d = (t_src[idx] - t_out[:, None]) / bandwidth_s
    w = np.where(inside, (1 - np.minimum(np.abs(d), 1.0) ** 3) ** 3, 0.0)
    A = np.stack([np.ones_like(d), d, d * d], axis=-1)  # (m, width, 3)
    AtA = np.einsum("mw,mwi,mwj->mij", w, A, A)
    Aty = np.einsum("mw,mwi,mwk->mik", w, A, y_src[idx])
    good = (w > 0).sum(axis=1) >= 3
    good &= np.abs(np.linalg.det(AtA)) > 1e-12
    if good.any():
        coef = np.linalg.solve(AtA[good], Aty[good])
        out[good] = coef[:, 0, :]
    return out


def polyfit_extrapolate(t_src, y_src, t_out, degree: int = 2) -> np.ndarray:
    """Fit a polynomial to (t_src, y_src) (k columns) and evaluate it at ``t_out``."""
    t0 = t_src[-1]
    coef = np.polyfit(t_src - t0, y_src, degree)
    return np.stack([np.polyval(coef[:, k], t_out - t0) for k in range(y_src.shape[1])], axis=1)


# -- writing (the simulator's exports, tests) ---------------------------------------------------
def _fmt(v: float, digits: int) -> str:
    return "" if math.isnan(v) else f"{v:.{digits}f}"


def write_vicon(path: str | os.PathLike, data: MocapData, unit: str = "mm",
                analog_rate_hz: float | None = None) -> Path:
    """A VICON Nexus style CSV: a ``Devices`` section with the analog channels (sub-frames at
    ``analog_rate_hz``), then ``Trajectories`` in ``unit``; empty cells where markers are lost."""
    path = Path(path)
    scale = 1.0 / LENGTH_UNITS[unit]
    lines: list[str] = []
    if data.analog:
        rate = analog_rate_hz or _analog_rate(data)
        n_sub = round(rate / data.rate_hz)
        chans = list(data.analog.values())
        devices, fields = [], []
        last = None
        for ch in chans:
            dev, _, fld = ch.name.rpartition("/")
            devices.append(dev if dev != last else "")
            fields.append(fld)
            last = dev
        lines += ["Devices", f"{rate:g}", ",," + ",".join(devices),
                  "Frame,Sub Frame," + ",".join(fields), ",," + ",".join(c.unit for c in chans)]
        t = chans[0].t_s
        frame = np.floor(t * data.rate_hz + 1e-6).astype(np.int64)
        sub = np.rint((t - frame / data.rate_hz) * rate).astype(np.int64)
        sub = np.clip(sub, 0, n_sub - 1)
        values = np.stack([c.values for c in chans], axis=1)
        for i in range(t.size):
            lines.append(f"{frame[i] + 1},{sub[i]}," + ",".join(_fmt(v, 6) for v in values[i]))
        lines.append("")
    names = list(data.markers)
    lines += ["Trajectories", f"{data.rate_hz:g}",
              ",," + ",".join(",".join([n, "", ""]) for n in names),
              "Frame,Sub Frame," + ",".join("X,Y,Z" for _ in names),
              ",," + ",".join(f"{unit},{unit},{unit}" for _ in names)]
    pos = np.concatenate([data.markers[n] * scale for n in names], axis=1) if names else None
    for i, f in enumerate(data.frames):
        cells = "" if pos is None else ",".join(_fmt(v, 5) for v in pos[i])
        lines.append(f"{int(f)},0,{cells}")
    path.write_text("\r\n".join(lines) + "\r\n")
    return path


def _analog_rate(data: MocapData) -> float:
    t = next(iter(data.analog.values())).t_s
    return float(round(1.0 / float(np.median(np.diff(t)))))


def write_optitrack(path: str | os.PathLike, data: MocapData, unit: str = "Millimeters") -> Path:
    """An OptiTrack Motive 1.23 style CSV (markers only)."""
    path = Path(path)
    scale = 1.0 / LENGTH_UNITS[unit.lower()]
    names = list(data.markers)
    meta = ["Format Version", "1.23", "Take Name", Path(data.source).stem or "take",
            "Capture Frame Rate", f"{data.rate_hz:.6f}", "Export Frame Rate",
            f"{data.rate_hz:.6f}", "Total Exported Frames", str(data.t_s.size),
            "Rotation Type", "Quaternion", "Length Units", unit, "Coordinate Space", "Global"]
    lines = [",".join(meta), "",
             ",Type," + ",".join("Marker,Marker,Marker" for _ in names),
             ",Name," + ",".join(f"{n},{n},{n}" for n in names),
             ",ID," + ",".join(f"{i + 1},{i + 1},{i + 1}" for i in range(len(names))),
             ",," + ",".join("Position,Position,Position" for _ in names),
             "Frame,Time (Seconds)," + ",".join("X,Y,Z" for _ in names)]
    pos = np.concatenate([data.markers[n] * scale for n in names], axis=1)
    for i in range(data.t_s.size):
        lines.append(f"{i},{data.t_s[i]:.6f}," + ",".join(_fmt(v, 6) for v in pos[i]))
    path.write_text("\r\n".join(lines) + "\r\n")
    return path


def write_generic(path: str | os.PathLike, data: MocapData, unit: str = "mm") -> Path:
    """A plain CSV: ``t_s``, ``<marker>_x_<unit>``..., then the analog channels at the frames."""
    path = Path(path)
    scale = 1.0 / LENGTH_UNITS[unit]
    names = list(data.markers)
    head = ["t_s"] + [f"{n}_{a}_{unit}" for n in names for a in "xyz"]
    cols = [data.t_s] + [data.markers[n][:, k] * scale for n in names for k in range(3)]
    for ch in data.analog.values():
        head.append(ch.name.replace("/", "-"))
        cols.append(np.interp(data.t_s, ch.t_s, ch.values))
    table = np.column_stack(cols)
    lines = [",".join(head)]
    lines += [",".join(_fmt(v, 6) for v in row) for row in table]
    path.write_text("\n".join(lines) + "\n")
    return path
