"""Time discontinuities: a jump of the sensor clock costs O(1), not one readout per empty window.

The probes of issue 27: a small EVT 2.0 file whose one TIME_HIGH jumps to 2^33 µs, an EVT 3.0
file with one corrupt TIME_HIGH word (0x8FFF), a forward gap in a sorted recording. Each must
finish in a handful of steps (counted, never timed), count its discontinuities, and leave the
readouts after a forward jump what stepping through every empty readout would have made.
"""

from __future__ import annotations

import numpy as np
import pytest

from edge_ttc.events import make_events, read_events, write_events
from edge_ttc.events.example import looming_disc_events
from edge_ttc.filterbank import FilterBank, render
from edge_ttc.profiles import load_profile

HEADER_END = b"% end\n"


def _body(path) -> tuple[bytes, bytes]:
    data = path.read_bytes()
    end = data.index(HEADER_END) + len(HEADER_END)
    return data[:end], data[end:]


def evt2_with_time_high_jump(path, ev, to_us: int = 1 << 33):
    """``ev`` as EVT 2.0 with its middle TIME_HIGH word replaced by one for ``to_us``."""
    write_events(path, ev, 640, 480, format="evt2")
    head, body = _body(path)
    w = np.frombuffer(body, np.uint32).copy()
    th = np.nonzero((w >> 28) == 8)[0]
    w[th[len(th) // 2]] = (8 << 28) | (to_us >> 6)
    path.write_bytes(head + w.tobytes())
    return path


def evt3_with_corrupt_word(path, ev, word: int = 0x8FFF):
    """``ev`` as EVT 3.0 with one ``word`` inserted after a third of its TIME_HIGH words."""
    write_events(path, ev, 640, 480, format="evt3")
    head, body = _body(path)
    w = np.frombuffer(body, np.uint16)
    th = np.nonzero((w >> 12) == 8)[0]
    i = th[len(th) // 3] + 1
    w = np.concatenate([w[:i], np.array([word], np.uint16), w[i:]])
    path.write_bytes(head + w.tobytes())
    return path


def small_disc(n: int = 300) -> np.ndarray:
    ev = looming_disc_events(duration_us=40_000)
    return ev[:: len(ev) // n][:n]


# ---- decoders: one corrupt TIME_HIGH does not move the clock for good ------------------------


def test_one_corrupt_evt3_time_high_does_not_move_the_clock(tmp_path):
    ev = looming_disc_events(duration_us=40_000)
    path = evt3_with_corrupt_word(tmp_path / "c.raw", ev)
    with pytest.warns(Warning, match="stepped back across the time wrap"):
        got = read_events(path)
    assert got.size == ev.size
    assert got["t"].max() < 40_000 + 4096  # not 16.8 s on (OpenEB's reading)
    assert got["t"][-1] == ev["t"][-1]  # the clock is back where it was
    moved = got["t"] != ev["t"]
    assert moved.sum() < ev.size // 5  # only those between the corrupt word and the next


def test_evt2_time_high_jump_comes_back(tmp_path):
    ev = small_disc()
    got = read_events(evt2_with_time_high_jump(tmp_path / "j.raw", ev))
    assert got["t"][-1] == ev["t"][-1]


# ---- the filterbank: jump_to in closed form -------------------------------------------------


def test_jump_forward_decays_in_closed_form_like_every_empty_readout():
    profile = load_profile("dart")
    a = looming_disc_events(duration_us=20_000, seed=1)
    b = looming_disc_events(duration_us=20_000, seed=2)
    b["t"] += 1_500_000  # 1.5 s later: the 0.5 s filters still hold a fifth of a
    t_ref, x_ref = render(np.concatenate([a, b]), profile)
    fb, got = FilterBank(profile), {}

    def keep(t, x):
        got[t] = x.copy()
    fb.ingest(a, keep)
    fb.flush(keep)
    made = fb.counters["readouts"]
    fb.jump_to(int(b["t"][0]))
    fb.ingest(b, keep)
    fb.flush(keep)
    assert fb.counters["readouts"] - made < 25  # not the 1480 empty readouts in between
    after = [i for i, t in enumerate(t_ref) if t > b["t"][0]]
    assert len(after) >= 19
    for i in after:
        diff = np.abs(got[int(t_ref[i])].astype(int) - x_ref[i].astype(int))
        assert diff.max() <= 1  # rounding of α^Δ in one product against Δ folds
    slow = x_ref[after[0]][9].astype(int)  # OFF 0.5 s: a's noise is still there
    assert slow.max() > 0


def test_jump_back_starts_again():
    profile = load_profile("dart")
    fb = FilterBank(profile)
    fb.ingest(looming_disc_events(duration_us=10_000))
    fb.flush()
    fb.readouts()
    assert fb.jump_to(5_000) == 6_000
    ev = make_events([5_100], [330], [230], [1])
    fb.ingest(ev)
    fb.flush()
    (t, x), = fb.readouts()
    fresh = FilterBank(profile)
    fresh.ingest(ev)
    fresh.flush()
    (t2, x2), = fresh.readouts()
    assert t == t2 == 6_000 and np.array_equal(x, x2)


# ---- the loop: a counted discontinuity, a few steps -----------------------------------------


def _run(path, mode="fast"):
    from edge_ttc.runtime import session as S
    from edge_ttc.runtime.loop import Loop, LoopOptions
    from edge_ttc.runtime.sources import FileSource

    profile = load_profile("dart")
    runner, _ = S.open_model(profile, None)
    loop = Loop(profile, runner, FileSource(path), None, LoopOptions(mode=mode))
    return loop.run()


@pytest.mark.parametrize("mode", ["fast", "paced"])
def test_loop_jumps_over_a_gap_in_o1(tmp_path, mode):
    a = looming_disc_events(duration_us=20_000, seed=1)
    b = looming_disc_events(duration_us=20_000, seed=2)
    b["t"] += 30_000_000  # 30 s of nothing: 30 000 empty readouts, or a minute paced
    path = tmp_path / "gap.raw"
    write_events(path, np.concatenate([a, b]), 640, 480, format="evt2")
    res = _run(path, mode)
    c = res.counters["time_discontinuities"]
    assert (c["forward"], c["back"]) == (1, 0)
    assert res.summary["time_discontinuities"] == 1
    assert res.summary["steps"] <= 45
    assert 29.9 < c["skipped_s"] < 30.0
    assert res.summary["sensor_s"] < 0.05  # the sensor time the loop went through


def test_loop_evt2_time_high_to_2_33_us(tmp_path):
    ev = looming_disc_events(duration_us=40_000)
    res = _run(evt2_with_time_high_jump(tmp_path / "j.raw", ev))
    c = res.counters["time_discontinuities"]
    assert (c["forward"], c["back"]) == (1, 1)
    assert res.summary["steps"] <= 45


def test_loop_corrupt_evt3_word(tmp_path):
    path = evt3_with_corrupt_word(tmp_path / "c.raw", looming_disc_events(duration_us=40_000))
    with pytest.warns(Warning, match="stepped back"):
        res = _run(path)
    assert res.summary["steps"] <= 45  # the 20 ms the corrupt word moved back are late events
    assert res.counters["filterbank"]["late"] > 0
