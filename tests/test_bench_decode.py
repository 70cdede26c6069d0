"""The decode benchmark runs end to end at a tiny size (its figures are not asserted)."""

from edge_ttc.events.bench import run_decode_bench


def test_decode_bench_smoke(tmp_path):
    report = run_decode_bench(n_events=20_000, out_dir=tmp_path, repeat=1,
                              rss_bytes=1 << 20, pin=False)
    for fmt in ("evt3", "evt2"):
        for mode in ("stream", "whole"):
            row = report[fmt][mode]
            assert row["edge_ttc"]["events"] == 20_000
            assert row.get("fastest_peer") != "edge_ttc_unmapped"
            if mode == "stream":
                assert row["edge_ttc_unmapped"]["events"] == 20_000
            for peer in ("faery", "expelliarmus"):
                assert row[peer] is None or row[peer]["events"] == 20_000
    assert report["streaming_rss"]["file_bytes"] >= 1 << 20
