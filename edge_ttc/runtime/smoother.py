"""Bayesian smoothing of the network's impact-point softmaxes (paper §IV, "Bayesian Filter").

Each readout the network gives p(R | frame) and p(θ | frame). The smoother treats them as
likelihoods and uses the previous posterior as the prior of the next update:

    prior_t     = (1 − ε) · posterior_{t−1} + ε · uniform      (forgetting / transition term)
    posterior_t ∝ prior_t · p_t ** β

ε keeps the filter able to move when the object's course changes (and bounds how sure it can
become); β < 1 tempers a network whose successive outputs are correlated, not independent.
A floor on the likelihood keeps one overconfident zero from vetoing a bin for good.

One numba kernel does the update for the streaming class (runtime) and the offline function
(evaluation), so both give identical numbers.
"""

from __future__ import annotations

import numba as nb
import numpy as np

# The settings are a profile section ([smoother]); defined with the other sections.
from edge_ttc.profiles import SmootherConfig

__all__ = ["BayesSmoother", "SmootherConfig", "bayes_update", "reachable_confidence",
           "smooth_sequence"]


@nb.njit(cache=True, nogil=True)
def bayes_update(posterior, likelihood, forgetting, power, floor):
    """One update, in place on ``posterior`` (float64, sums to 1). Returns its max."""
    n = posterior.shape[0]
    u = 1.0 / n
    total = 0.0
    for i in range(n):
        prior = (1.0 - forgetting) * posterior[i] + forgetting * u
        like = max(np.float64(likelihood[i]), floor)
        v = prior * like**power
        posterior[i] = v
        total += v
    best = 0.0
    if total > 0.0 and np.isfinite(total):
        for i in range(n):
            posterior[i] /= total
            best = max(best, posterior[i])
    else:  # a NaN or all-zero input: start over rather than carry garbage
        for i in range(n):
            posterior[i] = u
        best = u
    return best


def reachable_confidence(config: SmootherConfig, n_bins: int, updates: int = 400) -> float:
    """The largest posterior the smoother can reach over ``n_bins``: its fixed point under a
    network certain of one bin (every other bin at the floor). ε and β bound it whatever the
    network says (ε 0.75, β 0.1 and a 1e-4 floor stop 12 θ bins at 0.27), so an alert policy
    asking for more than this can never fire."""
    post = np.full(n_bins, 1.0 / n_bins)
    sure = np.zeros(n_bins, np.float32)
    sure[0] = 1.0
    best = post[0]
    for _ in range(updates):
        best = bayes_update(post, sure, config.forgetting, config.likelihood_power, config.floor)
    return float(best)


class BayesSmoother:
    """Streaming smoother for the R and θ posteriors; preallocated, no allocation per update."""

    def __init__(self, n_r: int = 4, n_theta: int = 12, config: SmootherConfig | None = None):
        self.config = config or SmootherConfig()
        self.post_r = np.full(n_r, 1.0 / n_r)
        self.post_theta = np.full(n_theta, 1.0 / n_theta)
        self.updates = 0
        self.resets = 0

    def reset(self) -> None:
        """Forget everything (the object was lost, or a new throw begins)."""
        self.post_r.fill(1.0 / self.post_r.size)
        self.post_theta.fill(1.0 / self.post_theta.size)
        if self.updates:
            self.resets += 1
        self.updates = 0

    def update(self, p_r: np.ndarray, p_theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        bayes_update(self.post_r, p_r, c.forgetting, c.likelihood_power, c.floor)
        bayes_update(self.post_theta, p_theta, c.forgetting, c.likelihood_power, c.floor)
        self.updates += 1
        return self.post_r, self.post_theta

    def state(self) -> dict:
        return {
            "updates": self.updates,
            "resets": self.resets,
            "posterior_r": self.post_r.round(6).tolist(),
            "posterior_theta": self.post_theta.round(6).tolist(),
        }


def smooth_sequence(
    p_r: np.ndarray,
    p_theta: np.ndarray,
    config: SmootherConfig | None = None,
    resets: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Posteriors after each of N readouts (offline form of ``BayesSmoother``).

    ``resets[k]`` true resets the smoother before readout k (e.g. at a new recording).
    """
    p_r = np.asarray(p_r, dtype=np.float64)
    p_theta = np.asarray(p_theta, dtype=np.float64)
    smoother = BayesSmoother(p_r.shape[1], p_theta.shape[1], config)
    out_r = np.empty_like(p_r)
    out_t = np.empty_like(p_theta)
    for k in range(p_r.shape[0]):
        if resets is not None and resets[k]:
            smoother.reset()
        r, t = smoother.update(p_r[k], p_theta[k])
        out_r[k] = r
        out_t[k] = t
    return out_r, out_t
