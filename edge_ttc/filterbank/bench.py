"""`edge-ttc bench filterbank`: ingest and readout speed, render() real-time factor, numba start.

Inputs, each at 1, 5 and 20 Mev/s (``--rates``): uniform noise over the sensor, and a dart
stream built from the simulator's dart recordings (copies shifted in time and space until the
rate is reached; a moving-blob stream when ``edge_ttc.sim`` is not importable or ``--no-sim``).
Peer, on the same events in the same run: tonic's ``ToFrame`` (per-polarity event counts per
readout period at full resolution, what a user would reach for), and ``ToTimesurface`` on a
0.1 s slice. ``ratio_vs_peer`` = our events/s (ingest and every readout) / the peer's.
``meets`` judges the targets on the worst run (``worst``): they hold at every rate.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HELP = "filterbank: ingest Mev/s, readout ms p50/p99, render() real-time factor, tonic as peer"
TARGETS = {"ingest_mev_s": 60.0, "readout_ms_p50": 0.3, "readout_ms_p99": 0.6,
           "render_realtime_factor": 1.5}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", default="dart", help="profile (default: dart)")
    parser.add_argument("--seconds", type=float, default=1.0,
                        help="stream length per input (default: 1.0)")
    parser.add_argument("--rates", default="1,5,20", help="Mev/s, comma separated")
    parser.add_argument("--no-sim", action="store_true",
                        help="dart input from moving blobs instead of the simulator")
    parser.add_argument("--no-peer", action="store_true", help="skip tonic")
    parser.add_argument("--no-start-times", action="store_true",
                        help="skip the cold/warm numba start measurement (two subprocesses)")


def run(args) -> dict:
    from edge_ttc.profiles import load_profile

    profile = load_profile(args.profile)
    rates = [float(r) for r in args.rates.split(",") if r.strip()]
    out: dict = {"profile": profile.name, "seconds": args.seconds}
    if not args.no_start_times:
        out.update(start_times(profile.name))
    warm_up(profile)
    dart_source, dart_maker = dart_stream_maker(profile, args.no_sim)
    out["dart_input"] = dart_source
    runs = []
    for rate in rates:
        for name, make in (("noise", lambda r: noise_stream(profile, r, args.seconds)),
                           ("dart", lambda r: dart_maker(r, args.seconds))):
            events = make(rate)
            row = {"input": name, "rate_mev_s": rate, "events": int(events.size),
                   **stream_figures(events, profile, args.seconds)}
            if not args.no_peer:
                row.update(peer_figures(events, profile, row["events_per_s"]))
            runs.append(row)
            print(f"  {name} {rate:g} Mev/s: {row}", file=sys.stderr)
            del events
    out["runs"] = runs
    top_rate = max(rates)
    head = next(r for r in runs if r["input"] == "noise" and r["rate_mev_s"] == top_rate)
    for key in ("ingest_mev_s", "readout_ms_p50", "readout_ms_p99", "peer", "ratio_vs_peer"):
        if key in head:
            out[key] = head[key]
    out["headline_input"] = f"noise {top_rate:g} Mev/s"
    noise = noise_stream(profile, top_rate, args.seconds)
    out.update(patch_figures(noise, profile))
    out.update(render_figures(noise, profile, args.seconds))
    if not args.no_peer:
        out.update(timesurface_figures(noise, profile))
    out["worst"] = worst_runs(runs)
    out["targets"] = TARGETS
    judged = {**out, **out["worst"]}
    out["meets"] = {k: bool(judged[k] >= v if k in ("ingest_mev_s", "render_realtime_factor")
                            else judged[k] <= v) for k, v in TARGETS.items() if k in judged}
    return out


def worst_runs(runs: list[dict]) -> dict:
    """The slowest ingest and readouts over every input and rate: what ``meets`` judges, since
    the targets hold per rate, not only for the headline run."""
    return {"ingest_mev_s": min(r["ingest_mev_s"] for r in runs),
            "readout_ms_p50": max(r["readout_ms_p50"] for r in runs),
            "readout_ms_p99": max(r["readout_ms_p99"] for r in runs)}


# -- inputs ------------------------------------------------------------------------------------
def noise_stream(profile, rate_mev_s: float, seconds: float, seed: int = 0) -> np.ndarray:
    """Uniform noise over the whole sensor: Poisson counts per µs, random pixel and polarity."""
    from edge_ttc.events import EVENT_DTYPE

    rng = np.random.default_rng(seed)
    t0 = 10_000_000
    counts = rng.poisson(rate_mev_s, int(seconds * 1e6))
    n = int(counts.sum())
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"] = np.repeat(np.arange(t0, t0 + counts.size, dtype=np.int64), counts)
    ev["x"] = rng.integers(0, profile.sensor.width, n)
    ev["y"] = rng.integers(0, profile.sensor.height, n)
    ev["p"] = rng.integers(0, 2, n)
    return ev


def dart_stream_maker(profile, no_sim: bool):
    """(description, make(rate, seconds)) for the dart input."""
    base = None
    if not no_sim:
        try:
            base = _sim_darts(profile, n_recordings=2)
            source = "edge_ttc.sim dart recordings (set 1, indices 0-1), copies shifted in " \
                     "time and space"
        except ImportError:
            base = None
    if base is None:
        base = _blob_stream(profile)
        source = "synthetic moving blobs (edge_ttc.sim not used)"
    return source, lambda rate, seconds: _tile(base, profile, rate, seconds)


def _sim_darts(profile, n_recordings: int) -> list[np.ndarray]:
    import dataclasses

    from edge_ttc.sim import SimConfig, simulate

    cfg = dataclasses.replace(SimConfig(), object="dart")
    out = []
    for i in range(n_recordings):
        ev = simulate(cfg, 1, i).events
        ev = ev[(ev["x"] < profile.sensor.width) & (ev["y"] < profile.sensor.height)]
        out.append(ev)
    return out


def _blob_stream(profile, seed: int = 1) -> list[np.ndarray]:
    """Discs growing and moving over 50 ms: ON events on the leading rim, OFF on the trailing."""
    from edge_ttc.events import make_events

    rng = np.random.default_rng(seed)
    w, h = profile.sensor.width, profile.sensor.height
    ts, xs, ys, ps = [], [], [], []
    cx, cy, vx, vy = w / 2, h / 2, 2000.0, -1200.0  # px/s
    for t in range(0, 50_000, 50):
        r = 5 + 60 * (t / 50_000) ** 2
        k = int(2 * np.pi * r)
        ang = rng.uniform(0, 2 * np.pi, k)
        x = cx + vx * t * 1e-6 + r * np.cos(ang)
        y = cy + vy * t * 1e-6 + r * np.sin(ang)
        lead = (np.cos(ang) * vx + np.sin(ang) * vy) > 0
        ts.append(t + rng.integers(0, 50, k))
        xs.append(x)
        ys.append(y)
        ps.append(lead.astype(np.uint8))
    x, y = np.concatenate(xs), np.concatenate(ys)
    keep = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    t = np.concatenate(ts)[keep]
    order = np.argsort(t, kind="stable")
    ev = make_events(t[order], x[keep][order].astype(np.uint16), y[keep][order].astype(np.uint16),
                     np.concatenate(ps)[keep][order])
    return [ev]


def _tile(base: list[np.ndarray], profile, rate_mev_s: float, seconds: float,
          seed: int = 2) -> np.ndarray:
    """Copies of the base recordings at random start times and shifts until the mean rate is
    reached over ``seconds``: several darts in flight at once at the high rates."""
    rng = np.random.default_rng(seed)
    want = int(rate_mev_s * 1e6 * seconds)
    t0 = 10_000_000
    parts, have, k = [], 0, 0
    while have < want:
        ev = base[k % len(base)]
        k += 1
        span = int(ev["t"].max() - ev["t"].min()) + 1
        start = rng.integers(0, max(1, int(seconds * 1e6) - span))
        dx = rng.integers(-120, 121)
        dy = rng.integers(-80, 81)
        x = ev["x"].astype(np.int64) + dx
        y = ev["y"].astype(np.int64) + dy
        keep = (x >= 0) & (x < profile.sensor.width) & (y >= 0) & (y < profile.sensor.height)
        c = ev[keep].copy()
        c["t"] = c["t"] - ev["t"].min() + t0 + start
        c["x"], c["y"] = x[keep], y[keep]
        parts.append(c)
        have += c.size
    ev = np.concatenate(parts)
    return ev[np.argsort(ev["t"], kind="stable")][:want]


# -- our figures -------------------------------------------------------------------------------
def warm_up(profile) -> None:
    from edge_ttc.filterbank import FilterBank, render

    ev = noise_stream(profile, 1.0, 0.01)
    for layout in ("chw", "patch4"):
        fb = FilterBank(profile, layout=layout)
        fb.ingest(ev, lambda t, x: None)
        fb.flush(lambda t, x: None)
    render(ev, profile)


def stream_figures(events: np.ndarray, profile, seconds: float, layout: str = "chw") -> dict:
    """The runtime path: FilterBank.ingest of the whole stream, each readout into the
    preallocated buffer handed to a callback."""
    from edge_ttc.filterbank import FilterBank

    fb = FilterBank(profile, layout=layout)
    t0 = time.perf_counter()
    fb.ingest(events, _discard)
    fb.flush(_discard)
    total = time.perf_counter() - t0
    ro = fb.timings_ns() / 1e6
    ingest_s = total - ro.sum() / 1e3
    return {
        "ingest_mev_s": round(events.size / ingest_s / 1e6, 1),
        "readout_ms_p50": round(float(np.median(ro)), 3),
        "readout_ms_p99": round(float(np.percentile(ro, 99)), 3),
        "readouts": int(ro.size),
        "stream_s": round(total, 3),
        "events_per_s": events.size / total,
        "stream_realtime_factor": round(seconds / total, 2),
        "outside": fb.counters["outside"],
    }


def _discard(t_us, x) -> None:
    pass


def patch_figures(events: np.ndarray, profile) -> dict:
    fig = stream_figures(events, profile, 1.0, layout="patch4")
    return {"readout_patch4_ms_p50": fig["readout_ms_p50"],
            "readout_patch4_ms_p99": fig["readout_ms_p99"]}


def render_figures(events: np.ndarray, profile, seconds: float, repeats: int = 3) -> dict:
    """render() in-process after a full-size warm-up (this VM backs fresh guest memory slowly
    the first time): into fresh memory (the call as written: the kernel zeroes each new page)
    and into a reused output array (what a dataset builder does). Medians of ``repeats``."""
    from edge_ttc.filterbank import render

    t_us, x = render(events, profile)
    n = int(t_us.size)
    del x
    fresh = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, x = render(events, profile)
        fresh.append(time.perf_counter() - t0)
        del x
    out = np.zeros((n, *profile.filterbank.shape), np.uint8)
    out.fill(1)  # touch every page before timing
    reused = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        render(events, profile, out=out)
        reused.append(time.perf_counter() - t0)
    del out
    f, r = float(np.median(fresh)), float(np.median(reused))
    return {"render_readouts": n, "render_s": round(f, 3),
            "render_realtime_factor": round(seconds / f, 2),
            "render_s_all": [round(v, 3) for v in fresh],
            "render_reused_out_s": round(r, 3),
            "render_reused_out_realtime_factor": round(seconds / r, 2),
            "output_gb_per_s_of_stream": round(n * x_bytes(profile) / seconds / 1e9, 2)}


def x_bytes(profile) -> int:
    c, h, w = profile.filterbank.shape
    return c * h * w


# -- peers -------------------------------------------------------------------------------------
def peer_figures(events: np.ndarray, profile, ours_events_per_s: float) -> dict:
    try:
        import tonic
        from tonic.transforms import ToFrame
    except ImportError:
        return {"peer": None, "peer_note": "tonic not installed (pip install '.[bench]')"}
    s = profile.sensor
    period = profile.filterbank.readout_period_us
    to_frame = ToFrame(sensor_size=(s.width, s.height, 2), time_window=period)
    t0 = time.perf_counter()
    frames = to_frame(events)
    dt = time.perf_counter() - t0
    peer_rate = events.size / dt
    del frames
    return {"peer": f"tonic {tonic.__version__} ToFrame(time_window={period})",
            "peer_mev_s": round(peer_rate / 1e6, 2),
            "ratio_vs_peer": round(ours_events_per_s / peer_rate, 2)}


def timesurface_figures(events: np.ndarray, profile, seconds: float = 0.1) -> dict:
    """ToTimesurface allocates a full float64 surface per readout: a 0.1 s slice only."""
    try:
        from tonic.transforms import ToTimesurface
    except ImportError:
        return {}
    from edge_ttc.filterbank import FilterBank

    ev = events[events["t"] < events["t"][0] + int(seconds * 1e6)]
    s, period = profile.sensor, profile.filterbank.readout_period_us
    ts = ToTimesurface(sensor_size=(s.width, s.height, 2), dt=period, tau=5000)
    t0 = time.perf_counter()
    ts(ev)
    peer = ev.size / (time.perf_counter() - t0)
    fb = FilterBank(profile)
    fb.ingest(ev[:1000], _discard)  # first touch of the state's pages
    fb.reset()
    t0 = time.perf_counter()
    fb.ingest(ev, _discard)
    fb.flush(_discard)
    ours = ev.size / (time.perf_counter() - t0)
    return {"peer_timesurface": f"tonic ToTimesurface(dt={period}, tau=5000), {seconds:g} s",
            "peer_timesurface_mev_s": round(peer / 1e6, 3),
            "ratio_vs_peer_timesurface": round(ours / peer, 1)}


# -- numba start -------------------------------------------------------------------------------
_START = """
import time
t0 = time.perf_counter()
import numpy as np
from edge_ttc.events import make_events
from edge_ttc.filterbank import FilterBank, render
ev = make_events(np.arange(0, 20000, 7), np.arange(2858) % 640, np.arange(2858) % 480,
                 np.arange(2858) % 2)
for layout in ("chw", "patch4"):
    fb = FilterBank({profile!r}, layout=layout)
    fb.ingest(ev, lambda t, x: None)
    fb.flush(lambda t, x: None)
render(ev, {profile!r})
print(time.perf_counter() - t0)
"""


def start_times(profile_name: str) -> dict:
    """A fresh process, import to first readouts: with an empty numba cache (compiles and
    writes it) and again with that cache (loads it)."""
    code = _START.format(profile=profile_name)
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        cold = _timed_process(code, env)
        warm = _timed_process(code, env)
    return {"numba_cold_start_s": cold[0], "numba_cold_process_s": cold[1],
            "numba_warm_start_s": warm[0], "numba_warm_process_s": warm[1]}


def _timed_process(code: str, env: dict) -> tuple[float, float]:
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True)
    wall = time.perf_counter() - t0
    return round(float(done.stdout.strip().splitlines()[-1]), 3), round(wall, 3)
