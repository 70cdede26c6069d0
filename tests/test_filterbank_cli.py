"""`edge-ttc filterbank` (npz + PNG) and `edge-ttc bench filterbank --json`."""

from __future__ import annotations

import json
import zlib

import numpy as np
import pytest
from fb_reference import random_events

from edge_ttc.cli import main
from edge_ttc.events import read_events, write_events
from edge_ttc.filterbank import render
from edge_ttc.profiles import load_profile


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    events = random_events(60_000, 1_000_000, 12_000, 640, 480, seed=12)
    path = tmp_path_factory.mktemp("rec") / "events.raw"
    return write_events(path, events, 640, 480, format="evt3")


def read_png(path):
    """Decode our own 8-bit grayscale PNGs (filter type 0 rows) to check what was written."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, {}
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        chunks[kind] = chunks.get(kind, b"") + data[pos + 8:pos + 8 + n]
        pos += 12 + n
    w, h = int.from_bytes(chunks[b"IHDR"][:4], "big"), int.from_bytes(chunks[b"IHDR"][4:8], "big")
    raw = np.frombuffer(zlib.decompress(chunks[b"IDAT"]), np.uint8).reshape(h, w + 1)
    assert not raw[:, 0].any()
    return raw[:, 1:]


def test_npz_and_png(recording, tmp_path, capsys):
    out, png = tmp_path / "tensors.npz", tmp_path / "png"
    assert main(["filterbank", "--source", str(recording.parent), "--profile", "dart",
                 "--out", str(out), "--png", str(png), "--png-count", "3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    events = read_events(recording)
    t_ref, x_ref = render(events, "dart")
    with np.load(out) as z:
        assert z["x"].dtype == np.uint8 and z["x"].shape == (t_ref.size, 20, 112, 112)
        assert z["t_us"].dtype == np.int64
        np.testing.assert_array_equal(z["t_us"], t_ref)
        assert z["x"].tobytes() == x_ref.tobytes()
        assert json.loads(str(z["profile_json"]))["filterbank"]["readout_period_us"] == 1000
    assert summary["readouts"] == t_ref.size and summary["events"] == events.size
    pngs = sorted(png.glob("readout_*us.png"))
    assert len(pngs) == 3
    img = read_png(pngs[-1])
    assert img.shape == (2 * 112 + 4, 10 * 112 + 9 * 4)
    np.testing.assert_array_equal(img[:112, :112], x_ref[-1, 0])  # OFF τ=200 µs, top left
    np.testing.assert_array_equal(img[116:, -112:], x_ref[-1, 19])  # ON τ=0.5 s, bottom right
    names = json.loads((png / "channels.json").read_text())["rows"]
    assert names[0][0] == "OFF_tau200us" and names[1][-1] == "ON_tau500000us"


def test_bins477_through_overrides(recording, tmp_path):
    out = tmp_path / "bins.npz"
    assert main(["filterbank", "--source", str(recording), "--profile", "ball",
                 "--set", "filterbank.representation=bins477",
                 "--set", "filterbank.scale=[16, 16]", "--out", str(out)]) == 0
    with np.load(out) as z:
        assert z["x"].shape[1:] == (2, 112, 112) and z["x"].any()
        assert np.all(np.diff(z["t_us"]) == 3000)


@pytest.mark.parametrize("argv, words", [
    (["--set", "filterbank.bogus=1"], ["--set filterbank.bogus: unknown key"]),
    (["--profile", "ball", "--set", "sensor.width=1280", "--set", "sensor.height=720"],
     ["640x480 recording", "1280x720"]),
    ([], ["nothing to write"]),
])
def test_errors_are_one_line(recording, tmp_path, capsys, argv, words):
    extra = [] if "nothing" in words[0] else ["--out", str(tmp_path / "x.npz")]
    assert main(["filterbank", "--source", str(recording), *argv, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    for w in words:
        assert w in err


def test_bench_json_keys(capsys):
    assert main(["bench", "filterbank", "--json", "--seconds", "0.02", "--rates", "2",
                 "--no-sim", "--no-start-times"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("ingest_mev_s", "readout_ms_p50", "readout_ms_p99", "peer", "ratio_vs_peer",
                "render_realtime_factor", "readout_patch4_ms_p50", "runs", "machine"):
        assert key in result, key
    assert {r["input"] for r in result["runs"]} == {"noise", "dart"}
    assert result["readout_ms_p50"] > 0 and result["ingest_mev_s"] > 0
    worst = result["worst"]
    assert worst["ingest_mev_s"] == min(r["ingest_mev_s"] for r in result["runs"])
    assert worst["readout_ms_p99"] == max(r["readout_ms_p99"] for r in result["runs"])
    assert set(result["meets"]) == set(result["targets"])
    if result["peer"] is not None:
        assert result["peer"].startswith("tonic") and result["ratio_vs_peer"] > 0
    assert load_profile(result["profile"]).name == "dart"
