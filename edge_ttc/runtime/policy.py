"""From smoothed posteriors to ALERT frames: object presence, episodes, rate limit, flags.

Two small state machines, one per thread of the loop:

- ``Presence`` (ingest thread, every boundary, shed or not): is the object in view? A window
  holds the object when its in-crop event count exceeds the background level by
  ``min_events`` and ``noise_sigmas`` Poisson deviations. The level is a running mean with
  time constant ``background_tau_s`` (ten times slower while the object is present, so a long
  ball flight does not teach it the ball) that follows a drop beyond that margin at once.
  After ``lost_after`` windows without the object it is *lost*; each new acquisition gets a
  new track number.
- ``AlertPolicy`` (inference thread, every processed readout): while the object is present
  the smoother is updated with the network's softmaxes; when it is lost (or a new track
  begins) the smoother resets. An episode starts at τ <= ``tau_on_s`` with both confidences
  (the posterior mass of the R bin and of the θ bin it sends, read by ``edge_ttc.decision``)
  >= ``min_confidence``, ends at τ > ``tau_off_s`` or a confidence below
  ``min_confidence - confidence_hysteresis`` (no frame), or when the object
  is lost (one last ALERT flagged OBJECT_LOST). Inside an episode ALERTs go out at most
  ``max_rate_hz`` (on the sensor clock), flagged IMMINENT below ``tau_imminent_s`` and DEGRADED
  while the loop sheds or misses deadlines.
"""

from __future__ import annotations

import math

import numpy as np

from edge_ttc.bins import R_EDGES_M, THETA_EDGES_DEG, bin_centres_r, bin_centres_theta
from edge_ttc.decision import decide_one, r_cost, theta_cost
from edge_ttc.profiles import AlertConfig
from firmware_bridge.protocol import AlertFlags

IMMINENT = int(AlertFlags.IMMINENT)
OBJECT_LOST = int(AlertFlags.OBJECT_LOST)
DEGRADED = int(AlertFlags.DEGRADED)
NO_ALERT = -1


class Presence:
    """Object presence from in-crop event counts per readout window (see module doc)."""

    def __init__(self, cfg: AlertConfig, period_us: int):
        self.cfg = cfg
        self.rise = min(1.0, period_us * 1e-6 / cfg.background_tau_s)
        self.level = -1.0
        self.present = False
        self.misses = 0
        self.track = 0
        self.acquisitions = 0
        self.losses = 0

    def update(self, n_events: int) -> bool:
        cfg, n = self.cfg, float(n_events)
        if self.level < 0:
            self.level = n
        margin = max(cfg.min_events, cfg.noise_sigmas * math.sqrt(self.level))
        now = n >= self.level + margin and n >= cfg.min_events
        if n < self.level - margin:  # the background really dropped (not noise): follow it
            self.level = n
        else:
            self.level += (self.rise * 0.1 if now else self.rise) * (n - self.level)
        if now:
            self.misses = 0
            if not self.present:
                self.present = True
                self.track += 1
                self.acquisitions += 1
        elif self.present:
            self.misses += 1
            if self.misses >= cfg.lost_after:
                self.present = False
                self.losses += 1
        return self.present

    def reset(self) -> None:
        """Forget the background level and the object (a time discontinuity): the next
        readout starts a new estimate, and the policy, seeing no object, resets the smoother."""
        self.level = -1.0
        self.misses = 0
        if self.present:
            self.present = False
            self.losses += 1

    def state(self) -> dict:
        return {"present": self.present, "background_level": round(self.level, 1),
                "track": self.track, "acquisitions": self.acquisitions, "losses": self.losses}


def impact_table_mm() -> np.ndarray:
    """(4, 12, 2): the (x, y) in mm of each (R bin, θ bin) centre, the ALERT's impact point."""
    r = bin_centres_r(R_EDGES_M) * 1000.0
    th = np.radians(bin_centres_theta(THETA_EDGES_DEG))
    return np.stack([np.outer(r, np.cos(th)), np.outer(r, np.sin(th))], axis=-1)


class AlertPolicy:
    """Episode logic on top of a ``BayesSmoother``; ``step()`` says whether to send an ALERT.

    After a step that returns flags (>= 0), ``tau_s``, ``r_bin``, ``theta_bin``, ``r_conf``,
    ``theta_conf``, ``x_mm``, ``y_mm`` describe the alert.
    """

    def __init__(self, cfg: AlertConfig, smoother):
        self.cfg = cfg
        self.smoother = smoother
        self.min_gap_us = 1e6 / cfg.max_rate_hz
        self.xy = impact_table_mm()
        # The bins go out as evaluation reads them (edge_ttc.decision), with their posterior
        # mass as the confidence.
        self.min_risk = smoother.config.decision == "min_risk"
        self.r_cost, self.theta_cost = r_cost(R_EDGES_M), theta_cost(THETA_EDGES_DEG)
        self.active = False
        self.track = 0
        self.last_alert_us = -(1 << 62)
        self.tau_s = math.nan  # what the alert says: the fused τ when the smoother fuses it
        self.tau_raw_s = math.nan  # the network's own at the same readout
        self.r_bin = self.theta_bin = 0
        self.r_conf = self.theta_conf = 0.0
        self.x_mm = self.y_mm = 0.0
        self.episodes = 0
        self.alerts = 0
        self.lost_alerts = 0

    def step(self, t_us: int, tau_s: float, p_r, p_theta, present: bool, track: int,
             degraded: bool) -> int:
        sm = self.smoother
        if not present or track != self.track:
            self.track = track
            if sm.updates:
                sm.reset()
            if self.active:
                self.active = False
                if not present:
                    self.lost_alerts += 1
                    return self._emit(t_us, OBJECT_LOST | (DEGRADED if degraded else 0))
            if not present:
                return NO_ALERT
        post_r, post_t = sm.update(p_r, p_theta)
        r, cr = decide_one(post_r, self.r_cost, self.min_risk)
        th, ct = decide_one(post_t, self.theta_cost, self.min_risk)
        self.tau_raw_s = float(tau_s)
        self.tau_s, self.r_bin, self.theta_bin = sm.update_tau(tau_s, t_us), int(r), int(th)
        self.r_conf, self.theta_conf = float(cr), float(ct)
        conf = min(self.r_conf, self.theta_conf)
        cfg = self.cfg
        if not self.active:
            if self.tau_s <= cfg.tau_on_s and conf >= cfg.min_confidence:
                self.active = True
                self.episodes += 1
        elif self.tau_s > cfg.tau_off_s or conf < cfg.min_confidence - cfg.confidence_hysteresis:
            self.active = False
        if not self.active or t_us - self.last_alert_us < self.min_gap_us:
            return NO_ALERT
        flags = IMMINENT if self.tau_s <= cfg.tau_imminent_s else 0
        return self._emit(t_us, flags | (DEGRADED if degraded else 0))

    def _emit(self, t_us: int, flags: int) -> int:
        self.last_alert_us = t_us
        self.x_mm = float(self.xy[self.r_bin, self.theta_bin, 0])
        self.y_mm = float(self.xy[self.r_bin, self.theta_bin, 1])
        self.alerts += 1
        return flags

    def state(self) -> dict:
        return {"active": self.active, "episodes": self.episodes, "alerts": self.alerts,
                "lost_alerts": self.lost_alerts}


class AlertLog:
    """Preallocated columns of the ALERTs sent, for ``--alerts`` JSON lines (a ring)."""

    FIELDS = (("step", np.int64), ("t_us", np.int64), ("wall_ns", np.int64),
              ("tau_s", np.float64), ("tau_raw_s", np.float64), ("tau_100us", np.int64),
              ("r_bin", np.int64),
              ("theta_bin", np.int64), ("r_conf", np.float64), ("theta_conf", np.float64),
              ("impact_x_mm", np.float64), ("impact_y_mm", np.float64), ("flags", np.int64))

    def __init__(self, capacity: int = 1 << 16):
        self.capacity = capacity
        self.cols = {name: np.zeros(capacity, dt) for name, dt in self.FIELDS}
        self.n = 0  # alerts logged (monotonic); rows [n - capacity, n) are kept

    def add(self, step: int, t_us: int, wall_ns: int, p: AlertPolicy, tau_100us: int,
            flags: int) -> None:
        i = self.n % self.capacity
        c = self.cols
        c["step"][i] = step
        c["t_us"][i] = t_us
        c["wall_ns"][i] = wall_ns
        c["tau_s"][i] = p.tau_s
        c["tau_raw_s"][i] = p.tau_raw_s
        c["tau_100us"][i] = tau_100us
        c["r_bin"][i] = p.r_bin
        c["theta_bin"][i] = p.theta_bin
        c["r_conf"][i] = p.r_conf
        c["theta_conf"][i] = p.theta_conf
        c["impact_x_mm"][i] = p.x_mm
        c["impact_y_mm"][i] = p.y_mm
        c["flags"][i] = flags
        self.n += 1

    def records(self, start: int, stop: int) -> list[dict]:
        """Rows [start, stop) as dicts (outside the loop: the JSON-lines writer)."""
        out = []
        for k in range(max(start, stop - self.capacity), stop):
            i = k % self.capacity
            rec = {name: self.cols[name][i].item() for name, _ in self.FIELDS}
            rec.pop("wall_ns")
            rec["tau_s"] = round(rec["tau_s"], 6)
            rec["tau_raw_s"] = round(rec["tau_raw_s"], 6)
            rec["r_conf"] = round(rec["r_conf"], 4)
            rec["theta_conf"] = round(rec["theta_conf"], 4)
            rec["impact_x_mm"] = round(rec["impact_x_mm"], 1)
            rec["impact_y_mm"] = round(rec["impact_y_mm"], 1)
            rec["flag_names"] = AlertFlags(rec["flags"] & 7).name or ""
            out.append(rec)
        return out
