"""Process and thread set-up for the real-time loop.

- Thread counts pinned: onnxruntime gets ``[model] threads`` intra-op threads and no
  spinning (model.session_options); the numba kernels are single-threaded (``nogil``, never
  ``parallel``), so numba's pool never starts (``NUMBA_NUM_THREADS=1`` is set for any that
  would, when numba is not imported yet); OpenMP/BLAS pools 1.
- The garbage collector is frozen after warm-up (``gc.freeze``: everything alive then is never
  scanned again) and disabled while the loop runs; nothing in the loop allocates arrays, so
  there is nothing for it to do there. Re-enabled afterwards.
- The GIL switch interval drops from 5 ms to 100 µs while the loop runs: when the inference
  thread comes back from onnxruntime it waits at most that long for the ingest thread's
  Python code (both spend most of their time in numba / onnxruntime with the GIL released).
- Each loop thread lowers its timer slack to 1 µs (Linux ``prctl``), so a paced ``sleep``
  wakes within microseconds of its deadline instead of the default 50 µs later.
- Optional CPU affinity per thread (``[latency] affinity``) and SCHED_FIFO real-time
  priority (``[latency] rt_priority``), Linux only.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys

PR_SET_TIMERSLACK = 29
SWITCH_INTERVAL_S = 1e-4
_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1"}


def pin_thread_env() -> dict[str, str]:
    """Thread-count environment for libraries not yet imported (existing values win)."""
    for k, v in _ENV.items():
        os.environ.setdefault(k, v)
    return {k: os.environ[k] for k in _ENV}


_libc = None


def _prctl():
    global _libc
    if _libc is None:
        name = ctypes.util.find_library("c")
        _libc = ctypes.CDLL(name, use_errno=True) if name else False
    return _libc or None


def thread_setup(cpu: int | None = None, rt_priority: int = 0) -> dict:
    """Call at the start of a loop thread: timer slack, optional affinity and real-time
    priority. Returns what was done (and what was refused)."""
    done: dict = {}
    if rt_priority > 0 and hasattr(os, "sched_setscheduler"):
        try:  # Linux: pid 0 is the calling thread
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            done["sched"] = f"SCHED_FIFO {rt_priority}"
        except OSError as exc:
            done["sched_error"] = f"SCHED_FIFO {rt_priority}: {exc.strerror}"

    libc = _prctl() if sys.platform.startswith("linux") else None
    if libc is not None:
        done["timerslack_ns"] = 1 if libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0 else None
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {cpu})  # Linux: pid 0 is the calling thread
            done["cpu"] = cpu
        except OSError as exc:
            done["cpu_error"] = f"cpu {cpu}: {exc.strerror}"
    return done


@contextlib.contextmanager
def loop_mode():
    """gc frozen and off, short GIL switch interval; restored on exit."""
    was_enabled = gc.isenabled()
    old_switch = sys.getswitchinterval()
    gc.collect()
    gc.freeze()
    gc.disable()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        yield
    finally:
        sys.setswitchinterval(old_switch)
        gc.unfreeze()
        if was_enabled:
            gc.enable()


def cpu_times(path: str = "/proc/stat") -> tuple[int, int] | None:
    """(steal, total) CPU ticks of all CPUs since boot, from Linux's ``/proc/stat``; None
    where it cannot be read. Steal is time a virtual CPU was runnable but the hypervisor ran
    someone else: on a shared VM it, not the loop, is what makes a run's figures bad."""
    try:
        with open(path) as fh:
            fields = fh.readline().split()
        ticks = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
    except (OSError, ValueError):
        return None
    if fields[:1] != ["cpu"] or len(ticks) < 8:
        return None
    return ticks[7], sum(ticks)


def steal_pct(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of all CPU time between two ``cpu_times`` readings that was stolen, in %."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return round(100.0 * (after[0] - before[0]) / (after[1] - before[1]), 2)


PROBE_ITERATIONS = 10_000_000
CALM_PROBE_S = 0.45  # this VM's calm phase ran the probe in 0.30 s, its slow phases 0.6-0.75 s


def cpu_probe_s(iterations: int = PROBE_ITERATIONS) -> float | None:
    """Seconds a plain CPython loop of ``iterations`` steps takes now: the machine's phase.

    A shared VM's speed changes by the hour without any steal showing; a latency figure
    is read against this (taken before and after the run) rather than against the CPU model."""
    # In a child process, as `python -c "for _ in range(10_000_000): pass"` (the figure the
    # project's notes quote for each phase): run in the measuring process itself, the loop
    # changed what followed it (a paced burst that sheds readouts no longer did).
    import subprocess

    code = (f"import time\nt = time.perf_counter()\nfor _ in range({int(iterations)}):\n"
            "    pass\nprint(time.perf_counter() - t)\n")
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=60, check=True).stdout
        return round(float(out), 3)
    except (OSError, ValueError, subprocess.SubprocessError):
        return None


def phase_words(probe_s: float | None) -> str:
    """``probe 0.31 s (calm)``: the probe as reports print it."""
    if probe_s is None:
        return "probe not taken"
    return f"probe {probe_s:.2f} s ({'calm' if probe_s <= CALM_PROBE_S else 'slow'})"


def machine() -> dict:
    """What ran the loop: for reports (latency figures mean little without it)."""
    import platform
    from datetime import UTC, datetime

    info = {"started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "hostname": platform.node(), "platform": platform.platform(),
            "python": platform.python_version(), "cpus": os.cpu_count()}
    with contextlib.suppress(OSError):
        info["cpus_usable"] = len(os.sched_getaffinity(0))
    with contextlib.suppress(OSError, ValueError):
        for line in open("/proc/cpuinfo"):  # noqa: SIM115 - read once
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
    with contextlib.suppress(OSError):
        info["load_average"] = [round(x, 2) for x in os.getloadavg()]
    versions = {}
    for mod in ("numpy", "numba", "onnxruntime"):
        m = sys.modules.get(mod)
        if m is not None:
            versions[mod] = getattr(m, "__version__", "?")
    info["versions"] = versions
    return info
