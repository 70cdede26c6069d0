"""The paper's metrics (§IV) on arrays of readouts: numpy only, shared by training and evaluation.

    ttc_median_pct   median |τ − τ̂| / τ × 100 over readouts (robust to the small-τ outliers)
    theta_err_deg    mean 30° × circular bin distance (bins 11 and 0 are neighbours)
    r_err_mm         mean |f(r) − f(r̂)|, f the lower edge of an R bin in mm
    theta_err_paper  the paper's printed form, mean 30·|θ_k − θ̂_k|² over bin indices
    r_err_paper      the paper's printed form, mean |f(r_k) − f(r̂_k)|² in mm²

The paper's sentences report degrees and millimetres ("θ error of 16.56°", "radius error of
10.99 mm"), which the first three follow; the squared forms are kept because the paper prints
them and later readers should not have to guess which one a number is.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from edge_ttc.bins import R_EDGES_M, THETA_EDGES_DEG

# τ intervals of the paper's per-interval tables (ms, high to low; an interval is (lo, hi]).
TTC_INTERVALS_MS: dict[str, tuple[tuple[float, float], ...]] = {
    "dart": ((40, 30), (30, 20), (20, 10), (10, 0)),
    "ball": ((300, 200), (200, 100), (100, 0)),
}
# Smoother windows T_start → −w ms: the posterior after every readout up to τ = w. The paper
# gives the dart's (30, 20, 10 ms); the ball's follow its interval edges, plus one at 50 ms.
SMOOTH_WINDOWS_MS: dict[str, tuple[float, ...]] = {
    "dart": (30, 20, 10),
    "ball": (200, 100, 50),
}


def r_lower_edges_mm(edges_m: Sequence[float] = R_EDGES_M) -> np.ndarray:
    return np.asarray(edges_m[:-1], dtype=np.float64) * 1000.0


def theta_bin_width_deg(edges_deg: Sequence[float] = THETA_EDGES_DEG) -> float:
    return 360.0 / (len(edges_deg) - 1)


def circular_bin_distance(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    d = np.abs(np.asarray(a, np.int64) - np.asarray(b, np.int64)) % n
    return np.minimum(d, n - d)


def ttc_rel_err(tau_true: np.ndarray, tau_pred: np.ndarray) -> np.ndarray:
    t = np.asarray(tau_true, np.float64)
    return np.abs(t - np.asarray(tau_pred, np.float64)) / t


def _nan_if_empty(values: np.ndarray, fn) -> float:
    return float(fn(values)) if values.size else float("nan")


def core_metrics(
    tau_true: np.ndarray,
    tau_pred: np.ndarray | None,
    r_true: np.ndarray,
    r_pred: np.ndarray,
    theta_true: np.ndarray,
    theta_pred: np.ndarray,
) -> dict[str, float | int]:
    """All five metrics over matching arrays (bins are integer indices). ``tau_pred=None``
    leaves τ out (the smoother's posteriors have no τ)."""
    n_theta = len(THETA_EDGES_DEG) - 1
    f = r_lower_edges_mm()
    dth = circular_bin_distance(theta_true, theta_pred, n_theta)
    lin = np.abs(np.asarray(theta_true, np.int64) - np.asarray(theta_pred, np.int64))
    dr = np.abs(f[np.asarray(r_true, np.int64)] - f[np.asarray(r_pred, np.int64)])
    width = theta_bin_width_deg()
    out: dict[str, float | int] = {"n": int(np.asarray(r_true).size)}
    if tau_pred is not None:
        out["ttc_median_pct"] = _nan_if_empty(100.0 * ttc_rel_err(tau_true, tau_pred), np.median)
    out["theta_err_deg"] = _nan_if_empty(width * dth, np.mean)
    out["r_err_mm"] = _nan_if_empty(dr, np.mean)
    out["theta_err_paper"] = _nan_if_empty(width * lin.astype(np.float64) ** 2, np.mean)
    out["r_err_paper"] = _nan_if_empty(dr**2, np.mean)
    return out


def interval_label(hi_ms: float, lo_ms: float) -> str:
    return f"{hi_ms:g}-{lo_ms:g}ms"


def by_interval(
    tau_true: np.ndarray,
    intervals_ms: Sequence[tuple[float, float]],
    metric_fn,
) -> list[dict]:
    """``metric_fn(mask)`` for each τ interval (hi, lo] in ms: one row of the paper's tables."""
    t_ms = np.asarray(tau_true, np.float64) * 1000.0
    rows = []
    for hi, lo in intervals_ms:
        mask = (t_ms > lo) & (t_ms <= hi)
        rows.append({"interval": interval_label(hi, lo), "hi_ms": hi, "lo_ms": lo,
                     **metric_fn(mask)})
    return rows


def intervals_for(profile_name: str, tau_max_s: float | None = None) -> tuple:
    """The paper's τ intervals for a profile; other profiles get four equal ones up to τ_max."""
    if profile_name in TTC_INTERVALS_MS:
        return TTC_INTERVALS_MS[profile_name]
    top = 1000.0 * (tau_max_s or 0.04)
    step = top / 4
    return tuple((top - i * step, top - (i + 1) * step) for i in range(4))


def windows_for(profile_name: str, intervals: Sequence[tuple[float, float]]) -> tuple:
    if profile_name in SMOOTH_WINDOWS_MS:
        return SMOOTH_WINDOWS_MS[profile_name]
    return tuple(lo for _, lo in intervals if lo > 0)


# The paper's test-set figures (§IV; docs/design.md §1), in the units of the metrics above.
PAPER: dict[str, dict[str, float]] = {
    "ball": {"ttc_median_pct": 10.23, "theta_err_deg": 16.56, "r_err_mm": 10.99},
    "dart": {"ttc_median_pct": 25.03, "theta_err_deg": 24.73, "r_err_mm": 18.4},
}
# Ablations on the dart (§IV-C): error ratios of (variant / full model).
PAPER_ABLATION_RATIOS: dict[str, dict[str, float]] = {
    "no_filterbank": {"r_err_mm": 2.0, "theta_err_deg": 3.0, "ttc_median_pct": 1.68},
    "no_augmentation": {"r_err_mm": 2.74, "theta_err_deg": 5.1, "ttc_median_pct": 30.0},
}
# The Bayesian filter's reduction between the shortest and longest window (dart).
PAPER_SMOOTHER_REDUCTION = {"theta_err_deg": 0.30, "r_err_mm": 0.51}


def paper_targets(profile_name: str) -> dict[str, float]:
    """The paper's figures for a profile; the dart's for any other (the harder object)."""
    return PAPER.get(profile_name, PAPER["dart"])
