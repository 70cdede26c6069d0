"""How sure a report's figures are: a bootstrap over recordings (Efron & Tibshirani, *An
Introduction to the Bootstrap*, 1993, ch. 13, percentile intervals).

Readouts of one recording are not independent (one flight, one impact point: a shot that lands
on the optical axis is hard at every readout), so the resampling unit is the recording. Each
resample draws as many recordings as the set holds, with replacement, and recomputes every
figure over the readouts of the drawn recordings; the same draw serves every estimator, so the
differences (CNN − baseline, smoothed − raw) are paired. With 100 recordings a θ error moves by
about a degree from one draw to the next: a difference inside that is not a result.
"""

from __future__ import annotations

from typing import Any

import numpy as np

N_RESAMPLES = 1000
SEED = 0


def _figures(errs: dict[str, np.ndarray], pick: np.ndarray, start: np.ndarray,
             stop: np.ndarray) -> dict[str, float]:
    """Every figure over the readouts of recordings ``pick`` (index into start/stop)."""
    idx = np.concatenate([np.arange(start[i], stop[i]) for i in pick])
    out = {}
    for key, e in errs.items():
        out[key] = float(np.median(e[idx]) if key.endswith("ttc_median_pct") else e[idx].mean())
    return out


def bootstrap(errs: dict[str, np.ndarray], lengths: list[int], pairs: dict[str, tuple[str, str]],
              n_resamples: int = N_RESAMPLES, seed: int = SEED) -> dict[str, Any]:
    """``errs``: name -> per-readout error (concatenated over recordings of ``lengths``; names
    ending in ``ttc_median_pct`` are medians, the rest means). ``pairs``: name -> (a, b), whose
    difference a − b is reported with the share of resamples in which a is the lower."""
    stop = np.cumsum(lengths)
    start = stop - np.asarray(lengths)
    rng = np.random.default_rng(seed)
    n = len(lengths)
    draws = [_figures(errs, rng.integers(0, n, n), start, stop) for _ in range(n_resamples)]
    table = {k: np.array([d[k] for d in draws]) for k in errs}

    def ci(v: np.ndarray) -> list[float]:
        return [round(float(q), 3) for q in np.percentile(v, [2.5, 97.5])]

    out: dict[str, Any] = {
        "method": f"bootstrap over recordings, {n_resamples} resamples (seed {seed}), 95 % "
                  "percentile intervals; differences paired (one draw serves every estimator)",
        "n_recordings": n,
        "ci95": {k: ci(v) for k, v in table.items()},
        "differences": {},
    }
    for name, (a, b) in pairs.items():
        d = table[a] - table[b]
        out["differences"][name] = {"ci95": ci(d), "share_lower": round(float((d < 0).mean()), 3)}
    return out
