"""Linear uint8 quantisation of filter values, how the profiles' scales were chosen, and layouts.

q = min(255, floor(y·s_c + 0.5)) with a fixed per-channel scale s_c (``[filterbank] scale``).
Every filter has unit DC gain (y → the mean count per step for a steady rate), so a steady rate
cannot tell the channels apart; what differs is the response to a burst, which a short τ follows
and a long τ averages away. The profiles' scales are ``burst_scales()``: 255 divided by each
filter's peak response to a reference burst (an edge crossing one downscaled pixel), so that burst
just reaches full scale in every channel.
"""

from __future__ import annotations

import math

import numpy as np

QMAX = 255


def quantise(y: np.ndarray, scale, axis: int = 0) -> np.ndarray:
    """Reference quantisation (float64) of filter values ``y`` with channels along ``axis``."""
    y = np.asarray(y, dtype=np.float64)
    shape = [1] * y.ndim
    shape[axis] = -1
    s = np.asarray(scale, dtype=np.float64).reshape(shape)
    return np.minimum(QMAX, np.floor(y * s + 0.5)).astype(np.uint8)


EDGE_EVENTS_PER_PIXEL = 6  # an object edge crossing a pixel: the profiles' reference burst


def reference_burst_events(downscale: int) -> int:
    """Events of the reference burst: an edge crossing one downscaled cell of downscale² pixels."""
    return EDGE_EVENTS_PER_PIXEL * downscale**2


def burst_peak(taus_us, step_us: int, events: float, duration_us: int) -> np.ndarray:
    """Peak of each filter's response to ``events`` events spread evenly over ``duration_us``
    (whole steps) in one pixel, from zero state: the exact recursion, in float64."""
    n_steps = max(1, round(duration_us / step_us))
    per_step = events / n_steps
    peaks = []
    for tau in taus_us:
        a = math.exp(-step_us / tau)
        y, peak = 0.0, 0.0
        for _ in range(n_steps):
            y = a * y + (1 - a) * per_step
            peak = max(peak, y)
        peaks.append(peak)
    return np.asarray(peaks)


def burst_scales(taus_us, step_us: int, events: float, duration_us: int) -> tuple[float, ...]:
    """Polarity-major scales (OFF τ_0.., ON τ_0..) putting the reference burst at q = 255,
    rounded to 4 significant digits so that they read well in a TOML file."""
    s = [float(f"{QMAX / p:.4g}") for p in burst_peak(taus_us, step_us, events, duration_us)]
    return tuple(s + s)


def steady_level(taus_us, step_us: int, rate_hz: float) -> np.ndarray:
    """Mean filter value for a steady Poisson rate (unit DC gain: the mean count per step)."""
    return np.full(len(taus_us), rate_hz * step_us * 1e-6)


def chw_to_patch4(x: np.ndarray) -> np.ndarray:
    """(…, C, H, W) -> (…, H/4, W/4, 4, C, 4): the patch-major layout.

    Each 4×4 patch is one contiguous row of 4·C·4 values in (dy, c, dx) order, so a 4×4
    stride-4 stem is one matrix product of the patches with its weight permuted from torch's
    [O, C, dy, dx] to [O, dy, C, dx]. The order is the filter state's own (a row of 4-pixel
    blocks, channels inside), which lets the readout write patches without a transpose."""
    *lead, c, h, w = x.shape
    if h % 4 or w % 4:
        raise ValueError(f"patch layout needs H and W divisible by 4, got {h}x{w}")
    y = x.reshape(*lead, c, h // 4, 4, w // 4, 4)
    n = len(lead)
    order = [*range(n), n + 1, n + 3, n + 2, n, n + 4]
    return np.ascontiguousarray(y.transpose(order))


def patch4_to_chw(p: np.ndarray) -> np.ndarray:
    """Inverse of ``chw_to_patch4``."""
    *lead, hp, wp, _, c, _ = p.shape
    n = len(lead)
    order = [*range(n), n + 3, n, n + 2, n + 1, n + 4]
    return np.ascontiguousarray(p.transpose(order)).reshape(*lead, c, hp * 4, wp * 4)
