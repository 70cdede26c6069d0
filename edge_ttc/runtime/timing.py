"""Per-step timings in preallocated buffers, and their summaries.

Every readout boundary the loop passes is one *step*: one row of an int64 table written with
``perf_counter_ns`` values and durations (no allocation in the loop; the table is a ring of
``[latency] timing_slots`` rows, so a long run keeps its most recent steps). The ingest thread
writes the columns up to the handoff, the inference thread the rest; a row is complete when
its DONE or SHED flag is set.

End to end is measured from the moment the step's events are complete (paced replay: the
wall-clock instant of the boundary on the sensor's clock; live input: the arrival of the
first bytes past the boundary; fast replay: when the source had delivered the step's last
event) to the moment its frame was handed to the serial port (or, for a step that sends no
frame, its decision was made).
"""

from __future__ import annotations

import numpy as np

# Columns of the step table.
T_US = 0  # boundary, sensor µs (the readout holds events with t < T_US)
COMPLETE_NS = 1  # the step's events complete (see module doc)
HANDOFF_NS = 2  # readout ready for inference
START_NS = 3  # inference started
DONE_NS = 4  # frame written / decision made
SOURCE_NS = 5  # decode + background generation for the step's events
INGEST_NS = 6  # filterbank ingest of the step's events
READOUT_NS = 7  # readout work after the boundary (the critical path)
EARLY_NS = 8  # early readout before the boundary (off the critical path)
INFERENCE_NS = 9
SMOOTHER_NS = 10  # smoother + alert policy
SEND_NS = 11  # encode + non-blocking write (ALERT and STATUS)
EVENTS = 12  # in-crop events of the readout window
FLAGS = 13
DUE_NS = 14  # the ingest thread starts the readout (woken, last events ingested)
N_COLS = 15

# Bits of the FLAGS column.
DONE = 1
SHED = 2  # readout skipped (stale): state advanced exactly, no inference
LATE = 4  # end to end over the budget
ALERT = 8  # an ALERT frame went out
PRESENT = 16  # the object was present in this window
EARLY = 32  # made from an early readout plus late-block requantisation

STAGES = ("source", "ingest", "readout", "inference", "smoother", "send")
_STAGE_COLS = {"source": SOURCE_NS, "ingest": INGEST_NS, "readout": READOUT_NS,
               "inference": INFERENCE_NS, "smoother": SMOOTHER_NS, "send": SEND_NS}


class StepTable:
    """A ring of per-step rows; ``row(step)`` is the step's row index."""

    def __init__(self, slots: int):
        self.slots = int(slots)
        self.data = np.zeros((self.slots, N_COLS), np.int64)
        self.steps = 0  # rows begun (monotonic)

    def begin(self, step: int, t_us: int) -> int:
        """Start the row of ``step`` (clears what a lap of the ring left there)."""
        i = step % self.slots
        row = self.data[i]
        row[:] = 0
        row[T_US] = t_us
        if step + 1 > self.steps:
            self.steps = step + 1
        return i

    def rows(self) -> np.ndarray:
        """The kept rows, oldest first (a copy; only for reports, never in the loop)."""
        n = self.steps
        if n <= self.slots:
            return self.data[:n].copy()
        i = n % self.slots
        return np.concatenate([self.data[i:], self.data[:i]])


def percentiles_ms(ns: np.ndarray) -> dict[str, float | None]:
    """p50, p95, p99, max, mean (ms) of durations in ns; None when there are none."""
    if ns.size == 0:
        return {"p50": None, "p95": None, "p99": None, "max": None, "mean": None, "n": 0}
    v = ns.astype(np.float64) / 1e6
    p50, p95, p99 = np.percentile(v, [50, 95, 99])
    return {"p50": round(float(p50), 4), "p95": round(float(p95), 4),
            "p99": round(float(p99), 4), "max": round(float(v.max()), 4),
            "mean": round(float(v.mean()), 4), "n": int(v.size)}


def summarise(rows: np.ndarray, budget_us: int) -> dict:
    """Latency summary of complete rows: end to end, per stage, misses and shed counts."""
    flags = rows[:, FLAGS]
    done = (flags & DONE) != 0
    shed = (flags & SHED) != 0
    d = rows[done]
    e2e = d[:, DONE_NS] - d[:, COMPLETE_NS]
    late = int((e2e > budget_us * 1000).sum())
    stages = {name: percentiles_ms(d[:, col]) for name, col in _STAGE_COLS.items()}
    early = d[(d[:, FLAGS] & EARLY) != 0]
    stages["early_readout"] = percentiles_ms(early[:, EARLY_NS])
    stages["tail"] = percentiles_ms(d[:, DUE_NS] - d[:, COMPLETE_NS])
    stages["queue"] = percentiles_ms(d[:, START_NS] - d[:, HANDOFF_NS])
    n_steps = int(done.sum() + shed.sum())
    misses = late + int(shed.sum())
    worst = slowest_steps(d, budget_us)
    return {
        "steps": n_steps,
        "processed": int(done.sum()),
        "end_to_end_ms": percentiles_ms(e2e),
        "stages": stages,
        "late_steps": late,
        "shed_readouts": int(shed.sum()),
        "deadline_misses": misses,
        "deadline_miss_pct": round(100.0 * misses / n_steps, 4) if n_steps else 0.0,
        "alerts": int(((flags & ALERT) != 0).sum()),
        "present_steps": int(((flags & PRESENT) != 0).sum()),
        "slowest_steps": worst,
    }


# The parts of a processed step's end-to-end time, in the order they happen.
PARTS = ("tail", "readout", "queue", "inference", "smoother", "send")


def step_parts_ns(d: np.ndarray) -> dict[str, np.ndarray]:
    """Each processed row's end to end cut into PARTS, plus "other" (what falls between them:
    the early readout's requantisation hand-over, thread switches)."""
    parts = {"tail": d[:, DUE_NS] - d[:, COMPLETE_NS], "readout": d[:, READOUT_NS],
             "queue": d[:, START_NS] - d[:, HANDOFF_NS], "inference": d[:, INFERENCE_NS],
             "smoother": d[:, SMOOTHER_NS], "send": d[:, SEND_NS]}
    parts["other"] = d[:, DONE_NS] - d[:, COMPLETE_NS] - sum(parts.values())
    return parts


def slowest_steps(d: np.ndarray, budget_us: int, n: int = 5) -> dict:
    """Where the slow steps' time went: the ``n`` slowest processed steps part by part, and
    for the steps over the budget the part that grew most over its median (the "cause" a
    person starts looking at: a late wake-up, a slow inference, a slow write)."""
    if d.shape[0] == 0:
        return {"steps": [], "late_by_cause": {}}
    parts = step_parts_ns(d)
    e2e = d[:, DONE_NS] - d[:, COMPLETE_NS]
    median = {k: float(np.median(v)) for k, v in parts.items()}
    names = [k for k in parts if k != "other"]
    excess = np.stack([parts[k] - median[k] for k in names], axis=1)
    cause = [names[i] for i in excess.argmax(axis=1)]
    order = np.argsort(e2e)[::-1][:n]
    rows = [{"t_us": int(d[i, T_US]), "end_to_end_ms": round(e2e[i] / 1e6, 4),
             "alert": bool(d[i, FLAGS] & ALERT), "cause": cause[i],
             **{f"{k}_ms": round(float(v[i]) / 1e6, 4) for k, v in parts.items()}}
            for i in order]
    late = np.flatnonzero(e2e > budget_us * 1000)
    counts: dict[str, int] = {}
    for i in late:
        counts[cause[i]] = counts.get(cause[i], 0) + 1
    return {"median_ms": {k: round(v / 1e6, 4) for k, v in median.items()},
            "steps": rows, "late_by_cause": dict(sorted(counts.items(), key=lambda kv: -kv[1]))}


def end_to_end_series(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(boundary µs, end-to-end ms) of the processed steps, for plots."""
    d = rows[(rows[:, FLAGS] & DONE) != 0]
    return d[:, T_US], (d[:, DONE_NS] - d[:, COMPLETE_NS]) / 1e6
