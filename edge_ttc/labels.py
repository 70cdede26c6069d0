"""Ground truth per readout: time to collision, impact point, (R, θ) and their bins, visibility.

The truth of a recording is its trajectory (``trajectory.csv``: the object centre in the camera
frame, motion-capture style) and its ``recording.json`` (intrinsics, object size). The impact is
where the sampled trajectory crosses Z = 0 (docs/design.md §5), interpolated linearly between
samples, so a recording written by any rig, simulated or not, gets its labels the same way.

    truth = load_truth("recordings/dart_00003")
    lab = labels_at(truth, t_us, "dart")      # or labels_at("recordings/dart_00003", ...)
    lab["tau_s"], lab["r_bin"], lab["theta_bin"], lab["in_view"]
    truth.t_first_event_us                    # the object's first events

``GroundTruth.transformed`` moves the flight the way ``edge_ttc.augment`` moves its events, so the
labels of an augmented example are those of the transformed trajectory by construction.
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from edge_ttc.bins import R_EDGES_M, THETA_EDGES_DEG, polar, r_bin, theta_bin
from edge_ttc.errors import EdgeTTCError
from edge_ttc.profiles import Profile, load_profile


class LabelError(EdgeTTCError, ValueError):
    """A recording's ground truth is missing, unreadable or has no impact."""


@dataclass(frozen=True)
class Impact:
    t_us: float
    x_m: float
    y_m: float

    @property
    def r_m(self) -> float:
        return math.hypot(self.x_m, self.y_m)

    @property
    def theta_deg(self) -> float:
        return float(polar(self.x_m, self.y_m)[1])


OPENCV_DISTORTION = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def distortion_terms(dist) -> dict[str, float]:
    """A recording.json ``camera.distortion`` as named terms: the simulator's mapping
    (``{"model": "radial", "k1": .., "k2": ..}``), or the list calibration tools write in
    OpenCV's order ``[k1, k2, p1, p2, k3, ...]``. None: no distortion."""
    if dist is None:
        return {}
    if isinstance(dist, list | tuple):
        if len(dist) > len(OPENCV_DISTORTION):
            raise ValueError(f"{len(dist)} distortion terms; OpenCV's list has at most "
                             f"{len(OPENCV_DISTORTION)}")
        return {k: float(v) for k, v in zip(OPENCV_DISTORTION, dist, strict=False)}
    if isinstance(dist, dict):
        return {k: float(v) for k, v in dist.items() if k in OPENCV_DISTORTION}
    raise TypeError(f"distortion must be a mapping or a list, got {type(dist).__name__}")


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """A recording's trajectory and metadata (never its events; those are read separately).

    ``t_us`` (n,) sample times, ``pos`` (n, 3) object centre in metres, camera frame (X right,
    Y down, Z out of the sensor). ``meta`` is the recording.json document.
    """

    name: str
    meta: dict
    t_us: np.ndarray
    pos: np.ndarray
    folder: Path | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        for a in (self.t_us, self.pos):
            a.setflags(write=False)

    # -- loading -----------------------------------------------------------------------------
    @classmethod
    def from_folder(cls, folder: str | os.PathLike) -> GroundTruth:
        from edge_ttc.sim.recording import SimulationError, load_recording

        folder = Path(folder)
        try:
            meta, t, pos = load_recording(folder)
        except SimulationError as exc:
            raise LabelError(str(exc)) from None
        return cls(folder.name, meta, np.asarray(t, np.float64), np.asarray(pos, np.float64),
                   folder)

    @classmethod
    def from_sim(cls, result, name: str = "sim") -> GroundTruth:
        """From an in-memory ``edge_ttc.sim.SimResult`` (what ``write_recording`` would write)."""
        t = np.asarray(result.traj_t_us, np.float64)
        return cls(name, copy.deepcopy(result.meta), t, np.array(result.traj_pos, np.float64))

    # -- geometry ----------------------------------------------------------------------------
    @cached_property
    def camera(self):
        """The pinhole with radial k1, k2 distortion (the simulator's model)."""
        from edge_ttc.sim.camera import Camera

        try:
            c = self.meta["camera"]
            dist = distortion_terms(c.get("distortion"))
            return Camera(int(c["width"]), int(c["height"]), float(c["fx"]), float(c["fy"]),
                          float(c["cx"]), float(c["cy"]), float(dist.get("k1", 0.0)),
                          float(dist.get("k2", 0.0)))
        except (KeyError, TypeError, ValueError) as exc:
            raise LabelError(f"{self._where}: recording.json has no usable 'camera' "
                             f"({exc!r})") from None

    @property
    def camera_is_exact(self) -> bool:
        """False when recording.json has lens terms ``camera`` leaves out (the tangential p1,
        p2 and the k3 of an OpenCV model): fine for visibility, not for moving events."""
        try:
            dist = distortion_terms(self.meta.get("camera", {}).get("distortion"))
        except (TypeError, ValueError) as exc:
            raise LabelError(f"{self._where}: recording.json has no usable 'camera' "
                             f"distortion ({exc})") from None
        return all(float(dist.get(k, 0.0)) == 0.0 for k in ("p1", "p2", "k3"))

    @cached_property
    def shape(self):
        """The object as the simulator's capsule (a ball is a capsule of zero length)."""
        from edge_ttc.sim.scene import ObjectShape

        try:
            o = self.meta["object"]
            return ObjectShape(str(o["kind"]), float(o["diameter_m"]),
                               float(o.get("length_m", 0.0)), float(o.get("tip_length_m", 0.0)))
        except (KeyError, TypeError, ValueError) as exc:
            raise LabelError(f"{self._where}: recording.json has no usable 'object' "
                             f"({exc!r})") from None

    @cached_property
    def vel(self) -> np.ndarray:
        v = np.gradient(self.pos, self.t_us * 1e-6, axis=0)
        v.setflags(write=False)
        return v

    def state(self, t_us) -> tuple[np.ndarray, np.ndarray]:
        """Centre position and velocity at ``t_us``: linear between samples, and continued
        with the end velocities outside them (the first sample can come up to one sample
        period after the object's first events)."""
        t = np.asarray(t_us, np.float64)
        vel = np.stack([np.interp(t, self.t_us, self.vel[:, k]) for k in range(3)], axis=-1)
        pos = np.stack([np.interp(t, self.t_us, self.pos[:, k]) for k in range(3)], axis=-1)
        lo, hi = self.t_us[0], self.t_us[-1]
        before = (np.minimum(t - lo, 0.0) * 1e-6)[..., None]
        after = (np.maximum(t - hi, 0.0) * 1e-6)[..., None]
        pos = pos + before * self.vel[0] + after * self.vel[-1]
        return pos, vel

    def capsule(self, t_us) -> tuple[np.ndarray, np.ndarray]:
        """Front and back sphere centres (..., 3) of the object at ``t_us``."""
        from edge_ttc.sim.scene import capsule

        pos, vel = self.state(t_us)
        return capsule(self.shape, pos, vel)

    def object_box(self, t_us) -> np.ndarray:
        """Sensor-pixel bounding boxes (..., 4) = (u0, v0, u1, v1) of the silhouette at
        ``t_us``; NaN where any part of the object is at or behind the camera plane."""
        a, b = self.capsule(t_us)
        cam, rho = self.camera, self.shape.radius_m
        ea, eb = cam.sphere_extent(a, rho), cam.sphere_extent(b, rho)
        box = np.concatenate([np.minimum(ea[..., :2], eb[..., :2]),
                              np.maximum(ea[..., 2:], eb[..., 2:])], axis=-1)
        behind = np.minimum(a[..., 2], b[..., 2]) - rho <= 0
        return np.where(behind[..., None], np.nan, box)

    # -- the impact --------------------------------------------------------------------------
    @cached_property
    def impact(self) -> Impact:
        """Where the sampled trajectory first crosses Z = 0 going down (linear interpolation)."""
        z = self.pos[:, 2]
        idx = np.nonzero((z[:-1] > 0) & (z[1:] <= 0))[0]
        if idx.size == 0:
            raise LabelError(f"{self._where}: the trajectory never crosses the camera plane "
                             "(Z = 0): no impact, no labels")
        i = int(idx[0])
        w = z[i] / (z[i] - z[i + 1])
        p = self.pos[i] + w * (self.pos[i + 1] - self.pos[i])
        t = self.t_us[i] + w * (self.t_us[i + 1] - self.t_us[i])
        return Impact(float(t), float(p[0]), float(p[1]))

    @property
    def t_first_event_us(self) -> int | None:
        """The object's first events (µs), as the recording states it."""
        v = self.meta.get("t_first_event_us")
        return None if v is None else int(v)

    @property
    def t_appear_us(self) -> float:
        return float(self.meta.get("t_appear_us", -math.inf))

    @property
    def t_gone_us(self) -> float:
        """After this the object makes no more events (the simulator stops drawing it when it
        comes within its near plane); +inf when the recording does not say."""
        v = self.meta.get("t_near_us")
        return math.inf if v is None else float(v)

    # -- augmentation ------------------------------------------------------------------------
    def transformed(self, rotation_deg: float = 0.0,
                    shift_m: tuple[float, float] = (0.0, 0.0),
                    variant: str | None = None) -> GroundTruth:
        """The flight rotated by ``rotation_deg`` about the optical axis (+X towards +Y), then
        translated by ``shift_m`` parallel to the camera plane (as ``sim.scene.transformed``)."""
        rot = rotation_z(rotation_deg)
        pos = self.pos @ rot.T + np.array([shift_m[0], shift_m[1], 0.0])
        meta = copy.deepcopy(self.meta)
        aug = {"rotation_deg": float(rotation_deg), "shift_m": [float(s) for s in shift_m]}
        meta["augmentation"] = [*meta.get("augmentation", []), aug]
        out = GroundTruth(variant or self.name, meta, self.t_us.copy(), pos, self.folder)
        imp = out.impact
        meta["impact"] = {"t_us": imp.t_us, "x_m": imp.x_m, "y_m": imp.y_m, "r_m": imp.r_m,
                          "theta_deg": imp.theta_deg}
        return out

    @property
    def _where(self) -> str:
        return str(self.folder) if self.folder is not None else f"recording {self.name!r}"


def rotation_z(rotation_deg: float) -> np.ndarray:
    a = math.radians(rotation_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def load_truth(recording: str | os.PathLike | GroundTruth) -> GroundTruth:
    if isinstance(recording, GroundTruth):
        return recording
    return GroundTruth.from_folder(recording)


def crop_region(profile: Profile) -> tuple[int, int, int, int]:
    """The part of the sensor the network sees: (u0, v0, u1, v1) sensor pixels, exclusive."""
    fb = profile.filterbank
    x0, y0, w, h = fb.crop
    d = fb.downscale
    return x0 * d, y0 * d, (x0 + w) * d, (y0 + h) * d


def labels_at(recording: str | os.PathLike | GroundTruth, t_us,
              profile: str | os.PathLike | Profile) -> dict[str, np.ndarray]:
    """Labels for readouts at ``t_us`` (µs, any 1-D array).

    ``tau_s`` = T_impact − t (s; negative after the impact), the impact point (X, Y) and its
    polar form (R in metres, θ in degrees from +X towards +Y) with their bins (edges of
    ``edge_ttc.bins``, the ones every model contract states), and ``in_view``: the object has
    appeared, still makes events, and its silhouette overlaps the profile's crop.
    """
    truth = load_truth(recording)
    prof = load_profile(profile)
    t = np.atleast_1d(np.asarray(t_us, np.float64))
    if t.ndim != 1:
        raise LabelError(f"t_us must be 1-D, got shape {t.shape}")
    imp = truth.impact
    n = t.size
    r, th = polar(imp.x_m, imp.y_m)
    return {
        "t_us": t.astype(np.int64),
        "tau_s": (imp.t_us - t) * 1e-6,
        "impact_x_m": np.full(n, imp.x_m),
        "impact_y_m": np.full(n, imp.y_m),
        "r_m": np.full(n, float(r)),
        "theta_deg": np.full(n, float(th)),
        "r_bin": np.full(n, int(r_bin(r, R_EDGES_M)), np.int64),
        "theta_bin": np.full(n, int(theta_bin(th, THETA_EDGES_DEG)), np.int64),
        "in_view": in_view(truth, t, prof),
    }


def in_view(truth: GroundTruth, t_us: np.ndarray, profile: Profile) -> np.ndarray:
    u0, v0, u1, v1 = crop_region(profile)
    box = truth.object_box(t_us)
    with np.errstate(invalid="ignore"):
        overlap = (box[:, 0] < u1) & (box[:, 2] > u0) & (box[:, 1] < v1) & (box[:, 3] > v0)
    return overlap & (t_us >= truth.t_appear_us) & (t_us <= truth.t_gone_us)


def readout_times(truth: GroundTruth, profile: str | os.PathLike | Profile,
                  stride: int = 1) -> np.ndarray:
    """The readouts that become examples: every ``stride``-th readout boundary b of the
    profile with t_first_event < b < T_impact, i.e. each tensor holds some of the object's
    events and its τ is positive (from the first events to the impact)."""
    fb = load_profile(profile).filterbank
    p = fb.readout_period_us
    t0 = truth.t_first_event_us
    if t0 is None:
        raise LabelError(f"{truth._where}: recording.json has no t_first_event_us (the object "
                         "made no events?)")
    first = (t0 // p + 1) * p
    last = math.ceil(truth.impact.t_us / p) * p - p  # largest boundary < T_impact
    return np.arange(first, last + 1, p * max(int(stride), 1), dtype=np.int64)
