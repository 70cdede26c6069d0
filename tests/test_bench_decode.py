"""The decode benchmark runs end to end at a tiny size (its figures are not asserted): every
stream is built, every tool is timed or its failure recorded, and the ratios are taken against
peers that read the whole stream."""

from conftest import REAL_DATA

from edge_ttc.events.bench import PEERS, STREAM_NAMES, run_decode_bench


def test_decode_bench_smoke(tmp_path):
    n = 20_000
    report = run_decode_bench(n_events=n, out_dir=tmp_path, repeat=1, rss_bytes=1 << 20,
                              pin=False, real=REAL_DATA)
    streams = report["streams"]
    assert set(streams) == set(STREAM_NAMES)
    for name, s in streams.items():
        if "absent" in s:
            assert not REAL_DATA.is_dir() and (name.endswith("gen3") or "gen41" in name
                                               or "triggers" in name)
            continue
        # Real streams hold whole copies of their recording; the others exactly n events.
        assert s["events"] >= n if name in ("evt3_gen41", "evt3_triggers", "evt2_gen3") \
            else s["events"] == n
        for mode in ("stream", "whole"):
            row = s[mode]
            assert row["edge_ttc"]["events"] == s["events"]
            assert row.get("fastest_peer", "").split(" ")[0] in (*PEERS, "")
            for peer in PEERS:
                assert row[peer] is None or "error" in row[peer] or "events" in row[peer]
        assert s["stream"]["edge_ttc_unmapped"]["events"] == s["events"]
        if s["format"] == "evt21":
            assert s["whole"]["faery"] is None or "error" in s["whole"]["faery"]
    if REAL_DATA.is_dir():
        assert report["streaming_rss"]["file_bytes"] >= 1 << 20
