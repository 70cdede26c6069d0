"""The step table's summary: misses, and where the slow steps' time went."""

from __future__ import annotations

import numpy as np

from edge_ttc.runtime import report as R
from edge_ttc.runtime import timing as T

US = 1000  # ns


def _table(n: int = 200) -> T.StepTable:
    """n processed steps of 400 µs each: tail 50, readout 40, queue 10, inference 280,
    smoother 10, send 5 and 5 µs between the parts."""
    table = T.StepTable(n)
    for k in range(n):
        i = table.begin(k, 1000 * (k + 1))
        row = table.data[i]
        t = 10_000_000 * k
        row[T.COMPLETE_NS] = t
        row[T.DUE_NS] = t + 50 * US
        row[T.READOUT_NS] = 40 * US
        row[T.HANDOFF_NS] = t + 95 * US
        row[T.START_NS] = t + 105 * US
        row[T.INFERENCE_NS] = 280 * US
        row[T.SMOOTHER_NS] = 10 * US
        row[T.SEND_NS] = 5 * US
        row[T.DONE_NS] = t + 400 * US
        row[T.FLAGS] = T.DONE
    return table


def _slow(table: T.StepTable, step: int, col: int, extra_us: int, alert: bool = False) -> None:
    row = table.data[step]
    row[col] += extra_us * US
    row[T.DONE_NS] += extra_us * US
    if col == T.DUE_NS:  # a late wake-up moves everything after it
        for c in (T.HANDOFF_NS, T.START_NS):
            row[c] += extra_us * US
    if alert:
        row[T.FLAGS] |= T.ALERT


def test_the_parts_add_up_to_the_end_to_end_time():
    d = _table().rows()
    parts = T.step_parts_ns(d)
    assert np.all(parts["other"] == 5 * US)
    assert np.array_equal(sum(parts.values()), d[:, T.DONE_NS] - d[:, T.COMPLETE_NS])


def test_late_steps_are_put_down_to_the_part_that_grew():
    table = _table()
    _slow(table, 10, T.SEND_NS, 900, alert=True)  # a slow write
    _slow(table, 20, T.DUE_NS, 700)  # a late wake-up
    _slow(table, 30, T.DUE_NS, 650)
    _slow(table, 40, T.INFERENCE_NS, 100)  # slow but inside the 1 ms budget
    s = T.summarise(table.rows(), budget_us=1000)
    assert s["late_steps"] == 3
    w = s["slowest_steps"]
    assert w["late_by_cause"] == {"tail": 2, "send": 1}
    assert [x["t_us"] for x in w["steps"][:4]] == [11_000, 21_000, 31_000, 41_000]
    first = w["steps"][0]
    assert first["cause"] == "send" and first["alert"] and first["send_ms"] == 0.905
    assert first["end_to_end_ms"] == 1.3
    assert w["steps"][3]["cause"] == "inference"
    assert w["median_ms"]["inference"] == 0.28


def test_the_markdown_report_lists_the_slowest_steps():
    table = _table()
    _slow(table, 10, T.SEND_NS, 900, alert=True)
    s = T.summarise(table.rows(), budget_us=1000)
    text = "\n".join(R._slowest_lines(s["slowest_steps"]))
    assert "## Slowest steps" in text and "Late steps by cause: send 1." in text
    assert "| 11 | 1.300 | 0.050 | 0.040 | 0.010 | 0.280 | 0.010 | 0.905 | 0.005 | yes | send |" \
        in text


def test_no_processed_steps_no_breakdown():
    assert T.slowest_steps(np.zeros((0, T.N_COLS), np.int64), 1000) == {
        "steps": [], "late_by_cause": {}}
    assert R._slowest_lines({"steps": [], "late_by_cause": {}}) == []
