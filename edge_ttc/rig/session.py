"""A rig session from its manifest: calibrate on the board recording, assemble every shot.

The manifest (JSON; paths relative to it)::

    {"mocap_format": "vicon", "units": null,
     "board": "board.json",
     "object": {"kind": "ball", "diameter_m": 0.025},
     "sync_channel": "Sync Box/IR",            # or "sync_marker": "Sync:IR"
     "calibration": {"events": "calibration/events.raw", "mocap": "calibration/mocap.csv"},
     "shots": [{"name": "ball_00000", "events": "shots/ball_00000/events.raw",
                "mocap": "shots/ball_00000/mocap.csv", "marker": "Ball:Ball"}, ...]}

``edge-ttc recording simulate-session`` writes one (its ``session.json``, which also holds the
simulator's truth under ``truth``, never read here).
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

from edge_ttc.rig.assemble import AssembleOptions, ObjectSpec, assemble, hashed, update_index
from edge_ttc.rig.calib import Board, calibrate
from edge_ttc.rig.errors import RigError, RigWarning
from edge_ttc.rig.mocap import read_mocap
from edge_ttc.rig.sync import synchronise


def load_manifest(path: str | os.PathLike) -> tuple[dict, Path]:
    path = Path(path)
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise RigError(f"{path}: unreadable session manifest: {exc}") from None
    for key in ("board", "object", "calibration", "shots"):
        if key not in m:
            raise RigError(f"{path}: session manifest has no {key!r}")
    return m, path.parent


def _sync_source(entry: dict, manifest: dict) -> dict:
    return {"channel": entry.get("sync_channel", manifest.get("sync_channel")),
            "marker": entry.get("sync_marker", manifest.get("sync_marker"))}


def assemble_session(manifest_path: str | os.PathLike, out: str | os.PathLike,
                     model: str = "radial2", opts: AssembleOptions | None = None) -> dict:
    opts = opts or AssembleOptions()
    from edge_ttc.events import open_recording, read_events

    m, base = load_manifest(manifest_path)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fmt, units = m.get("mocap_format", "vicon"), m.get("units")
    board = Board.load(base / m["board"])
    o = m["object"]
    obj = ObjectSpec(o["kind"], float(o["diameter_m"]), float(o.get("length_m", 0.0)),
                     float(o.get("tip_length_m", 0.0)))

    def load(entry):
        ev_path, mo_path = base / entry["events"], base / entry["mocap"]
        info = open_recording(ev_path)
        return (read_events(ev_path), info.width, info.height, read_mocap(mo_path, fmt, units),
                ev_path, mo_path)

    c = m["calibration"]
    ev, w, h, data, ev_path, mo_path = load(c)
    sync = synchronise(ev, w, h, data, **_sync_source(c, m), events_source=str(ev_path))
    calib = calibrate(ev, w, h, data, board, sync, model=model, exclude=tuple(sync.roi),
                      sources={"events": hashed(ev_path), "mocap": hashed(mo_path),
                               "board": hashed(base / m["board"])})
    calib.save(out / "calibration.json")
    del ev
    syncs = {"calibration": sync.to_dict()}
    shots, failed = [], []
    for s in m["shots"]:
        try:
            ev, w, h, data, ev_path, mo_path = load(s)
            sy = synchronise(ev, w, h, data, **_sync_source(s, m), events_source=str(ev_path))
            markers = s["marker"] if isinstance(s["marker"], list) else [s["marker"]]
            sources = {"events": hashed(ev_path), "mocap": hashed(mo_path),
                       "calibration": hashed(out / "calibration.json"), "markers": markers,
                       "mocap_format": fmt}
            meta = assemble(ev, w, h, data, markers, calib, sy, obj, out / s["name"], opts,
                            sources)
        except RigError as exc:
            warnings.warn(f"shot {s['name']}: not assembled: {exc}", RigWarning, stacklevel=2)
            failed.append({"name": s["name"], "error": str(exc)})
            continue
        update_index(out, s["name"], meta)
        syncs[s["name"]] = sy.to_dict()
        shots.append({"name": s["name"], "impact": meta["impact"],
                      "t_first_event_us": meta["t_first_event_us"],
                      "sync_sigma_us": sy.sigma_offset_us,
                      "label_uncertainty": meta["label_uncertainty"]})
    (out / "sync.json").write_text(json.dumps(syncs, indent=2) + "\n")
    if not shots:
        raise RigError(f"{manifest_path}: no shot could be assembled: "
                       + "; ".join(f"{f['name']}: {f['error']}" for f in failed))
    rep = calib.report
    return {"out": str(out), "calibration": {
                "camera": calib.camera_dict(), "reprojection": rep["reprojection"]
                ["mocap_chain_rms_px"], "intrinsic_rms_px": rep["reprojection"]
                ["intrinsic_rms_px"], "extrinsics_sigma": rep["extrinsics_sigma"],
                "views": len(rep["views"]), "dropped_views": rep["dropped_views"]},
            "shots": shots, "failed": failed}
