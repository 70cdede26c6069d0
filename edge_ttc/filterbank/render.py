"""``render(events, profile)``: a whole recording through the streaming kernel, offline.

It drives a ``FilterBank`` (the runtime's class, the same numba kernel) with every event at once
and writes each readout straight into one preallocated output array, so the training tensors are
the runtime's tensors byte for byte (docs/design.md §3) without a copy per readout.
"""

from __future__ import annotations

import os

import numpy as np

from edge_ttc.errors import ConfigError
from edge_ttc.filterbank.stream import FilterBank, as_events
from edge_ttc.profiles import Profile, load_profile


def readout_times(events: np.ndarray, profile: str | os.PathLike | Profile) -> np.ndarray:
    """The boundaries (µs) ``render`` reads out at: from the window of the first event to the
    window of the latest one, every readout period, empty windows included."""
    fb = load_profile(profile).filterbank
    t = as_events(events)["t"]
    if t.size == 0:
        return np.empty(0, np.int64)
    period = fb.readout_period_us
    first, last = int(t[0]) // period, int(t.max()) // period
    return (np.arange(first, last + 1, dtype=np.int64) + 1) * period


def render(
    events: np.ndarray,
    profile: str | os.PathLike | Profile,
    *,
    start_us: int | None = None,
    end_us: int | None = None,
    layout: str = "chw",
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """All readouts of a recording: ``(t_us[N] int64, x[N, C, H, W] uint8)``.

    ``t_us`` are the readout boundaries (each tensor holds the events with t < t_us).
    ``start_us``/``end_us`` keep only the readouts with start_us <= t_us <= end_us; the events
    before start_us still pass through the filters (the 0.5 s filter remembers them), so the kept
    tensors are exactly those of the full render. ``layout="patch4"`` gives (N, H/4, W/4, 4, C, 4).
    ``out``: an array to write the tensors into instead of a new one (a dataset builder reuses
    one; fresh memory costs the kernel's page zeroing), shaped (>= N, …) uint8; the result is
    ``out[:N]``. ``events`` is not modified.
    """
    t_us, x, _ = render_counted(events, profile, start_us=start_us, end_us=end_us,
                                layout=layout, out=out)
    return t_us, x


def render_counted(events, profile, *, start_us=None, end_us=None, layout="chw", out=None):
    """``render`` plus the FilterBank's counters (events, outside, late, readouts)."""
    profile = load_profile(profile)
    fbank = FilterBank(profile, layout=layout)
    times = readout_times(events, profile)
    keep = np.ones(times.size, bool)
    if start_us is not None:
        keep &= times >= start_us
    if end_us is not None:
        keep &= times <= end_us
    t_out = times[keep]
    x_out = _output(out, t_out.size, fbank.shape)
    if t_out.size == 0:
        return t_out, x_out, fbank.counters
    slot = {int(t): n for n, t in enumerate(t_out)}

    def target(t_us: int):
        n = slot.get(t_us)
        return (None, None) if n is None else (x_out[n], None)

    last = int(t_out[-1])
    fbank._drive(events if end_us is None else _until(events, last), target)
    if fbank.started and fbank.next_boundary_us <= last:
        while fbank.next_boundary_us <= last:
            fbank._readout(target)
    return t_out, x_out, fbank.counters


def _output(out: np.ndarray | None, n: int, shape: tuple[int, ...]) -> np.ndarray:
    if out is None:
        return np.empty((n, *shape), np.uint8)
    if out.dtype != np.uint8 or out.shape[1:] != shape or out.shape[0] < n or not (
        out.flags.c_contiguous
    ):
        raise ConfigError(f"render out= must be a C-contiguous uint8 array of shape "
                          f"({n} or more, {', '.join(map(str, shape))}), got {out.dtype} "
                          f"{out.shape}")
    return out[:n]


def _until(events: np.ndarray, last_us: int) -> np.ndarray:
    """The events the readouts up to ``last_us`` can see: all before the first one at or past
    it (stream order: the kernel stops there too)."""
    past = np.flatnonzero(events["t"] >= last_us)
    return events if past.size == 0 else events[: past[0] + 1]
