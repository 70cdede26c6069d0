"""Reading one bin of the polar grid from a distribution over it: the decision rule.

The evaluation scores a bin by its cost against the true one (``edge_ttc.train.metrics``):
30° × circular bin distance for θ, and for R the distance between the bins' lower edges in mm.
Given p over the bins (a network softmax or the smoother's posterior), the bin that minimises
the expected cost, ``argmin_k Σ_j p_j · c(k, j)``, is the Bayes decision for that cost: a
circular median for θ, a weighted median of the lower edges for R (Berger, *Statistical
Decision Theory and Bayesian Analysis*, 1985, §4.4). The most probable bin (argmax) is the
Bayes decision for a 0/1 cost instead, which the metrics do not use; the two agree when p is
peaked and part when it is broad (a far object, an impact near the optical axis where every θ
is close), and there the median costs less: one bin off instead of a coin flip between
opposite sides.

``decide`` is vectorised for evaluation; ``decide_one`` is the runtime's allocation-free numba
kernel; both give the same bin (ties go to the lower index, as numpy's argmax and argmin).
"""

from __future__ import annotations

from collections.abc import Sequence

import numba as nb
import numpy as np

from edge_ttc.bins import DECISIONS, R_EDGES_M, THETA_EDGES_DEG
from edge_ttc.errors import ConfigError


def theta_cost(edges_deg: Sequence[float] = THETA_EDGES_DEG) -> np.ndarray:
    """(n, n) cost in degrees: bin width × circular bin distance (bins n-1 and 0 neighbour)."""
    n = len(edges_deg) - 1
    i = np.arange(n)
    d = np.abs(i[:, None] - i[None, :]) % n
    return np.minimum(d, n - d) * (360.0 / n)


def r_cost(edges_m: Sequence[float] = R_EDGES_M) -> np.ndarray:
    """(n, n) cost in mm: the distance between the bins' lower edges."""
    f = np.asarray(edges_m[:-1], np.float64) * 1000.0
    return np.abs(f[:, None] - f[None, :])


def check_decision(decision: str) -> str:
    if decision not in DECISIONS:
        raise ConfigError(f"decision must be one of {list(DECISIONS)}, got {decision!r}")
    return decision


def decide(p: np.ndarray, cost: np.ndarray, decision: str = "min_risk") -> np.ndarray:
    """The bin read from each row of ``p`` (shape (..., n)); int64, the shape of p[..., 0]."""
    p = np.asarray(p, np.float64)
    if check_decision(decision) == "argmax":
        return p.argmax(axis=-1).astype(np.int64)
    # cost is symmetric, so p @ cost is each bin's expected cost.
    return (p @ np.asarray(cost, np.float64)).argmin(axis=-1).astype(np.int64)


@nb.njit(cache=True, nogil=True)
def decide_one(p, cost, min_risk):
    """(bin, p[bin]) for one distribution ``p``: least expected ``cost`` if ``min_risk``,
    else the most probable bin. No allocation (the runtime calls it every readout)."""
    n = p.shape[0]
    best = 0
    if min_risk:
        lowest = np.inf
        for k in range(n):
            risk = 0.0
            for j in range(n):
                risk += p[j] * cost[k, j]
            if risk < lowest:
                best, lowest = k, risk
    else:
        for k in range(1, n):
            if p[k] > p[best]:
                best = k
    return best, p[best]
