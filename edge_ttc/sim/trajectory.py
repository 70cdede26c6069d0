"""Physics of the two scenes: gravity and quadratic air drag, integrated by RK4.

Flights are built backwards from the impact state, so the impact point and time are exact by
construction (the state at ``t_impact_us`` is (X, Y, 0)), the way motion capture would measure
them. The sampled ranges (start height/distance, speed, flight time) are then checked on the
integrated trajectory and a sample that misses them is drawn again.

Ball: the camera looks up, gravity is -Z (tilted by ``scene.tilt_deg`` when the camera is not
square to the throw, as for the dart). The tracked flight starts at Z = h with the ball
already falling; before that (the pre-roll) the physics is continued backwards up to the
release point (the apex, where the ball is at rest in the hand) and held there.
Dart: the camera looks horizontally, gravity is +Y (image down). The dart exists from the
muzzle exit (the tracked start) on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from edge_ttc.bins import R_EDGES_M
from edge_ttc.errors import ConfigError
from edge_ttc.sim.config import BallConfig, DartConfig, SceneConfig

MAX_TRIES = 2000
POST_IMPACT_US = 1000.0


@nb.njit(cache=True)
def rk4(p0, v0, dt_s, n_steps, k_drag, g, z_stop=np.inf):
    """RK4 steps of dx/dt = v, dv/dt = g - k|v|v from (p0, v0); dt may be < 0.

    Stops after ``n_steps`` or at the first state with Z >= ``z_stop``; returns the states
    computed (scalar arithmetic: no temporaries in the inner loop).
    """
    pos = np.empty((n_steps + 1, 3))
    vel = np.empty((n_steps + 1, 3))
    pos[0] = p0
    vel[0] = v0
    gx, gy, gz = g[0], g[1], g[2]
    h = dt_s
    n = n_steps
    for i in range(n_steps):
        px, py, pz = pos[i, 0], pos[i, 1], pos[i, 2]
        vx, vy, vz = vel[i, 0], vel[i, 1], vel[i, 2]
        s = k_drag * math.sqrt(vx * vx + vy * vy + vz * vz)
        ax1, ay1, az1 = gx - s * vx, gy - s * vy, gz - s * vz
        vx2, vy2, vz2 = vx + 0.5 * h * ax1, vy + 0.5 * h * ay1, vz + 0.5 * h * az1
        s = k_drag * math.sqrt(vx2 * vx2 + vy2 * vy2 + vz2 * vz2)
        ax2, ay2, az2 = gx - s * vx2, gy - s * vy2, gz - s * vz2
        vx3, vy3, vz3 = vx + 0.5 * h * ax2, vy + 0.5 * h * ay2, vz + 0.5 * h * az2
        s = k_drag * math.sqrt(vx3 * vx3 + vy3 * vy3 + vz3 * vz3)
        ax3, ay3, az3 = gx - s * vx3, gy - s * vy3, gz - s * vz3
        vx4, vy4, vz4 = vx + h * ax3, vy + h * ay3, vz + h * az3
        s = k_drag * math.sqrt(vx4 * vx4 + vy4 * vy4 + vz4 * vz4)
        ax4, ay4, az4 = gx - s * vx4, gy - s * vy4, gz - s * vz4
        c = h / 6.0
        pos[i + 1, 0] = px + c * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4)
        pos[i + 1, 1] = py + c * (vy + 2.0 * vy2 + 2.0 * vy3 + vy4)
        pos[i + 1, 2] = pz + c * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4)
        vel[i + 1, 0] = vx + c * (ax1 + 2.0 * ax2 + 2.0 * ax3 + ax4)
        vel[i + 1, 1] = vy + c * (ay1 + 2.0 * ay2 + 2.0 * ay3 + ay4)
        vel[i + 1, 2] = vz + c * (az1 + 2.0 * az2 + 2.0 * az3 + az4)
        if pos[i + 1, 2] >= z_stop:
            n = i + 1
            break
    return pos[: n + 1], vel[: n + 1]


@dataclass(frozen=True)
class Trajectory:
    """Object centre on a uniform time grid (µs, sensor time), with velocities.

    Between grid points positions are cubic Hermite interpolants (exact to far below a
    micrometre at a 10 µs grid); before the grid the object is held at the first point.
    """

    t_us: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    t_start_us: float  # tracked flight starts (ball at its start height, dart at the muzzle)
    t_impact_us: float  # Z = 0
    t_appear_us: float  # the object exists (is rendered) from here on

    def state(self, t_us) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity (m, m/s) at times ``t_us`` (any shape -> (..., 3))."""
        t = np.asarray(t_us, dtype=np.float64)
        h = self.t_us[1] - self.t_us[0]
        tc = np.clip(t, self.t_us[0], self.t_us[-1])
        i = np.clip(((tc - self.t_us[0]) / h).astype(np.int64), 0, self.t_us.size - 2)
        s = ((tc - self.t_us[i]) / h)[..., None]
        p0, p1 = self.pos[i], self.pos[i + 1]
        hs = h * 1e-6
        m0, m1 = self.vel[i] * hs, self.vel[i + 1] * hs
        s2, s3 = s * s, s * s * s
        pos = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 \
            + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
        vel = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0
               + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1) / hs
        # Before the grid the object is held where the grid starts (the ball at rest at its
        # release, the dart not yet out): keep that first velocity, so a dart keeps its heading.
        held = (t < self.t_us[0])[..., None]
        vel = np.where(held, self.vel[0], vel)
        return pos, vel

    def speed_range(self) -> tuple[float, float]:
        """Min and max speed over the tracked flight (start to impact)."""
        sel = (self.t_us >= self.t_start_us - 1e-6) & (self.t_us <= self.t_impact_us + 1e-6)
        s = np.linalg.norm(self.vel[sel], axis=1)
        return float(s.min()), float(s.max())

    def samples(self, rate_hz: float, t_end_us: float | None = None):
        """Motion-capture style samples (t_us integer, (n, 3) metres) at ``rate_hz``.

        From the object's appearance to the first sample past the impact, so the Z = 0
        crossing can be interpolated from the file alone.
        """
        step = 1e6 / rate_hz
        first = math.ceil(self.t_appear_us / step)
        last = math.floor(self.t_impact_us / step) + 1
        if t_end_us is not None:
            last = max(last, math.floor(t_end_us / step))
        t = np.arange(first, last + 1, dtype=np.float64) * step
        pos, _ = self.state(t)
        return np.rint(t).astype(np.int64), pos


def drag_constant(diameter_m: float, mass_kg: float, cd: float, rho_air: float) -> float:
    """k in a = -k|v|v for a body of this frontal diameter."""
    area = math.pi * diameter_m * diameter_m / 4.0
    return 0.5 * rho_air * cd * area / mass_kg


def sample_impact(rng: np.random.Generator, r_max_m: float, edges=R_EDGES_M):
    """An impact point: R bin drawn uniformly, R uniform inside it, θ uniform in [0, 360)."""
    lows = [lo for lo in edges[:-1] if lo < r_max_m]
    b = int(rng.integers(0, len(lows)))
    hi = min(edges[b + 1], r_max_m)
    r = rng.uniform(lows[b], hi)
    theta = rng.uniform(0.0, 2.0 * math.pi)
    return r * math.cos(theta), r * math.sin(theta)


def _disc(rng: np.random.Generator, radius: float) -> tuple[float, float]:
    r = radius * math.sqrt(rng.random())
    a = rng.uniform(0.0, 2.0 * math.pi)
    return r * math.cos(a), r * math.sin(a)


def _backward(p_imp, v_imp, z_start, dt_us, t_max_s, k, g):
    """Integrate back from impact until Z >= z_start; (pos, vel) from impact back, or None."""
    n = math.ceil(t_max_s * 1e6 / dt_us) + 2
    pos, vel = rk4(np.asarray(p_imp, float), np.asarray(v_imp, float), -dt_us * 1e-6, n, k, g,
                   float(z_start))
    above = np.nonzero(pos[:, 2] >= z_start)[0]
    if above.size == 0:
        return None
    m = int(above[0])
    return pos[: m + 1], vel[: m + 1]


def _assemble(pos_b, vel_b, t_start_us, dt_us, k, g, pre_b=None) -> Trajectory:
    """Grid in forward time from backward arrays, continued 1 ms through the camera plane so
    that samples on both sides of the crossing exist at any sample rate >= 1 kHz."""
    m = pos_b.shape[0] - 1
    if pre_b is not None:
        pos_b = np.concatenate([pos_b, pre_b[0][1:]])
        vel_b = np.concatenate([vel_b, pre_b[1][1:]])
    fwd_p, fwd_v = rk4(pos_b[0], vel_b[0], dt_us * 1e-6, math.ceil(POST_IMPACT_US / dt_us), k, g)
    pos = np.concatenate([pos_b[::-1], fwd_p[1:]])
    vel = np.concatenate([vel_b[::-1], fwd_v[1:]])
    i_impact = pos_b.shape[0] - 1
    i_start = i_impact - m
    t = t_start_us + (np.arange(pos.shape[0]) - i_start) * dt_us
    # Start and impact are grid points exactly, so state() returns them without rounding.
    t_impact = float(t[i_impact])
    t_start_us = float(t[i_start])
    return Trajectory(t, pos, vel, t_start_us, t_impact, 0.0)


def gravity(axis: tuple[float, float, float], scene: SceneConfig) -> np.ndarray:
    """Gravity in the camera frame: along ``axis`` (the scene's own, unit), tilted by
    ``scene.tilt_deg`` about the image-plane direction at ``scene.tilt_axis_deg`` from +X."""
    g = scene.gravity * np.asarray(axis, dtype=np.float64)
    if scene.tilt_deg == 0.0:
        return g
    a = math.radians(scene.tilt_axis_deg)
    k = np.array([math.cos(a), math.sin(a), 0.0])
    phi = math.radians(scene.tilt_deg)
    # Rodrigues' rotation of g about the unit axis k
    return (g * math.cos(phi) + np.cross(k, g) * math.sin(phi)
            + k * float(k @ g) * (1.0 - math.cos(phi)))


def ball_flight(rng, ball: BallConfig, scene: SceneConfig, t_start_us: float) -> Trajectory:
    g = gravity((0.0, 0.0, -1.0), scene)
    k = drag_constant(ball.diameter_m, ball.mass_kg, ball.drag_coefficient, scene.air_density)
    dt = scene.integration_dt_us
    for _ in range(MAX_TRIES):
        x, y = sample_impact(rng, scene.r_max_m)
        flight = rng.uniform(ball.flight_min_s, ball.flight_max_s)
        h = rng.uniform(ball.height_min_m, ball.height_max_m)
        if h / flight - 0.5 * scene.gravity * flight < 0:
            continue  # would need the ball tossed upwards
        vz = -(h / flight + 0.5 * scene.gravity * flight)
        vx, vy = _disc(rng, ball.lateral_speed_max_mps)
        v_imp = np.array([vx, vy, vz])
        if not ball.speed_min_mps <= np.linalg.norm(v_imp) <= ball.speed_max_mps:
            continue
        back = _backward([x, y, 0.0], v_imp, h, dt, ball.flight_max_s * 1.5, k, g)
        if back is None:
            continue
        pos_b, vel_b = back
        duration = (pos_b.shape[0] - 1) * dt * 1e-6
        if not ball.flight_min_s <= duration <= ball.flight_max_s:
            continue
        if pos_b[-1, 2] > ball.height_max_m:
            continue
        pre = _ball_preroll(pos_b[-1], vel_b[-1], t_start_us, dt, k, g)
        traj = _assemble(pos_b, vel_b, t_start_us, dt, k, g, pre)
        return traj
    raise ConfigError("ball: no trajectory satisfies the height, speed and flight ranges")


def _ball_preroll(p0, v0, t_start_us, dt_us, k, g):
    """Continue backwards through the pre-roll, stopping at the apex (the release)."""
    n = math.ceil(t_start_us / dt_us)
    if n <= 0:
        return None
    pos, vel = rk4(p0, v0, -dt_us * 1e-6, n, k, g)
    rising = np.nonzero(vel[:, 2] >= 0.0)[0]
    if rising.size:
        m = int(rising[0])
        pos, vel = pos[: m + 1], vel[: m + 1]
        vel[-1] = 0.0  # at rest in the hand at release
    return pos, vel


def dart_flight(rng, dart: DartConfig, scene: SceneConfig, t_start_us: float) -> Trajectory:
    g = gravity((0.0, 1.0, 0.0), scene)
    k = drag_constant(dart.diameter_m, dart.mass_kg, dart.drag_coefficient, scene.air_density)
    dt = scene.integration_dt_us
    for _ in range(MAX_TRIES):
        x, y = sample_impact(rng, scene.r_max_m)
        z0 = rng.uniform(dart.distance_min_m, dart.distance_max_m)
        speed = rng.uniform(dart.speed_min_mps, dart.speed_max_mps)
        x0, y0 = _disc(rng, dart.start_spread_m)
        d = np.array([x - x0, y - y0, -z0])
        v_imp = speed * d / np.linalg.norm(d)
        back = _backward([x, y, 0.0], v_imp, z0, dt, dart.flight_max_s * 1.5, k, g)
        if back is None:
            continue
        pos_b, vel_b = back
        duration = (pos_b.shape[0] - 1) * dt * 1e-6
        if not dart.flight_min_s <= duration <= dart.flight_max_s:
            continue
        if pos_b[-1, 2] > dart.distance_max_m:
            continue
        s = np.linalg.norm(vel_b, axis=1)
        if s.min() < dart.speed_min_mps or s.max() > dart.speed_max_mps:
            continue
        traj = _assemble(pos_b, vel_b, t_start_us, dt, k, g)
        return Trajectory(traj.t_us, traj.pos, traj.vel, traj.t_start_us, traj.t_impact_us,
                          t_start_us)
    raise ConfigError("dart: no trajectory satisfies the distance, speed and flight ranges")


def impact_crossing(t_us, z_m) -> float:
    """Time where sampled Z crosses 0 going down (linear interpolation), NaN if it never does."""
    t = np.asarray(t_us, dtype=np.float64)
    z = np.asarray(z_m, dtype=np.float64)
    idx = np.nonzero((z[:-1] > 0) & (z[1:] <= 0))[0]
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    return float(t[i] + (t[i + 1] - t[i]) * z[i] / (z[i] - z[i + 1]))
