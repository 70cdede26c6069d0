"""The streaming filterbank: events in any chunks, a uint8 tensor out at every readout boundary.

    fb = FilterBank("dart")
    for chunk in source:
        fb.ingest(chunk, on_readout=lambda t_us, x: ...)   # x: the preallocated buffer
    fb.flush(on_readout=...)                                 # the window of the last event

Without ``on_readout`` the readouts are copied into a queue that ``readouts()`` drains.
A readout at boundary b holds every event with t < b. It is made when the first event at or
past b arrives (or on ``advance(b)`` / ``flush()``), never because a chunk ended, so where the
chunks end does not change a single byte.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from edge_ttc.errors import ConfigError, EventFormatError
from edge_ttc.events import EVENT_DTYPE
from edge_ttc.filterbank import kernel as K
from edge_ttc.filterbank.early import EarlyReadout
from edge_ttc.profiles import Profile, load_profile

LAYOUTS = ("chw", "patch4")
R_STEP = K.R_STEP
STARTED = K.STARTED
perf_counter_ns = time.perf_counter_ns
TIMING_SLOTS = 1 << 14  # readout timings kept (a ring): about 16 s at 1 kHz

Sink = Callable[[int, np.ndarray], Any]
Target = Callable[[int], tuple[np.ndarray | None, Sink | None]]


class FilterBank:
    """Per pixel and polarity exponential filters (or the bins477 ablation), read out as uint8.

    ``layout="chw"`` gives (C, H, W) tensors; ``"patch4"`` gives (H/4, W/4, 4, C, 4), the
    patch-major layout a 4×4 stride-4 stem reads as one matrix product (``quantise``
    explains the order); both hold the same bytes (``quantise.chw_to_patch4``).
    ``keep_values=True`` also keeps the float values that were quantised (``values()``), for
    tests and inspection.
    """

    def __init__(self, profile: str | os.PathLike | Profile, layout: str = "chw",
                 keep_values: bool = False):
        if layout not in LAYOUTS:
            raise ConfigError(f"layout must be one of {list(LAYOUTS)}, got {layout!r}")
        self.profile = load_profile(profile)
        fb = self.profile.filterbank
        c, h, w = fb.shape
        if layout == "patch4" and h % 4:
            raise ConfigError(f"patch4 layout needs a crop height divisible by 4, got {h}")
        self.layout = layout
        self.shape = (c, h, w) if layout == "chw" else (h // 4, w // 4, 4, c, 4)
        self._cfg = _config_array(self.profile)
        self._xoff, self._yoff = _offset_tables(self.profile)
        self._la = _log_alpha(self.profile)
        self._ref = np.zeros(c, np.int64)
        self._wcur = np.zeros(max(1, c // 2), np.float32)
        self._s4 = np.repeat(np.asarray(fb.scale, np.float32), K.BLOCK)
        self._S = np.zeros(h * w * c, np.float32)
        self._cur = np.zeros(K.CURSOR_LEN, np.int64)
        self._buf = np.zeros(self.shape, np.uint8)
        self._buf_views = self._views(self._buf)
        self._step_us = fb.step_us
        self._values = np.zeros((c, h, w) if keep_values else (0, 0, 0), np.float32)
        for a in (self._S, self._buf, self._values):
            a.fill(0)  # np.zeros maps pages lazily: fault them in now, not in the first readouts
        self._queue: list[tuple[int, np.ndarray]] = []
        self.readout_ns = np.zeros(TIMING_SLOTS, np.int64)
        self.n_timed = 0

    # -- streaming API -------------------------------------------------------------------------
    def ingest(self, events: np.ndarray, on_readout: Sink | None = None,
               skip_before_us: int | None = None) -> int:
        """Add a chunk of events (any length, ending anywhere); make every readout whose
        boundary an event of the chunk has passed. Returns how many boundaries were passed.

        Boundaries before ``skip_before_us`` are passed without a tensor (a runtime that is
        behind sheds them): the filter state stays exactly what it would have been."""
        return self._drive(events, self._target(on_readout, skip_before_us))

    def advance(self, t_us: int, on_readout: Sink | None = None,
                skip_before_us: int | None = None) -> int:
        """Declare every event with t < t_us delivered: make the readouts at boundaries <= t_us."""
        target, n = self._target(on_readout, skip_before_us), 0
        while self.started and self.next_boundary_us <= t_us:
            self._readout(target)
            n += 1
        return n

    def flush(self, on_readout: Sink | None = None) -> int:
        """End of stream: make the readout of the window holding the last event."""
        if not self.started or not self._cur[K.SEEN]:
            return 0
        return self.advance(self.next_boundary_us, on_readout)

    def readouts(self) -> list[tuple[int, np.ndarray]]:
        """Drain the queued (t_us, tensor) readouts (those made without ``on_readout``)."""
        out, self._queue = self._queue, []
        return out

    def reset(self) -> None:
        """Back to zero state, before any event."""
        self._S[:] = 0
        self._ref[:] = 0
        self._cur[:] = 0
        self._queue = []
        self.n_timed = 0

    def jump_to(self, t_us: int) -> int:
        """Move the open window to the one holding ``t_us`` without passing the boundaries in
        between one by one (a time discontinuity: the sensor clock jumped). Forward, every
        filter decays in closed form, ``y <- α^Δ·y``: what the empty readouts in between would
        have left, up to rounding (the memoryless bins477 state is cleared). Backward, the
        state is cleared and the filterbank starts again at ``t_us``. The counters are kept.
        Returns the new window's boundary in µs."""
        fb = self.profile.filterbank
        k, step, cur = fb.steps_per_readout, fb.step_us, self._cur
        r_new = (int(t_us) // step // k + 1) * k - 1
        start = r_new - k  # the last step before the new window
        if self.started and r_new > int(cur[R_STEP]) and not fb.bins_us:
            c, h, w = fb.shape
            state = self._S.reshape(h, w // K.BLOCK, c, K.BLOCK)
            decay = np.exp(self._la * (start - self._ref)).astype(np.float32)
            state *= decay[None, None, :, None]
            state[np.abs(state) < K.FLUSH] = 0
        else:
            self._S[:] = 0
        self._ref[:] = start
        cur[R_STEP], cur[STARTED] = r_new, 1
        cur[K.PENDING] = cur[K.ST0] = cur[K.ST1] = cur[K.SEEN] = 0
        return (r_new + 1) * step

    # -- inspection ----------------------------------------------------------------------------
    @property
    def started(self) -> bool:
        return bool(self._cur[K.STARTED])

    @property
    def next_boundary_us(self) -> int:
        """Boundary of the open window (its readout holds events with t below it)."""
        return int((self._cur[K.R_STEP] + 1) * self.profile.filterbank.step_us)

    @property
    def counters(self) -> dict[str, int]:
        """events: ingested; outside: dropped (outside the crop); late: stamped before the open
        window (added exactly for later readouts, see kernel); readouts: boundaries passed."""
        c = self._cur
        return {"events": int(c[K.N_IN]), "outside": int(c[K.N_OUTSIDE]),
                "late": int(c[K.N_LATE]), "readouts": int(c[K.N_READOUTS])}

    def values(self) -> np.ndarray:
        """The float (C, H, W) values behind the most recent readout (``keep_values=True``)."""
        if not self._values.shape[0]:
            raise RuntimeError("FilterBank(keep_values=True) keeps the readout values")
        return self._values

    def timings_ns(self) -> np.ndarray:
        """Durations of the materialised readouts, oldest first (at most TIMING_SLOTS)."""
        n = self.n_timed
        if n <= TIMING_SLOTS:
            return self.readout_ns[:n].copy()
        i = n % TIMING_SLOTS
        return np.concatenate([self.readout_ns[i:], self.readout_ns[:i]])

    # -- a real-time loop's API: nothing allocated per call -----------------------------------
    # A loop drives the boundaries itself: it feeds the events before each boundary, then at
    # the boundary makes the readout into a buffer of its own (or passes it, when shedding).
    def feed(self, events: np.ndarray) -> int:
        """Add a chunk of events that lie before the open window's boundary. A boundary the
        chunk passes all the same is passed without a tensor (the state stays exact), so a
        caller that wants every readout cuts its chunks at the boundaries. Returns how many
        boundaries were passed."""
        return self._drive(events, _pass)

    def readout_into(self, dest: np.ndarray) -> int:
        """Make the open window's readout into ``dest`` now (uint8, ``self.shape``,
        C-contiguous) and open the next window. Returns the boundary in µs."""
        return self._read(dest, None)

    def skip_readout(self) -> int:
        """Pass the open window's boundary without making its tensor: the state advances (and
        folds) exactly as a readout would have left it. A loop that sheds a readout, or has
        made it with an early readout, calls this. Returns the boundary in µs."""
        return self._read(None, None)

    def early_readout(self) -> EarlyReadout:
        """An early readout of this filterbank (patch4 layout): most of a readout's work before
        its boundary, the same bytes after it (``edge_ttc.filterbank.early``)."""
        return EarlyReadout(self)

    @property
    def events_in_crop(self) -> int:
        """Events ingested inside the crop so far (``counters["events"]``, without a dict)."""
        return int(self._cur[K.N_IN])

    @property
    def window_has_events(self) -> bool:
        """Whether events (in the crop or not) arrived since the last readout: at the end of a
        stream, whether the open window still has a readout to make."""
        return bool(self._cur[K.SEEN])

    # -- the one driver (render() uses it too) -------------------------------------------------
    def _target(self, on_readout: Sink | None, skip_before_us: int | None = None) -> Target:
        if on_readout is None:
            def on_readout(t_us, x):
                self._queue.append((t_us, x.copy()))
        buf, skip = self._buf, -(1 << 62) if skip_before_us is None else skip_before_us
        return lambda t_us: (None, None) if t_us < skip else (buf, on_readout)

    def _drive(self, events: np.ndarray, target: Target) -> int:
        ev = as_events(events)
        i, n, made = 0, ev.shape[0], 0
        # Locals: at 1 kHz readouts with few events each, attribute lookups are a fair part of
        # the time outside the kernels.
        ingest, readout, pending = K.ingest, self._readout, K.PENDING
        xoff, yoff, S, ref, wcur, la, cfg, cur = (self._xoff, self._yoff, self._S, self._ref,
                                                  self._wcur, self._la, self._cfg, self._cur)
        while i < n:
            i = ingest(ev, i, xoff, yoff, S, ref, wcur, la, cfg, cur)
            if not cur[pending]:
                break
            readout(target)
            made += 1
        return made

    def _readout(self, target: Target) -> None:
        """One readout; ``target(t_us)`` says where it goes: (buffer, callback), or (None, None)
        to pass the boundary without materialising it (the state stays exactly the same)."""
        dest, done = target((int(self._cur[R_STEP]) + 1) * self._step_us)
        self._read(dest, done)

    def _read(self, dest: np.ndarray | None, done: Sink | None) -> int:
        """The readout at the open window's boundary into ``dest`` (None: passed without a
        tensor), then ``done(t_us, dest)``. Returns the boundary in µs."""
        chw32, patch8 = self._buf_views if dest is self._buf else self._views(dest)
        t0 = perf_counter_ns()
        t_us = K.readout(self._S, self._ref, self._la, self._s4, self._cfg, self._cur, chw32,
                         patch8, self._values, dest is not None)
        if dest is not None:
            n = self.n_timed
            self.readout_ns[n % TIMING_SLOTS] = perf_counter_ns() - t0
            self.n_timed = n + 1
            if done is not None:
                done(t_us, dest)
        return t_us


    def _views(self, dest: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's views of a destination: (C, H, W/4) uint32 or (H/4, W/4, 4, C·4)."""
        if dest is None:
            return _EMPTY3, _EMPTY4
        if self.layout == "chw":
            return dest.view(np.uint32), _EMPTY4
        return _EMPTY3, dest.reshape(*self.shape[:3], -1)


def _pass(t_us: int) -> tuple[None, None]:
    """The target of ``feed``: boundaries are passed without a tensor."""
    return (None, None)


_EMPTY3 = np.zeros((0, 0, 0), np.uint32)
_EMPTY4 = np.zeros((0, 0, 0, 0), np.uint8)


def as_events(events: np.ndarray) -> np.ndarray:
    """``events`` as a 1-D ``EVENT_DTYPE`` array: itself if it already is one, else a copy of
    its t, x, y, p fields (the kernel is compiled for the one dtype)."""
    dtype = getattr(events, "dtype", None)
    if dtype == EVENT_DTYPE and events.ndim == 1:
        return events
    names = getattr(dtype, "names", None) or ()
    missing = [k for k in EVENT_DTYPE.names if k not in names]
    if missing or getattr(events, "ndim", 0) != 1:
        raise EventFormatError(
            f"events must be a 1-D structured array with fields t, x, y, p; got {dtype}"
            + (f" (missing {missing})" if missing else "")
        )
    out = np.empty(events.shape[0], EVENT_DTYPE)
    for name in EVENT_DTYPE.names:
        out[name] = events[name]
    return out


def _config_array(profile: Profile) -> np.ndarray:
    fb = profile.filterbank
    c, h, w = fb.shape
    cfg = np.zeros(K.CFG_LEN, np.int64)
    cfg[K.CFG_STEP] = fb.step_us
    cfg[K.CFG_K] = fb.steps_per_readout
    cfg[K.CFG_H] = h
    cfg[K.CFG_NB] = w // K.BLOCK
    cfg[K.CFG_C] = c
    cfg[K.CFG_NF] = c // 2
    cfg[K.CFG_BINS] = fb.bins_us
    return cfg


def _offset_tables(profile: Profile) -> tuple[np.ndarray, np.ndarray]:
    """Sensor x (y) -> offset in the state of the downscaled, cropped column (row); -1 outside
    the crop. Downscaling before filtering equals block-summing after it: the filter is linear."""
    fb = profile.filterbank
    x0, y0, w, h = fb.crop
    d, cb = fb.downscale, fb.n_channels * K.BLOCK

    def table(first: int, size: int) -> np.ndarray:
        idx = np.arange((first + size) * d, dtype=np.int64) // d - first
        return idx, (idx < 0) | (idx >= size)
    u, u_out = table(x0, w)
    v, v_out = table(y0, h)
    xoff = np.where(u_out, -1, (u // K.BLOCK) * cb + u % K.BLOCK)
    yoff = np.where(v_out, -1, v * (w // K.BLOCK) * cb)
    return xoff.astype(np.int64), yoff.astype(np.int64)


def _log_alpha(profile: Profile) -> np.ndarray:
    """ln α_c = -Δ/τ_c per channel (polarity-major); 0 for the memoryless bins."""
    fb = profile.filterbank
    if fb.bins_us:
        return np.zeros(fb.n_channels)
    la = np.array([-fb.step_us / tau for tau in fb.taus_us])
    return np.concatenate([la, la])
