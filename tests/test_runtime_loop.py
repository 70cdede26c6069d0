"""The loop: same predictions as the offline path, policy and presence, sources, faults."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from runtime_util import ALWAYS_ALERT, REPO, edge_ttc, read_jsonl

from edge_ttc.events import EVENT_DTYPE, read_events
from edge_ttc.filterbank import chw_to_patch4, render
from edge_ttc.profiles import AlertConfig, load_profile
from edge_ttc.runtime.loop import Loop, LoopOptions
from edge_ttc.runtime.model import ModelRunner
from edge_ttc.runtime.policy import IMMINENT, NO_ALERT, OBJECT_LOST, AlertPolicy, Presence
from edge_ttc.runtime.smoother import BayesSmoother, smooth_sequence
from edge_ttc.runtime.sources import BackgroundSource, Burst, FileSource, StreamSource

SETS = [a for s in ALWAYS_ALERT for a in ("--set", s)]


def _drain(src, step_us: int = 1000, after_step=None) -> np.ndarray:
    parts, t = [], src.t_next()
    while not src.at_end:
        t += step_us
        while True:
            parts.append(src.next_chunk(t).copy())
            if src.caught_up or src.at_end:
                break
        if after_step is not None:
            after_step(t)
    return np.concatenate(parts)


# ---- predictions: runtime == offline ------------------------------------------------------


def test_predictions_equal_the_offline_path(dart_recording, dart_model):
    """render() -> chw_to_patch4 -> the same model, readout by readout, and the streaming
    smoother equals smooth_sequence with the runtime's resets (what evaluation computes)."""
    profile = load_profile("dart")
    runner = ModelRunner(dart_model, profile)
    loop = Loop(profile, runner, FileSource(dart_recording), None,
                LoopOptions(mode="fast", record_predictions=True))
    pred = loop.run().predictions
    t_ref, x_ref = render(read_events(dart_recording / "events.raw"), profile)
    outs = [runner.run(chw_to_patch4(x_ref[i:i + 1])) for i in range(len(t_ref))]
    assert np.array_equal(pred["t_us"], t_ref)
    assert np.array_equal(pred["tau"], np.concatenate([o[0] for o in outs]))
    assert np.array_equal(pred["p_r"], np.concatenate([o[1] for o in outs]))
    assert np.array_equal(pred["p_theta"], np.concatenate([o[2] for o in outs]))
    upd = pred["updated"]
    assert upd.sum() > 10 and not upd.all()  # the object comes into view and leaves
    post_r, post_t = smooth_sequence(pred["p_r"][upd], pred["p_theta"][upd], profile.smoother,
                                     resets=pred["reset"][upd])
    assert np.array_equal(post_r, pred["post_r"][upd])
    assert np.array_equal(post_t, pred["post_theta"][upd])


def test_predictions_equal_edge_ttc_evals(dart_recording, dart_model):
    """The evaluation code itself (``edge-ttc eval``'s scoring of one recording) against the
    runtime, readout by readout. Eval runs the model's dynamic-batch twin 64 readouts at a
    time, so its floats may differ in the last bits (export checks the twins agree)."""
    ev = pytest.importorskip("edge_ttc.train.evaluate", reason="edge-ttc eval not present")
    profile = load_profile("dart")
    pred = Loop(profile, ModelRunner(dart_model, profile), FileSource(dart_recording), None,
                LoopOptions(mode="fast", record_predictions=True)).run().predictions
    scored = ev.score_recording(dart_recording, profile, ev.OnnxPredictor(dart_model, profile),
                                profile.smoother)
    index = {int(t): i for i, t in enumerate(pred["t_us"])}
    rows = [index[int(t)] for t in scored.t_us]
    assert len(rows) > 10
    assert np.allclose(pred["tau"][rows], scored.tau_hat, rtol=0, atol=1e-5)
    assert np.allclose(pred["p_r"][rows], scored.p_r, rtol=0, atol=1e-5)
    assert np.allclose(pred["p_theta"][rows], scored.p_theta, rtol=0, atol=1e-5)
    assert np.array_equal(pred["p_theta"][rows].argmax(1), scored.p_theta.argmax(1))


def test_shed_readouts_leave_later_predictions_exact(dart_recording, dart_model):
    """Live input arriving all at once sheds readouts; the ones processed are still exact."""
    profile = load_profile("dart")
    runner = ModelRunner(dart_model, profile)
    with open(dart_recording / "events.raw", "rb") as fh:
        src = StreamSource(fh.fileno(), read_bytes=4096)
        loop = Loop(profile, runner, src, None,
                    LoopOptions(mode="live", record_predictions=True, workers=2))
        res = loop.run()
    pred = res.predictions
    t_ref, x_ref = render(read_events(dart_recording / "events.raw"), profile)
    index = {int(t): i for i, t in enumerate(t_ref)}
    assert res.summary["steps"] == len(t_ref)
    assert len(pred["t_us"]) == res.summary["processed"] > 0
    for t, tau in zip(pred["t_us"], pred["tau"], strict=True):
        i = index[int(t)]
        assert tau == runner.run(chw_to_patch4(x_ref[i:i + 1]))[0][0]


def test_real_time_priority_is_asked_for_only_by_a_paced_or_live_loop(dart_recording,
                                                                        dart_model):
    """A fast replay never runs under SCHED_FIFO (it would hold the cores with nothing to wait
    for); a live loop asks, and the report says whether the system allowed it."""
    profile = load_profile("dart", {"latency.rt_priority": 10})
    runner = ModelRunner(dart_model, profile)
    fast = Loop(profile, runner, FileSource(dart_recording), None,
                LoopOptions(mode="fast")).run()
    setups = fast.counters["setup"]["threads"].values()
    assert setups and not any("sched" in s or "sched_error" in s for s in setups)
    with open(dart_recording / "events.raw", "rb") as fh:
        live = Loop(profile, runner, StreamSource(fh.fileno(), read_bytes=1 << 16), None,
                    LoopOptions(mode="live", workers=2)).run()
    setups = list(live.counters["setup"]["threads"].values())
    assert len(setups) == 2
    assert all(s.get("sched") == "SCHED_FIFO 10" or "sched_error" in s for s in setups)


# ---- policy and presence ------------------------------------------------------------------


def _peaked(n: int, k: int, p: float) -> np.ndarray:
    out = np.full(n, (1 - p) / (n - 1), np.float32)
    out[k] = p
    return out


def test_policy_episode_hysteresis_rate_limit_and_lost():
    cfg = AlertConfig(tau_on_s=0.05, tau_off_s=0.06, tau_imminent_s=0.01, min_confidence=0.5,
                      confidence_hysteresis=0.1, max_rate_hz=500.0)
    pol = AlertPolicy(cfg, BayesSmoother(4, 12))
    pr, pt = _peaked(4, 2, 0.9), _peaked(12, 7, 0.9)
    seen = []
    for i, tau in enumerate([0.08, 0.055, 0.045, 0.044, 0.043, 0.058, 0.061, 0.04, 0.008]):
        seen.append(pol.step(1000 * i, tau, pr, pt, True, 1, False))
    # τ 0.08, 0.055: no episode yet; 0.045 starts one; 500 Hz means every 2nd readout;
    # 0.058 is inside the hysteresis band; 0.061 ends it; 0.04 starts a new one; 0.008 imminent
    assert seen[:2] == [NO_ALERT, NO_ALERT]
    assert seen[2] == 0 and seen[3] == NO_ALERT and seen[4] == 0
    assert seen[5] == NO_ALERT  # still active, rate-limited
    assert seen[6] == NO_ALERT
    assert seen[7] == 0 and seen[8] == NO_ALERT  # rate limit again
    assert pol.r_bin == 2 and pol.theta_bin == 7 and pol.episodes == 2
    assert pol.step(10_000, 0.008, pr, pt, True, 1, True) == IMMINENT | 4  # DEGRADED
    assert pol.step(11_000, 0.008, pr, pt, False, 1, False) == OBJECT_LOST
    assert pol.smoother.updates == 0 and not pol.active
    assert pol.step(12_000, 0.008, pr, pt, False, 1, False) == NO_ALERT
    x, y = pol.x_mm, pol.y_mm
    assert math.isclose(math.hypot(x, y), 106.0, abs_tol=0.1)  # R bin 2 centre: 91-121 mm
    assert 210 <= math.degrees(math.atan2(y, x)) % 360 <= 240  # θ bin 7


def test_policy_needs_confidence_and_resets_on_a_new_track():
    cfg = AlertConfig(min_confidence=0.5)
    pol = AlertPolicy(cfg, BayesSmoother(4, 12))
    flat_r, flat_t = np.full(4, 0.25, np.float32), np.full(12, 1 / 12, np.float32)
    assert pol.step(0, 0.01, flat_r, flat_t, True, 1, False) == NO_ALERT
    pr, pt = _peaked(4, 1, 0.95), _peaked(12, 3, 0.95)
    for i in range(1, 6):
        pol.step(1000 * i, 0.01, pr, pt, True, 1, False)
    assert pol.active and pol.smoother.updates == 6
    pol.step(7000, 0.01, pr, pt, True, 2, False)  # a new object: smoother starts over
    assert pol.smoother.updates == 1 and pol.smoother.resets == 1


def test_presence_against_background():
    cfg = AlertConfig(min_events=100, noise_sigmas=5.0, lost_after=3, background_tau_s=0.5)
    pres = Presence(cfg, 1000)
    rng = np.random.default_rng(0)
    bg = 15_000  # ~20 Mev/s of background in the crop
    states = [pres.update(int(rng.poisson(bg))) for _ in range(300)]
    assert not any(states)
    states = [pres.update(int(rng.poisson(bg)) + 1500) for _ in range(30)]
    assert all(states) and pres.track == 1
    states = [pres.update(int(rng.poisson(bg))) for _ in range(5)]
    assert states == [True, True, False, False, False] and pres.losses == 1
    assert abs(pres.level - bg) < 0.05 * bg


# ---- sources --------------------------------------------------------------------------------


def test_repeat_continues_time_on_the_readout_grid(dart_recording):
    ev = read_events(dart_recording / "events.raw")
    src = FileSource(dart_recording, repeat=3, align_us=1000, block_bytes=8192)
    got = _drain(src)
    n = ev.shape[0]
    span = src._span
    assert got.shape[0] == 3 * n and span % 1000 == 0 and span > ev["t"].max() - ev["t"][0]
    for lap in range(3):
        part = got[lap * n:(lap + 1) * n]
        assert np.array_equal(part["t"] - lap * span, ev["t"])
        assert np.array_equal(part[["x", "y", "p"]], ev[["x", "y", "p"]])
    assert src.counters["truncated_bytes"] == 0


@pytest.mark.parametrize("every", [1, 3])
def test_read_ahead_changes_no_event(dart_recording, every):
    """Blocks decoded early (the current block's rest copied out, a lap's re-open done ahead)
    deliver the same events in the same order as decoding on demand, across lap ends."""
    want = _drain(FileSource(dart_recording, repeat=3, block_bytes=4096), step_us=700)
    src = FileSource(dart_recording, repeat=3, block_bytes=4096)
    steps, early = [0], [0]

    def ahead(t):
        steps[0] += 1
        if steps[0] % every == 0:
            before = src._ahead
            src.read_ahead(t + 700)
            early[0] += before is None and src._ahead is not None

    got = _drain(src, 700, ahead)
    assert early[0] > 10 and got.shape == want.shape and np.array_equal(got, want)


def test_background_rate_uniformity_and_burst(dart_recording):
    ev = read_events(dart_recording / "events.raw")
    src = BackgroundSource(FileSource(dart_recording), 4.0, Burst(40.0, 10.0, 5.0), seed=2)
    got = _drain(src, step_us=137)
    extra = got.shape[0] - ev.shape[0]
    span = int(ev["t"][-1] - ev["t"][0]) + 1
    assert abs(extra - (4.0 * (span - 5000) + 40.0 * 5000)) < 5
    t0 = int(ev["t"][0])
    in_burst = ((got["t"] >= t0 + 10_000) & (got["t"] < t0 + 15_000)).sum()
    assert abs(in_burst - 200_000) < 0.01 * 200_000
    assert np.all(np.diff(got["t"]) >= 0) == np.all(np.diff(ev["t"]) >= 0)
    def hist(e):
        return np.bincount(e["x"].astype(np.int64) * 4 // 640, minlength=4)
    bg = hist(got) - hist(ev)  # the background alone, in four column bands
    assert bg.min() > 0.98 * bg.max()
    assert abs((got["p"].sum() - ev["p"].sum()) / extra - 0.5) < 0.01


def test_stream_source_reads_a_header_and_any_cut_points(dart_recording, tmp_path):
    raw = (dart_recording / "events.raw").read_bytes()
    r, w = os.pipe()
    proc = subprocess.Popen([sys.executable, "-c",
                             "import os,sys,time\nd=open(sys.argv[1],'rb').read()\n"
                             "for i in range(0,len(d),777):\n os.write(1,d[i:i+777])\n",
                             str(dart_recording / "events.raw")], stdout=w)
    os.close(w)
    src = StreamSource(r, read_bytes=1000)
    got = _drain(src)
    proc.wait(30)
    os.close(r)
    assert src.width == 640 and src.height == 480 and src.format == "evt3"
    assert np.array_equal(got, read_events(dart_recording / "events.raw"))
    assert len(raw) > 1000


# ---- faults and refusals (the CLI) ------------------------------------------------------------


def test_a_model_for_another_profile_is_refused_before_the_loop(dart_recording, dart_model):
    res = edge_ttc("run", "--source", str(dart_recording), "--profile", "ball", "--model",
                   str(dart_model), "--quiet")
    assert res.returncode == 2
    assert "does not match profile 'ball'" in res.stderr and "Traceback" not in res.stderr
    assert "steps" not in res.stderr  # the loop never ran


def test_a_missing_model_names_the_file(dart_recording):
    res = edge_ttc("run", "--source", str(dart_recording), "--set",
                   "model.file=models/nothing-here.onnx", "--quiet")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "models/nothing-here.onnx" in res.stderr and "--model" in res.stderr


def test_truncated_recording_stops_cleanly_with_a_report(dart_recording, dart_model, tmp_path):
    raw = (dart_recording / "events.raw").read_bytes()
    cut = tmp_path / "cut.raw"
    cut.write_bytes(raw[: len(raw) // 2 + 1])  # half the events, and half a word
    res = edge_ttc("run", "--source", str(cut), "--model", str(dart_model), "--report",
                   str(tmp_path / "rep" / "latency.json"), "--alerts",
                   str(tmp_path / "a.jsonl"), "--quiet", *SETS)
    assert res.returncode == 0, res.stderr
    assert "truncated recording (1 byte(s) cut)" in res.stderr
    rep = json.loads((tmp_path / "rep" / "latency.json").read_text())
    assert rep["end"] == "end of source" and rep["counters"]["source"]["truncated_bytes"] == 1
    full = render(read_events(dart_recording / "events.raw"), "dart")[0]
    assert 0.3 * len(full) < rep["steps"] < 0.8 * len(full)
    assert (tmp_path / "rep" / "latency.md").is_file()


def test_profile_writes_the_report_files_and_keys(dart_recording, dart_model, tmp_path):
    res = edge_ttc("profile", "--source", str(dart_recording), "--model", str(dart_model),
                   "--repeat", "2", "--rate-mev-s", "1", "--out", str(tmp_path / "p"),
                   "--serial", "pty", *SETS)
    assert res.returncode == 0, res.stderr
    rep = json.loads((tmp_path / "p" / "latency.json").read_text())
    for key in ("budget_ms", "end_to_end_ms", "stages", "deadline_misses", "shed_readouts",
                "steps", "events_per_s", "realtime", "machine"):
        assert key in rep
    for stage in ("ingest", "readout", "inference", "smoother", "send"):
        assert set(rep["stages"][stage]) >= {"p50", "p95", "p99", "max"}
    assert rep["budget_ms"] == 1.0 and rep["realtime"] is False and rep["steps"] > 100
    got = rep["serial"]["received"]
    sent = read_jsonl(tmp_path / "p" / "alerts.jsonl")
    assert got["ALERT"] == len(sent) > 10 and got["HELLO"] >= 1
    assert rep["serial"]["receiver_counters"]["seq_lost"] == 0
    assert (tmp_path / "p" / "latency.md").read_text().startswith("# Latency")
    steal = rep["machine"]["cpu_steal_pct"]  # None only where /proc/stat cannot be read
    assert steal is None or 0.0 <= steal <= 100.0
    assert rep["machine"]["cpu_probe_s"] > 0 and rep["machine"]["cpu_probe_after_s"] > 0
    # which export ran, not just which checkpoint: the file's own hash and its ensemble
    import hashlib

    assert rep["model_file_sha256"] == hashlib.sha256(Path(dart_model).read_bytes()).hexdigest()
    assert rep["model_ensemble"] == "none"


def test_cpu_steal_is_read_from_proc_stat_and_taken_over_the_run(tmp_path):
    from edge_ttc.runtime.realtime import cpu_times, steal_pct

    stat = tmp_path / "stat"
    stat.write_text("cpu  100 0 50 800 10 0 5 35 0 0\ncpu0 50 0 25 400 5 0 2 18 0 0\n")
    assert cpu_times(str(stat)) == (35, 1000)
    assert steal_pct((35, 1000), (85, 1200)) == 25.0  # 50 of 200 ticks stolen
    assert steal_pct((35, 1000), (35, 1000)) is None and steal_pct(None, (1, 2)) is None
    for bad in ("", "intr 1 2 3\n", "cpu  1 2 x 4 5 6 7 8\n", "cpu  1 2 3\n"):
        stat.write_text(bad)
        assert cpu_times(str(stat)) is None, bad
    assert cpu_times(str(tmp_path / "missing")) is None


@pytest.mark.slow
def test_event_burst_is_shed_and_recovers(dart_recording, dart_model, tmp_path):
    """150 Mev/s for 100 ms in a paced replay: the ingest thread falls behind (more events than
    it can filter in real time), sheds the stale readouts (counted) instead of queueing them,
    the readouts it does make stay within bounds, and after the burst it catches up."""
    res = edge_ttc("profile", "--source", str(dart_recording), "--model", str(dart_model),
                   "--realtime", "--repeat", "16", "--rate-mev-s", "1", "--burst",
                   "150,150,100", "--serial", "none", "--out", str(tmp_path / "b"))
    assert res.returncode == 0, res.stderr
    rep = json.loads((tmp_path / "b" / "latency.json").read_text())
    rows = _rows_of(tmp_path / "b")
    t = rows["t_us"] - rows["t_us"][0]
    burst = (t >= 150_000) & (t < 250_000)
    # how many it sheds depends on the machine and its load (6 to 100 in runs here): some, all
    # counted
    assert rows["shed"][burst].sum() > 0 and rep["shed_readouts"] >= rows["shed"].sum()
    # it really fell behind: how far depends on the machine (3 ms on a quiet one, > 5 loaded),
    # so against its own lag before the burst and the 1 ms budget
    before = np.median(rows["lag_ms"][t < 150_000])
    assert rows["lag_ms"][burst].max() > max(1.0, 3 * before)
    tail = t > t[-1] - 100_000
    assert np.median(rows["lag_ms"][tail]) < 2.0  # ... and caught up again
    done = rows["done"]
    assert np.nanmax(rows["end_to_end_ms"][done]) < 100.0  # what it makes is never stale


def test_early_readouts_stop_from_the_second_step_at_a_high_event_rate(dart_recording,
                                                                         dart_model, tmp_path):
    """At 20 Mev/s early readouts cost more than they save (too many late blocks): the loop
    knows it from the first window's event count on, not after its average has crept up."""
    res = edge_ttc("profile", "--source", str(dart_recording), "--model", str(dart_model),
                   "--realtime", "--rate-mev-s", "20", "--serial", "none",
                   "--out", str(tmp_path / "e"))
    assert res.returncode == 0, res.stderr
    rows = _rows_of(tmp_path / "e")
    assert len(rows["early"]) > 50 and not rows["early"][1:].any()


def _rows_of(folder):
    """The per-step table the profile command saves next to its report."""
    with np.load(folder / "steps.npz") as z:
        return {k: z[k] for k in z.files}


def test_empty_background_source_of_an_empty_stream():
    r, w = os.pipe()
    os.close(w)
    src = BackgroundSource(_EmptyStream(r), 5.0)
    assert src.next_chunk(10**9).shape[0] == 0 and src.at_end
    os.close(r)


class _EmptyStream:
    width, height, live, t_first_us, events_read, counters = 640, 480, True, None, 0, {}

    def __init__(self, fd):
        self.fd = fd
        self.at_end = True
        self.caught_up = True

    def t_next(self):
        return None

    def next_chunk(self, upto):
        return np.zeros(0, EVENT_DTYPE)


def test_repo_profiles_name_their_models():
    for name in ("dart", "ball"):
        p = load_profile(name)
        assert p.model.file == f"models/{name}.onnx"
        assert (REPO / "profiles").samefile(os.path.dirname(p.source))


def test_policy_sends_the_bins_evaluation_reads_with_their_posterior_mass():
    from edge_ttc.profiles import SmootherConfig

    p_t = np.zeros(12, np.float32)
    p_t[[0, 5, 6, 7]] = [0.3, 0.25, 0.25, 0.2]  # argmax 0; least expected cost 5
    p_r = np.array([0.4, 0.0, 0.3, 0.3], np.float32)  # argmax 0; weighted median 2
    for decision, r_bin, theta_bin in (("min_risk", 2, 5), ("argmax", 0, 0)):
        plain = SmootherConfig(forgetting=1.0, likelihood_power=1.0, floor=0.0,
                               decision=decision)  # the posterior is the network's output
        pol = AlertPolicy(AlertConfig(min_confidence=0.1), BayesSmoother(4, 12, plain))
        pol.step(0, 0.01, p_r, p_t, True, 1, False)
        assert (pol.r_bin, pol.theta_bin) == (r_bin, theta_bin)
        assert pol.r_conf == pytest.approx(p_r[r_bin]) and pol.theta_conf == pytest.approx(
            p_t[theta_bin])


def test_the_profile_summary_flags_a_run_the_hypervisor_slowed():
    from edge_ttc.runtime.cli_profile import _steal_note

    assert _steal_note({"machine": {"cpu_steal_pct": 27.1}}).startswith(", CPU steal 27.1 % (high")
    assert _steal_note({"machine": {"cpu_steal_pct": 0.8}}) == ", CPU steal 0.8 %"
    assert _steal_note({"machine": {"cpu_steal_pct": None}}) == "" == _steal_note({})
    slow = {"machine": {"cpu_steal_pct": 0.0, "cpu_probe_s": 0.71}}
    assert _steal_note(slow) == ", CPU probe 0.71 s (slow), CPU steal 0.0 %"


def test_the_cpu_probe_times_a_plain_loop():
    from edge_ttc.runtime.realtime import cpu_probe_s, phase_words

    short, long_ = cpu_probe_s(200_000), cpu_probe_s(2_000_000)
    assert 0 < short < long_  # ten times the steps cannot take less time
    assert phase_words(0.3) == "probe 0.30 s (calm)" and phase_words(None) == "probe not taken"


def _fake_reference(monkeypatch, calls: list, run: int):
    """``reference`` with the simulator and the profiled run replaced: each case writes a small
    report marked with ``run``."""
    from types import SimpleNamespace

    import edge_ttc.sim as sim
    from edge_ttc.runtime import cli_profile

    def fake_profile_once(args, obj, folder, rate, repeat, out, title="", source_name=""):
        calls.append(out.name)
        r = {"profile": obj, "mode": "paced", "budget_ms": 1.0, "steps": 1000, "late_steps": 0,
             "end_to_end_ms": {"p50": 0.3, "p95": 0.4, "p99": 0.5, "max": 0.6}, "run": run,
             "deadline_misses": 0, "deadline_miss_pct": 0.0, "shed_readouts": 0,
             "events_per_s": 1.0, "source": {"repeat": repeat},
             "machine": {"started_utc": f"2026-12-20T0{run}:00:00+00:00"},
             "model": f"profiles/models/{obj}.onnx", "model_sha256": f"{obj}-{run}"}
        if run == 2:  # reports since the file's hash and the ensemble are recorded
            r.update(model_file_sha256=f"file-{run}", model_ensemble="d2")
        out.mkdir(parents=True, exist_ok=True)
        (out / "latency.json").write_text(json.dumps(r))
        return r

    monkeypatch.setattr(cli_profile, "profile_once", fake_profile_once)
    monkeypatch.setattr(sim, "simulate", lambda *a: SimpleNamespace(meta={"duration_us": 60_000}))
    monkeypatch.setattr(sim, "write_recording", lambda folder, res: folder)


def test_reference_only_reruns_one_profile_and_keeps_the_other_reports(monkeypatch, tmp_path,
                                                                       capsys):
    from argparse import Namespace

    from edge_ttc.errors import ConfigError
    from edge_ttc.runtime.cli_profile import reference

    calls: list[str] = []
    _fake_reference(monkeypatch, calls, run=1)
    args = dict(out=str(tmp_path), overrides=[], realtime=False)
    assert reference(Namespace(only=None, **args)) == 0
    assert len(calls) == 8
    calls.clear()
    _fake_reference(monkeypatch, calls, run=2)
    assert reference(Namespace(only="ball", **args)) == 0
    assert calls == ["ball-20mev-default", "ball-20mev-normal"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary) == 8
    index = (tmp_path / "README.md").read_text()
    assert "| [dart-1mev-default](dart-1mev-default/latency.md) | 2026-12-20T01:00:00 |" in index
    assert "| [ball-20mev-normal](ball-20mev-normal/latency.md) | 2026-12-20T02:00:00 |" in index
    assert "dart: `profiles/models/dart.onnx` (`dart-1`)" in index
    assert "ball: `profiles/models/ball.onnx` (`ball-2`, file `file-2`, ensemble `d2`)" in index
    (tmp_path / "dart-5mev-normal" / "latency.json").unlink()
    with pytest.raises(ConfigError, match=r"dart-5mev-normal.*without --only"):
        reference(Namespace(only="ball", **args))


def test_only_needs_reference():
    res = edge_ttc("profile", "--only", "ball")
    assert res.returncode != 0 and "--only goes with --reference" in res.stderr
