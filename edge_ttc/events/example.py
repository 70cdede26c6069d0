"""A small recording edge-ttc can always write itself: a bright disc looming toward the sensor.

It exists so `edge-ttc info --example` (and tests) have a real EVT 3.0 file without any data of
the user's. It is geometry, not physics: the rig simulator (`edge_ttc.sim`) is the real source.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edge_ttc.events.dtype import make_events
from edge_ttc.events.writer import write_events


def looming_disc_events(
    width: int = 640, height: int = 480, duration_us: int = 40_000, seed: int = 0
) -> np.ndarray:
    """ON events on the growing rim of a disc, OFF noise around it; sorted by t."""
    rng = np.random.default_rng(seed)
    cx, cy = width / 2 + 40, height / 2 - 30
    ts, xs, ys, ps = [], [], [], []
    for t in range(0, duration_us, 100):
        radius = 4 + 60 * (t / duration_us) ** 3  # looming: the image grows ever faster
        n_rim = int(2 * np.pi * radius)
        ang = rng.uniform(0, 2 * np.pi, n_rim)
        x = np.clip(cx + radius * np.cos(ang), 0, width - 1)
        y = np.clip(cy + radius * np.sin(ang), 0, height - 1)
        n_noise = rng.poisson(3)
        ts.append(np.full(n_rim + n_noise, t) + rng.integers(0, 100, n_rim + n_noise))
        xs.append(np.concatenate([x, rng.integers(0, width, n_noise)]))
        ys.append(np.concatenate([y, rng.integers(0, height, n_noise)]))
        ps.append(np.concatenate([np.ones(n_rim), np.zeros(n_noise)]))
    t = np.concatenate(ts)
    order = np.argsort(t, kind="stable")
    ev = make_events(t, np.concatenate(xs), np.concatenate(ys), np.concatenate(ps))
    return ev[order]


def write_example(path: str | Path, width: int = 640, height: int = 480) -> Path:
    return write_events(path, looming_disc_events(width, height), width, height, format="evt3")
