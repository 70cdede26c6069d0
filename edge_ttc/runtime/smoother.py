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

__all__ = ["BayesSmoother", "SmootherConfig", "bayes_update", "fuse_tau", "reachable_confidence",
           "smooth_sequence", "tau_update"]

# tau_update's state: track τ (s), its variance (s²), consecutive outliers, time of the last
# update (µs; NaN: no track)
TAU, VAR, REJECTS, LAST_US = 0, 1, 2, 3
MAX_REJECTS = 3  # this many outliers in a row: the track is wrong, start a new one


@nb.njit(cache=True, nogil=True)
def tau_update(state, tau_s, t_us, rel_std, process, gate, floor_s):
    """One readout's τ into the track, in place on ``state`` (float64[4]). Returns the
    track's τ now (never below 0).

    A 1-D Kalman filter whose dynamic is exact: between readouts the true τ falls by the
    time elapsed. The measurement std is ``rel_std`` × τ (the network's error is relative; τ
    is the track's prediction, not the measurement, whose own size would weigh low readings
    up), the track drifts by ``process`` s/√s, and a measurement more than ``gate`` std away
    is an outlier, skipped unless ``MAX_REJECTS`` come in a row (then the track restarts).
    """
    if not np.isfinite(tau_s):
        return max(state[TAU], 0.0)
    if not np.isfinite(state[LAST_US]):
        sigma = rel_std * max(tau_s, floor_s)
        state[TAU], state[VAR], state[REJECTS], state[LAST_US] = tau_s, sigma * sigma, 0.0, t_us
        return max(tau_s, 0.0)
    dt = max(t_us - state[LAST_US], 0.0) * 1e-6
    state[TAU] -= dt
    state[VAR] += process * process * dt
    state[LAST_US] = t_us
    sigma = rel_std * max(state[TAU], floor_s)
    innov = tau_s - state[TAU]
    s = state[VAR] + sigma * sigma
    if innov * innov > gate * gate * s:
        state[REJECTS] += 1.0
        if state[REJECTS] >= MAX_REJECTS:
            fresh = rel_std * max(tau_s, floor_s)
            state[TAU], state[VAR], state[REJECTS] = tau_s, fresh * fresh, 0.0
        return max(state[TAU], 0.0)
    k = state[VAR] / s
    state[TAU] += k * innov
    state[VAR] *= 1.0 - k
    state[REJECTS] = 0.0
    return max(state[TAU], 0.0)


def new_tau_state() -> np.ndarray:
    return np.array([np.nan, np.nan, 0.0, np.nan])


def fuse_tau(tau_hat: np.ndarray, t_us: np.ndarray, config: SmootherConfig,
             resets: np.ndarray | None = None) -> np.ndarray:
    """The fused τ after each of N readouts (offline form of ``BayesSmoother.update_tau``)."""
    out = np.empty(len(tau_hat))
    state = new_tau_state()
    c = config
    for k in range(out.size):
        if resets is not None and resets[k]:
            state = new_tau_state()
        out[k] = tau_update(state, float(tau_hat[k]), float(t_us[k]), c.tau_rel_std,
                            c.tau_process, c.tau_gate, c.tau_floor_s)
    return out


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
        self.tau_state = new_tau_state()

    def reset(self) -> None:
        """Forget everything (the object was lost, or a new throw begins)."""
        self.post_r.fill(1.0 / self.post_r.size)
        self.post_theta.fill(1.0 / self.post_theta.size)
        self.tau_state[:] = new_tau_state()
        if self.updates:
            self.resets += 1
        self.updates = 0

    def update(self, p_r: np.ndarray, p_theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        bayes_update(self.post_r, p_r, c.forgetting, c.likelihood_power, c.floor)
        bayes_update(self.post_theta, p_theta, c.forgetting, c.likelihood_power, c.floor)
        self.updates += 1
        return self.post_r, self.post_theta

    def update_tau(self, tau_s: float, t_us: int) -> float:
        """The network's τ at readout ``t_us`` into the τ track; the τ to act on: the
        track's with ``tau_filter = "kalman"``, else the readout's own."""
        c = self.config
        fused = tau_update(self.tau_state, tau_s, float(t_us), c.tau_rel_std, c.tau_process,
                           c.tau_gate, c.tau_floor_s)
        return fused if c.tau_filter == "kalman" else tau_s

    def state(self) -> dict:
        return {
            "tau_track_s": round(float(self.tau_state[TAU]), 6),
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
