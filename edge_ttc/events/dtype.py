"""The one event dtype of the project, and the trigger dtype.

Packed (13 bytes per event) so that arrays match what other tools and the reference ``.npy`` in
``shared/data/real`` use. ``t`` is absolute sensor time in microseconds: no reader shifts it.
"""

import numba as nb
import numpy as np

EVENT_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])
"""CD events: t in µs (absolute sensor time), x/y pixel, p in {0 (OFF), 1 (ON)}."""

TRIGGER_DTYPE = np.dtype([("t", "<i8"), ("value", "u1"), ("id", "u1")])
"""External trigger edges: t in µs, value 0/1 (falling/rising), id the trigger channel."""


def empty_events(n: int = 0) -> np.ndarray:
    """An uninitialised event array of length ``n``."""
    return np.empty(n, dtype=EVENT_DTYPE)


def make_events(t, x, y, p) -> np.ndarray:
    """Pack four columns into an ``EVENT_DTYPE`` array (copies; inputs are not touched)."""
    t = np.asarray(t)
    ev = np.empty(t.shape[0], dtype=EVENT_DTYPE)
    ev["t"] = t
    ev["x"] = x
    ev["y"] = y
    ev["p"] = p
    return ev


@nb.njit(inline="always")
def put_event(out, n, t, x, y, p) -> None:
    """Write event ``n`` of an ``EVENT_DTYPE`` array inside a numba decoder (inlined, so it
    costs what the four field stores cost)."""
    r = out[np.uint64(n)]
    r.t = t
    r.x = x
    r.y = y
    r.p = p
