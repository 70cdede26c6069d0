"""`edge-ttc filterbank`: a recording -> the network's input tensors (npz) and pictures of them."""

from __future__ import annotations

import argparse
import json
import struct
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from edge_ttc.errors import ConfigError

HELP = "turn a recording into filterbank tensors (npz: x uint8 N,C,H,W and t_us) and PNGs"
GAP = 4  # pixels between channel tiles in a PNG mosaic
MAX_OUTPUT_BYTES = 8 << 30  # the npz is written from memory


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", required=True, metavar="FILE",
                        help="recording: EVT 3.0 / EVT 2.0 RAW, DAT, AEDAT4, or a recording folder")
    parser.add_argument("--profile", default="dart",
                        help="profile name (dart, ball) or TOML file (default: dart)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a profile key, e.g. filterbank.representation=bins477 "
                             "(repeatable)")
    parser.add_argument("--out", metavar="NPZ", help="write arrays x (N,C,H,W uint8), t_us")
    parser.add_argument("--png", metavar="DIR", help="write channel mosaics of some readouts")
    parser.add_argument("--png-count", type=int, default=8, metavar="N",
                        help="how many readouts --png draws, evenly spaced (default: 8)")
    parser.add_argument("--start-us", type=int, help="keep readouts at t_us >= this")
    parser.add_argument("--end-us", type=int, help="keep readouts at t_us <= this")
    parser.add_argument("--geometry", metavar="WxH", help="sensor size, for files without one")
    parser.add_argument("--json", action="store_true", help="print a JSON summary")


def run(args) -> int:
    from edge_ttc.events import events_file, open_recording, read_events
    from edge_ttc.filterbank.render import render_counted
    from edge_ttc.profiles import load_profile, parse_overrides

    if not args.out and not args.png:
        raise ConfigError("nothing to write: give --out NPZ and/or --png DIR")
    if args.out:
        from edge_ttc.errors import check_output_file

        check_output_file(args.out, "--out", make_parents=True)
    profile = load_profile(args.profile, parse_overrides(args.set))
    source = events_file(args.source)
    info = open_recording(source, args.geometry)
    _check_geometry(info.width, info.height, profile, source)
    t0 = time.perf_counter()
    events = read_events(source, args.geometry)
    t1 = time.perf_counter()
    _check_size(events, profile, args, source)
    t_us, x, counters = render_counted(events, profile, start_us=args.start_us,
                                       end_us=args.end_us)
    t2 = time.perf_counter()
    summary = {
        "source": str(source), "profile": profile.name, "events": int(events.size),
        "in_crop": counters["events"], "outside": counters["outside"],
        "late": counters["late"], "readouts": int(t_us.size), "shape": list(x.shape[1:]),
        "decode_s": round(t1 - t0, 3), "render_s": round(t2 - t1, 3),
    }
    if args.out:
        _write_npz(Path(args.out), x, t_us, profile)
        summary["out"] = args.out
    if args.png:
        summary["png"] = [str(p) for p in write_mosaics(Path(args.png), t_us, x, profile,
                                                          args.png_count)]
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['readouts']} readouts {tuple(summary['shape'])} from {events.size} "
              f"events (outside the crop {counters['outside']}, late {counters['late']}) in "
              f"{summary['render_s']} s", file=sys.stderr)
    return 0


def _check_geometry(width: int, height: int, profile, source: Path) -> None:
    from edge_ttc.profiles import check_geometry

    check_geometry(profile, width, height, source)


def _check_size(events, profile, args, source: Path) -> None:
    """Refuse, with advice, a render that cannot fit in memory (a long recording, or a
    timestamp jump in a damaged one)."""
    from edge_ttc.filterbank import readout_times

    t = readout_times(events, profile)
    if args.start_us is not None:
        t = t[t >= args.start_us]
    if args.end_us is not None:
        t = t[t <= args.end_us]
    c, h, w = profile.filterbank.shape
    need = t.size * c * h * w
    if need > MAX_OUTPUT_BYTES:
        raise ConfigError(
            f"{source}: {t.size} readouts would need {need / 1e9:.1f} GB; choose a time range "
            f"with --start-us/--end-us (readouts span {t[0]}..{t[-1]} us)"
        )


def _write_npz(path: Path, x: np.ndarray, t_us: np.ndarray, profile) -> None:
    # The profile goes along as JSON text (no pickle), so the file says how it was made.
    # Through a file object: np.savez given a name adds ".npz" to one without it.
    with open(path, "wb") as fh:
        np.savez(fh, x=x, t_us=t_us, profile_json=np.array(json.dumps(profile.to_dict())))


def write_mosaics(folder: Path, t_us: np.ndarray, x: np.ndarray, profile, count: int) -> list:
    """One grayscale PNG per chosen readout: OFF channels on the top row, ON below, filters
    left to right in profile order; ``channels.json`` names the tiles."""
    folder.mkdir(parents=True, exist_ok=True)
    if count <= 0 or t_us.size == 0:
        return []
    picks = np.unique(np.linspace(0, t_us.size - 1, min(count, t_us.size)).round().astype(int))
    names = profile.filterbank.channel_names()
    rows = 2
    cols = len(names) // rows
    (folder / "channels.json").write_text(json.dumps(
        {"rows": [names[:cols], names[cols:]], "tile": list(x.shape[2:]), "gap": GAP}, indent=1))
    paths = []
    for n in picks:
        path = folder / f"readout_{int(t_us[n])}us.png"
        write_png(path, mosaic(x[n], rows, cols))
        paths.append(path)
    return paths


def mosaic(tensor: np.ndarray, rows: int, cols: int) -> np.ndarray:
    c, h, w = tensor.shape
    out = np.full((rows * h + (rows - 1) * GAP, cols * w + (cols - 1) * GAP), 96, np.uint8)
    for k in range(c):
        r, q = divmod(k, cols)
        out[r * (h + GAP):r * (h + GAP) + h, q * (w + GAP):q * (w + GAP) + w] = tensor[k]
    return out


def write_png(path: Path, gray: np.ndarray) -> None:
    """8-bit grayscale PNG, no dependency (zlib and the PNG chunk layout)."""
    h, w = gray.shape
    raw = b"".join(b"\x00" + gray[r].tobytes() for r in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                     + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
