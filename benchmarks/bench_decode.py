"""Decode speed against faery and expelliarmus, and streaming RSS; prints JSON.

    python benchmarks/bench_decode.py [--events 20000000] [--out bench-out] [--rss-gb 2]

Peers are optional: `pip install faery expelliarmus`. Same as `edge-ttc bench decode`.
"""

import argparse
import json
from pathlib import Path

from edge_ttc.events.bench import run_decode_bench

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=20_000_000)
    ap.add_argument("--out", type=Path, default=Path("bench-out"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rss-gb", type=float, default=2.0, help="0 skips the streaming RSS run")
    a = ap.parse_args()
    report = run_decode_bench(a.events, a.out, a.repeat, int(a.rss_gb * (1 << 30)))
    print(json.dumps(report, indent=2))
