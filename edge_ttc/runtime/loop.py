"""The real-time loop: events -> filterbank -> model -> smoother -> alert policy -> serial.

One *step* per readout boundary b (every 1 ms for dart, 3 ms for ball). Two threads share it
(``[latency] workers = 2``; numba kernels and onnxruntime's I/O-bound run release the GIL, so
they really run on two cores):

- the **ingest thread** takes the source's events as they become due, feeds the filterbank,
  tracks object presence, and at b makes the readout into a free input slot (with
  ``early_readout_us``: most of it before b, see ``filterbank.early``, while the event rate is
  low enough for that to pay), then hands the slot over and only then advances the state;
- the **inference thread** runs the model on the slot, updates the smoother and the alert
  policy, and sends ALERT / STATUS frames through the non-blocking serial link.

With ``workers = 1`` the ingest thread does both halves itself.

Modes:

- **paced** (``--realtime``): a file replayed at the sensor's clock. Events with t < now are
  delivered every ``ingest_slice_us``; a step's events are complete at the wall-clock instant
  of b, and end to end is measured from there, so queueing delay is real.
- **live** (``-``, a camera on stdin): the data sets the pace; a step's events are complete
  when the bytes carrying the first event past b arrived.
- **fast** (a file without ``--realtime``): as fast as possible, every readout processed
  (the ingest thread waits for the inference thread rather than shedding), so its predictions
  are exactly the offline evaluation's; end to end is compute latency plus that wait.

Load shedding (paced and live only), stated and counted: (1) a readout is *stale* when the next
boundary has already passed by the time the ingest thread reaches it (live input: the next
boundary's events have arrived and this one's are older than the budget); it is skipped — the
filterbank passes the boundary without materialising it, which leaves its state bit-identical,
and every event is still ingested, so later readouts are exact; (2) when a new readout is ready
while the previous one still waits for the inference thread, the waiting one is dropped (only
the newest is worth inferring). Both count as shed readouts and deadline misses, and set the
DEGRADED flag of the alerts that follow for ``[alerts] degraded_hold`` readouts. The smoother
simply gets fewer updates while shedding.

The loop never waits for the serial port (``firmware_bridge.link`` queues, drops heartbeats
first, reconnects in its own thread) and allocates no arrays per step: slots, outputs, timing
rows and alert records are preallocated; the garbage collector is off (``realtime.loop_mode``).
"""

from __future__ import annotations

import _thread
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from edge_ttc.filterbank import FilterBank
from edge_ttc.profiles import Profile
from edge_ttc.runtime import timing as T
from edge_ttc.runtime.infer import BoundModel
from edge_ttc.runtime.policy import NO_ALERT, AlertLog, AlertPolicy, Presence
from edge_ttc.runtime.realtime import SWITCH_INTERVAL_S, loop_mode, thread_setup
from edge_ttc.runtime.smoother import BayesSmoother
from edge_ttc.runtime.sources import warm_up as warm_sources
from firmware_bridge.protocol import Alert

N_SLOTS = 3  # one being written, one waiting, one being inferred
TAIL_US = 100  # paced replay: an ingest just before each boundary, so little is left after it
SPIN_US = 20  # paced replay: the inference thread polls from this long before each boundary
INFER_THREAD_WARMUP = 20  # model runs per slot on the inference thread before the clock starts
EARLY_MAX_LATE = 2000  # early readout only while fewer events than this are expected after it
MODES = ("fast", "paced", "live")


@dataclass
class LoopOptions:
    mode: str = "fast"
    workers: int | None = None  # None: the profile's for paced/live, 1 for fast
    early_readout_us: int | None = None  # None: the profile's (paced/live only)
    speed: float = 1.0  # paced replay speed (1 = the sensor's clock)
    max_seconds: float | None = None  # stop after this much sensor time
    record_predictions: bool = False  # keep every processed readout's outputs
    readout_hook: Callable[[int, np.ndarray], None] | None = None  # tests: each readout
    affinity: tuple[int, ...] | None = None  # None: the profile's
    spin_us: int | None = None  # paced: inference thread polls this long before b (None: SPIN_US)
    tail_us: int | None = None  # paced: last ingest this long before b (None: TAIL_US)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")


@dataclass
class LoopResult:
    rows: np.ndarray
    summary: dict
    alerts: AlertLog
    predictions: dict | None
    counters: dict = field(default_factory=dict)


class Predictions:
    """Per processed readout: network outputs, smoother state (``--predictions``)."""

    def __init__(self, capacity: int, n_r: int, n_t: int):
        self.capacity, self.n = capacity, 0
        self.t_us = np.zeros(capacity, np.int64)
        self.tau = np.zeros(capacity, np.float32)
        self.p_r = np.zeros((capacity, n_r), np.float32)
        self.p_theta = np.zeros((capacity, n_t), np.float32)
        self.post_r = np.zeros((capacity, n_r), np.float64)
        self.post_theta = np.zeros((capacity, n_t), np.float64)
        self.updated = np.zeros(capacity, bool)
        self.reset = np.zeros(capacity, bool)

    def as_dict(self) -> dict:
        n = min(self.n, self.capacity)
        return {k: getattr(self, k)[:n].copy() for k in
                ("t_us", "tau", "p_r", "p_theta", "post_r", "post_theta", "updated", "reset")}


class Loop:
    """One run of the real-time loop over a source; ``run()`` returns a ``LoopResult``."""

    def __init__(self, profile: Profile, runner, source, link=None,
                 options: LoopOptions | None = None):
        opts = options or LoopOptions()
        self.profile, self.runner, self.source, self.link, self.opts = \
            profile, runner, source, link, opts
        lat, fbc = profile.latency, profile.filterbank
        self.period = fbc.readout_period_us
        self.budget_ns = lat.budget_us * 1000
        self.workers = opts.workers or (1 if opts.mode == "fast" else lat.workers)
        self._realtime = opts.mode != "fast"
        early = lat.early_readout_us if opts.early_readout_us is None else opts.early_readout_us
        if opts.mode == "fast" or runner.layout != "patch4":
            early = 0  # nothing to hide in fast replay; the early kernel writes patch4 only
        self.early_us = min(early, self.period - fbc.step_us) if early else 0
        self.affinity = lat.affinity if opts.affinity is None else opts.affinity
        # Real-time priority only for work paced by a clock: an as-fast-as-possible replay
        # under SCHED_FIFO would hold both cores with nothing to wait for.
        self.rt_priority = lat.rt_priority if self._realtime else 0
        self.spin_us = SPIN_US if opts.spin_us is None else opts.spin_us
        self.tail_us = TAIL_US if opts.tail_us is None else opts.tail_us
        self.fb = FilterBank(profile, layout=runner.layout)
        self.slots = [np.zeros((1, *self.fb.shape), np.uint8) for _ in range(N_SLOTS)]
        self._slot_bufs = [s[0] for s in self.slots]  # the readouts' destinations
        self.early = self.fb.early_readout() if self.early_us else None
        self.model = BoundModel(runner, self.slots)
        self.smoother = BayesSmoother(4, 12, profile.smoother)
        self.policy = AlertPolicy(profile.alerts, self.smoother)
        self.presence = Presence(profile.alerts, self.period)
        self.table = T.StepTable(lat.timing_slots)
        self.alerts = AlertLog()
        self.preds = Predictions(lat.timing_slots, 4, 12) if opts.record_predictions else None
        # Slot hand-off (ingest -> inference): metadata arrays, a mutex, two binary signals.
        self.slot_step = np.zeros(N_SLOTS, np.int64)
        self.slot_t_us = np.zeros(N_SLOTS, np.int64)
        self.slot_row = np.zeros(N_SLOTS, np.int64)
        self.slot_track = np.zeros(N_SLOTS, np.int64)
        self.slot_present = np.zeros(N_SLOTS, bool)
        self._mutex = threading.Lock()
        self._ready = _thread.allocate_lock()
        self._ready.acquire()
        self._space = _thread.allocate_lock()
        self._space.acquire()
        self._pending = -1
        self._busy = -1
        self._a_done = False
        self._stop = False
        self._errors: list[BaseException] = []
        self.shed_stale = 0
        self.shed_replaced = 0
        self.late = 0
        self.jumps_forward = self.jumps_back = 0  # time discontinuities (see _discontinuity)
        self.skipped_us = 0  # sensor time the discontinuities jumped over (signed)
        self.last_trouble_step = -(1 << 40)
        self.status_interval_ns = int(1e9 / profile.serial.status_hz) \
            if profile.serial.status_hz > 0 else 0
        self._next_status_ns = 0
        self._next_due_ns = 0  # paced: wall-clock ns of the next boundary
        self.thread_setup: dict = {}
        self.wall_ns = 0
        self.sensor_span_us = 0
        self.end_reason = ""
        self._prepared = False
        self._events_ema = 0.0  # in-crop events per readout window (decides early readouts)
        self._ema_seeded = False
        # The ingest thread starts the clock only once the inference thread has run the model
        # on its own thread (the first run on a new thread took 0.5-0.7 ms against 0.2-0.4).
        self._infer_warm = threading.Event()

    # ---- public ---------------------------------------------------------------------------

    def stop(self) -> None:
        self._stop = True

    def prepare(self) -> None:
        """Compile (or load) every kernel and touch every buffer; ``run()`` does it if not
        done yet. The first run on a machine compiles the numba kernels: tens of seconds."""
        if not self._prepared:
            self._warm_up()
            self._prepared = True

    def run(self, on_idle: Callable[[], None] | None = None) -> LoopResult:
        """Run to the end of the source (or ``max_seconds``, or ``stop()``)."""
        self.prepare()
        t0 = time.perf_counter_ns()
        with loop_mode():
            if self.workers == 2:
                self._infer_warm.clear()
                b = threading.Thread(target=self._guard, args=(self._infer_loop, 1),
                                     name="edge-ttc-infer", daemon=True)
                b.start()
                a = threading.Thread(target=self._guard, args=(self._ingest_loop, 0),
                                     name="edge-ttc-ingest", daemon=True)
                a.start()
                threads = [a, b]
            else:
                a = threading.Thread(target=self._guard, args=(self._ingest_loop, 0),
                                     name="edge-ttc-loop", daemon=True)
                a.start()
                threads = [a]
            try:
                while any(t.is_alive() for t in threads):
                    threads[0].join(0.02)
                    if on_idle is not None:
                        on_idle()
            except KeyboardInterrupt:
                self._stop = True
                self.end_reason = "interrupted"
                stop_source = getattr(self.source, "stop", None)
                if stop_source is not None:  # a live source waiting for data returns at once
                    stop_source()
                for t in threads:
                    t.join(5.0)
        self.wall_ns = time.perf_counter_ns() - t0
        if on_idle is not None:
            on_idle()
        if self._errors:
            raise self._errors[0]
        return self._result()

    # ---- threads ---------------------------------------------------------------------------

    def _guard(self, fn, index: int) -> None:
        cpu = self.affinity[index] if len(self.affinity) > index else None
        self.thread_setup[threading.current_thread().name] = thread_setup(cpu, self.rt_priority)
        try:
            fn()
        except BaseException as exc:  # surfaced by run(); the other thread stops too
            self._errors.append(exc)
            self._stop = True
        finally:
            if fn == self._ingest_loop:
                self._a_done = True
                _signal(self._ready)

    def _ingest_loop(self) -> None:
        if self.workers == 2:  # the clock (wall0 below) starts after the inference warm-up
            while not self._infer_warm.wait(0.05) and not self._stop:
                pass
        src, fb, P = self.source, self.fb, self.period
        early = self.early
        clock = time.perf_counter_ns
        mode = self.opts.mode
        paced, live = mode == "paced", mode == "live"
        t_first = src.t_next()
        if t_first is None:
            self.end_reason = "empty source"
            return
        read_ahead = getattr(src, "read_ahead", None) if paced else None
        jump_us = self.profile.latency.max_time_jump_us
        floored = hasattr(src, "floor_us")  # sources without it never stop at a jump back
        b = (t_first // P + 1) * P
        if floored:
            src.floor_us = b - P - jump_us
        s0, wall0, speed = t_first, clock(), self.opts.speed
        ns_per_us = 1000.0 / speed
        t_stop = t_first + int(self.opts.max_seconds * 1e6) if self.opts.max_seconds else None
        slice_us, early_us = self.profile.latency.ingest_slice_us, self.early_us
        tail_us, budget_ns = self.tail_us, self.budget_ns
        spin_ns = self.spin_us * 4000  # the ingest thread polls 4x longer: its wake sets b
        step, k, n_in_last = 0, 0, 0
        acc_src = acc_ing = early_ns = 0
        early_skip = False
        step_start = clock()  # fast replay: the step's events are "complete" from here on
        while not self._stop:
            if paced:
                s_now = s0 + int((clock() - wall0) / ns_per_us)
                upto = s_now if s_now < b else b
            elif early is not None and not early.active and not early_skip:
                upto = b - early_us
            else:
                upto = b
            while True:
                t1 = clock()
                ev = src.next_chunk(upto)
                t2 = clock()
                if ev.shape[0]:
                    fb.feed(ev)
                    if early is not None:
                        early.mark(ev)
                acc_src += t2 - t1
                acc_ing += clock() - t2
                if src.caught_up or src.at_end:
                    break
            if src.at_end:
                if fb.window_has_events and not self._stop:  # the window of the last event
                    done = clock() if paced or live else step_start
                    self._boundary(b, step, k, done, False, acc_src, acc_ing, early_ns,
                                   fb.events_in_crop - n_in_last)
                    self.sensor_span_us = b - t_first - self.skipped_us
                self.end_reason = self.end_reason or "end of source"
                return
            if upto < b:
                if early is not None and not early.active and not early_skip \
                        and upto >= b - early_us:
                    if live and src.buffered_until() >= b:
                        early_skip = True  # b's events are all in already: nothing to win
                    else:
                        te = clock()
                        early.start(self.slots[k][0])
                        early_ns = clock() - te
                    continue
                if paced:
                    nxt = min(b, s_now + slice_us)
                    if early is not None and not early.active and b - early_us > s_now:
                        nxt = min(nxt, b - early_us)
                    if b - tail_us > s_now:  # leave only the last few µs for after b
                        nxt = min(nxt, b - tail_us)
                    wake = wall0 + (nxt - s0) * ns_per_us
                    if nxt == b and spin_ns:  # a timer wake-up is late by tens of µs here
                        dt = wake - spin_ns - clock()
                        if dt > 0:
                            time.sleep(dt * 1e-9)
                        while clock() < wake and not self._stop:
                            time.sleep(0)
                    else:
                        dt = wake - clock()
                        if dt > 0:
                            time.sleep(dt * 1e-9)
                continue
            # b is due: every event before it has been ingested.
            if paced:
                complete = int(wall0 + (b - s0) * ns_per_us)
                stale = s0 + (clock() - wall0) / ns_per_us >= b + P
            elif live:  # stale: a newer boundary is complete and this one is over budget
                complete = src.arrival_ns
                stale = src.buffered_until() >= b + P and clock() - complete > budget_ns
            else:
                complete, stale = step_start, False
            t_next = src.t_next()  # buffered: the source is caught up
            jumped = t_next is not None and not b - P - jump_us <= t_next < b + jump_us
            k = self._boundary(b, step, k, complete, stale, acc_src, acc_ing, early_ns,
                               fb.events_in_crop - n_in_last)
            n_in_last = fb.events_in_crop
            acc_src = acc_ing = early_ns = 0
            early_skip = early is not None and not self._early_pays()
            step_start = clock()
            step += 1
            b += P
            if jumped:
                skipped = self._discontinuity(t_next, b, step)
                b += skipped
                s0 += skipped  # paced: the wall clock goes on from the new time
                if t_stop is not None:
                    t_stop += skipped
            if floored:
                src.floor_us = b - P - jump_us
            self.sensor_span_us = b - t_first - self.skipped_us
            if paced:
                self._next_due_ns = int(wall0 + (b - s0) * ns_per_us)
                if read_ahead is not None:
                    read_ahead(b)
            if t_stop is not None and b > t_stop:
                self.end_reason = "max seconds"
                return
        self.end_reason = self.end_reason or "stopped"

    def _boundary(self, b: int, step: int, k: int, complete: int, stale: bool, src_ns: int,
                  ing_ns: int, early_ns: int, n_events: int) -> int:
        """Make (or shed) the readout at ``b`` into slot ``k``; returns the next slot."""
        fb, early, data = self.fb, self.early, self.table.data
        present = self.presence.update(n_events)
        row = self.table.begin(step, b)
        r = data[row]
        r[T.COMPLETE_NS] = complete
        r[T.SOURCE_NS] = src_ns
        r[T.INGEST_NS] = ing_ns
        r[T.EVENTS] = n_events
        flags = T.PRESENT if present else 0
        r[T.DUE_NS] = time.perf_counter_ns()
        if stale:
            if early is not None and early.active:
                early.cancel()
            fb.skip_readout()
            r[T.FLAGS] = flags | T.SHED
            self.shed_stale += 1
            self.last_trouble_step = step
            return k
        # Seeded by the first window, not by 0: from 0 it took five windows at 20 Mev/s to see
        # that early readouts cost more than they save, and those were late.
        a = 0.1 if self._ema_seeded else 1.0
        self._ema_seeded = True
        self._events_ema += a * (n_events - self._events_ema)
        t0 = time.perf_counter_ns()
        advanced = True
        if early is not None and early.active:
            early.finish(self.slots[k][0])
            advanced = False
            flags |= T.EARLY
            r[T.EARLY_NS] = early_ns
        else:
            fb.readout_into(self._slot_bufs[k])
        r[T.READOUT_NS] = time.perf_counter_ns() - t0
        r[T.FLAGS] = flags
        if self.opts.readout_hook is not None:
            self.opts.readout_hook(b, self.slots[k][0])
        self.slot_step[k], self.slot_t_us[k], self.slot_row[k] = step, b, row
        self.slot_present[k], self.slot_track[k] = present, self.presence.track
        r[T.HANDOFF_NS] = time.perf_counter_ns()
        if self.workers == 1:
            self._process(k)
            nxt = k
        else:
            nxt = self._publish(k)
        if not advanced:  # the slot is out: now advance (and fold) the state, off the path
            fb.skip_readout()
        return nxt

    def _discontinuity(self, t_next: int, b: int, step: int) -> int:
        """The sensor clock jumped (next event at ``t_next``, the open window ends at ``b``):
        the filterbank moves to ``t_next``'s window in O(1) (``FilterBank.jump_to``), presence
        starts again (so the policy resets the smoother and ends an episode), the alerts that
        follow are DEGRADED. Returns the boundary shift in µs (negative for a jump back)."""
        new_b = self.fb.jump_to(t_next)
        self.presence.reset()
        if t_next >= b:
            self.jumps_forward += 1
        else:
            self.jumps_back += 1
        self.skipped_us += new_b - b
        self.last_trouble_step = step
        return new_b - b

    def _early_pays(self) -> bool:
        """Requantising a late block costs ~6x its share of a full readout (random access):
        read out early only while few events arrive after the early readout."""
        return self._events_ema * self.early_us / self.period <= EARLY_MAX_LATE

    def _publish(self, k: int) -> int:
        """Hand slot k to the inference thread; returns the slot to write next."""
        fast = self.opts.mode == "fast"
        while True:
            with self._mutex:
                old = self._pending
                if old < 0 or not fast:
                    self._pending = k
                    busy = self._busy
                    break
            self._space.acquire(True, 0.05)  # fast replay: wait for the inference thread
            if self._stop:
                return k
        _signal(self._ready)
        time.sleep(0)  # let go of the GIL now: the inference thread wants it at once
        if old >= 0:  # the waiting readout is stale now: shed it
            data = self.table.data
            data[self.slot_row[old], T.FLAGS] |= T.SHED
            self.shed_replaced += 1
            self.last_trouble_step = int(self.slot_step[old])
        for j in range(N_SLOTS):
            if j != k and j != busy:
                return j
        return k  # unreachable with three slots

    def _infer_loop(self) -> None:
        spin = self.opts.mode == "paced" and self.spin_us > 0
        clock = time.perf_counter_ns
        for _ in range(INFER_THREAD_WARMUP):
            for k in range(N_SLOTS):
                self.model.run(k)
        self._infer_warm.set()
        while True:
            signalled = False
            if spin and self._pending < 0:
                signalled = self._spin_until_ready(clock)
            if not signalled:
                self._ready.acquire(True, 0.05)
            with self._mutex:
                k = self._pending
                if k >= 0:
                    self._pending = -1
                    self._busy = k
            if k < 0:
                if self._a_done or self._stop:
                    return
                continue
            _signal(self._space)
            self._process(k)
            with self._mutex:
                self._busy = -1

    def _spin_until_ready(self, clock) -> bool:
        """Paced replay: wait on the signal until just before the next boundary, then poll for
        its readout instead of sleeping on a lock. Waking a thread on another CPU takes tens of
        µs here (a virtual machine's IPI); polling costs ~0.1 ms of CPU per step instead.
        The wait, not a sleep, lets a readout that comes early (the last, partial window at the
        end of a source) through at once. True: the signal was taken here."""
        due = self._next_due_ns
        if not due:
            return False
        dt = due - self.spin_us * 1000 - clock()
        if dt > 0 and self._ready.acquire(True, dt * 1e-9):
            return True
        limit = due + self.budget_ns
        while self._pending < 0 and not self._a_done and not self._stop and clock() < limit:
            time.sleep(0)
        return False

    def _process(self, k: int) -> None:
        """Inference, smoother + policy, frames, timings of slot k's readout."""
        clock = time.perf_counter_ns
        data, model, policy, link = self.table.data, self.model, self.policy, self.link
        row, step, t_us = int(self.slot_row[k]), int(self.slot_step[k]), int(self.slot_t_us[k])
        r = data[row]
        start = clock()
        model.run(k)
        t_inf = clock()
        degraded = step - self.last_trouble_step < self.profile.alerts.degraded_hold
        resets = self.smoother.resets
        updates_before = self.smoother.updates
        present = bool(self.slot_present[k])
        flags = policy.step(t_us, float(model.tau[0]), model.p_r1, model.p_theta1, present,
                            int(self.slot_track[k]), degraded)
        t_sm = clock()
        f = int(r[T.FLAGS]) | T.DONE
        if flags != NO_ALERT:
            msg = Alert.from_estimate(policy.tau_s, policy.r_bin, policy.theta_bin, policy.r_conf,
                                      policy.theta_conf, policy.x_mm, policy.y_mm, flags)
            if link is not None:
                link.send(msg)
            self.alerts.add(step, t_us, t_sm, policy, msg.tau_100us, flags)
            f |= T.ALERT
        if link is not None and self.status_interval_ns and t_sm >= self._next_status_ns:
            self._next_status_ns = t_sm + self.status_interval_ns
            link.send(link.status(self.late + self.shed_stale + self.shed_replaced, 0,
                                  (t_sm - int(r[T.COMPLETE_NS])) // 1000))
        done = clock()
        r[T.START_NS] = start
        r[T.INFERENCE_NS] = t_inf - start
        r[T.SMOOTHER_NS] = t_sm - t_inf
        r[T.SEND_NS] = done - t_sm
        r[T.DONE_NS] = done
        if done - r[T.COMPLETE_NS] > self.budget_ns:
            f |= T.LATE
            self.late += 1
            if self._realtime:  # compute latency of a fast replay degrades nothing
                self.last_trouble_step = step
        r[T.FLAGS] = f
        p = self.preds
        if p is not None and p.n < p.capacity:
            i = p.n
            p.t_us[i] = t_us
            p.tau[i] = model.tau[0]
            p.p_r[i] = model.p_r1
            p.p_theta[i] = model.p_theta1
            p.post_r[i] = self.smoother.post_r
            p.post_theta[i] = self.smoother.post_theta
            p.updated[i] = self.smoother.updates > updates_before
            p.reset[i] = self.smoother.resets > resets or (present and updates_before == 0)
            p.n = i + 1

    # ---- set-up and results ----------------------------------------------------------------

    def _warm_up(self) -> None:
        """Compile / load every kernel and touch every buffer before the clock starts."""
        from edge_ttc.events import make_events

        fb = FilterBank(self.profile, layout=self.runner.layout)
        ev = make_events([10, 20, 1500, 2600], [300, 310, 320, 330], [200, 210, 220, 230],
                         [0, 1, 0, 1])
        er = fb.early_readout() if self.early is not None else None
        dest = self._slot_bufs[0]
        fb.feed(ev[:2])
        if er is not None:
            er.start(dest)
            er.mark(ev[:2])
            er.finish(dest)
        fb.readout_into(dest)
        fb.feed(ev[2:])
        fb.readout_into(dest)
        fb.skip_readout()
        for s in self.slots:
            s.fill(0)
        warm_sources()
        self.source.next_chunk(-(1 << 62))  # opens the file: the first block is decoded
        sm = BayesSmoother(4, 12, self.profile.smoother)
        sm.update(self.model.p_r1, self.model.p_theta1)
        AlertPolicy(self.profile.alerts, sm).step(0, 0.01, self.model.p_r1,
                                                  self.model.p_theta1, True, 1, False)
        self.table.data.fill(0)

    def _result(self) -> LoopResult:
        rows = self.table.rows()
        summary = T.summarise(rows, self.profile.latency.budget_us)
        wall_s = self.wall_ns / 1e9
        n_ev = int(self.fb.counters["events"])
        counters = {
            "filterbank": self.fb.counters,
            "source_events": int(getattr(self.source, "events_read", 0)),
            "source": dict(getattr(self.source, "counters", {}) or {}),
            "shed_stale": self.shed_stale,
            "shed_replaced": self.shed_replaced,
            "time_discontinuities": {"forward": self.jumps_forward, "back": self.jumps_back,
                                     "skipped_s": round(self.skipped_us / 1e6, 6)},
            "early_patched_blocks": self.early.patched_total if self.early else 0,
            "presence": self.presence.state(),
            "policy": self.policy.state(),
            "smoother": self.smoother.state(),
            "setup": {
                "threads": self.thread_setup,
                "onnxruntime_intra_op_threads": self.profile.model.threads,
                "numba": "single-threaded nogil kernels (no parallel pool)",
                "gc": "collected, frozen and disabled while the loop runs",
                "switch_interval_s": SWITCH_INTERVAL_S,
                "spin_us": self.spin_us, "tail_us": self.tail_us,
            },
        }
        summary.update({
            "budget_ms": self.budget_ns / 1e6,
            "mode": self.opts.mode,
            "realtime": self.opts.mode != "fast",
            "workers": self.workers,
            "early_readout_us": self.early_us,
            "wall_s": round(wall_s, 4),
            "sensor_s": round(self.sensor_span_us / 1e6, 4),
            "realtime_factor": round(self.sensor_span_us / 1e6 / wall_s, 3) if wall_s else None,
            "events": n_ev,
            "events_per_s": round(counters["source_events"] / wall_s, 1) if wall_s else None,
            "end": self.end_reason,
            "time_discontinuities": self.jumps_forward + self.jumps_back,
        })
        preds = self.preds.as_dict() if self.preds is not None else None
        return LoopResult(rows, summary, self.alerts, preds, counters)


def _signal(lock) -> None:
    """Release a binary-semaphore lock if it is held (a second signal is a no-op)."""
    if lock.locked():
        try:  # noqa: SIM105 - no context-manager object per step
            lock.release()
        except RuntimeError:  # released by a racing signal: already signalled
            pass
