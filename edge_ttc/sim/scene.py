"""One recording's scene: trajectory, object appearance, lighting and background parameters.

Sampling only (no rendering), so a batch of trajectories for physics tests is cheap. The four
random streams of a recording (scene, background texture, pixel initial state, noise) are
independent children of the recording seed: turning noise off or changing a threshold does not
move the object.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from edge_ttc.bins import polar, r_bin, theta_bin
from edge_ttc.sim.config import SimConfig
from edge_ttc.sim.trajectory import Trajectory, ball_flight, dart_flight

# Appended streams never move the earlier ones (SeedSequence children are numbered), so a
# recording without randomisation, distractor or sensor effects is what it was before them.
STREAMS = ("scene", "texture", "pixels", "noise", "randomise", "extras", "readout")


def recording_seed(set_seed: int, index: int) -> int:
    """The seed of recording ``index`` of a set: independent of worker count and order."""
    state = np.random.SeedSequence(entropy=int(set_seed), spawn_key=(int(index),))
    words = state.generate_state(2, dtype=np.uint32)
    return int((int(words[0]) << 31) ^ int(words[1]))


def streams(seed: int) -> dict[str, np.random.Generator]:
    children = np.random.SeedSequence(int(seed)).spawn(len(STREAMS))
    return {name: np.random.default_rng(c) for name, c in zip(STREAMS, children, strict=True)}


@dataclass(frozen=True)
class ObjectShape:
    kind: str
    diameter_m: float
    length_m: float  # 0 for the ball
    tip_length_m: float

    @property
    def radius_m(self) -> float:
        return 0.5 * self.diameter_m

    @property
    def half_axis_m(self) -> float:
        """Half the distance between the capsule's two sphere centres."""
        return max(0.5 * self.length_m - self.radius_m, 0.0)

    @property
    def tip_fraction(self) -> float:
        """Where, from the front sphere's centre (0) to the back one's (1), the tip ends."""
        if self.kind != "dart":
            return 0.0
        span = self.length_m - self.diameter_m
        return min(max((self.tip_length_m - self.radius_m) / span, 0.0), 1.0)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "diameter_m": self.diameter_m, "length_m": self.length_m,
                "tip_length_m": self.tip_length_m, "reference_point": "centre",
                "shape": "sphere" if self.kind == "ball" else "capsule along the velocity"}


def object_shape(cfg: SimConfig) -> ObjectShape:
    if cfg.object == "ball":
        return ObjectShape("ball", cfg.ball.diameter_m, 0.0, 0.0)
    d = cfg.dart
    return ObjectShape("dart", d.diameter_m, d.length_m, d.tip_length_m)


def capsule(shape: ObjectShape, pos, vel) -> tuple[np.ndarray, np.ndarray]:
    """Front and back sphere centres (..., 3) of the object at these centre states."""
    pos = np.asarray(pos, dtype=np.float64)
    if shape.half_axis_m == 0.0:
        return pos, pos
    vel = np.asarray(vel, dtype=np.float64)
    norm = np.linalg.norm(vel, axis=-1, keepdims=True)
    # At rest (never for a flying dart) fall back to pointing at the camera.
    u = np.where(norm > 1e-9, vel / np.maximum(norm, 1e-12), np.array([0.0, 0.0, -1.0]))
    off = shape.half_axis_m * u
    return pos + off, pos - off


@dataclass(frozen=True)
class Scene:
    kind: str
    shape: ObjectShape
    trajectory: Trajectory
    t_end_us: float
    lux: float
    background_mean: float
    body_reflectance: float
    tip_reflectance: float

    def impact(self) -> dict:
        pos, vel = self.trajectory.state(self.trajectory.t_impact_us)
        x, y = float(pos[0]), float(pos[1])
        r, th = polar(x, y)
        return {
            "t_us": float(self.trajectory.t_impact_us),
            "x_m": x, "y_m": y, "r_m": float(r), "theta_deg": float(th),
            "r_bin": int(r_bin(r)), "theta_bin": int(theta_bin(th)),
            "velocity_mps": [float(v) for v in vel],
            "speed_mps": float(np.linalg.norm(vel)),
        }

    def t_near_us(self, z_near_m: float) -> float:
        """When the object's front first comes within ``z_near_m`` of the camera plane."""
        tr = self.trajectory
        a, b = capsule(self.shape, tr.pos, tr.vel)
        front = np.minimum(a[:, 2], b[:, 2]) - self.shape.radius_m
        idx = np.nonzero((front <= z_near_m) & (tr.t_us >= tr.t_appear_us))[0]
        return float(tr.t_us[idx[0]]) if idx.size else float(tr.t_impact_us)


def sample_scene(cfg: SimConfig, rng: np.random.Generator) -> Scene:
    sc = cfg.scene
    t_start = sc.preroll_us + rng.uniform(0.0, sc.start_jitter_us)
    if cfg.object == "ball":
        traj = ball_flight(rng, cfg.ball, sc, t_start)
    else:
        traj = dart_flight(rng, cfg.dart, sc, t_start)
    lux = math.exp(rng.uniform(math.log(sc.lux_min), math.log(sc.lux_max)))
    bg = rng.uniform(sc.background_min, sc.background_max)
    body = rng.uniform(sc.object_reflectance_min, sc.object_reflectance_max)
    tip = body
    if cfg.object == "dart":
        tip = _tip_reflectance(rng, body, sc)
    return Scene(cfg.object, object_shape(cfg), traj, traj.t_impact_us + sc.postroll_us,
                 lux, bg, body, tip)


def _tip_reflectance(rng, body: float, sc) -> float:
    tip = body
    for _ in range(100):
        tip = rng.uniform(sc.tip_reflectance_min, sc.tip_reflectance_max)
        if abs(math.log(tip / body)) >= sc.tip_contrast_min:
            return tip
    return tip


def transformed(scene: Scene, rotation_deg: float = 0.0,
                shift_m: tuple[float, float] = (0.0, 0.0)) -> Scene:
    """The same scene with the flight rotated by ``rotation_deg`` about the optical axis (+X
    towards +Y) and then translated by ``shift_m`` = (ΔX, ΔY) parallel to the camera plane.

    Depth and timing are unchanged, so the impact moves to R_z·(X, Y) + (ΔX, ΔY) at the same
    time. With ``simulate(..., scene=transformed(...))`` this is the ground truth the event
    augmentations (``edge_ttc.augment``) are checked against.
    """
    a = math.radians(rotation_deg)
    rot = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0],
                    [0.0, 0.0, 1.0]])
    tr = scene.trajectory
    pos = tr.pos @ rot.T + np.array([shift_m[0], shift_m[1], 0.0])
    traj = dataclasses.replace(tr, pos=pos, vel=tr.vel @ rot.T)
    return dataclasses.replace(scene, trajectory=traj)
