"""The polar impact grid of docs/design.md §1: θ in 12 bins of 30°, R in 4 bins.

θ = atan2(Y, X) in [0°, 360°), 0° along camera +X, counter-clockwise towards +Y (in image terms
+Y points down, so on a displayed image θ turns clockwise). R = hypot(X, Y).
R edges are {0, 60, 91, 121, ∞} mm (the paper's bins). Edges are parameters so that a profile
can carry its own; the defaults are the paper's.

Every function is vectorised (scalars in, numpy scalars out; arrays in, int arrays out) and never
mutates its input.
"""

from __future__ import annotations

import numpy as np

from edge_ttc.errors import ConfigError

R_EDGES_M: tuple[float, ...] = (0.0, 0.060, 0.091, 0.121, float("inf"))
"""R bin edges in metres: bin i is [edges[i], edges[i+1])."""

THETA_EDGES_DEG: tuple[float, ...] = tuple(float(30 * i) for i in range(13))
"""θ bin edges in degrees, 0..360 in 30° steps: bin j is [edges[j], edges[j+1])."""

DECISIONS: tuple[str, ...] = ("min_risk", "argmax")
"""How a bin is read from a distribution over the grid (``edge_ttc.decision``): ``min_risk``, the
bin of least expected metric cost, or ``argmax``, the most probable bin."""

N_R_BINS = len(R_EDGES_M) - 1
N_THETA_BINS = len(THETA_EDGES_DEG) - 1


def _checked_edges(edges, name: str) -> np.ndarray:
    e = np.asarray(edges, dtype=np.float64)
    if e.ndim != 1 or e.size < 2 or not np.all(np.diff(e) > 0):
        raise ConfigError(f"{name} must be a strictly increasing list of >= 2 edges, got {edges!r}")
    return e


def r_bin(r_m, edges_m=R_EDGES_M):
    """Index of the R bin holding ``r_m`` (metres). Values outside the edges raise ConfigError."""
    e = _checked_edges(edges_m, "R edges")
    r = np.asarray(r_m, dtype=np.float64)
    if np.any(~np.isfinite(r) & ~np.isposinf(r)) or np.any(r < e[0]) or np.any(r >= e[-1]):
        raise ConfigError(f"R value outside the bin edges {e.tolist()}: {r_m!r}")
    return np.searchsorted(e, r, side="right") - 1


def theta_deg(x_m, y_m):
    """θ = atan2(Y, X) in degrees, wrapped to [0, 360)."""
    th = np.degrees(np.arctan2(np.asarray(y_m, dtype=np.float64), np.asarray(x_m, np.float64)))
    th = np.mod(th, 360.0)
    # mod can return exactly 360.0 for tiny negative angles (rounding): fold it back to 0.
    return np.where(th >= 360.0, 0.0, th)


def theta_bin(theta, edges_deg=THETA_EDGES_DEG):
    """Index of the θ bin holding ``theta`` (degrees; wrapped into [edges[0], edges[0] + 360))."""
    e = _checked_edges(edges_deg, "theta edges")
    if not np.isclose(e[-1] - e[0], 360.0):
        raise ConfigError(f"theta edges must span exactly 360 degrees, got {e.tolist()}")
    th = np.asarray(theta, dtype=np.float64)
    if np.any(~np.isfinite(th)):
        raise ConfigError(f"theta must be finite, got {theta!r}")
    wrapped = e[0] + np.mod(th - e[0], 360.0)
    wrapped = np.where(wrapped >= e[-1], e[0], wrapped)
    return np.clip(np.searchsorted(e, wrapped, side="right") - 1, 0, e.size - 2)


def polar(x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
    """(R in metres, θ in degrees) of an impact point (X, Y) on the camera plane."""
    return np.hypot(x_m, y_m), theta_deg(x_m, y_m)


def bin_centres_r(edges_m=R_EDGES_M, last_width_m: float | None = None) -> np.ndarray:
    """A representative R per bin (mid-point; the open last bin gets edge + last_width/2)."""
    e = _checked_edges(edges_m, "R edges")
    width = last_width_m if last_width_m is not None else e[-2] - e[-3]
    hi = np.where(np.isinf(e[1:]), e[-2] + width, e[1:])
    return 0.5 * (e[:-1] + hi)


def bin_centres_theta(edges_deg=THETA_EDGES_DEG) -> np.ndarray:
    """The mid-angle of each θ bin, degrees."""
    e = _checked_edges(edges_deg, "theta edges")
    return 0.5 * (e[:-1] + e[1:])
