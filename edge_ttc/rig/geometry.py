"""Rigid transforms between the rig's frames, and the few pieces of geometry around them.

Frames: ``cam`` is the DVS camera (OpenCV axes: X right, Y down, Z out of the sensor), ``mocap``
the motion-capture world, ``board`` the LED board (origin at LED (0, 0), X along the columns,
Y along the rows, Z into the board, so its LED side faces -Z). ``Rigid(R, t)`` maps points of
its source frame into its target frame: ``p_target = R @ p_source + t``, and its name says which
(``cam_from_mocap``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Rigid:
    R: np.ndarray  # (3, 3) rotation
    t: np.ndarray  # (3,) translation, metres

    def __post_init__(self):
        object.__setattr__(self, "R", np.array(self.R, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "t", np.array(self.t, dtype=np.float64).reshape(3))

    @classmethod
    def identity(cls) -> Rigid:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_rvec(cls, rvec, tvec) -> Rigid:
        return cls(rodrigues(np.asarray(rvec, np.float64).reshape(3)), tvec)

    def apply(self, points) -> np.ndarray:
        """(..., 3) points of the source frame -> the target frame."""
        return np.asarray(points, np.float64) @ self.R.T + self.t

    def inverse(self) -> Rigid:
        return Rigid(self.R.T, -self.R.T @ self.t)

    def compose(self, other: Rigid) -> Rigid:
        """``self ∘ other``: apply ``other`` first."""
        return Rigid(self.R @ other.R, self.R @ other.t + self.t)

    def rvec(self) -> np.ndarray:
        return rotation_vector(self.R)

    def to_dict(self) -> dict:
        return {"R": self.R.tolist(), "t_m": self.t.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Rigid:
        return cls(np.array(d["R"], np.float64), np.array(d["t_m"], np.float64))


def rodrigues(rvec) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis times angle, radians)."""
    r = np.asarray(rvec, np.float64)
    a = float(np.linalg.norm(r))
    if a < 1e-15:
        return np.eye(3)
    k = r / a
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * (kx @ kx)


def rotation_vector(R) -> np.ndarray:
    """Rotation vector of a rotation matrix (inverse of ``rodrigues``)."""
    R = np.asarray(R, np.float64)
    c = min(max((np.trace(R) - 1) / 2, -1.0), 1.0)
    a = math.acos(c)
    if a < 1e-12:
        return np.zeros(3)
    if math.pi - a < 1e-6:
        # near 180°: the axis is the eigenvector of eigenvalue 1
        w, v = np.linalg.eigh((R + R.T) / 2)
        return v[:, int(np.argmax(w))] * a
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * math.sin(a))
    return axis * a


def rotation_angle_deg(Ra, Rb) -> float:
    """The angle of the rotation taking ``Rb`` to ``Ra`` (degrees)."""
    c = (np.trace(np.asarray(Ra) @ np.asarray(Rb).T) - 1) / 2
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))


def kabsch(src, dst, weights=None) -> tuple[Rigid, float]:
    """Least-squares rigid transform with ``dst ≈ R @ src + t`` and its RMS residual (metres).

    Needs at least three points that are not on one line.
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    w = np.ones(src.shape[0]) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    cs = w @ src
    cd = w @ dst
    h = ((src - cs) * w[:, None]).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    R = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = cd - R @ cs
    res = dst - (src @ R.T + t)
    return Rigid(R, t), float(math.sqrt(np.mean(np.sum(res * res, axis=1))))


def mean_rigid(transforms: list[Rigid]) -> Rigid:
    """The chordal mean of rotations (SVD-projected) and the mean of translations."""
    m = sum(tr.R for tr in transforms) / len(transforms)
    u, _, vt = np.linalg.svd(m)
    R = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return Rigid(R, np.mean([tr.t for tr in transforms], axis=0))


def look_rotation(forward, up_hint) -> np.ndarray:
    """A rotation whose columns are (X, Y, Z) axes with Z along ``forward`` and Y as close to
    ``-up_hint`` as possible (OpenCV's Y points down)."""
    z = np.asarray(forward, np.float64)
    z = z / np.linalg.norm(z)
    down = -np.asarray(up_hint, np.float64)
    y = down - (down @ z) * z
    if np.linalg.norm(y) < 1e-9:
        y = np.cross(z, [1.0, 0.0, 0.0])
    y = y / np.linalg.norm(y)
    x = np.cross(y, z)
    return np.column_stack([x, y, z])
