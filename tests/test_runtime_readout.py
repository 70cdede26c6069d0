"""The runtime's readouts are the training tensors, byte for byte (docs/design.md §3).

The loop's readouts (fast replay; paced replay with the early readout and late-block
requantisation; with shed readouts) are compared with ``filterbank.render`` on the very events
the loop ingested.
"""

from __future__ import annotations

import numpy as np
import pytest
from runtime_util import Recorder

from edge_ttc.events import read_events
from edge_ttc.filterbank import FilterBank, chw_to_patch4, render
from edge_ttc.profiles import load_profile
from edge_ttc.runtime.loop import Loop, LoopOptions
from edge_ttc.runtime.model import ModelRunner
from edge_ttc.runtime.sources import BackgroundSource, FileSource, open_source


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_early_readout_plus_late_blocks_equals_the_readout(dart_recording, seed):
    """Early readouts at random times before each boundary, background events after them."""
    profile = load_profile("dart")
    src = BackgroundSource(FileSource(dart_recording), 3.0, seed=seed)
    parts, t = [], src.t_next()
    while not src.at_end:
        t += 100
        while True:
            parts.append(src.next_chunk(t).copy())
            if src.caught_up or src.at_end:
                break
    ev = np.concatenate(parts)
    t_ref, x_ref = render(ev, profile, layout="patch4")
    fb = FilterBank(profile, layout="patch4")
    early = fb.early_readout()
    dest = np.zeros(fb.shape, np.uint8)
    rng = np.random.default_rng(seed)
    tt, i, n, got = ev["t"], 0, ev.shape[0], []
    fb.feed(ev[:1])
    i = 1
    while i < n:
        b = fb.next_boundary_us
        j = i + int(np.searchsorted(tt[i:], b - int(rng.integers(0, 1000))))
        fb.feed(ev[i:j])
        early.start(dest)
        k = i + int(np.searchsorted(tt[i:], b))
        k = max(k, j)
        fb.feed(ev[j:k])
        early.mark(ev[j:k])
        i = k
        patched = early.finish(dest)
        assert patched <= fb.shape[0] * fb.shape[1] * 4
        got.append((fb.next_boundary_us, dest.copy()))
        fb.skip_readout()
    assert early.patched_total > 1000  # the requantisation path really ran
    assert [g[0] for g in got] == t_ref.tolist()
    for (tb, x), ref in zip(got, x_ref, strict=True):
        assert np.array_equal(x, ref), f"readout at {tb} µs differs"


def _loop_readouts(profile, runner, source, mode: str, **opts):
    got: list[tuple[int, np.ndarray]] = []
    rec = Recorder(source)
    loop = Loop(profile, runner, rec, None,
                LoopOptions(mode=mode, readout_hook=lambda t, x: got.append((t, x.copy())),
                            **opts))
    result = loop.run()
    return got, rec.events(), result


def _check_against_render(got, events, profile):
    t_ref, x_ref = render(events, profile)  # CHW, as training data is stored
    index = {int(t): i for i, t in enumerate(t_ref)}
    assert got, "no readouts"
    for t, x in got:
        assert t in index, f"runtime readout at {t} µs is not a render() boundary"
        assert np.array_equal(x, chw_to_patch4(x_ref[index[t]])), f"readout at {t} µs differs"
    return t_ref


def test_fast_replay_readouts_are_render_byte_for_byte(dart_recording, dart_model):
    profile = load_profile("dart")
    runner = ModelRunner(dart_model, profile)
    got, events, result = _loop_readouts(profile, runner, FileSource(dart_recording), "fast")
    t_ref = _check_against_render(got, events, profile)
    assert [t for t, _ in got] == t_ref.tolist()  # every readout, none shed
    assert np.array_equal(events, read_events(dart_recording / "events.raw"))
    assert result.summary["shed_readouts"] == 0


def test_paced_replay_with_early_readout_and_background_is_exact(dart_recording, dart_model):
    """Paced at the sensor clock, early readouts 400 µs ahead, 0.5 Mev/s added background:
    the readouts that were made are render()'s; shed ones (a loaded machine) are absent."""
    profile = load_profile("dart")
    runner = ModelRunner(dart_model, profile)
    src = open_source(str(dart_recording), profile, rate_mev_s=0.5, paced=True, seed=4)
    got, events, result = _loop_readouts(profile, runner, src, "paced", early_readout_us=400)
    _check_against_render(got, events, profile)
    s = result.summary
    assert s["steps"] == len(render(events, profile)[0])
    assert s["processed"] + s["shed_readouts"] == s["steps"]
    # Whether any early block needed patching depends on when events arrive relative to the
    # early readout, i.e. on the machine's load; exactness (checked above) holds either way.
